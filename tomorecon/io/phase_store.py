"""The SQLite store of a phase-transition sweep: one row per instance, resumable.

Rows are committed as they arrive (WAL journal), so a killed sweep keeps every
row it had stored; a rerun of the same sweep skips them. The store knows the
sweep only as the JSON of its spec (:meth:`tomorecon.pipeline.PhaseSpec.to_json`).

A file is checked for what it claims to be before anything is written to it:
a path that is not a regular file, a file that is not SQLite (text, random
bytes, a truncated database) and an SQLite database that is not a phase store
(other tables, or a ``meta`` table without the format marker) are refused with
a :class:`~tomorecon.core.errors.TomoreconError`, and such a file is never
modified. Stores written before the marker existed (``meta`` holding only
``spec``, and the ``instances`` table) are accepted and given the marker when
opened for writing.

Closing a store opened for writing checkpoints the write-ahead log into the
main file (``PRAGMA wal_checkpoint(TRUNCATE)``), so after a run the ``.sqlite``
file alone is complete and may be copied like any file. While a sweep writes
into it, copy it with SQLite's backup (``sqlite3 FILE.sqlite ".backup
copy.sqlite"`` or :meth:`sqlite3.Connection.backup`), not ``cp``: rows still in
``FILE.sqlite-wal`` would be missing from a plain copy.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import stat
import struct
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from tomorecon.core.display import short_value
from tomorecon.core.errors import TomoreconError

#: The ``format`` and ``version`` rows of ``meta`` that mark a phase store.
FORMAT = "tomorecon.phase"
VERSION = 1
# row keys, in the order of the table's columns (the row's "unique" is unique_orthant)
_COLUMNS = ("d", "rho_index", "trial", "rho", "k", "m_red", "n_red", "full_rank", "unique",
            "unique_box", "methods", "seconds")
_TABLES = {
    "meta": ("key", "value"),
    "instances": ("d", "rho_index", "trial", "rho", "k", "m_red", "n_red", "full_rank",
                  "unique_orthant", "unique_box", "methods", "seconds"),
}
_SCHEMA = (
    "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)",
    "CREATE TABLE instances (d INTEGER, rho_index INTEGER, trial INTEGER,"
    " rho REAL, k INTEGER, m_red INTEGER, n_red INTEGER, full_rank INTEGER,"
    " unique_orthant INTEGER, unique_box INTEGER, methods TEXT, seconds REAL,"
    " PRIMARY KEY (d, rho_index, trial))",
)
_MAGIC = b"SQLite format 3\x00"
_HEADER_BYTES = 100


def _writable(path: Path) -> bool:
    """Whether ``path`` may be written: permitted, and not marked read-only.

    ``os.access`` alone says yes to root for any file; a file or folder with
    no write bit set is treated as read-only for everyone, as its owner meant.
    """
    return os.access(path, os.W_OK) and bool(path.stat().st_mode & 0o222)


class SQLiteRowStore:
    """A resumable SQLite store of rows: a ``meta`` table with the spec, an ``instances`` table.

    The file checks, the binding to a spec and the write-ahead log are shared;
    a subclass names its format (``FORMAT``, ``VERSION``), what it holds
    (``KIND``, ``HOLDS``), its tables and schema, its key columns and how a
    stored row is checked (:meth:`_row_problem`). :class:`PhaseStore` (the
    phase sweeps) and :class:`tomorecon.io.ladder_store.LadderStore` (the
    seeding ladders of ``advise --case``) are the two.

    Parameters
    ----------
    path : str or Path
        The store file. For writing, a missing file is created if its folder
        exists; an existing file must be a phase store (or an empty file or
        an empty SQLite database, which becomes one).
    read_only : bool
        Open for reading only: the file must exist, nothing is created or
        written (SQLite's URI ``mode=ro``; ``immutable=1`` when no sweep has
        the store open, so that no ``-wal`` or ``-shm`` file appears beside it).
    label : str
        How messages name the path: the parameter or option the user gave it
        by (``"argument --store"`` in the CLI).

    Raises
    ------
    TomoreconError
        If the path is a directory, is missing (or its folder is), cannot be
        read or (unless ``read_only``) written, is not an SQLite file, or is an
        SQLite database but not a phase store. Nothing has been written then.
    """

    FORMAT = FORMAT
    VERSION = VERSION
    KIND = "phase store"
    HOLDS = "phase sweep"
    TABLES = _TABLES
    SCHEMA = _SCHEMA
    COLUMNS = _COLUMNS
    KEY = ("d", "rho_index", "trial")
    #: Whether files from before the format marker (``meta`` holding only ``spec``) are taken.
    LEGACY = True

    def __init__(self, path: str | Path, *, read_only: bool = False, label: str = "path"):
        self.path = Path(path)
        self.read_only = bool(read_only)
        self.label = label
        self.con: sqlite3.Connection | None = None
        if self._check_path():
            kind, con = "empty", None
        else:
            con = self._connect_read_only()
            try:
                kind = self._kind(con)
            except BaseException:
                con.close()
                raise
        if self.read_only:
            if kind == "empty":
                if con is not None:
                    con.close()
                raise self._error(f"is empty: it holds no {self.HOLDS}")
            self.con = con
            return
        if con is not None:
            con.close()
        self._check_writable()
        self.con = self._open_for_writing(kind)

    # -- checks before anything is opened for writing ------------------------------------

    def _error(self, what: str) -> TomoreconError:
        return TomoreconError(f"{self.label}: {str(self.path)!r} {what}")

    def _check_path(self) -> bool:
        """Refuse what is not a readable SQLite file; True when the file is new or empty."""
        try:
            st = self.path.stat()
        except (FileNotFoundError, NotADirectoryError):
            st = None
        except OSError as exc:
            raise self._error(f"cannot be read ({exc.strerror})") from None
        if st is None:
            if self.read_only:
                raise TomoreconError(f"{self.label}: no such file {str(self.path)!r}")
            parent = self.path.parent
            if not parent.is_dir():
                what = "is not a folder" if parent.exists() else "does not exist"
                raise TomoreconError(f"{self.label}: no such folder {str(parent)!r} (it {what}) "
                                     f"for {str(self.path)!r}")
            return True
        if stat.S_ISDIR(st.st_mode):
            raise self._error("is a directory, not a store file")
        if not stat.S_ISREG(st.st_mode):
            raise self._error("is not a regular file")
        if st.st_size == 0:
            return True
        try:
            with open(self.path, "rb") as fh:
                head = fh.read(_HEADER_BYTES)
        except OSError as exc:
            raise self._error(f"cannot be read ({exc.strerror})") from None
        if not head.startswith(_MAGIC):
            raise self._error("is not an SQLite database (it lacks the SQLite header)")
        if len(head) < _HEADER_BYTES:
            raise self._error(f"is a truncated SQLite database ({st.st_size} bytes)")
        page = struct.unpack(">H", head[16:18])[0]
        page = 65536 if page == 1 else page
        counter, n_pages = struct.unpack(">II", head[24:32])
        valid_for = struct.unpack(">I", head[92:96])[0]
        if page < 512 or page & (page - 1):
            raise self._error("is not an SQLite database (its header is damaged)")
        # the header's page count is valid when its change counter matches (SQLite file format)
        if st.st_size % page or (n_pages and counter == valid_for
                                 and st.st_size < n_pages * page):
            raise self._error(f"is a truncated SQLite database ({st.st_size:,} bytes)")
        return False

    def _connect_read_only(self) -> sqlite3.Connection:
        # Without a -wal file no sweep has the store open: read it as immutable, so that
        # SQLite creates no -wal and -shm files beside it (mode=ro alone leaves them behind).
        wal = self.path.with_name(self.path.name + "-wal")
        query = "mode=ro" if wal.exists() else "mode=ro&immutable=1"
        try:
            return sqlite3.connect(f"{self.path.resolve().as_uri()}?{query}", uri=True,
                                   isolation_level=None)
        except sqlite3.DatabaseError as exc:
            raise self._error(f"cannot be opened ({exc})") from None

    def _foreign(self, detail: str) -> TomoreconError:
        return self._error(f"is an SQLite database but not a tomorecon {self.KIND} ({detail}); "
                           f"it was left unchanged")

    def _kind(self, con: sqlite3.Connection) -> str:
        """``"store"``, ``"legacy"`` (no format marker yet) or ``"empty"``; refuse the rest."""
        try:
            check = con.execute("PRAGMA quick_check").fetchone()[0]
            objects = con.execute("SELECT type, name FROM sqlite_master "
                                  "WHERE substr(name, 1, 7) != 'sqlite_'").fetchall()
        except sqlite3.DatabaseError as exc:
            raise self._error(f"is not a readable SQLite database ({exc})") from None
        if check != "ok":
            raise self._error(f"is a damaged SQLite database ({str(check).splitlines()[0]})")
        if not objects:
            return "empty"
        if sorted(objects) != sorted(("table", t) for t in self.TABLES):
            names = ", ".join(f"{t} {n}" for t, n in sorted(objects))
            raise self._foreign(f"it holds {names}")
        for table, columns in self.TABLES.items():
            found = tuple(r[1] for r in con.execute(f"PRAGMA table_info({table})"))
            if found != columns:
                raise self._foreign(f"its {table} table has the columns {', '.join(found)}")
        meta = dict(con.execute("SELECT key, value FROM meta").fetchall())
        if "format" not in meta:
            if not self.LEGACY or set(meta) - {"spec"}:
                raise self._foreign("its meta table has no format marker")
            return "legacy"
        if meta["format"] != self.FORMAT:
            raise self._foreign(f"its meta table names the format {meta['format']!r}")
        if meta.get("version") != str(self.VERSION):
            raise self._error(f"is a {self.KIND} of version {meta.get('version')!r}; this "
                              f"tomorecon reads version {self.VERSION}")
        return "store"

    def _check_writable(self) -> None:
        if self.path.exists() and not _writable(self.path):
            raise self._error("is read-only, and a sweep writes into its store: make it "
                              "writable or use another file")
        folder = self.path.parent
        if not _writable(folder):
            # SQLite keeps FILE-wal and FILE-shm beside the store while it writes
            raise self._error(f"cannot be written: its folder {str(folder)!r} is read-only")

    def _open_for_writing(self, kind: str) -> sqlite3.Connection:
        mode = "rw" if self.path.exists() else "rwc"
        try:
            con = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode={mode}", uri=True,
                                  isolation_level=None)
        except sqlite3.DatabaseError as exc:
            raise self._error(f"cannot be opened for writing ({exc})") from None
        try:
            con.execute("PRAGMA journal_mode=WAL")
            if kind != "store":
                con.execute("BEGIN IMMEDIATE")
                if kind == "empty":
                    if con.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]:
                        raise self._error("changed while it was being opened; try again")
                    for sql in self.SCHEMA:
                        con.execute(sql)
                con.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                [("format", self.FORMAT), ("version", str(self.VERSION))])
                con.execute("COMMIT")
        except sqlite3.DatabaseError as exc:
            con.close()
            raise self._error(f"cannot be written ({exc})") from None
        except BaseException:
            con.close()
            raise
        return con

    # -- the store ----------------------------------------------------------------------

    @contextmanager
    def _sql(self, action: str) -> Iterator[sqlite3.Connection]:
        if self.con is None:
            raise TomoreconError(f"{self.label}: the store {str(self.path)!r} is closed")
        try:
            yield self.con
        except sqlite3.DatabaseError as exc:
            raise self._error(f"could not be {action} ({exc})") from None

    def _writing(self) -> None:
        if self.read_only:
            raise self._error("was opened read-only")

    def bind(self, spec_json: str) -> None:
        """Record the sweep's spec (JSON), or check that the store holds the same sweep."""
        self._writing()
        with self._sql("written") as con:
            cur = con.execute("SELECT value FROM meta WHERE key='spec'").fetchone()
            if cur is None:
                con.execute("INSERT INTO meta VALUES ('spec', ?)", (spec_json,))
                return
        if cur[0] != spec_json:
            raise self._error(f"holds another sweep ({_difference(cur[0], spec_json)}); use "
                              f"another file for this sweep")

    def spec_json(self) -> str:
        """The spec the store was bound to, as JSON."""
        with self._sql("read") as con:
            cur = con.execute("SELECT value FROM meta WHERE key='spec'").fetchone()
        if cur is None:
            raise self._error("holds no sweep")
        if not isinstance(cur[0], str):
            raise self._error(f"holds a damaged sweep spec ({short_value(cur[0])})")
        return cur[0]

    def done(self) -> set[tuple]:
        """The keys (the ``KEY`` columns, ``(d, rho_index, trial)`` for a sweep) stored."""
        key = ", ".join(self.KEY)
        with self._sql("read") as con:
            keys = {tuple(r) for r in con.execute(f"SELECT {key} FROM instances")}
        bad = [k for k in keys if self._key_problem(k)]
        if bad:
            raise self._error(f"holds a damaged row {bad[0]}: {self._key_problem(bad[0])}")
        return keys

    def _key_problem(self, key: tuple) -> str | None:
        if not all(type(v) is int for v in key):
            return "its key is not three integers"
        return None

    def add(self, row: dict) -> None:
        """Store one row (committed before returning); a key already stored is kept."""
        self._writing()
        values = [row[c] for c in self.COLUMNS]
        with self._sql("written") as con:
            con.execute(f"INSERT OR IGNORE INTO instances VALUES "
                        f"({','.join('?' * len(values))})", values)

    def rows(self) -> list[dict]:
        """Every row, ordered by its key, checked and decoded (:meth:`_row_problem`).

        Raises
        ------
        TomoreconError
            If a row does not hold what the format says (a damaged or edited store).
        """
        with self._sql("read") as con:
            cur = con.execute(f"SELECT * FROM instances ORDER BY {', '.join(self.KEY)}")
            names = [c[0] for c in cur.description]
            records = cur.fetchall()
        out = []
        for r in records:
            row = dict(zip(names, r, strict=True))
            problem = self._row_problem(row)
            if problem:
                key = tuple(row[c] for c in self.KEY)
                raise self._error(f"holds a damaged row {key}: {problem}")
            out.append(row)
        return out

    def _row_problem(self, row: dict) -> str | None:
        """What is wrong with a stored row, or None; may decode JSON columns in place."""
        return _row_problem(row)

    def close(self) -> None:
        """Close the store; when it was written, fold the write-ahead log into the file.

        After the checkpoint the ``.sqlite`` file alone holds every row, so it can
        be copied like any file once the sweep has ended.
        """
        con, self.con = self.con, None
        if con is None:
            return
        try:
            if not self.read_only:
                # the rows are committed either way; another process still reading the log
                # only postpones the checkpoint to the next close
                with suppress(sqlite3.OperationalError):
                    con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        finally:
            con.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"



class PhaseStore(SQLiteRowStore):
    """The SQLite store of a phase sweep: a ``meta`` table with the spec, ``instances`` rows.

    See :class:`SQLiteRowStore` for the parameters and the checks.
    """


def _difference(stored: str, given: str) -> str:
    """Which parameters two spec JSONs differ in, for the refusal of another sweep."""
    try:
        a, b = json.loads(stored), json.loads(given)
    except (json.JSONDecodeError, TypeError):
        return f"stored: {short_value(stored, 80)}"
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return f"stored: {short_value(stored, 80)}"
    def show(value: object) -> str:
        text = json.dumps(value)
        return text if len(text) <= 40 else text[:37] + "..."

    parts = [f"{k} {show(a.get(k))} there, {show(b.get(k))} here"
             for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return "; ".join(parts) or "the same parameters written differently"


def _row_problem(row: dict) -> str | None:
    """What is wrong with a stored row, or None; decodes ``methods`` in place."""
    for c in ("d", "rho_index", "trial", "k", "m_red", "n_red"):
        if type(row[c]) is not int or row[c] < 0:
            return f"{c} = {row[c]!r} is not a nonnegative integer"
    if type(row["rho"]) is not float or not math.isfinite(row["rho"]) or row["rho"] <= 0:
        return f"rho = {row['rho']!r} is not a positive number"
    for c in ("full_rank", "unique_orthant", "unique_box"):
        if row[c] not in (0, 1, None) or type(row[c]) not in (int, type(None)):
            return f"{c} = {row[c]!r} is not 0, 1 or NULL"
    if row["seconds"] is not None and type(row["seconds"]) is not float:
        return f"seconds = {row['seconds']!r} is not a number"
    text = row["methods"]
    try:
        methods = json.loads(text) if text else {}
    except (json.JSONDecodeError, TypeError):
        return f"methods = {short_value(text)} is not JSON"
    if not isinstance(methods, dict) or not all(
            isinstance(v, dict) and isinstance(v.get("exact"), bool)
            and isinstance(v.get("error"), int | float) for v in methods.values()):
        return f"methods = {short_value(text)} is not an object of per-method results"
    row["methods"] = methods
    return None
