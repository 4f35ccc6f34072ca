"""Off-screen 3D scenes with PyVista: volumes, particles, camera rigs, regions, vortex cores.

Every function renders without a display (``Plotter(off_screen=True)``) and
writes a PNG; VTK files for ParaView are written by :mod:`tomorecon.io.vtk`,
which this module does not import. PyVista, and through it VTK, is imported
inside the functions only: importing :mod:`tomorecon` (or this module) does
not load them.

World units are mm. ``origin`` is the corner of the grid with the smallest
coordinates, and a volume ``volume[ix, iy, iz]`` holds the value at the voxel
centre ``origin + (i + 1/2) voxel_size``, as in
:class:`tomorecon.geometry.VoxelGrid`; it becomes a ``pyvista.ImageData`` with
point data ``"intensity"`` whose first point sits at ``origin + voxel_size / 2``
(the layout of the ``.vti`` files of :func:`tomorecon.io.vtk.export_volume_vtk`).

Without an X server VTK (>= 9.4 wheels) tries X, then falls back to EGL, then
OSMesa; EGL needs Mesa's ``libegl1`` and ``libgl1-mesa-dri`` (software
llvmpipe is enough), OSMesa ``libosmesa6``. The "bad X server connection"
warning of the first attempt is silenced while rendering headless.
"""

from __future__ import annotations

import os
import secrets
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Literal

import numpy as np

from tomorecon.core.checks import (
    as_real_array,
    check_float,
    check_int,
    check_origin,
    check_points,
    check_volume,
)
from tomorecon.core.errors import TomoreconError

VOLUME_MODES = ("volume", "isosurface")

#: Colours of the particle sets (matplotlib's tab10 blue, green, red, orange).
PARTICLE_COLORS = {
    "true": "#1f77b4",
    "detected": "#2ca02c",
    "ghosts": "#d62728",
    "missed": "#ff7f0e",
}
RIG_COLOR = "#7f7f7f"
REGION_COLOR = "#303030"
BACKGROUND = "white"
TEXT_COLOR = "black"
#: The volume as a filled box in the rig's overview (tab10 purple).
VOLUME_MARK_COLOR = "#9467bd"
#: Axis titles of every 3D scene: world units are mm.
AXIS_TITLES = ("x (mm)", "y (mm)", "z (mm)")

# default iso-levels in isosurface mode: min + fraction (max - min)
DEFAULT_ISO_FRACTIONS = (0.25, 0.5, 0.75)
# sphere diameter as a fraction of the particles' bounding-box diagonal
_DEFAULT_POINT_FRACTION = 0.02
# fallback diameter (mm) when the particles span no extent (one particle)
_FALLBACK_POINT_SIZE_MM = 0.05


# --- validation --------------------------------------------------------------------------


def _check_png_path(path: str | Path) -> Path:
    p = Path(path)
    if p.suffix.lower() != ".png":
        raise TomoreconError(f"path must name a .png file, got {str(p)!r}")
    return p


def _check_window_size(window_size: object) -> tuple[int, int]:
    try:
        w, h = window_size  # type: ignore[misc]
    except (TypeError, ValueError):
        raise TomoreconError(f"window_size must be (width, height) in pixels, "
                             f"got {window_size!r}") from None
    return (check_int("window_size width", w, minimum=1, maximum=8192),
            check_int("window_size height", h, minimum=1, maximum=8192))


def _check_title(title: object) -> str | None:
    if title is not None and not isinstance(title, str):
        raise TomoreconError(f"title must be a string or None, got {title!r}")
    return title


def _check_rig(rig: object) -> list:
    """The cameras of a CameraRig (or of a sequence of camera models)."""
    if rig is None:
        return []
    try:
        cams = list(rig)  # type: ignore[call-overload]
    except TypeError:
        raise TomoreconError(f"rig must be a CameraRig or a sequence of camera models, "
                             f"got {type(rig).__name__}") from None
    for cam in cams:
        if not all(hasattr(cam, a) for a in ("back_project", "center", "optical_axis",
                                              "width", "height", "name")):
            raise TomoreconError(f"rig must hold camera models (PinholeCamera, PolynomialCamera), "
                                 f"got {type(cam).__name__}")
    return cams


def _check_region(region: object):
    """A mesh with ``vertices`` and ``faces``: a trimesh mesh, or a VoxelGrid's region."""
    if region is None:
        return None
    if hasattr(region, "region_mesh"):  # a VoxelGrid: its region or its bounding box
        region = region.region_mesh()
    V = np.asarray(getattr(region, "vertices", None), dtype=np.float64)
    F = np.asarray(getattr(region, "faces", None))
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3 or F.size == 0:
        raise TomoreconError(f"region must be a triangle mesh (trimesh.Trimesh) or a VoxelGrid, "
                             f"got {type(region).__name__}")
    return V, F.astype(np.int64)


def _check_frustum_length(frustum_length: object) -> float | None:
    if frustum_length is None:
        return None
    return check_float("frustum_length", frustum_length, minimum=0.0, strict=True)


def _check_cmap(pv, cmap: object) -> str:
    if not isinstance(cmap, str):
        raise TomoreconError(f"cmap must be a colormap name, got {cmap!r}")
    try:
        from pyvista.plotting.colors import get_cmap_safe
    except ImportError:  # pragma: no cover - a PyVista without the helper: let it decide
        return cmap
    try:
        get_cmap_safe(cmap)
    except (ValueError, KeyError, TypeError):
        raise TomoreconError(f"cmap must be a matplotlib colormap name, got {cmap!r}") from None
    return cmap


# --- pieces of a scene -------------------------------------------------------------------


def _pyvista():
    import pyvista

    return pyvista


@contextmanager
def _off_screen() -> Iterator[object]:
    """PyVista with ``OFF_SCREEN`` set for the duration, restored afterwards.

    Without a display VTK first tries X, logs "bad X server connection" as a
    warning and falls back to EGL or OSMesa; VTK's log is then limited to
    errors for the duration, so that a command prints nothing but its result.
    """
    pv = _pyvista()
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    quiet = pv.vtk_verbosity("error") if headless and hasattr(pv, "vtk_verbosity") else \
        nullcontext()
    previous = pv.OFF_SCREEN
    pv.OFF_SCREEN = True
    try:
        with quiet:
            yield pv
    finally:
        pv.OFF_SCREEN = previous


def _new_plotter(pv, window_size: tuple[int, int]):
    pl = pv.Plotter(off_screen=True, window_size=list(window_size))
    pl.set_background(BACKGROUND)
    return pl


def _image_data(pv, vol: np.ndarray, origin: np.ndarray, voxel_size: float):
    """The volume as ImageData whose points are the voxel centres (``origin`` = the corner)."""
    grid = pv.ImageData(dimensions=vol.shape, spacing=(voxel_size,) * 3,
                        origin=tuple(origin + voxel_size / 2))
    grid.point_data["intensity"] = vol.ravel(order="F")  # VTK's x index runs fastest
    return grid


def _region_polydata(pv, region: tuple[np.ndarray, np.ndarray]):
    """The region's outline: its feature edges (a box's 12 edges), else every edge."""
    V, F = region
    faces = np.column_stack([np.full(F.shape[0], 3, dtype=np.int64), F]).ravel()
    poly = pv.PolyData(V, faces=faces)
    edges = poly.extract_feature_edges(feature_angle=20.0, boundary_edges=True,
                                       non_manifold_edges=False, feature_edges=True,
                                       manifold_edges=False)
    return edges if edges.n_cells else poly.extract_all_edges()


def frustum_corners(camera, length: float) -> np.ndarray:
    """World points of a camera's viewing pyramid: the centre, then the 4 image corners.

    Parameters
    ----------
    camera : camera model
    length : float
        Depth of the pyramid's base along the optical axis, mm.

    Returns
    -------
    ndarray, shape (5, 3)
        The projection centre, then the points at depth ``length`` on the lines
        of sight through the image corners ``(-1/2, -1/2)``, ``(w - 1/2, -1/2)``,
        ``(w - 1/2, h - 1/2)`` and ``(-1/2, h - 1/2)`` (pixel edges, since pixel
        centres sit at integer coordinates).
    """
    length = check_float("length", length, minimum=0.0, strict=True)
    w, h = camera.width, camera.height
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    origins, directions = camera.back_project(corners)
    depth = directions @ camera.optical_axis
    if np.any(depth <= 0):
        raise TomoreconError(f"camera {camera.name!r}: an image corner looks backwards")
    return np.vstack([camera.center, origins + directions * (length / depth)[:, None]])


def _frustum_length(camera, scene_center: np.ndarray, frustum_length: float | None) -> float:
    if frustum_length is not None:
        return frustum_length
    # the depth of the scene centre: the pyramid's base then frames the field of view there
    depth = float((scene_center - camera.center) @ camera.optical_axis)
    return depth if depth > 0 else float(np.linalg.norm(scene_center - camera.center)) or 1.0


def _add_rig(pv, pl, cams: list, scene_center: np.ndarray, frustum_length: float | None,
             *, labels: bool = True, line_width: float = 2.0, opacity: float = 1.0) -> None:
    # apex-to-corner lines, then the closed base
    lines = np.array([2, 0, 1, 2, 0, 2, 2, 0, 3, 2, 0, 4, 5, 1, 2, 3, 4, 1])
    for cam in cams:
        pts = frustum_corners(cam, _frustum_length(cam, scene_center, frustum_length))
        pl.add_mesh(pv.PolyData(pts, lines=lines), color=RIG_COLOR, line_width=line_width,
                    opacity=opacity)
    if not labels:
        return
    centers = np.array([cam.center for cam in cams], dtype=np.float64)
    pl.add_point_labels(centers, [str(cam.name) for cam in cams], text_color=TEXT_COLOR,
                        shape=None, font_size=14, point_color=RIG_COLOR, point_size=8,
                        always_visible=True)


def _add_region(pv, pl, region) -> None:
    pl.add_mesh(_region_polydata(pv, region), color=REGION_COLOR, line_width=2)


def _add_title(pl, title: str | None) -> None:
    if title:
        pl.add_text(title, position="upper_edge", font_size=12, color=TEXT_COLOR)


def _add_mm_axes(pl, bounds: Sequence[float]) -> None:
    """Axes along ``bounds`` (xmin, xmax, ymin, ymax, zmin, zmax) with titles in mm."""
    b = np.asarray(bounds, dtype=np.float64)
    extent = b[1::2] - b[::2]
    # a thin volume gets two z labels, not five on top of each other
    thin = extent[2] < 0.4 * max(float(extent[0]), float(extent[1]), 1e-12)
    pl.show_bounds(bounds=b.tolist(), xtitle=AXIS_TITLES[0], ytitle=AXIS_TITLES[1],
                   ztitle=AXIS_TITLES[2], color=TEXT_COLOR, font_size=10,
                   n_zlabels=2 if thin else 5, fmt="%.3g")


def _bounds_of(points: np.ndarray) -> np.ndarray:
    """``(xmin, xmax, ymin, ymax, zmin, zmax)`` of points, shape (N, 3)."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    return np.column_stack([lo, hi]).ravel()


def _add_legend(pl, entries: list[dict], viewport_size: tuple[float, float], *,
                lower: bool = False) -> None:
    """A legend in the upper (or lower) right corner of the active viewport, sized for its text."""
    # VTK scales the legend's text to fit the box: give each entry 5 % of the height (at
    # least 14 px) and room for the longest label (glyphs ~0.6 of their height wide)
    w_px, h_px = viewport_size
    entry = max(0.05, 14.0 / h_px)
    rows = min(0.9, entry * len(entries) + 0.02)
    chars = max(len(e["label"]) for e in entries) + 3
    width = min(0.6, chars * 0.6 * entry * h_px / w_px)
    legend = pl.add_legend(labels=entries, bcolor=BACKGROUND, border=True, loc=None)
    # placed by hand: PyVista 0.49's loc="upper right" offsets x by the height, not the width
    legend.SetPosition(1.0 - width - 0.02, 0.02 if lower else 1.0 - rows - 0.02)
    legend.SetPosition2(width, rows)


def _rig_overview(pv, size: tuple[int, int], cams: list, bounds: np.ndarray,
                  frustum_length: float | None):
    """A plotter of two views, the rig's overview drawn in the left one; the right one active.

    Seen from the cameras, the volume is a dot at the pyramids' apex: the left
    view shows the whole rig, with the volume as a filled box and a legend of
    what can be seen there (cameras, volume); the right view, left active for
    the caller, is zoomed on ``bounds`` (the volume's), where the cameras
    appear as the lines of sight around it.
    """
    pl = pv.Plotter(off_screen=True, window_size=list(size), shape=(1, 2), border=False)
    for col in (0, 1):
        pl.subplot(0, col)
        pl.set_background(BACKGROUND)
    pl.subplot(0, 0)
    center = (bounds[::2] + bounds[1::2]) / 2
    _add_rig(pv, pl, cams, center, frustum_length)
    # a box of a few mm seen from metres is below a pixel: mark it at a fixed screen size
    pl.add_points(center[None, :], color=VOLUME_MARK_COLOR, point_size=14,
                  render_points_as_spheres=True)
    centers = np.array([cam.center for cam in cams], dtype=np.float64)
    _add_mm_axes(pl, _bounds_of(np.vstack([centers, bounds[::2], bounds[1::2]])))
    pl.add_text("whole rig", position="lower_left", font_size=10, color=TEXT_COLOR)
    _add_legend(pl, [{"label": "cameras", "color": RIG_COLOR, "face": "line"},
                     {"label": "volume", "color": VOLUME_MARK_COLOR, "face": "circle"}],
                (size[0] / 2, size[1]), lower=True)
    pl.subplot(0, 1)
    # thin and faint: the lines of sight frame the volume without hiding it
    _add_rig(pv, pl, cams, center, frustum_length, labels=False, line_width=1.0, opacity=0.6)
    pl.add_text("zoom on the volume", position="lower_left", font_size=10, color=TEXT_COLOR)
    return pl


def _zoom_on(pl, bounds: np.ndarray) -> None:
    """Isometric view of the active viewport framing ``bounds``, whatever else it holds."""
    pl.view_isometric()
    pl.reset_camera(bounds=bounds.tolist())
    pl.renderer.camera_set = True  # else the first render resets it to every actor's bounds


def _screenshot(pl, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    pl.screenshot(str(path), return_img=False)
    return path


# --- volumes -----------------------------------------------------------------------------


def _check_opacity(pv, opacity: object, mode: str):
    """What add_volume / add_mesh take: a name, an array in [0, 1], or one number."""
    if isinstance(opacity, str):
        try:
            pv.opacity_transfer_function(opacity, 256)
        except (ValueError, KeyError):
            raise TomoreconError(f"opacity must be a PyVista transfer function name such as "
                                 f"'linear' or 'sigmoid', a number or an array in [0, 1], "
                                 f"got {opacity!r}") from None
        return opacity
    values = np.asarray(opacity, dtype=np.float64)
    if values.size == 0 or values.ndim > 1 or not np.all((values >= 0) & (values <= 1)):
        raise TomoreconError(f"opacity must be a name, a number or a 1-D array with values in "
                             f"[0, 1], got {opacity!r}")
    if mode == "isosurface":
        if values.ndim != 0:
            raise TomoreconError("opacity: in isosurface mode give one number in [0, 1] or a "
                                 "name (which selects the graded default)")
        return float(values)
    return np.full(256, float(values)) if values.ndim == 0 else values


def _check_iso_levels(iso_levels: object, vmin: float, vmax: float) -> np.ndarray:
    if vmax <= vmin:
        raise TomoreconError("volume is constant: there are no iso-surfaces to draw")
    if iso_levels is None:
        return vmin + np.array(DEFAULT_ISO_FRACTIONS) * (vmax - vmin)
    levels = np.sort(np.atleast_1d(np.asarray(iso_levels, dtype=np.float64)))
    if levels.ndim != 1 or levels.size == 0:
        raise TomoreconError(f"iso_levels must be a non-empty 1-D sequence, got {iso_levels!r}")
    if not np.all((levels > vmin) & (levels < vmax)):
        raise TomoreconError(f"iso_levels must lie strictly between the volume's minimum {vmin:g} "
                             f"and maximum {vmax:g}, got {levels.tolist()}")
    return levels


def render_volume(volume: np.ndarray, *, origin, voxel_size: float, path: str | Path,
                  mode: Literal["volume", "isosurface"] = "volume", cmap: str = "viridis",
                  opacity: str | float | Sequence[float] = "sigmoid",
                  iso_levels: Sequence[float] | None = None,
                  window_size: tuple[int, int] = (800, 600), rig=None, region=None,
                  title: str | None = None, frustum_length: float | None = None) -> Path:
    """Render a voxel volume off-screen to a PNG, by volume rendering or as iso-surfaces.

    Parameters
    ----------
    volume : array_like, shape (nx, ny, nz)
        Voxel values, at least 2 along each axis; finite.
    origin : array_like, shape (3,)
        Corner of the grid with the smallest coordinates, mm; voxel
        ``(ix, iy, iz)`` is centred at ``origin + (i + 1/2) voxel_size``.
    voxel_size : float
        Voxel edge length, mm.
    path : str or Path
        The PNG to write (parent folders are created).
    mode : {"volume", "isosurface"}
        ``"volume"``: ray-cast volume rendering (``Plotter.add_volume``);
        ``"isosurface"``: contour surfaces at ``iso_levels``.
    cmap : str
        A matplotlib colormap name, spanning the volume's value range.
    opacity : str, float or array_like
        In volume mode, a PyVista opacity transfer function name
        (``"linear"``, ``"sigmoid"``, ...), a constant in [0, 1], or an array
        of values in [0, 1] over the value range. In isosurface mode, one
        number applies to every surface, and a name selects graded opacities
        from 0.35 for the lowest level to 1 for the highest, so that inner
        surfaces show through outer ones.
    iso_levels : sequence of float, optional
        Contour values, strictly inside the volume's value range; by default
        ``min + (0.25, 0.5, 0.75) (max - min)``. Isosurface mode only.
    window_size : (int, int)
        Image width and height, pixels.
    rig : CameraRig, optional
        Draw each camera's viewing pyramid and name (see ``frustum_length``).
    region : trimesh.Trimesh or VoxelGrid, optional
        Draw the region's outline (a grid's region, or its bounding box).
    title : str, optional
        Text along the top edge.
    frustum_length : float, optional
        Depth of the viewing pyramids, mm; by default each camera's depth of
        the volume's centre, so the pyramid's base frames the field of view there.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message), a constant volume in
        isosurface mode, or iso-levels outside the value range.
    """
    vol = check_volume(volume)
    org = check_origin(origin)
    vs = check_float("voxel_size", voxel_size, minimum=0.0, strict=True)
    out = _check_png_path(path)
    if mode not in VOLUME_MODES:
        raise TomoreconError(f"mode must be one of {', '.join(VOLUME_MODES)}, got {mode!r}")
    size = _check_window_size(window_size)
    cams = _check_rig(rig)
    mesh = _check_region(region)
    title = _check_title(title)
    flen = _check_frustum_length(frustum_length)
    vmin, vmax = float(vol.min()), float(vol.max())
    if mode == "isosurface":
        levels = _check_iso_levels(iso_levels, vmin, vmax)
    elif iso_levels is not None:
        raise TomoreconError("iso_levels applies only to mode='isosurface'")
    clim = (vmin, vmax if vmax > vmin else vmin + 1.0)

    with _off_screen() as pv:
        cmap = _check_cmap(pv, cmap)
        alpha = _check_opacity(pv, opacity, mode)
        grid = _image_data(pv, vol, org, vs)
        bar = {"title": "intensity", "color": TEXT_COLOR}
        bounds = np.column_stack([org, org + np.array(vol.shape) * vs]).ravel()
        pl = _rig_overview(pv, size, cams, bounds, flen) if cams else _new_plotter(pv, size)
        try:
            if mode == "volume":
                pl.add_volume(grid, scalars="intensity", cmap=cmap, opacity=alpha, clim=clim,
                              scalar_bar_args=bar)
            else:
                graded = np.linspace(0.35, 1.0, levels.size) if isinstance(alpha, str) else \
                    np.full(levels.size, alpha)
                shown_bar = False
                for level, a in zip(levels, graded, strict=True):
                    surface = grid.contour(isosurfaces=[float(level)], scalars="intensity")
                    if surface.n_points == 0:
                        continue
                    pl.add_mesh(surface, scalars="intensity", cmap=cmap, clim=clim,
                                opacity=float(a), smooth_shading=True,
                                show_scalar_bar=not shown_bar, scalar_bar_args=bar)
                    shown_bar = True
            if mesh is not None:
                _add_region(pv, pl, mesh)
            _add_mm_axes(pl, bounds)
            if cams:
                _zoom_on(pl, bounds)
                pl.subplot(0, 0)  # the title spans the picture, above the overview
            _add_title(pl, title)
            return _screenshot(pl, out)
        finally:
            pl.close()


# --- particles ---------------------------------------------------------------------------


def _missed_face(pv):
    """A square ring for the legend: the hollow box marking missed particles."""
    outer = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    pts = np.column_stack([np.vstack([outer, 0.6 * outer]), np.zeros(8)])
    quads = [[4, i, (i + 1) % 4, 4 + (i + 1) % 4, 4 + i] for i in range(4)]
    return pv.PolyData(pts, faces=np.array(quads).ravel())


def _particle_scene(pv, true_positions, *, detected, ghosts, missed, rig, region,
                    window_size, point_size, title, frustum_length):
    """The plotter of :func:`render_particles`, not yet rendered (the caller closes it)."""
    sets = {
        "true": check_points("true_positions", true_positions),
        "detected": check_points("detected", [] if detected is None else detected),
        "ghosts": check_points("ghosts", [] if ghosts is None else ghosts),
        "missed": check_points("missed", [] if missed is None else missed),
    }
    size = _check_window_size(window_size)
    cams = _check_rig(rig)
    mesh = _check_region(region)
    title = _check_title(title)
    flen = _check_frustum_length(frustum_length)
    every = np.vstack(list(sets.values()))
    if every.shape[0] == 0:
        raise TomoreconError("true_positions: no particles to render (every set is empty)")
    lo, hi = every.min(axis=0), every.max(axis=0)
    if point_size is None:
        diagonal = float(np.linalg.norm(hi - lo))
        diameter = _DEFAULT_POINT_FRACTION * diagonal if diagonal > 0 else \
            _FALLBACK_POINT_SIZE_MM
    else:
        diameter = check_float("point_size", point_size, minimum=0.0, strict=True)
    radius = diameter / 2

    # true particles: small opaque cores; matched reconstructions: translucent spheres around
    # them, so both show; ghosts: opaque; misses: hollow boxes (12 edges) around the core
    looks = {
        "true": {"scale": 0.5, "opacity": 1.0, "style": "surface"},
        "detected": {"scale": 1.0, "opacity": 0.45, "style": "surface"},
        "ghosts": {"scale": 1.0, "opacity": 1.0, "style": "surface"},
        "missed": {"scale": 2.4, "opacity": 1.0, "style": "wireframe"},  # edge 1.2 d
    }
    labels = {"true": "true", "detected": "matched", "ghosts": "ghosts", "missed": "missed"}
    sphere = pv.Sphere(radius=1.0, theta_resolution=16, phi_resolution=12)
    box = pv.Cube(x_length=1.0, y_length=1.0, z_length=1.0)  # quads: wireframe = 12 edges
    view = _bounds_of(every if mesh is None else np.vstack([every, mesh[0]]))
    if cams:
        pl = _rig_overview(pv, size, cams, view, flen)
        viewport = (size[0] / 2, size[1])
    else:
        pl = _new_plotter(pv, size)
        viewport = size
    entries = []
    for key, P in sets.items():
        if P.shape[0] == 0:
            continue
        look = looks[key]
        geom = box if look["style"] == "wireframe" else sphere
        glyphs = pv.PolyData(P).glyph(geom=geom, scale=False, orient=False,
                                      factor=radius * look["scale"])
        pl.add_mesh(glyphs, color=PARTICLE_COLORS[key], opacity=look["opacity"],
                    style=look["style"], line_width=2, smooth_shading=look["style"] == "surface")
        face = _missed_face(pv) if key == "missed" else "circle"
        entries.append({"label": f"{labels[key]} ({P.shape[0]})",
                        "color": PARTICLE_COLORS[key], "face": face})
    if mesh is not None:
        _add_region(pv, pl, mesh)
        entries.append({"label": "region", "color": REGION_COLOR, "face": "line"})
    _add_mm_axes(pl, view)
    if cams:
        # the lines of sight pass by the volume: they are seen in this view too
        entries.append({"label": "cameras", "color": RIG_COLOR, "face": "line"})
        _zoom_on(pl, view)
    _add_legend(pl, entries, viewport)
    if cams:
        pl.subplot(0, 0)
        _add_title(pl, title)  # above the overview, clear of the zoomed view's legend
        pl.subplot(0, 1)  # the caller's active view: the zoom, with the particles' legend
    else:
        _add_title(pl, title)
    return pl


def render_particles(true_positions: np.ndarray, *, detected: np.ndarray | None = None,
                     ghosts: np.ndarray | None = None, missed: np.ndarray | None = None,
                     path: str | Path, rig=None, region=None,
                     window_size: tuple[int, int] = (800, 600),
                     point_size: float | None = None, title: str | None = None,
                     frustum_length: float | None = None) -> Path:
    """Render true and reconstructed particles off-screen to a PNG, with a legend.

    Parameters
    ----------
    true_positions : array_like, shape (N, 3)
        True particle positions, mm: small opaque blue spheres.
    detected : array_like, shape (M, 3), optional
        Reconstructed particles matched to a true one: translucent green
        spheres (around the true particle they match).
    ghosts : array_like, shape (G, 3), optional
        Reconstructed particles matching no true one: opaque red spheres.
    missed : array_like, shape (K, 3), optional
        True particles that were not reconstructed: hollow orange boxes (their
        12 edges) around them.
    path : str or Path
        The PNG to write (parent folders are created).
    rig : CameraRig, optional
        Draw each camera's viewing pyramid and name.
    region : trimesh.Trimesh or VoxelGrid, optional
        Draw the region's outline (a grid's region, or its bounding box).
    window_size : (int, int)
        Image width and height, pixels.
    point_size : float, optional
        Diameter of the matched and ghost spheres, mm (true cores are half of
        it, miss boxes 1.2 times it on a side); by default 2 % of the diagonal of the
        particles' bounding box.
    title : str, optional
        Text along the top edge.
    frustum_length : float, optional
        Depth of the viewing pyramids, mm; by default each camera's depth of
        the particles' centre.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message) or when every set is empty.

    Notes
    -----
    The legend names each non-empty set with its count (empty or absent sets
    are left out, together with their colour), then the region and cameras
    when drawn. Colours are :data:`PARTICLE_COLORS`.
    """
    out = _check_png_path(path)
    with _off_screen() as pv:
        pl = _particle_scene(pv, true_positions, detected=detected, ghosts=ghosts,
                             missed=missed, rig=rig, region=region, window_size=window_size,
                             point_size=point_size, title=title, frustum_length=frustum_length)
        try:
            return _screenshot(pl, out)
        finally:
            pl.close()


# --- vector fields -----------------------------------------------------------------------


def render_vectors(positions: np.ndarray, vectors: np.ndarray, *, path: str | Path,
                   region=None, window_size: tuple[int, int] = (900, 650),
                   scale: float | None = None, cmap: str = "viridis",
                   title: str | None = None, label: str = "|u| (mm/s)") -> Path:
    """Arrow glyphs of a vector field, coloured by magnitude, off-screen to a PNG.

    Parameters
    ----------
    positions : array_like, shape (N, 3), mm
    vectors : array_like, shape (N, 3)
        For example velocities in mm/s.
    scale : float, optional
        Arrow length per unit of ``|vector|`` in mm; by default the longest
        arrow is 1.5 times the mean spacing of the points.
    """
    P = check_points("positions", positions)
    V = check_points("vectors", vectors)
    if P.shape != V.shape or P.shape[0] == 0:
        raise TomoreconError(f"vectors must match positions, non-empty: {P.shape} and {V.shape}")
    if not np.all(np.isfinite(V)):
        raise TomoreconError("vectors must be finite")
    path = _check_png_path(path)
    size = _check_window_size(window_size)
    mag = np.linalg.norm(V, axis=1)
    if scale is None:
        extent = np.ptp(P, axis=0)
        spacing = float(np.cbrt(np.prod(np.maximum(extent, 1e-9)) / max(P.shape[0], 1)))
        scale = 1.5 * spacing / max(float(mag.max()), 1e-300)
    regions = _check_region(region) if region is not None else None
    with _off_screen() as pv:
        cmap_name = _check_cmap(pv, cmap)
        cloud = pv.PolyData(P)
        cloud["vectors"] = V
        cloud[label] = mag
        arrows = cloud.glyph(orient="vectors", scale=label, factor=scale)
        pl = _new_plotter(pv, size)
        pl.add_mesh(arrows, scalars=label, cmap=cmap_name,
                    scalar_bar_args={"title": label, "color": TEXT_COLOR})
        if regions is not None:
            _add_region(pv, pl, regions)
        _add_title(pl, _check_title(title))
        pl.view_isometric()
        out = _screenshot(pl, path)
        pl.close()
    return out



# --- vortex cores ------------------------------------------------------------------------

#: Default level of :func:`q_isosurface_png`: this fraction of the largest positive Q.
DEFAULT_Q_FRACTION = 0.2
#: Colour of the Q iso-surface when it is not coloured by speed (tab10 blue).
Q_SURFACE_COLOR = "#1f77b4"


def _check_grid_axes(x, y, z) -> list[np.ndarray]:
    coords = []
    for name, value in (("x", x), ("y", y), ("z", z)):
        c = np.asarray(value, dtype=np.float64) if not isinstance(value, str) else np.array([])
        if c.ndim != 1 or c.size < 2 or not np.all(np.isfinite(c)) or np.any(np.diff(c) <= 0):
            raise TomoreconError(f"{name} must be a 1-D array of at least 2 strictly increasing "
                                 f"grid coordinates (mm)")
        coords.append(c)
    return coords


def _atomic_screenshot(pl, path: Path) -> Path:
    """:func:`_screenshot` under a hidden temporary name, renamed onto ``path`` when complete."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        pl.screenshot(str(tmp), return_img=False)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def q_isosurface_png(x, y, z, q: np.ndarray, path: str | Path, *, level: float | None = None,
                     velocity: np.ndarray | None = None,
                     window_size: tuple[int, int] = (900, 700)) -> Path:
    """The vortex cores of a velocity field: an iso-surface of the Q-criterion, off-screen to a PNG.

    Parameters
    ----------
    x, y, z : array_like, shape (nx,), (ny,), (nz,)
        Grid coordinates along each axis, mm, strictly increasing, at least 2
        each (the grid may be non-uniform).
    q : array_like, shape (nx, ny, nz)
        Q-criterion, 1/s^2 (:func:`tomorecon.piv.q_criterion`); NaN (a missing
        value) counts as 0, outside any core.
    path : str or Path
        The PNG to write (parent folders are created; written under a
        temporary name and renamed, never left half-written).
    level : float, optional
        The iso-value, 1/s^2, strictly between 0 and the largest Q; by default
        :data:`DEFAULT_Q_FRACTION` (0.2) of the largest positive Q, a common
        choice that shows the cores without the noise around them.
    velocity : array_like, shape (nx, ny, nz, 3), optional
        Velocity, mm/s: the surface is then coloured by speed ``|u|`` (with a
        colour bar ``"speed (mm/s)"``); otherwise it is one colour.
    window_size : (int, int)
        Image width and height, pixels.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message), and when Q has no
        positive value ("no vortex core to draw").

    Notes
    -----
    The scene shows the grid's outline and its bounds with axis titles in mm,
    and an orientation marker, seen from the isometric view.
    """
    coords = _check_grid_axes(x, y, z)
    shape = tuple(c.size for c in coords)
    qq = np.array(as_real_array("q", q), dtype=np.float64)
    if qq.shape != shape:
        raise TomoreconError(f"q must have shape {shape} (one value per grid point of x, y, z), "
                             f"got {qq.shape}")
    if np.any(np.isinf(qq)):
        raise TomoreconError("q must be finite or NaN (missing), found inf")
    qq[np.isnan(qq)] = 0.0  # a missing value is no evidence of a core
    q_max = float(qq.max())
    if q_max <= 0:
        raise TomoreconError("Q-criterion has no positive value: no vortex core to draw")
    if level is None:
        iso = DEFAULT_Q_FRACTION * q_max
    else:
        iso = check_float("level", level, minimum=0.0, strict=True)
        if iso >= q_max:
            raise TomoreconError(f"level must lie between 0 and the largest Q {q_max:g}, "
                                 f"got {iso:g}")
    speed = None
    if velocity is not None:
        vel = as_real_array("velocity", velocity)
        if vel.shape != (*shape, 3):
            raise TomoreconError(f"velocity must have shape {(*shape, 3)}, got {vel.shape}")
        speed = np.linalg.norm(vel, axis=-1)
        if np.any(np.isinf(speed)):
            raise TomoreconError("velocity must be finite or NaN (missing), found inf")
    out = _check_png_path(path)
    size = _check_window_size(window_size)
    with _off_screen() as pv:
        grid = pv.RectilinearGrid(*coords)  # points in VTK order, x fastest
        grid.point_data["Q"] = qq.ravel(order="F")
        if speed is not None:
            grid.point_data["speed (mm/s)"] = speed.ravel(order="F")
        surface = grid.contour(isosurfaces=[iso], scalars="Q")
        pl = _new_plotter(pv, size)
        try:
            if surface.n_points == 0:  # pragma: no cover - 0 < level < max Q always cuts
                raise TomoreconError(f"level {iso:g}: the Q iso-surface is empty")
            if speed is not None:
                # VTK's font draws no "|": the bar says "speed"
                pl.add_mesh(surface, scalars="speed (mm/s)", cmap="viridis",
                            smooth_shading=True,
                            scalar_bar_args={"title": "speed (mm/s)", "color": TEXT_COLOR})
            else:
                pl.add_mesh(surface, color=Q_SURFACE_COLOR, smooth_shading=True)
            pl.add_mesh(grid.outline(), color=REGION_COLOR, line_width=2)
            # a thin volume gets two z labels, not five on top of each other
            depth = float(z[-1] - z[0]) / max(float(x[-1] - x[0]), float(y[-1] - y[0]), 1e-12)
            pl.show_bounds(xtitle="x (mm)", ytitle="y (mm)", ztitle="z (mm)",
                           color=TEXT_COLOR, font_size=10, n_zlabels=2 if depth < 0.4 else 5)
            pl.add_axes(color=TEXT_COLOR)
            _add_title(pl, f"Q-criterion iso-surface at Q = {iso:.3g} 1/s^2")
            pl.view_isometric()
            return _atomic_screenshot(pl, out)
        finally:
            pl.close()
