"""VTK files for ParaView: volumes and fields as ImageData (``.vti``), points as PolyData
(``.vtp``).

This is tomorecon's one VTK module: every ``.vti`` and ``.vtp`` file it writes
(``tomorecon synth``, ``tomorecon piv``, the functions below) comes from VTK's
own XML writers (``vtkXMLImageDataWriter``, ``vtkXMLPolyDataWriter``), set to

* appended raw binary data, compressed with zlib in blocks
  (``compressor="vtkZLibDataCompressor"`` in the file's ``<VTKFile>`` tag);
* 64-bit headers and ids (``header_type="UInt64"``), so an array above 4 GiB
  is written and read back (a 32-bit header cannot state its size);
* atomically: the file is written under a temporary name in the target's
  folder and renamed onto the target only when complete
  (:func:`tomorecon.io.writers.atomic_path`).

Origin convention (the same in every tomorecon format): ``origin`` is the
corner of the grid with the smallest coordinates, mm, and voxel ``(ix, iy, iz)``
is centred at ``origin + (i + 1/2) voxel_size``, as in
:class:`tomorecon.geometry.VoxelGrid`. VTK ImageData keeps values at its points,
which are the voxel centres: the file's ``Origin`` is ``origin + voxel_size / 2``
and its ``Spacing`` the voxel size. Fields sampled at points rather than in
voxels (the window centres of a PIV field, :func:`export_field_vtk`) are
placed by their first point instead, which is the file's ``Origin`` as it is.

PyVista and VTK are imported inside the functions only.
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

from tomorecon.core.checks import (
    check_float,
    check_origin,
    check_points,
    check_suffix,
)
from tomorecon.core.errors import TomoreconError
from tomorecon.io.writers import atomic_path

#: The array name of a volume's values (point data) and of particle intensities.
INTENSITY = "intensity"


def export_volume_vtk(volume: np.ndarray, *, origin, voxel_size: float,
                      path: str | Path, name: str = INTENSITY,
                      field_data: Mapping[str, object] | None = None) -> Path:
    """Write a voxel volume as VTK ImageData (``.vti``), compressed, for ParaView.

    Parameters
    ----------
    volume : array_like, shape (nx, ny, nz)
        Finite voxel values, at least 1 along each axis; stored as float32
        point data ``"intensity"`` (x index fastest, VTK's order).
    origin : array_like, shape (3,)
        Corner of the grid with the smallest coordinates, mm: voxel
        ``(ix, iy, iz)`` is centred at ``origin + (i + 1/2) voxel_size``. The
        image's points are the voxel centres, so its ``Origin`` in the file is
        ``origin + voxel_size / 2``.
    voxel_size : float
        Voxel edge length, mm (the image spacing).
    path : str or Path
        A ``.vti`` file; parent folders are created, an existing file is
        replaced (atomically: never left half-written).
    name : str
        Name of the point-data array (default ``"intensity"``, the name
        :func:`load_volume_vtk` prefers).
    field_data : mapping of str to str or array_like, optional
        Arrays of the whole image (VTK field data, shown in ParaView's
        *Information* panel): a string becomes a one-entry string array
        (``{"units": "mm"}``), anything else a finite float64 array.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message).
    TypeError
        When ``name`` is not a string or ``field_data`` not a mapping.
    OSError
        When VTK cannot write the file (the target is then left as it was).

    Notes
    -----
    zlib-compressed appended binary data with a ``UInt64`` header: no 4 GiB
    limit, and a sparse volume takes a fraction of its float32 size.
    :func:`load_volume_vtk` reads it back bit for bit.
    """
    vol = _check_volume(volume)
    org = check_origin(origin)
    vs = check_float("voxel_size", voxel_size, minimum=0.0, strict=True)
    out = check_suffix(path, ".vti")
    if not isinstance(name, str):
        raise TypeError(f"name must be a string, got {type(name).__name__}")
    if not name:
        raise TomoreconError("name must be a non-empty string")
    fields = _field_arrays(field_data)
    image = _image_data(vol, org, vs, name)
    for key, value in fields.items():
        image.field_data[key] = value
    return _write_xml(image, out, "vtkXMLImageDataWriter")


def _field_arrays(field_data: object) -> dict[str, object]:
    """``field_data`` checked: names to a one-string list or a finite float64 array."""
    if field_data is None:
        return {}
    if not isinstance(field_data, Mapping):
        raise TypeError(f"field_data must be a mapping of names to values, got "
                        f"{type(field_data).__name__}")
    out: dict[str, object] = {}
    for key, value in field_data.items():
        if not isinstance(key, str) or not key:
            raise TomoreconError(f"field_data: names must be non-empty strings, got {key!r}")
        if isinstance(value, str):
            out[key] = [value]
            continue
        arr = np.atleast_1d(np.asarray(value, dtype=np.float64))
        if arr.ndim != 1 or arr.size == 0 or not np.all(np.isfinite(arr)):
            raise TomoreconError(f"field_data[{key!r}] must be a string or finite numbers, "
                                 f"got shape {arr.shape}")
        out[key] = arr
    return out

def export_particles_vtk(positions: np.ndarray, path: str | Path,
                         intensities: np.ndarray | None = None) -> Path:
    """Write particles as VTK PolyData points (``.vtp``), for ParaView.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Particle positions, mm; each becomes a point with a vertex cell.
    path : str or Path
        A ``.vtp`` file; parent folders are created, an existing file is
        replaced (atomically).
    intensities : array_like, shape (N,), optional
        Stored as point data ``"intensity"``; absent when not given.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message).
    OSError
        When VTK cannot write the file.
    """
    P = check_points("positions", positions)
    out = check_suffix(path, ".vtp")
    values = None
    if intensities is not None:
        values = np.asarray(intensities, dtype=np.float64)
        if values.shape != (P.shape[0],) or not np.all(np.isfinite(values)):
            raise TomoreconError(f"intensities must be {P.shape[0]} finite numbers (one per "
                                 f"particle), got shape {values.shape}")
    pv = _pyvista()
    cloud = pv.PolyData(P) if P.shape[0] else pv.PolyData()
    if values is not None:
        cloud.point_data[INTENSITY] = values
    return _write_xml(cloud, out, "vtkXMLPolyDataWriter")

class _DropAll(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return False

@contextmanager
def _quiet_vtk(pv) -> Iterator[None]:
    """Silence VTK's reports of a corrupt file or a failed write: our error says it in one line.

    PyVista turns VTK errors into warnings and root-logger records; both are
    dropped for the duration only.
    """
    root, drop = logging.getLogger(), _DropAll()
    verbosity = pv.vtk_verbosity("off") if hasattr(pv, "vtk_verbosity") else nullcontext()
    root.addFilter(drop)
    try:
        with verbosity, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        root.removeFilter(drop)

def load_volume_vtk(path: str | Path) -> tuple[np.ndarray, np.ndarray, float]:
    """Read a voxel volume from VTK ImageData (``.vti``), as written by ParaView or synth.

    Point data is taken to sit at voxel centres (the layout of
    :func:`export_volume_vtk`), so the returned ``origin`` is the first point
    less half a voxel; cell data, when there is no point data, fills the voxels
    between points, whose first point is then the corner itself. A
    ``WholeExtent`` that does not start at 0 (ParaView writes such files for
    cropped images) moves the first point to ``Origin + extent_min * Spacing``.

    Parameters
    ----------
    path : str or Path
        A ``.vti`` file with cubic voxels (equal spacing along x, y, z) and one
        scalar array (``"intensity"`` is preferred when there are several).

    Returns
    -------
    volume : ndarray, shape (nx, ny, nz), float32
    origin : ndarray, shape (3,)
        Grid corner with the smallest coordinates, mm (voxel ``i`` is centred
        at ``origin + (i + 1/2) voxel_size``).
    voxel_size : float
        mm.

    Raises
    ------
    TomoreconError
        For a missing or unreadable file, a file that is not ImageData,
        unequal spacing, a rotated image (a direction matrix other than the
        identity), or no data array.
    """
    p = check_suffix(path, ".vti")
    if not p.is_file():
        raise TomoreconError(f"path: no such file {str(p)!r}")
    with p.open("rb") as fh:
        head = fh.read(4096)
    if b"<VTKFile" not in head or b'type="ImageData"' not in head:
        raise TomoreconError(f"path: {str(p)!r} is not a VTK XML ImageData file")
    pv = _pyvista()
    try:
        with _quiet_vtk(pv):
            image = pv.read(str(p))
    except Exception as exc:  # VTK's readers raise assorted types for corrupt files
        raise TomoreconError(f"path: cannot read {str(p)!r} as VTK ImageData ({exc})") from None
    if not isinstance(image, pv.ImageData) or image.n_points == 0:
        raise TomoreconError(f"path: {str(p)!r} holds no VTK ImageData")
    spacing = np.asarray(image.spacing, dtype=np.float64)
    if not np.allclose(spacing, spacing[0], rtol=1e-9, atol=0) or spacing[0] <= 0:
        raise TomoreconError(f"path: {str(p)!r} has non-cubic voxels (spacing {spacing.tolist()})")
    vs = float(spacing[0])
    direction = np.asarray(getattr(image, "direction_matrix", np.eye(3)), dtype=np.float64)
    if not np.allclose(direction, np.eye(3), rtol=0, atol=1e-12):
        raise TomoreconError(f"path: {str(p)!r} is a rotated image (direction matrix "
                             f"{direction.tolist()}); only axis-aligned grids are volumes")
    first_point = (np.asarray(image.origin, dtype=np.float64)
                   + np.asarray(image.extent[::2], dtype=np.float64) * spacing)
    dims = tuple(int(d) for d in image.dimensions)
    for data, shape, shift in ((image.point_data, dims, vs / 2),
                               (image.cell_data, tuple(max(d - 1, 1) for d in dims), 0.0)):
        names = [n for n in data.keys() if n != "vtkGhostType"]
        if names:
            name = INTENSITY if INTENSITY in names else names[0]
            values = np.asarray(data[name])
            if values.ndim != 1:
                raise TomoreconError(f"path: array {name!r} in {str(p)!r} is not scalar")
            # a view of VTK's array when it holds float32 (no copy of a large volume)
            volume = np.asarray(values.reshape(shape, order="F"), dtype=np.float32)
            return volume, first_point - shift, vs
    raise TomoreconError(f"path: {str(p)!r} holds no data array")

def export_vectors_vtk(positions: np.ndarray, vectors: np.ndarray, path: str | Path,
                       name: str = "velocity",
                       point_data: Mapping[str, np.ndarray] | None = None) -> Path:
    """Points with a vector array as VTK PolyData (``.vtp``), for ParaView glyphs.

    Parameters
    ----------
    positions : array_like, shape (N, 3)
        Points, mm; each becomes a point with a vertex cell.
    vectors : array_like, shape (N, 3)
        One vector per point (for example a velocity, mm/s), stored as point
        data ``name``, with its magnitude as ``|name|``.
    path : str or Path
        A ``.vtp`` file; parent folders are created, an existing file is
        replaced (atomically).
    name : str
        Name of the vector array.
    point_data : mapping of str to array_like, optional
        More point arrays, each of shape (N,) or (N, 3) and finite (for
        example ``{"true_velocity": ...}``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message).
    TypeError
        When ``name`` is not a string or ``point_data`` not a mapping.
    OSError
        When VTK cannot write the file.
    """
    P = check_points("positions", positions)
    V = check_points("vectors", vectors)
    if P.shape != V.shape:
        raise TomoreconError(f"vectors must match positions, got {P.shape} and {V.shape}")
    if not isinstance(name, str):
        raise TypeError(f"name must be a string, got {type(name).__name__}")
    if not name:
        raise TomoreconError("name must be a non-empty string")
    if point_data is not None and not isinstance(point_data, Mapping):
        raise TypeError(f"point_data must be a mapping of names to arrays, got "
                        f"{type(point_data).__name__}")
    arrays = {name: V, f"|{name}|": np.linalg.norm(V, axis=1)}
    for key, value in (point_data or {}).items():
        if not isinstance(key, str) or not key or key in arrays:
            raise TomoreconError(f"point_data: names must be new non-empty strings, got {key!r}")
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape not in ((P.shape[0],), (P.shape[0], 3)) or not np.all(np.isfinite(arr)):
            raise TomoreconError(f"point_data[{key!r}] must be {P.shape[0]} finite numbers or "
                                 f"3-vectors (one per point), got shape {arr.shape}")
        arrays[key] = arr
    out = check_suffix(path, ".vtp")
    pv = _pyvista()
    cloud = pv.PolyData(P) if P.shape[0] else pv.PolyData()
    for key, arr in arrays.items():
        cloud.point_data[key] = arr
    return _write_xml(cloud, out, "vtkXMLPolyDataWriter")


def export_field_vtk(path: str | Path, *, origin_mm, spacing_mm,
                     point_data: Mapping[str, np.ndarray],
                     field_data: Mapping[str, object] | None = None) -> Path:
    """Write fields on a regular grid of points (a PIV field) as VTK ImageData (``.vti``).

    ImageData is a structured grid, so ParaView's filters that need the grid's
    neighbours (Gradient, with its vorticity and Q-criterion options; slices;
    contours; stream tracers) work on the file directly.

    Parameters
    ----------
    path : str or Path
        A ``.vti`` file; parent folders are created, an existing file is
        replaced (atomically: never left half-written).
    origin_mm : array_like, shape (3,)
        Position of the first point ``[0, 0, 0]``, mm: point ``(i, j, k)`` sits
        at ``origin_mm + (i, j, k) * spacing_mm``. Unlike the voxel volumes of
        :func:`export_volume_vtk`, this is a point (a window centre), not a
        grid corner, and it is the file's ``Origin`` as it is.
    spacing_mm : float or array_like, shape (3,)
        Step between neighbouring points along each axis, mm (the window-centre
        step of a PIV grid), > 0.
    point_data : mapping of str to array_like
        At least one array, all on one grid of shape (nx, ny, nz): scalars of
        shape (nx, ny, nz) or vectors of shape (nx, ny, nz, 3), component ``c``
        along axis ``c``, stored under their names (for example
        ``"velocity"``, ``"vorticity"``, ``"Q"``, ``"speed"``,
        ``"peak_ratio"``). Floats keep float32 when given float32 and are
        stored as float64 otherwise (NaN and inf are kept: NaN marks a missing
        value); integers keep their type; booleans (``"replaced"``) become
        uint8 0 / 1. The first vector array is made the active vectors and the
        first scalar array the active scalars (ParaView's defaults for glyphs
        and contours).
    field_data : mapping of str to str or array_like, optional
        Arrays of the whole image, as for :func:`export_volume_vtk` (for
        example ``{"velocity_units": "mm/s"}``).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message): an empty ``point_data``,
        arrays of different grids or of another shape, a bad origin or spacing.
    TypeError
        When ``point_data`` or ``field_data`` is not a mapping, a name is not a
        string, or an array does not hold real numbers.
    OSError
        When VTK cannot write the file (the target is then left as it was).

    Notes
    -----
    Point order in the file is VTK's, x index fastest: ``array[i, j, k]`` is
    point ``i + nx (j + ny k)``. Compressed appended binary data with a
    ``UInt64`` header, as every tomorecon ``.vti``.
    """
    out = check_suffix(path, ".vti")
    org = _check_vector3("origin_mm", origin_mm, positive=False)
    step = _check_vector3("spacing_mm", spacing_mm, positive=True)
    if not isinstance(point_data, Mapping):
        raise TypeError(f"point_data must be a mapping of names to arrays, got "
                        f"{type(point_data).__name__}")
    if not point_data:
        raise TomoreconError("point_data must hold at least one array")
    arrays: dict[str, np.ndarray] = {}
    shape: tuple[int, ...] | None = None
    for key, value in point_data.items():
        if not isinstance(key, str):
            raise TypeError(f"point_data: names must be strings, got {type(key).__name__}")
        if not key:
            raise TomoreconError("point_data: names must be non-empty strings")
        arr = _point_array(f"point_data[{key!r}]", value)
        if arr.ndim not in (3, 4) or (arr.ndim == 4 and arr.shape[-1] != 3) or 0 in arr.shape:
            raise TomoreconError(f"point_data[{key!r}] must have shape (nx, ny, nz) or "
                                 f"(nx, ny, nz, 3), got {arr.shape}")
        if shape is None:
            shape = arr.shape[:3]
        elif arr.shape[:3] != shape:
            raise TomoreconError(f"point_data[{key!r}] has grid shape {arr.shape[:3]}, the "
                                 f"first array {shape}: every array must be on one grid")
        arrays[key] = arr
    fields = _field_arrays(field_data)
    pv = _pyvista()
    grid = pv.ImageData(dimensions=shape, spacing=tuple(step), origin=tuple(org))
    vectors = scalars = None
    for key, arr in arrays.items():
        if arr.ndim == 4:
            # x index fastest: (k, j, i) in C order is VTK's point order
            grid.point_data[key] = np.ascontiguousarray(arr.transpose(2, 1, 0, 3)).reshape(-1, 3)
            vectors = vectors or key
        else:
            grid.point_data[key] = arr.ravel(order="F")
            scalars = scalars or key
    if vectors is not None:
        grid.point_data.active_vectors_name = vectors
    if scalars is not None:
        grid.point_data.active_scalars_name = scalars
    for key, value in fields.items():
        grid.field_data[key] = value
    return _write_xml(grid, out, "vtkXMLImageDataWriter")


def _check_vector3(name: str, value: object, *, positive: bool) -> np.ndarray:
    """``value`` as 3 finite floats; when ``positive``, > 0 and one number stands for 3."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.full(1, np.nan)
    if arr.ndim == 0 and positive and not isinstance(value, bool):
        arr = np.full(3, float(arr))  # a cubic grid's one step
    kind = "one or 3 positive numbers" if positive else "3 finite numbers"
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or (positive and np.any(arr <= 0)):
        raise TomoreconError(f"{name} must be {kind} (mm), got {value!r}")
    return arr


def _point_array(name: str, value: object) -> np.ndarray:
    """A point array as VTK stores it: bool as uint8, float32 kept, other floats as float64."""
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        return arr.astype(np.uint8)
    if arr.dtype.kind in "iu" or arr.dtype == np.float32:
        return arr
    if arr.dtype.kind == "f":
        return arr.astype(np.float64)
    raise TypeError(f"{name} must hold real numbers or booleans, got dtype {arr.dtype}")


def _pyvista():
    import pyvista

    return pyvista


def _check_volume(volume: object) -> np.ndarray:
    """``volume`` as a finite float32 3-D array (VTK takes a single layer too)."""
    vol = np.asarray(volume, dtype=np.float32)
    if vol.ndim != 3 or vol.size == 0:
        raise TomoreconError(f"volume must be a non-empty 3-D array (nx, ny, nz), "
                             f"got shape {vol.shape}")
    if not np.all(np.isfinite(vol)):
        raise TomoreconError("volume must be finite (no NaN or inf)")
    return vol


def _image_data(vol: np.ndarray, origin: np.ndarray, voxel_size: float,
                name: str = INTENSITY):
    """PyVista ImageData with the voxel centres as points (``origin`` = the grid corner)."""
    grid = _pyvista().ImageData(dimensions=vol.shape, spacing=(voxel_size,) * 3,
                                origin=tuple(origin + voxel_size / 2))
    grid.point_data[name] = vol.ravel(order="F")  # VTK's x index runs fastest
    return grid


def _xml_writer(class_name: str):
    """A VTK XML writer set to compressed appended binary with 64-bit headers and ids."""
    from vtkmodules import vtkIOXML

    writer = getattr(vtkIOXML, class_name)()
    writer.SetHeaderTypeToUInt64()
    writer.SetIdTypeToInt64()
    writer.SetCompressorTypeToZLib()
    writer.SetDataModeToAppended()
    writer.EncodeAppendedDataOff()  # raw bytes after the XML, not base64
    return writer


def _run_writer(writer) -> None:
    """Run a configured writer; raises OSError when VTK reports a failure."""
    from vtkmodules.util.misc import calldata_type
    from vtkmodules.util.vtkConstants import VTK_STRING
    from vtkmodules.vtkCommonCore import vtkCommand
    from vtkmodules.vtkCommonMisc import vtkErrorCode

    errors: list[str] = []

    @calldata_type(VTK_STRING)
    def on_error(_obj, _event, message) -> None:  # an observer also keeps VTK from printing
        lines = [line.strip() for line in str(message).splitlines() if line.strip()]
        errors.append(lines[-1] if lines else "VTK error")

    tag = writer.AddObserver(vtkCommand.ErrorEvent, on_error)
    try:
        with _quiet_vtk(_pyvista()):
            ok = writer.Write()
    finally:
        writer.RemoveObserver(tag)
    code = writer.GetErrorCode()
    if ok != 1 or code or errors:
        reason = errors[-1] if errors else vtkErrorCode.GetStringFromErrorCode(code)
        raise OSError(reason)


def _write_xml(data, out: Path, class_name: str) -> Path:
    """Write ``data`` with a VTK XML writer to a temporary file, then rename it onto ``out``."""
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = _xml_writer(class_name)
    writer.SetInputData(data)
    with atomic_path(out) as tmp:
        writer.SetFileName(str(tmp))
        try:
            _run_writer(writer)
        except OSError as exc:
            raise OSError(f"could not write {out}: {exc}") from None
    return out
