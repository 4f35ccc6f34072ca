"""A command's folder of outputs, written whole or not at all.

Every command that writes a set of files (``synth``, ``piv``, ``compare``,
``demo``) writes it through :class:`OutputSet`:

1. **The target is checked** before anything is written
   (:func:`check_target`). Refused: an empty path, the current folder or a
   folder that contains it (``.``, ``..``), the home folder or one that
   contains it, the file system's root, and an existing file. An absent or
   empty folder is taken. So is a folder that is a complete earlier output of
   the same command: it holds a ``manifest.json`` of the same ``format`` and no
   file that the manifest does not list, each at its listed size. Any other
   non-empty folder (someone's data, another command's output, an output with
   files added or changed by hand) is refused unless ``overwrite`` is given.
   Either way the old folder is replaced whole: its files, stale ones
   included, are gone once the new set is in place.
2. **The files are written into a hidden folder beside the target**,
   ``.NAME.tmp-<pid>-<random>`` in the target's parent (the same file system,
   so the final rename is atomic).
3. **The manifest is written last**: ``manifest.json`` with ``format``
   (``"tomorecon.<kind>"``), ``version`` (1), ``tomorecon`` (the version that
   wrote it), the command's own keys, and ``files``: for every other file, by
   its path relative to the folder (``/``-separated), its ``sha256`` and size
   in ``bytes``. Every file and the folder are flushed to disk (``fsync``).
4. **The folder is swapped in**: the old target, if any, is renamed aside to
   ``.NAME.old-<pid>-<random>``, the new folder renamed onto the target, and
   the old one renamed to ``.NAME.del-<pid>-<random>`` and deleted. Another
   run into the same target waits for the swap (an ``flock`` on the parent
   folder), and the last run to finish wins, whole.

An exception or an interrupt (Ctrl-C) inside the ``with`` block deletes the
hidden folder and leaves the target as it was; so does a target that stopped
being acceptable while the files were written (it is checked again before the
swap).

What a killed process (SIGKILL, a power cut after the ``fsync``) can leave: a
hidden ``.NAME.tmp-*`` folder beside an untouched target, never a half-written
target. Killed in the instant between the two renames, the target is missing
and the old set waits, complete, in ``.NAME.old-*``; killed while the old set
is deleted, a partial ``.NAME.del-*`` is left beside the complete new target.
The next run into the same target cleans up first: it renames a waiting
``.NAME.old-*`` back onto a missing target, then deletes every other
``.NAME.tmp-*``, ``.NAME.old-*`` and ``.NAME.del-*`` folder that no live
process holds (each run holds an ``flock`` on its hidden folder while it
writes, which dies with the process). Where ``flock`` is not available
(Windows) or refused (some network file systems), hidden folders are left
alone rather than risk deleting one in use.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import secrets
import shutil
from pathlib import Path

from tomorecon.core.errors import TomoreconError

__all__ = ["MANIFEST", "AtomicFolder", "OutputSet", "check_target", "read_manifest"]

#: The manifest's name inside every output folder.
MANIFEST = "manifest.json"

#: Keys of the manifest that :class:`OutputSet` writes itself.
RESERVED = ("format", "version", "tomorecon", "files")


def _format(kind: str) -> str:
    return f"tomorecon.{kind}"


def read_manifest(folder: str | Path) -> dict | None:
    """The ``manifest.json`` of ``folder`` as a dict, or None when it has none (or no dict)."""
    try:
        data = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _files(folder: Path) -> list[Path]:
    """Every non-directory under ``folder`` (symbolic links included, not followed)."""
    out = []
    for root, dirs, names in os.walk(folder):
        dirs.sort()
        out += [Path(root) / n for n in sorted(names)]
        # a link to a folder is a file of the set, not a folder to walk
        out += [Path(root) / d for d in dirs if (Path(root) / d).is_symlink()]
    return sorted(out)


def _foreign_reason(folder: Path, kind: str) -> str | None:
    """Why ``folder`` is not a complete earlier output of ``kind``; None when it is."""
    manifest = read_manifest(folder)
    if manifest is None:
        return f"it has no readable {MANIFEST}"
    if manifest.get("format") != _format(kind):
        return f"its {MANIFEST} is not a {_format(kind)} set"
    listed = manifest.get("files")
    if not isinstance(listed, dict):
        return f"its {MANIFEST} lists no files"
    for f in _files(folder):
        rel = f.relative_to(folder).as_posix()
        if rel == MANIFEST:
            continue
        meta = listed.get(rel)
        if not isinstance(meta, dict):
            return f"{rel} is not in its {MANIFEST}"
        if f.is_symlink() or f.stat().st_size != meta.get("bytes"):
            return f"{rel} differs from its {MANIFEST}"
    return None


def check_target(target: str | Path, kind: str, *, overwrite: bool = False,
                 option: str = "out_dir", overwrite_option: str = "overwrite=True") -> Path:
    """Check that ``target`` may receive a ``kind`` output set; return it resolved.

    Parameters
    ----------
    target : str or Path
        The output folder, as the user gave it.
    kind : str
        The command (``"synth"``, ``"piv"``, ...): the manifest's format is
        ``"tomorecon.<kind>"``.
    overwrite : bool
        Accept a non-empty folder that is not a complete ``kind`` output.
    option, overwrite_option : str
        How the user names the folder and the overwrite switch, for the
        messages (the CLI passes ``"argument -o/--out"`` and ``"--overwrite"``).

    Raises
    ------
    TomoreconError
        For the targets refused in the module's description.
    """
    text = os.fspath(target)
    if not text.strip():
        raise TomoreconError(f"{option}: an empty path would mean the current folder; "
                             f"name an output folder")
    path = Path(text).expanduser().resolve()
    for name, folder in (("the current folder", Path.cwd().resolve()),
                         ("the home folder", Path.home().resolve())):
        if path == folder or path in folder.parents:
            what = name if path == folder else f"a folder that contains {name}"
            raise TomoreconError(f"{option}: {text!r} is {what}, which a set of outputs "
                                 f"would replace whole; name an output folder of its own")
    if path.exists() and not path.is_dir():
        raise TomoreconError(f"{option}: {text!r} is a file, not a folder")
    if path.is_dir() and not overwrite and any(path.iterdir()):
        reason = _foreign_reason(path, kind)
        if reason is not None:
            raise TomoreconError(
                f"{option}: {text!r} is not empty and not a complete tomorecon {kind} output "
                f"({reason}); name another folder, or pass {overwrite_option} to replace it "
                f"and everything in it")
    return path


# --- locks -------------------------------------------------------------------------------


def _lock(path: Path, *, wait: bool) -> int | None:
    """An exclusive ``flock`` on a folder: its descriptor, or None if taken or unsupported."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows: no locks
        return None
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except OSError:
        os.close(fd)
        return None
    return fd


def _unlock(fd: int | None) -> None:
    if fd is not None:
        os.close(fd)  # closing the descriptor releases the flock


def _fsync(path: Path) -> None:
    """Flush a file or a folder to disk, where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - Windows cannot open a folder
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover - some file systems refuse fsync on folders
        pass
    finally:
        os.close(fd)


def _hash_and_sync(path: Path) -> dict:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
        os.fsync(fh.fileno())
    return {"sha256": h.hexdigest(), "bytes": path.stat().st_size}


def _hidden(target: Path, tag: str) -> Path:
    return target.with_name(f".{target.name}.{tag}-{os.getpid()}-{secrets.token_hex(4)}")


def _recover(target: Path) -> None:
    """Clean up after killed runs into ``target`` (the caller holds the parent's lock)."""
    parent = target.parent
    if not parent.is_dir():
        return
    olds = sorted(parent.glob(f".{target.name}.old-*"))
    rest = sorted(parent.glob(f".{target.name}.tmp-*")) + sorted(
        parent.glob(f".{target.name}.del-*"))
    for hidden in olds + rest:
        fd = _lock(hidden, wait=False)
        if fd is None:  # a live run's, or no locks here: leave it
            continue
        try:
            if hidden in olds and not os.path.lexists(target):
                os.rename(hidden, target)  # killed between the two renames: the old set
            else:
                shutil.rmtree(hidden, ignore_errors=True)
        finally:
            _unlock(fd)


class AtomicFolder:
    """A hidden folder beside ``target`` to write into, renamed onto it on success.

    The protocol every folder tomorecon writes follows (output sets, Zarr
    stores): the hidden folder is locked while it is written, the parent's lock
    is held around the clean-up of killed runs and around the swap, an old
    target is renamed aside, the new folder renamed into place, and the old one
    deleted; on any failure the hidden folder (and any parent created for it)
    is removed and the target is left as it was.

    Parameters
    ----------
    target : Path
        The final folder (resolved).
    check : callable
        Called under the parent's lock before the folder is made and again before
        the swap (the target may have changed meanwhile); raises to refuse.
    changed : str
        The message of the error raised when another process put a folder at
        ``target`` during the swap.

    Use ``with AtomicFolder(...) as folder:`` and write into ``folder``; the swap
    happens when the block ends without an exception.
    """

    def __init__(self, target: Path, check, changed: str = "the target changed meanwhile"):
        self.target = target
        self.check = check
        self.changed = changed
        self.dir: Path | None = None
        self._fd: int | None = None
        self._made: list[Path] = []

    def __enter__(self) -> Path:
        parent = self.target.parent
        self._made = [p for p in (parent, *parent.parents) if not p.exists()]  # deepest first
        try:
            parent.mkdir(parents=True, exist_ok=True)
            with self._parent_lock():
                _recover(self.target)
                # a killed run's folder may have been restored: check again
                self.check()
                self.dir = _hidden(self.target, "tmp")
                self.dir.mkdir()
                # locked before another run's clean-up can see it
                self._fd = _lock(self.dir, wait=False)
        except BaseException:
            self.discard()
            raise
        return self.dir

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            if exc_type is None:
                self._commit()
        except BaseException:
            self.discard()
            raise
        if exc_type is not None:
            self.discard()
        return False

    @contextlib.contextmanager
    def _parent_lock(self):
        fd = _lock(self.target.parent, wait=True)
        try:
            yield
        finally:
            _unlock(fd)

    def discard(self) -> None:
        """Remove the hidden folder and the parents created for it."""
        _unlock(self._fd)
        self._fd = None
        if self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
        for p in self._made:  # parents created for nothing: remove them again
            try:
                p.rmdir()
            except OSError:
                break

    def _commit(self) -> None:
        _fsync(self.dir)
        with self._parent_lock():
            self.check()  # the target may have changed while the files were written
            aside = None
            if os.path.lexists(self.target):
                aside = _hidden(self.target, "old")
                os.rename(self.target, aside)
            try:
                os.rename(self.dir, self.target)
            except BaseException as exc:  # an interrupt too: put the old folder back
                if aside is not None:
                    os.rename(aside, self.target)
                if getattr(exc, "errno", None) in (errno.ENOTEMPTY, errno.EEXIST):
                    raise TomoreconError(self.changed) from None
                raise
            _unlock(self._fd)
            self._fd = None
            self._made = []
            if aside is not None:
                # renamed first, so that a kill half-way through the deletion leaves a
                # folder the next run deletes, not an "old" folder it would restore
                doomed = _hidden(self.target, "del")
                os.rename(aside, doomed)
                if doomed.is_dir() and not doomed.is_symlink():
                    shutil.rmtree(doomed, ignore_errors=True)
                else:
                    doomed.unlink(missing_ok=True)
            _fsync(self.target.parent)


class OutputSet:
    """Write a folder of outputs completely or not at all (see the module's description).

    Parameters
    ----------
    target : str or Path
        The output folder.
    kind : str
        The command that writes it (``"synth"``, ``"piv"``, ``"compare"``,
        ``"demo"``); the manifest's ``format`` is ``"tomorecon.<kind>"``.
    overwrite : bool
        Replace a non-empty folder that is not a complete ``kind`` output.
    option, overwrite_option : str
        How the user names the folder and the switch, for error messages.

    Attributes
    ----------
    dir : Path
        The hidden folder to write into, inside the ``with`` block.
    target : Path
        The final folder (resolved).
    manifest : dict
        The command's own manifest keys; set them inside the block. The keys
        ``format``, ``version``, ``tomorecon`` and ``files`` are written by the
        set itself.

    Examples
    --------
    >>> with OutputSet("out", "compare") as out:            # doctest: +SKIP
    ...     (out.dir / "compare.md").write_text("# table")
    ...     out.manifest["title"] = "cube4"
    """

    def __init__(self, target: str | Path, kind: str, *, overwrite: bool = False,
                 option: str = "out_dir", overwrite_option: str = "overwrite=True"):
        self.kind = kind
        self.overwrite = bool(overwrite)
        self._given = target
        self._names = {"option": option, "overwrite_option": overwrite_option}
        self.target = check_target(target, kind, overwrite=overwrite, **self._names)
        self.manifest: dict = {}
        self.dir: Path | None = None
        self._folder: AtomicFolder | None = None

    def __repr__(self) -> str:
        return f"OutputSet({str(self.target)!r}, {self.kind!r}, overwrite={self.overwrite})"

    def final(self, path: str | Path = MANIFEST) -> Path:
        """Where a path inside :attr:`dir` (or relative to it) is once the set is in place.

        Spelt from the target as the caller gave it (a relative target gives a
        relative path); the default is the manifest's.
        """
        path = Path(path)
        rel = path.relative_to(self.dir) if path.is_absolute() else path
        return Path(os.fspath(self._given)).expanduser() / rel

    def __enter__(self) -> OutputSet:
        self._folder = AtomicFolder(
            self.target,
            lambda: check_target(self._given, self.kind, overwrite=self.overwrite,
                                 **self._names),
            changed=f"{self._names['option']}: {str(self._given)!r} changed while the "
                    f"outputs were written")
        self.dir = self._folder.__enter__()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                self._write_manifest()
            except BaseException:
                self._folder.discard()
                raise
        return self._folder.__exit__(exc_type, exc, tb)

    def _write_manifest(self) -> None:
        from tomorecon import __version__

        files = {}
        for f in _files(self.dir):
            rel = f.relative_to(self.dir).as_posix()
            if rel == MANIFEST:
                raise RuntimeError(f"{MANIFEST} is written by the output set, not by hand")
            files[rel] = _hash_and_sync(f)
        extra = {k: v for k, v in self.manifest.items() if k not in RESERVED}
        manifest = {**extra, "format": _format(self.kind), "version": 1,
                    "tomorecon": __version__, "files": files}
        path = self.dir / MANIFEST
        path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
        _hash_and_sync(path)
