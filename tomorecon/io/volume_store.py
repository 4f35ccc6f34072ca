"""Zarr stores of recorded experiments: one reconstructed volume per frame, and vector fields.

Two stores, both zarr v3 groups that ``xarray.open_zarr(path)`` opens as a
Dataset (this module is the only one that imports zarr, inside the functions
that use it):

**The volume store** (``OUT.zarr``, :class:`VolumeStore`) is created empty,
with every frame's place reserved, and filled one frame at a time, by
workers in other processes as well; a run that is stopped resumes where it
left off.

* ``intensity``: float32 (n_frames, nx, ny, nz), dimensions ``frame, x, y,
  z``, one chunk of at most 64^3 voxels (1 MiB) per frame and block,
  Zstandard level 3, fill value NaN: a frame not yet written
  reads as NaN. Attributes ``units`` (``"counts"``) and ``long_name``.
* ``frame`` (int64, the frame numbers, not necessarily from 0), ``x``, ``y``,
  ``z`` (float64, voxel centres in mm, ``origin_mm + (i + 1/2) voxel_mm``, the
  convention of :mod:`tomorecon.io.volume_files`), and ``time`` (float64 s,
  ``frame * dt``) when a frame interval is given.
* ``done``: bool (n_frames,), one chunk per frame, for xarray users.
* group attributes: ``{"tomorecon": {"kind": "volumes", "version", "run",
  "origin_mm", "voxel_size_mm", "shape", "dt_s"}}``, ``run`` being the JSON of the
  configuration the store belongs to (rig, grid, preprocessing, method...).

The metadata is consolidated once, when the store is created: the arrays
never change shape afterwards, and writing a frame touches only its chunks.

**A frame is done iff its marker exists**: ``OUT.zarr/.tomorecon/frames/
<frame>.json``, a small JSON file of what the caller reports for the frame
(timings, status, counts), written atomically after the frame's chunks. The
``done`` array is set after the marker; on resume the markers are the truth.
A frame whose chunks were written but not marked (a worker killed between
the two) is not done, and a resume writes it again. zarr and xarray ignore
the hidden folder when they read through the consolidated metadata, as they
do by default; listing the group without it
(``zarr.open_group(..., use_consolidated=False)``) warns that ``.tomorecon``
is not part of the hierarchy, and is otherwise unaffected.

**The vector store** (``VECTORS.zarr``, :func:`write_vector_store`) holds
the fields of a series of PIV pairs, written whole: one scalar array per
field or vector component (``u``, ``v``, ``w``, ``omega_x``...), dimensions
``pair, x, y, z``, with coordinates ``pair``, ``frame_a``, ``frame_b`` and the
window-centre grid ``x``, ``y``, ``z`` (mm).

Both stores are never half-created: the skeleton (or the whole vector store)
is built in a hidden folder beside the target (``.NAME.tmp-<pid>-<random>``,
locked while it is written) and renamed onto it, the rules and the clean-up
after killed runs being those of :class:`tomorecon.io.output_set.OutputSet`.
An existing path that is not a store of the same kind is refused unless
``overwrite`` is given.
"""

from __future__ import annotations

import itertools
import json
import math
import numbers
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from tomorecon.core.checks import check_float, check_origin
from tomorecon.core.display import short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.io.output_set import AtomicFolder, _fsync
from tomorecon.io.writers import atomic_path

__all__ = [
    "VECTOR_KIND",
    "VOLUME_KIND",
    "VolumeStore",
    "check_vector_target",
    "read_vector_store",
    "write_vector_store",
]

#: The ``kind`` of a volume store's ``tomorecon`` group attribute.
VOLUME_KIND = "volumes"
#: The ``kind`` of a vector store's ``tomorecon`` group attribute.
VECTOR_KIND = "vectors"
#: The folder of frame markers, relative to the store (zarr ignores hidden folders
#: when it reads through the consolidated metadata).
MARKERS = Path(".tomorecon") / "frames"
#: Default chunk edge: 64^3 float32 voxels are 1 MiB, within the 1-4 MB that keeps
#: both the per-chunk overhead and the read amplification of a slice small.
CHUNK_EDGE = 64
#: Zstandard level 3: deterministic, and on reconstructed volumes (mostly zeros) 56x
#: smaller than raw float32 for 1 % random non-zeros and 125x for particle blobs,
#: against 33x and 81x for Blosc zstd-3 with byte shuffle, and faster (64^3 chunks).
_ZSTD_LEVEL = 3
_METADATA = "zarr.json"
#: How messages call a store of each kind.
_NOUN = {VOLUME_KIND: "volume store", VECTOR_KIND: "vector store"}
_VECTOR_COORDS = ("pair", "frame_a", "frame_b", "x", "y", "z")
_READ_KEYS = ("pairs", "units", "attrs", *_VECTOR_COORDS)


# --- checks -------------------------------------------------------------------------------


def _plain(value: object) -> object:
    """NumPy scalars and arrays as the Python values JSON writes (json's ``default``)."""
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    raise TypeError(f"Object of type {type(value).__name__} is not JSON serializable")


def _json_ready(name: str, value: object, *, allow_nan: bool = False) -> object:
    """``value`` as JSON gives it back (tuples as lists): how a store compares it later.

    A run must be finite (NaN equals nothing, so a run holding one would never
    resume); a frame's record may hold NaN (a metric that does not apply), which
    Python's json writes and reads back.
    """
    try:
        return json.loads(json.dumps(value, allow_nan=allow_nan, sort_keys=True,
                                     default=_plain))
    except (TypeError, ValueError) as exc:
        raise TomoreconError(f"{name} must be JSON-ready (dicts, lists, strings, finite "
                             f"numbers): {exc}") from None


def _check_shape(shape: object) -> tuple[int, int, int]:
    try:
        dims = tuple(shape)
    except TypeError:
        dims = ()
    if len(dims) != 3 or not all(isinstance(n, numbers.Integral) and not isinstance(n, bool)
                                 and n >= 1 for n in dims):
        raise TomoreconError(f"shape must be 3 positive integers (nx, ny, nz), got {shape!r}")
    return tuple(int(n) for n in dims)


def _check_frames(frames: object) -> tuple[int, ...]:
    try:
        values = tuple(frames)
    except TypeError:
        raise TomoreconError(f"frames must be a sequence of frame numbers, got "
                             f"{frames!r}") from None
    if not values or not all(isinstance(f, numbers.Integral) and not isinstance(f, bool)
                             for f in values):
        raise TomoreconError(f"frames must be a non-empty sequence of integers, got "
                             f"{short_value(values)}")
    values = tuple(int(f) for f in values)
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise TomoreconError(f"frames must be ascending and distinct, got {short_value(values)}")
    return values


def _check_chunks(chunks: object, shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """The (cx, cy, cz) of one chunk, clipped to the grid."""
    if chunks is None:
        chunks = (CHUNK_EDGE,) * 3
    try:
        edges = tuple(chunks)
    except TypeError:
        edges = ()
    if len(edges) != 3 or not all(isinstance(c, numbers.Integral) and not isinstance(c, bool)
                                  and c >= 1 for c in edges):
        raise TomoreconError(f"chunks must be 3 positive integers (cx, cy, cz), got {chunks!r}")
    return tuple(min(int(c), n) for c, n in zip(edges, shape, strict=True))


def _centres(origin: float, voxel: float, n: int) -> np.ndarray:
    """Voxel-centre coordinates along one axis, mm (``origin + (i + 1/2) voxel``)."""
    return origin + (np.arange(n, dtype=np.float64) + 0.5) * voxel


def _store_kind(path: Path) -> str | None:
    """The ``kind`` of the tomorecon zarr store at ``path``, or None if it is none."""
    try:
        meta = json.loads((path / _METADATA).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("node_type") != "group":
        return None
    info = (meta.get("attributes") or {}).get("tomorecon")
    return info.get("kind") if isinstance(info, dict) else None


def check_vector_target(target: str | os.PathLike, *, overwrite: bool = False,
                        option: str = "-o/--out",
                        overwrite_option: str = "--overwrite") -> Path:
    """Refuse, before any work, a ``target`` that :func:`write_vector_store` would refuse."""
    return _check_target(target, VECTOR_KIND, overwrite=overwrite, replace_same=True,
                         option=option, overwrite_option=overwrite_option)


def _check_target(target: str | os.PathLike, kind: str, *, overwrite: bool, replace_same: bool,
                  option: str, overwrite_option: str) -> Path:
    """Check that a ``kind`` store may be created at ``target``; return it resolved.

    Refused always: an empty path, the current or home folder or one that contains
    them (a store replaces its path whole). Refused unless ``overwrite``: an existing
    path that is not an empty folder, except a store of the same kind when
    ``replace_same`` (the vector store, written whole like an output set).
    """
    text = os.fspath(target)
    if not str(text).strip():
        raise TomoreconError(f"{option}: an empty path would mean the current folder; "
                             f"name a store")
    path = Path(text).expanduser().resolve()
    for name, folder in (("the current folder", Path.cwd().resolve()),
                         ("the home folder", Path.home().resolve())):
        if path == folder or path in folder.parents:
            what = name if path == folder else f"a folder that contains {name}"
            raise TomoreconError(f"{option}: {str(text)!r} is {what}, which a store would "
                                 f"replace whole; name a store of its own")
    if overwrite or not os.path.lexists(path):
        return path
    if path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
        return path
    found = _store_kind(path) if path.is_dir() else None
    if found == kind and replace_same:
        return path
    if found == kind:
        reason = f"it holds a tomorecon {_NOUN[kind]} already"
    elif found is not None:
        reason = (f"it is a tomorecon {_NOUN.get(found, f'{found} store')}, not a "
                  f"{_NOUN[kind]}")
    else:
        reason = ("it is a file" if not path.is_dir() else
                  "it is a folder that is not a tomorecon store")
    raise TomoreconError(f"{option}: {str(text)!r} exists and {reason}; name another store, "
                         f"or pass {overwrite_option} to replace it and everything in it")


# --- building a store beside its target and swapping it in ----------------------------------


def _sync_tree(folder: Path) -> None:
    """Flush every file and folder under ``folder`` to disk, deepest first."""
    for root, _, names in os.walk(folder, topdown=False):
        for name in names:
            _fsync(Path(root) / name)
        _fsync(Path(root))


class _Building(AtomicFolder):
    """:class:`~tomorecon.io.output_set.AtomicFolder` that syncs the whole zarr tree first.

    No manifest: a zarr store describes itself, and a volume store grows after
    it is created.
    """

    def _commit(self) -> None:
        _sync_tree(self.dir)
        super()._commit()


def _compressor():
    from zarr.codecs import ZstdCodec

    return ZstdCodec(level=_ZSTD_LEVEL)


def _consolidate(folder: Path) -> None:
    import zarr

    with warnings.catch_warnings():
        # zarr 3 warns that consolidated metadata is not (yet) in the v3 specification;
        # zarr and xarray read it, and it spares readers listing the store
        warnings.filterwarnings("ignore", message="Consolidated metadata",
                                category=UserWarning)
        zarr.consolidate_metadata(str(folder))


def _coordinate(group, name: str, values: np.ndarray, dim: str, attrs: dict) -> None:
    group.create_array(name, data=values, chunks=values.shape, dimension_names=(dim,),
                       attributes=attrs)


# --- the volume store -----------------------------------------------------------------------


class VolumeStore:
    """A zarr store of reconstructed volumes, one per frame, filled frame by frame.

    Create it with :meth:`create` (or :meth:`create_or_resume`), open it with
    :meth:`open`. The object holds the store's path and metadata only, never an
    open handle: it pickles (Dask workers receive it) and every method opens
    what it needs, so a worker in another process writes its frames through
    its own copy. The layout is the module's description.

    Attributes
    ----------
    path : Path
        The store's folder (``OUT.zarr``).
    frames : tuple of int
        The frame numbers, ascending.
    shape : tuple of int
        The volume of one frame, (nx, ny, nz) voxels.
    origin_mm : ndarray, shape (3,)
        The grid's corner with the smallest coordinates, mm.
    voxel_mm : float
        The voxel edge, mm.
    run : dict
        The configuration the store belongs to, as JSON gives it back.
    dt : float or None
        The time between frames, s (the ``time`` coordinate is ``frame * dt``).
    mode : {"r", "r+"}
        Whether frames may be written.
    """

    def __init__(self, path: Path, *, frames: tuple[int, ...], shape: tuple[int, int, int],
                 origin_mm: np.ndarray, voxel_mm: float, run: dict, dt: float | None,
                 mode: str):
        # built by create/open, which check everything; absolute, so that a worker
        # started in another folder finds the store
        self.path = Path(path).expanduser().absolute()
        self.frames = tuple(frames)
        self.shape = tuple(shape)
        self.origin_mm = np.asarray(origin_mm, dtype=np.float64)
        self.voxel_mm = float(voxel_mm)
        self.run = run
        self.dt = dt
        self.mode = mode
        self._index = {f: i for i, f in enumerate(self.frames)}

    def __repr__(self) -> str:
        nx, ny, nz = self.shape
        return (f"VolumeStore({str(self.path)!r}, {len(self.frames)} frames "
                f"{short_value(list(self.frames))}, {nx}x{ny}x{nz} voxels of "
                f"{self.voxel_mm:.4g} mm, mode={self.mode!r})")

    # -- creating and opening --------------------------------------------------------------

    @classmethod
    def create(cls, path: str | os.PathLike, *, frames: Sequence[int],
               shape: tuple[int, int, int], origin_mm, voxel_mm: float, run: dict,
               dt: float | None = None, chunks: tuple[int, int, int] | None = None,
               overwrite: bool = False, option: str = "-o/--out",
               overwrite_option: str = "--overwrite") -> VolumeStore:
        """Create an empty store: metadata and coordinates, every frame NaN and not done.

        Parameters
        ----------
        path : str or Path
            The store's folder (``OUT.zarr``).
        frames : sequence of int
            The frame numbers, ascending and distinct (they need not start at 0).
        shape : tuple of int
            (nx, ny, nz), the voxels of one frame's volume.
        origin_mm : array_like, shape (3,)
            The grid's corner with the smallest coordinates, mm.
        voxel_mm : float
            The voxel edge, mm (> 0).
        run : dict
            The JSON-ready configuration the store belongs to (rig, grid,
            preprocessing, method...); :meth:`create_or_resume` resumes a store
            only for the same run.
        dt : float, optional
            The time between frames, s (> 0): adds the ``time`` coordinate.
        chunks : tuple of int, optional
            (cx, cy, cz) voxels per chunk, clipped to the grid; default 64^3
            (1 MiB of float32).
        overwrite : bool
            Replace whatever is at ``path``.
        option, overwrite_option : str
            How the user names the path and the overwrite switch, for messages.

        Returns
        -------
        VolumeStore
            Opened for writing (``mode="r+"``).

        Raises
        ------
        TomoreconError
            For a bad argument, or (unless ``overwrite``) an existing path that
            is not an empty folder: someone's data, another kind of store, or a
            volume store already (resume that with :meth:`create_or_resume`).
            Nothing is written then, and a failure while the store is built
            leaves ``path`` as it was.
        """
        frames = _check_frames(frames)
        shape = _check_shape(shape)
        origin = check_origin(origin_mm)
        voxel = check_float("voxel_mm", voxel_mm, minimum=0.0, strict=True)
        if not isinstance(run, Mapping):
            raise TypeError(f"run must be a dict, got {type(run).__name__}")
        run = _json_ready("run", dict(run))
        dt = None if dt is None else check_float("dt", dt, minimum=0.0, strict=True)
        chunk = _check_chunks(chunks, shape)
        names = {"option": option, "overwrite_option": overwrite_option}
        target = _check_target(path, VOLUME_KIND, overwrite=overwrite, replace_same=False,
                               **names)

        def check() -> None:
            _check_target(path, VOLUME_KIND, overwrite=overwrite, replace_same=False, **names)

        with _Building(target, check) as tmp:
            cls._build(tmp, frames=frames, shape=shape, origin=origin, voxel=voxel, run=run,
                       dt=dt, chunk=chunk)
        return cls(Path(os.fspath(path)).expanduser(), frames=frames, shape=shape,
                   origin_mm=origin, voxel_mm=voxel, run=run, dt=dt, mode="r+")

    @staticmethod
    def _build(folder: Path, *, frames, shape, origin, voxel, run, dt, chunk) -> None:
        import zarr

        from tomorecon import __version__

        attrs = {"tomorecon": {"kind": VOLUME_KIND, "version": __version__, "run": run,
                               "origin_mm": origin.tolist(), "voxel_size_mm": voxel,
                               "shape": list(shape), "dt_s": dt}}
        group = zarr.create_group(str(folder), zarr_format=3, attributes=attrs)
        # xarray makes `time` a coordinate of the variables whose attribute names it
        data_attrs = {"coordinates": "time"} if dt is not None else {}
        group.create_array(
            "intensity", shape=(len(frames), *shape), dtype="float32", chunks=(1, *chunk),
            dimension_names=("frame", "x", "y", "z"), fill_value=np.nan,
            compressors=_compressor(),
            attributes={"units": "counts", "long_name": "reconstructed intensity",
                        **data_attrs})
        # one chunk per frame: workers marking different frames never share a chunk
        group.create_array(
            "done", shape=(len(frames),), dtype="bool", chunks=(1,), fill_value=False,
            dimension_names=("frame",),
            attributes={"long_name": "frame reconstructed", **data_attrs})
        numbers_ = np.asarray(frames, dtype=np.int64)
        _coordinate(group, "frame", numbers_, "frame", {"units": "1", "long_name": "frame number"})
        for axis, o, n in zip("xyz", origin, shape, strict=True):
            _coordinate(group, axis, _centres(float(o), voxel, n), axis,
                        {"units": "mm", "long_name": f"{axis} of the voxel centre"})
        if dt is not None:
            _coordinate(group, "time", numbers_ * dt, "frame", {"units": "s", "long_name": "time"})
        _consolidate(folder)
        (folder / MARKERS).mkdir(parents=True)

    @classmethod
    def open(cls, path: str | os.PathLike, mode: str = "r", *,
             option: str = "path") -> VolumeStore:
        """Open an existing store, for reading (``"r"``) or for writing frames (``"r+"``).

        Raises
        ------
        TomoreconError
            If ``path`` is not a tomorecon volume store, naming the path.
        """
        import zarr

        if mode not in ("r", "r+"):
            raise TomoreconError(f"mode must be 'r' or 'r+', got {mode!r}")
        text = os.fspath(path)
        folder = Path(text).expanduser()
        found = _store_kind(folder) if folder.is_dir() else None
        if found != VOLUME_KIND:
            what = ("does not exist" if not os.path.lexists(folder) else
                    f"is a tomorecon {_NOUN.get(found, f'{found} store')}" if found else
                    "is not a tomorecon volume store")
            raise TomoreconError(f"{option}: {str(text)!r} {what}; a volume store is a folder "
                                 f"written by tomorecon (OUT.zarr)")
        meta = json.loads((folder / _METADATA).read_text())["attributes"]["tomorecon"]
        try:
            group = zarr.open_group(str(folder), mode="r")
            frames = tuple(int(f) for f in np.asarray(group["frame"][...]))
            shape = _check_shape(meta["shape"])
            stored = tuple(group["intensity"].shape)
            dt = None if meta.get("dt_s") is None else float(meta["dt_s"])
            origin = check_origin(meta["origin_mm"])
            voxel = float(meta["voxel_size_mm"])
            run = meta["run"]
        except (KeyError, IndexError, TypeError, ValueError) as exc:
            raise TomoreconError(f"{option}: {str(text)!r} is a damaged volume store "
                                 f"({type(exc).__name__}: {exc})") from None
        if stored != (len(frames), *shape):
            raise TomoreconError(f"{option}: {str(text)!r} is a damaged volume store (its "
                                 f"intensity is {stored}, its metadata says "
                                 f"{(len(frames), *shape)})")
        return cls(folder, frames=frames, shape=shape, origin_mm=origin, voxel_mm=voxel,
                   run=run, dt=dt, mode=mode)

    @classmethod
    def create_or_resume(cls, path: str | os.PathLike, *, frames: Sequence[int],
                         shape: tuple[int, int, int], origin_mm, voxel_mm: float, run: dict,
                         dt: float | None = None, chunks: tuple[int, int, int] | None = None,
                         overwrite: bool = False, option: str = "-o/--out",
                         overwrite_option: str = "--overwrite") -> tuple[VolumeStore, bool]:
        """Resume the store at ``path`` if it belongs to this run, else create it.

        Parameters are those of :meth:`create`. A store at ``path`` is resumed
        when its run, frames, shape, origin, voxel size and frame interval all
        equal the arguments (``chunks`` does not matter); with ``overwrite`` a
        new store replaces it whatever it holds.

        Returns
        -------
        store : VolumeStore
            Opened for writing.
        resumed : bool
            True for an existing store (its done frames are kept).

        Raises
        ------
        TomoreconError
            For a store of another run, saying what differs; and as :meth:`create`.
        """
        args = {"frames": frames, "shape": shape, "origin_mm": origin_mm, "voxel_mm": voxel_mm,
                "run": run, "dt": dt, "chunks": chunks, "overwrite": overwrite,
                "option": option, "overwrite_option": overwrite_option}
        folder = Path(os.fspath(path)).expanduser()
        if overwrite or not folder.is_dir() or _store_kind(folder) != VOLUME_KIND:
            return cls.create(path, **args), False
        store = cls.open(path, "r+", option=option)
        here = {"frames": _check_frames(frames), "shape": _check_shape(shape),
                "origin_mm": check_origin(origin_mm).tolist(),
                "voxel_mm": check_float("voxel_mm", voxel_mm, minimum=0.0, strict=True),
                "dt": None if dt is None else check_float("dt", dt, minimum=0.0, strict=True),
                "run": _json_ready("run", dict(run))}
        there = {"frames": store.frames, "shape": store.shape,
                 "origin_mm": store.origin_mm.tolist(), "voxel_mm": store.voxel_mm,
                 "dt": store.dt, "run": store.run}
        for key in ("run", "frames", "shape", "origin_mm", "voxel_mm", "dt"):
            what = _difference(key, there[key], here[key])
            if what is not None:
                flag = option.removeprefix("argument ")  # the CLI's "argument -o/--out"
                raise TomoreconError(f"{option}: {os.fspath(path)!r} holds another run: {what}; "
                                     f"give another {flag} or {overwrite_option}")
        return store, True

    # -- frames ----------------------------------------------------------------------------

    def _position(self, frame: object) -> int:
        if isinstance(frame, bool) or not isinstance(frame, numbers.Integral):
            raise TypeError(f"frame must be an integer, got {type(frame).__name__}")
        try:
            return self._index[int(frame)]
        except KeyError:
            raise TomoreconError(f"frame {int(frame)} is not in the store {str(self.path)!r} "
                                 f"(frames {short_value(list(self.frames))})") from None

    def _marker(self, frame: int) -> Path:
        return self.path / MARKERS / f"{int(frame)}.json"

    def _writable(self) -> None:
        if self.mode != "r+":
            raise TomoreconError(f"the store {str(self.path)!r} is open for reading; open it "
                                 f"with mode='r+' to write frames")

    def _array(self, name: str, mode: str):
        import zarr

        return zarr.open_array(str(self.path), path=name, mode=mode)

    def done_frames(self) -> set[int]:
        """The frames whose marker exists (those a resume skips)."""
        try:
            names = os.listdir(self.path / MARKERS)
        except FileNotFoundError:
            return set()
        done = set()
        for name in names:
            # hidden names are markers still being written (writers.atomic_path)
            if name.startswith(".") or not name.endswith(".json"):
                continue
            try:
                frame = int(name[:-len(".json")])
            except ValueError:
                continue
            if frame in self._index:
                done.add(frame)
        return done

    def frame_info(self, frame: int) -> dict | None:
        """What :meth:`mark_done` stored for ``frame``, or None if it is not done."""
        self._position(frame)
        try:
            return json.loads(self._marker(frame).read_text())
        except FileNotFoundError:
            return None

    def write_frame(self, frame: int, volume: np.ndarray) -> None:
        """Write one frame's volume (its chunks only); it is done once :meth:`mark_done`.

        Safe to call from another process, for different frames at once.
        Writing a done frame again first unmarks it, so that a write cut short
        never leaves a frame marked done with half its new data.

        Parameters
        ----------
        frame : int
            One of :attr:`frames`.
        volume : array_like, shape (nx, ny, nz)
            The reconstruction, stored as float32.
        """
        self._writable()
        i = self._position(frame)
        vol = np.asarray(volume)
        if vol.shape != self.shape:
            raise TomoreconError(f"volume: shape {vol.shape} does not match the store's "
                                 f"{self.shape}")
        if vol.dtype.kind not in "biuf":
            raise TomoreconError(f"volume must hold real numbers, got dtype {vol.dtype}")
        vol = np.ascontiguousarray(vol, dtype=np.float32)
        marker = self._marker(frame)
        if marker.exists():
            marker.unlink(missing_ok=True)
            self._array("done", "r+")[i] = False
        self._array("intensity", "r+")[i] = vol

    def mark_done(self, frame: int, info: dict) -> None:
        """Mark ``frame`` done: its marker (``info`` as JSON), then ``done[frame]``.

        Parameters
        ----------
        frame : int
            A frame whose volume :meth:`write_frame` has written.
        info : dict
            JSON-ready facts about the frame (timings, status, counts).
        """
        self._writable()
        i = self._position(frame)
        if not isinstance(info, Mapping):
            raise TypeError(f"info must be a dict, got {type(info).__name__}")
        record = _json_ready("info", dict(info), allow_nan=True)
        text = json.dumps(record, indent=1, sort_keys=True) + "\n"
        marker = self._marker(frame)
        marker.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(marker) as tmp:
            tmp.write_text(text)
        self._array("done", "r+")[i] = True

    def read_frame(self, frame: int) -> np.ndarray:
        """One done frame's volume, float32 (nx, ny, nz).

        Raises
        ------
        TomoreconError
            If the frame is not in the store or not done.
        """
        i = self._position(frame)
        if not self._marker(frame).exists():
            raise TomoreconError(f"frame {int(frame)} of {str(self.path)!r} is not done")
        return np.asarray(self._array("intensity", "r")[i], dtype=np.float32)

    def coordinates(self) -> dict[str, np.ndarray]:
        """The voxel-centre coordinates ``x``, ``y``, ``z`` (mm), as the store holds them."""
        return {axis: _centres(float(o), self.voxel_mm, n)
                for axis, o, n in zip("xyz", self.origin_mm, self.shape, strict=True)}

    def memory_per_frame(self) -> int:
        """Bytes of one frame's float32 volume in memory."""
        return 4 * math.prod(self.shape)


def _difference(key: str, there: object, here: object) -> str | None:
    """How ``there`` (the store's) and ``here`` (the caller's) differ, or None."""
    if isinstance(there, dict) and isinstance(here, dict):
        for k in sorted(set(there) | set(here), key=str):
            name = k if key == "run" else f"{key}.{k}"
            if k not in there:
                return f"{name} is not set there, {short_value(here[k])} here"
            if k not in here:
                return f"{name} is {short_value(there[k])} there, not set here"
            what = _difference(name, there[k], here[k])
            if what is not None:
                return what
        return None
    if isinstance(there, list | tuple) and isinstance(here, list | tuple):
        same = list(there) == list(here)
    else:
        same = there == here
    if same:
        return None
    return f"{key} is {short_value(there)} there, {short_value(here)} here"


# --- the vector store -----------------------------------------------------------------------


def _check_name(name: object) -> str:
    if not isinstance(name, str) or not name or "/" in name or name.startswith((".", "__")):
        raise TomoreconError(f"fields: {name!r} is not a usable name (a non-empty string, no "
                             f"'/', not starting with '.' or '__')")
    return name


def _axis(name: str, values: object) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
        raise TomoreconError(f"{name} must be a non-empty 1-D array of finite coordinates (mm)")
    return arr


def write_vector_store(path: str | os.PathLike, *, pairs: Sequence[tuple[int, int]], x, y, z,
                       fields: Mapping[str, np.ndarray], units: Mapping[str, str],
                       attrs: Mapping | None = None,
                       components: Mapping[str, Sequence[str]] | None = None,
                       overwrite: bool = False, option: str = "-o/--out",
                       overwrite_option: str = "--overwrite") -> Path:
    """Write the fields of a series of frame pairs as a zarr store, whole or not at all.

    Parameters
    ----------
    path : str or Path
        The store's folder (``VECTORS.zarr``). An earlier vector store there
        is replaced; anything else only with ``overwrite``.
    pairs : sequence of (int, int)
        The frames (a, b) of each pair, shape (n_pairs, 2).
    x, y, z : array_like
        1-D coordinates of the window-centre grid, mm (nx, ny, nz values).
    fields : dict of str to ndarray
        (n_pairs, nx, ny, nz) scalar fields, stored under their name, and
        (n_pairs, nx, ny, nz, 3) vector fields, stored as one scalar array per
        component: ``NAME_x``, ``NAME_y``, ``NAME_z`` unless ``components``
        names them. Floats keep their dtype (fill NaN), booleans stay
        booleans (fill False).
    units : dict of str to str
        The units of each field by its name (``"mm/s"``, ``"1/s"``, ``"1"``);
        required for every non-boolean field.
    attrs : dict, optional
        JSON-ready provenance (the run's configuration), stored in the group's
        ``tomorecon`` attribute and returned by :func:`read_vector_store`.
    components : dict of str to 3 str, optional
        Component names of vector fields, e.g. ``{"velocity": ("u", "v", "w")}``.
    overwrite : bool
        Replace whatever is at ``path``.
    option, overwrite_option : str
        How the user names the path and the switch, for messages.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For shapes that disagree, clashing or unusable names, missing units,
        and an existing path that is neither empty nor a vector store (unless
        ``overwrite``). Nothing is written then.
    """
    import zarr

    from tomorecon import __version__

    pairs_arr = np.asarray(pairs)
    if pairs_arr.ndim != 2 or pairs_arr.shape[1] != 2 or not len(pairs_arr) \
            or pairs_arr.dtype.kind not in "iu":
        raise TomoreconError(f"pairs must be a non-empty sequence of (frame_a, frame_b) "
                             f"integer pairs, got {short_value(pairs)}")
    pairs_arr = pairs_arr.astype(np.int64)
    coords = {"x": _axis("x", x), "y": _axis("y", y), "z": _axis("z", z)}
    grid = (len(pairs_arr), *(len(c) for c in coords.values()))
    if not isinstance(fields, Mapping) or not fields:
        raise TomoreconError("fields must be a non-empty dict of arrays")
    components = dict(components or {})
    units = dict(units)
    arrays: dict[str, tuple[np.ndarray, str | None, str]] = {}  # name -> data, units, long name
    layout: dict[str, dict] = {}
    for name, value in fields.items():
        _check_name(name)
        if name in _READ_KEYS:
            raise TomoreconError(f"fields: {name!r} is a name the store uses itself "
                                 f"({', '.join(_READ_KEYS)})")
        data = np.asarray(value)
        if data.dtype.kind not in "biuf":
            raise TomoreconError(f"fields[{name!r}] must hold real numbers or booleans, got "
                                 f"dtype {data.dtype}")
        unit = units.get(name)
        if unit is None and data.dtype.kind != "b":
            raise TomoreconError(f"units: no units for the field {name!r}")
        if unit is not None and not isinstance(unit, str):
            raise TomoreconError(f"units[{name!r}] must be a string, got {unit!r}")
        if data.shape == grid:
            parts = {name: data}
            if name in components:
                raise TomoreconError(f"components: {name!r} is a scalar field")
        elif data.shape == (*grid, 3):
            names = tuple(components.get(name, (f"{name}_x", f"{name}_y", f"{name}_z")))
            if len(names) != 3:
                raise TomoreconError(f"components[{name!r}] must name 3 components, got "
                                     f"{names!r}")
            parts = {_check_name(c): data[..., k] for k, c in enumerate(names)}
        else:
            raise TomoreconError(f"fields[{name!r}] has shape {data.shape}; expected {grid} "
                                 f"(pairs, x, y, z) or {(*grid, 3)} for a vector field")
        for k, (part, part_data) in enumerate(parts.items()):
            if part in arrays or part in _READ_KEYS:
                raise TomoreconError(f"fields: the array name {part!r} is used twice")
            long_name = name if len(parts) == 1 else f"{name}, {'xyz'[k]} component"
            arrays[part] = (np.ascontiguousarray(part_data), unit, long_name)
        layout[name] = {"units": unit,
                        "components": None if len(parts) == 1 else list(parts)}
    extra = sorted(set(units) - set(fields), key=str)
    if extra:
        raise TomoreconError(f"units: {extra[0]!r} is not one of the fields "
                             f"({', '.join(map(str, fields))})")
    unknown = sorted(set(components) - set(fields), key=str)
    if unknown:
        raise TomoreconError(f"components: {unknown[0]!r} is not one of the fields")
    info = {"kind": VECTOR_KIND, "version": __version__, "fields": layout,
            "attrs": _json_ready("attrs", dict(attrs or {}))}
    names = {"option": option, "overwrite_option": overwrite_option}
    target = _check_target(path, VECTOR_KIND, overwrite=overwrite, replace_same=True, **names)

    def check() -> None:
        _check_target(path, VECTOR_KIND, overwrite=overwrite, replace_same=True, **names)

    chunk = (1, *_check_chunks(None, grid[1:]))
    with _Building(target, check) as tmp:
        group = zarr.create_group(str(tmp), zarr_format=3, attributes={"tomorecon": info})
        _coordinate(group, "pair", np.arange(len(pairs_arr), dtype=np.int64), "pair",
                    {"units": "1", "long_name": "pair index"})
        _coordinate(group, "frame_a", np.ascontiguousarray(pairs_arr[:, 0]), "pair",
                    {"units": "1", "long_name": "first frame of the pair"})
        _coordinate(group, "frame_b", np.ascontiguousarray(pairs_arr[:, 1]), "pair",
                    {"units": "1", "long_name": "second frame of the pair"})
        for axis, values in coords.items():
            _coordinate(group, axis, values, axis,
                        {"units": "mm", "long_name": f"{axis} of the window centre"})
        for part, (data, unit, long_name) in arrays.items():
            fill = (False if data.dtype.kind == "b" else np.nan if data.dtype.kind == "f"
                    else 0)
            field_attrs = {"long_name": long_name, "coordinates": "frame_a frame_b"}
            if unit is not None:
                field_attrs["units"] = unit
            array = group.create_array(part, shape=data.shape, dtype=data.dtype, chunks=chunk,
                                       dimension_names=("pair", "x", "y", "z"),
                                       fill_value=fill, compressors=_compressor(),
                                       attributes=field_attrs)
            array[...] = data
        _consolidate(tmp)
    return Path(os.fspath(path)).expanduser()


def read_vector_store(path: str | os.PathLike, *, option: str = "path") -> dict:
    """Read a store written by :func:`write_vector_store`.

    Returns
    -------
    dict
        ``pairs`` (n_pairs, 2) int64; ``x``, ``y``, ``z`` (mm); every field
        under the name it was written with, vector fields stacked back to
        (..., 3); ``units`` (by field name) and ``attrs``.

    Raises
    ------
    TomoreconError
        If ``path`` is not a tomorecon vector store.
    """
    import zarr

    text = os.fspath(path)
    folder = Path(text).expanduser()
    found = _store_kind(folder) if folder.is_dir() else None
    if found != VECTOR_KIND:
        what = ("does not exist" if not os.path.lexists(folder) else
                f"is a tomorecon {_NOUN.get(found, f'{found} store')}" if found else
                "is not a tomorecon vector store")
        raise TomoreconError(f"{option}: {str(text)!r} {what}")
    group = zarr.open_group(str(folder), mode="r")
    info = dict(group.attrs)["tomorecon"]
    out: dict = {"pairs": np.stack([np.asarray(group["frame_a"][...]),
                                    np.asarray(group["frame_b"][...])], axis=1)}
    for axis in "xyz":
        out[axis] = np.asarray(group[axis][...])
    for name, meta in info["fields"].items():
        parts = meta["components"]
        if parts is None:
            out[name] = np.asarray(group[name][...])
        else:
            out[name] = np.stack([np.asarray(group[p][...]) for p in parts], axis=-1)
    out["units"] = {name: meta["units"] for name, meta in info["fields"].items()}
    out["attrs"] = info["attrs"]
    return out
