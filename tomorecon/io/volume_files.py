"""Voxel volumes as files: VTK ImageData (``.vti``, for ParaView) and NPZ, side by side.

:func:`write_volume` writes one volume twice, ``STEM.vti`` and ``STEM.npz``,
each with its origin, voxel size and units; :func:`read_volume_npz` reads the
NPZ back. ``tomorecon reconstruct --case CASE.toml -o OUT`` writes
``OUT/volume.*`` (the reconstruction) this way, and ``OUT/truth.*`` (the
case's true volume) with ``--write-truth``.

Conventions (those of :class:`tomorecon.geometry.VoxelGrid` and of every
tomorecon file):

* **Axis order** x, y, z: ``volume[ix, iy, iz]``, stored in C order in the NPZ
  (z fastest) and with x fastest in the ``.vti`` (VTK's order); the two hold
  the same float32 values.
* **Origin**: ``origin_mm`` is the corner of the grid with the smallest
  coordinates, mm; voxel ``(ix, iy, iz)`` is the cube from
  ``origin + i voxel_size`` to ``origin + (i + 1) voxel_size``, centred at
  ``origin + (i + 1/2) voxel_size``.
* **Point data at voxel centres**: a voxel's value is a *point* value of the
  ImageData, at the voxel's centre, so the ``.vti``'s ``Origin`` (its first
  point, what ParaView shows) is ``origin_mm + voxel_size_mm / 2``, its
  ``Spacing`` the voxel size and its ``Dimensions`` the volume's shape.
  ParaView interpolates between voxel centres and draws the outline from the
  first to the last centre, half a voxel inside the grid's faces.

NPZ arrays: ``volume`` (nx, ny, nz) float32; ``origin_mm`` (3,) float64;
``voxel_size_mm`` a float64 scalar; ``spacing`` (3,) float64, the voxel size
along x, y, z, mm (VTK's ``Spacing``); ``metadata``, a 0-d unicode array
holding one JSON object (:data:`FORMAT`, units, axis order, origin convention,
shape, and what the caller adds: case, method, quality, ...). The ``.vti``
carries the same JSON as the field-data string array ``tomorecon_metadata``,
and ``units`` (``"mm"``) beside it.

Both files are written atomically and together: each goes to a hidden
temporary file beside its target, and both are renamed into place only when
both are complete, so a failure (or Ctrl-C) mid-write leaves neither a partial
file nor a new file of one kind beside an old one of the other.
"""

from __future__ import annotations

import json
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from tomorecon.core.checks import check_float, check_origin
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.io.vtk import INTENSITY, export_volume_vtk
from tomorecon.io.writers import atomic_path

__all__ = ["AXIS_ORDER", "FORMAT", "read_volume_npz", "volume_write_memory", "write_volume"]

#: The ``format`` key of a volume file's metadata.
FORMAT = "tomorecon.volume"
#: The metadata's ``version``.
VERSION = 1
#: How ``volume``'s axes map to space.
AXIS_ORDER = "xyz"
#: The origin convention, as the metadata states it.
ORIGIN_CONVENTION = ("origin_mm is the grid corner with the smallest coordinates; voxel "
                     "(ix, iy, iz) is centred at origin_mm + (i + 1/2) voxel_size_mm; the .vti "
                     "holds point data at the voxel centres (its Origin is origin_mm + "
                     "voxel_size_mm / 2)")
#: Keys of the metadata that :func:`write_volume` sets itself.
RESERVED = ("format", "version", "name", "units", "value_units", "axis_order", "origin",
            "shape", "dtype", "origin_mm", "voxel_size_mm")

#: The length units of every tomorecon file (the arrays' names carry them).
_LENGTH_UNITS = "mm"
#: Fixed zip timestamps: the same volume gives the same bytes.
_EPOCH = (1980, 1, 1, 0, 0, 0)
# Peak memory of write_volume beside the caller's array, per voxel: the float32 copy
# (4 bytes, none when the volume is float32 already), the x-fastest copy that VTK
# writes from (4; VTK compresses it in 32 KiB blocks, no further copy) and the
# finiteness mask (1). Measured (VmHWM) 4.1 to 5.3 bytes per voxel for the .vti of
# a float32 volume of 256^3 and 400^3 voxels. The NPZ is streamed into the zip in
# 16 MiB chunks (numpy.lib.format.write_array), a constant.
_BYTES_PER_VOXEL = 9
_FIXED_BYTES = 64 * 2**20


def volume_write_memory(n_voxels: int) -> float:
    """Estimated peak memory, bytes, of :func:`write_volume` for ``n_voxels`` voxels."""
    return float(_BYTES_PER_VOXEL) * n_voxels + _FIXED_BYTES


def _targets(target: str | Path, stem: str) -> tuple[Path, Path]:
    """``(STEM.vti, STEM.npz)``: inside ``target`` when it is a folder, else ``target`` + suffix."""
    text = os.fspath(target)
    if not text.strip():
        raise TomoreconError("target: name a folder or a file prefix, got an empty path")
    path = Path(text).expanduser()
    if path.is_dir() or text.endswith(("/", os.sep)):
        base = path / stem
    elif path.suffix in (".vti", ".npz"):
        base = path.with_suffix("")
    else:
        base = path
    return base.with_name(base.name + ".vti"), base.with_name(base.name + ".npz")


def _grid_values(grid: object, origin: object, voxel_size: object,
                 shape: tuple[int, ...]) -> tuple[np.ndarray, float]:
    if grid is not None:
        if origin is not None or voxel_size is not None:
            raise TomoreconError("give grid or origin and voxel_size, not both")
        missing = [a for a in ("origin", "voxel_size") if not hasattr(grid, a)]
        if missing:
            raise TomoreconError(f"grid must have origin and voxel_size (a VoxelGrid), "
                                 f"got {type(grid).__name__}")
        grid_shape = getattr(grid, "shape", None)
        if grid_shape is not None and tuple(grid_shape) != shape:
            raise TomoreconError(f"volume must have the grid's shape {tuple(grid_shape)}, "
                                 f"got {shape}")
        origin, voxel_size = grid.origin, grid.voxel_size
    elif origin is None or voxel_size is None:
        raise TomoreconError("give grid (a VoxelGrid) or both origin and voxel_size (mm)")
    org = check_origin(origin)
    vs = check_float("voxel_size", voxel_size, minimum=0.0, strict=True)
    return org, vs


def _finite_or_none(value: object) -> object:
    """NaN and infinities as None (JSON null), in nested dicts and lists too."""
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer | np.bool_):
        return value.item()
    if isinstance(value, Mapping):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(v) for v in value]
    return value


def _metadata(name: str, units: str, value_units: str | None, shape: tuple[int, ...],
              origin: np.ndarray, voxel_size: float, extra: Mapping | None) -> dict:
    if extra is not None and not isinstance(extra, Mapping):
        raise TypeError(f"metadata must be a mapping, got {type(extra).__name__}")
    clash = sorted(k for k in (extra or {}) if k in RESERVED)
    if clash:
        raise TomoreconError(f"metadata: {', '.join(map(repr, clash))} "
                             f"{'is' if len(clash) == 1 else 'are'} set by write_volume itself")
    meta = {"format": FORMAT, "version": VERSION, "name": name, "units": units,
            "value_units": value_units, "axis_order": AXIS_ORDER,
            "origin": ORIGIN_CONVENTION, "shape": list(shape), "dtype": "float32",
            "origin_mm": origin.tolist(), "voxel_size_mm": voxel_size}
    meta.update(_finite_or_none(dict(extra or {})))
    try:
        json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise TomoreconError(f"metadata must be JSON (strings, finite numbers, lists, "
                             f"dicts): {exc}") from None
    return meta


def write_volume(target: str | Path, volume: np.ndarray, grid: object = None, *,
                 origin=None, voxel_size: float | None = None, name: str = INTENSITY,
                 units: str = "mm", value_units: str | None = None,
                 metadata: Mapping | None = None, stem: str = "volume",
                 max_memory: int | None = None) -> dict[str, Path]:
    """Write a voxel volume as ``.vti`` (VTK ImageData, for ParaView) and ``.npz``.

    Parameters
    ----------
    target : str or Path
        An existing folder (or a path ending in ``/``): the files are
        ``target/STEM.vti`` and ``target/STEM.npz``. Any other path is a
        prefix: ``target.vti`` and ``target.npz`` (a ``.vti`` or ``.npz``
        suffix given is dropped first). Missing parent folders are created.
    volume : array_like, shape (nx, ny, nz)
        Finite voxel values, axis order x, y, z; written as float32.
    grid : VoxelGrid, optional
        Anything with ``origin`` and ``voxel_size`` (mm), and, if it has one,
        the ``shape`` the volume must have. Or give ``origin`` and
        ``voxel_size`` instead.
    origin : array_like, shape (3,), optional
        Grid corner with the smallest coordinates, mm (see the module's
        description).
    voxel_size : float, optional
        Voxel edge length, mm.
    name : str
        Name of the values: the ``.vti``'s point-data array and the
        metadata's ``name`` (default ``"intensity"``).
    units : str
        Length units of origin and voxel size; tomorecon's files are in mm,
        and only ``"mm"`` is accepted (the NPZ arrays' names carry it).
    value_units : str, optional
        Units of the values (``"counts"`` for tomorecon's volumes), stated in
        the metadata.
    metadata : mapping, optional
        More JSON-serialisable keys for the metadata (``case``, ``method``,
        ``quality``, ...); NaN and infinities become null, numpy scalars
        Python numbers; the keys of :data:`RESERVED` are refused.
    stem : str
        File name without suffix when ``target`` is a folder.
    max_memory : int, optional
        Refuse (before writing) when the estimated memory,
        :func:`volume_write_memory`, exceeds this many bytes (default: the
        machine's memory).

    Returns
    -------
    dict
        ``{"vti": Path, "npz": Path}``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named), or an estimate above the memory limit.
    TypeError
        For a ``metadata`` that is not a mapping, or a ``name`` that is not a string.
    OSError
        When a file cannot be written (the targets are then left as they were).
    """
    if units != _LENGTH_UNITS:
        raise TomoreconError(f"units: tomorecon's volume files are in {_LENGTH_UNITS} "
                             f"(origin_mm, voxel_size_mm), got {units!r}")
    if not isinstance(name, str):
        raise TypeError(f"name must be a string, got {type(name).__name__}")
    if not name:
        raise TomoreconError("name must be a non-empty string")
    if value_units is not None and not isinstance(value_units, str):
        raise TypeError(f"value_units must be a string, got {type(value_units).__name__}")
    if not isinstance(stem, str) or not stem or "/" in stem or os.sep in stem:
        raise TomoreconError(f"stem must be a file name without folders, got {stem!r}")
    shape = tuple(np.shape(volume))
    if len(shape) != 3 or 0 in shape:
        raise TomoreconError(f"volume must be a non-empty 3-D array (nx, ny, nz), "
                             f"got shape {shape}")
    org, vs = _grid_values(grid, origin, voxel_size, shape)
    meta = _metadata(name, units, value_units, shape, org, vs, metadata)
    n_voxels = int(np.prod(shape, dtype=np.int64))
    check_memory(volume_write_memory(n_voxels), f"writing a volume of "
                 f"{' x '.join(map(str, shape))} voxels", max_memory,
                 detail=f"{format_count(n_voxels)} voxels in float32 and VTK's copy")
    vol = np.asarray(volume, dtype=np.float32)
    if not np.all(np.isfinite(vol)):
        raise TomoreconError("volume must be finite (no NaN or inf)")
    vti, npz = _targets(target, stem)
    vti.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(meta, allow_nan=False, sort_keys=True)
    arrays = {"volume": vol, "origin_mm": org, "voxel_size_mm": np.array(vs),
              "spacing": np.full(3, vs), "metadata": np.array(text)}
    # both to temporary files first; the NPZ is renamed into place, then the .vti
    with atomic_path(vti) as tmp_vti, atomic_path(npz) as tmp_npz:
        _save_npz_stream(tmp_npz, arrays)
        export_volume_vtk(vol, origin=org, voxel_size=vs, path=tmp_vti, name=name,
                          field_data={"units": units, "tomorecon_metadata": text})
    return {"vti": vti, "npz": npz}


def _save_npz_stream(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    """A deterministic ``.npz`` (fixed timestamps), each array streamed into the zip.

    Unlike :func:`tomorecon.io.writers.save_npz` no array is copied whole into
    memory first: ``numpy.lib.format.write_array`` writes in 16 MiB chunks.
    Arrays over 2 GiB get zip64 entries.
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            arr = np.asarray(arrays[key])
            info = zipfile.ZipInfo(f"{key}.npy", date_time=_EPOCH)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            with zf.open(info, "w", force_zip64=arr.nbytes > 2**31) as fh:
                np.lib.format.write_array(fh, arr, allow_pickle=False)


def read_volume_npz(path: str | Path) -> tuple[np.ndarray, dict]:
    """Read a volume ``.npz`` of :func:`write_volume` (or ``synth``'s ``volume_frame*.npz``).

    Parameters
    ----------
    path : str or Path
        An NPZ with ``volume`` (nx, ny, nz), ``origin_mm`` (3,) and
        ``voxel_size_mm``; ``metadata`` (JSON) is read when present.

    Returns
    -------
    volume : ndarray, shape (nx, ny, nz), float32
    metadata : dict
        The file's metadata (empty of its own keys for a ``synth`` file), with
        ``origin_mm`` (list of 3 floats: the grid corner), ``voxel_size_mm``
        (float), ``shape`` and ``units`` always set from the arrays.

    Raises
    ------
    TomoreconError
        For a missing or unreadable file, or one without those arrays.
    """
    p = Path(path)
    if not p.is_file():
        raise TomoreconError(f"path: no such file {str(p)!r}")
    try:
        with np.load(p, allow_pickle=False) as data:
            names = set(data.files)
            missing = [k for k in ("volume", "origin_mm", "voxel_size_mm") if k not in names]
            if missing:
                raise TomoreconError(f"path: {str(p)!r} is not a volume file (no "
                                     f"{', '.join(missing)})")
            volume = np.asarray(data["volume"], dtype=np.float32)
            origin = np.asarray(data["origin_mm"], dtype=np.float64)
            vs = np.asarray(data["voxel_size_mm"], dtype=np.float64)
            text = str(data["metadata"][()]) if "metadata" in names else None
    except TomoreconError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise TomoreconError(f"path: cannot read {str(p)!r} as NPZ ({exc})") from None
    if volume.ndim != 3 or origin.shape != (3,) or vs.size != 1:
        raise TomoreconError(f"path: {str(p)!r} holds volume {volume.shape}, origin_mm "
                             f"{origin.shape}, voxel_size_mm {vs.shape}; expected "
                             f"(nx, ny, nz), (3,) and a scalar")
    meta: dict = {}
    if text is not None:
        try:
            meta = json.loads(text)
        except ValueError:
            meta = None
        if not isinstance(meta, dict):
            raise TomoreconError(f"path: the metadata of {str(p)!r} is not a JSON object")
    meta.update({"origin_mm": origin.tolist(), "voxel_size_mm": float(vs.reshape(())),
                 "shape": list(volume.shape)})
    meta.setdefault("units", _LENGTH_UNITS)
    meta.setdefault("axis_order", AXIS_ORDER)
    return volume, meta
