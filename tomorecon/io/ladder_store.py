"""The SQLite store of a seeding ladder (``tomorecon advise --case``): one row per seeding.

A ladder reconstructs a synthetic case at several seeding densities, several
independent seedings each; a row is one ``(ppp, trial)`` with its measures (Q,
ghosts per particle, missed fraction, position error, and optionally the PIV
error). The store is bound to the ladder's spec (the case, method, trials,
seed), not to its list of densities, so a rerun with a longer ladder or more
refinement adds rows to the same file and skips those stored. The rig's
Monte-Carlo thresholds, computed once, are kept in ``meta`` too.

The file checks, the write-ahead log and the refusal of another ladder's store
are those of :class:`tomorecon.io.phase_store.SQLiteRowStore`.
"""

from __future__ import annotations

import json
import math
from typing import ClassVar

from tomorecon.core.display import short_value
from tomorecon.io.phase_store import SQLiteRowStore

#: The numbers of a row's ``measures``; ``piv_error`` only when the ladder measures PIV.
MEASURE_KEYS = ("quality", "ghosts", "missed", "position_error", "particles")


class LadderStore(SQLiteRowStore):
    """The store of ``advise --case``: ``meta`` (spec, thresholds) and ``instances`` rows.

    A row is ``{"ppp": float, "trial": int, "measures": dict, "seconds": float}``.
    See :class:`~tomorecon.io.phase_store.SQLiteRowStore` for the parameters
    and the checks.
    """

    FORMAT = "tomorecon.seeding_ladder"
    VERSION = 1
    KIND = "seeding-ladder store"
    HOLDS = "seeding ladder"
    TABLES: ClassVar[dict] = {"meta": ("key", "value"),
                              "instances": ("ppp", "trial", "measures", "seconds")}
    SCHEMA = (
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT)",
        "CREATE TABLE instances (ppp REAL, trial INTEGER, measures TEXT, seconds REAL,"
        " PRIMARY KEY (ppp, trial))",
    )
    COLUMNS = ("ppp", "trial", "measures", "seconds")
    KEY = ("ppp", "trial")
    LEGACY = False

    def add(self, row: dict) -> None:
        """Store one row, its ``measures`` as JSON (committed before returning)."""
        super().add({**row, "measures": json.dumps(row["measures"], sort_keys=True)})

    def _key_problem(self, key: tuple) -> str | None:
        ppp, trial = key
        if type(ppp) is not float or not math.isfinite(ppp) or ppp <= 0:
            return f"ppp = {ppp!r} is not a positive number"
        if type(trial) is not int or trial < 0:
            return f"trial = {trial!r} is not a nonnegative integer"
        return None

    def _row_problem(self, row: dict) -> str | None:
        problem = self._key_problem((row["ppp"], row["trial"]))
        if problem:
            return problem
        text = row["measures"]
        try:
            measures = json.loads(text)
        except (json.JSONDecodeError, TypeError):
            return f"measures = {short_value(text)} is not JSON"
        if not isinstance(measures, dict) or any(
                k not in measures or not (measures[k] is None or isinstance(measures[k],
                                                                            int | float))
                for k in MEASURE_KEYS):
            return f"measures = {short_value(text)} lacks one of {', '.join(MEASURE_KEYS)}"
        if row["seconds"] is not None and type(row["seconds"]) is not float:
            return f"seconds = {row['seconds']!r} is not a number"
        row["measures"] = measures
        return None

    def get_meta(self, key: str) -> str | None:
        """A value of ``meta`` (the thresholds' JSON), or None."""
        with self._sql("read") as con:
            cur = con.execute("SELECT value FROM meta WHERE key=?", (key,)).fetchone()
        return None if cur is None else cur[0]

    def set_meta(self, key: str, value: str) -> None:
        """Keep a value in ``meta``, committed before returning."""
        if key in ("format", "version", "spec"):
            raise ValueError(f"meta key {key!r} belongs to the store itself")
        self._writing()
        with self._sql("written") as con:
            con.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))
