"""Figures of a PIV velocity field: a plane of arrows over the vorticity normal to it.

Every function imports matplotlib when called, never at import, and writes its
PNG atomically (:func:`tomorecon.viz.figures.save_figure`). Coordinates are mm,
velocities mm/s and vorticities 1/s.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np

from tomorecon.core.checks import as_real_array, check_int
from tomorecon.core.errors import TomoreconError
from tomorecon.viz.figures import save_figure

AXES = ("x", "y", "z")

#: At most this many arrows along each side of a plane (larger grids show every n-th vector).
MAX_ARROWS = 32


def _check_coordinates(x, y, z) -> list[np.ndarray]:
    coords = []
    for name, value in zip(AXES, (x, y, z), strict=True):
        c = as_real_array(name, value)
        if c.ndim != 1 or c.size == 0 or not np.all(np.isfinite(c)):
            raise TomoreconError(f"{name} must be a non-empty 1-D array of finite grid "
                                 f"coordinates (mm), got shape {c.shape}")
        if c.size > 1 and not np.all(np.diff(c) > 0):
            raise TomoreconError(f"{name} must be strictly increasing (grid coordinates, mm)")
        coords.append(c)
    return coords


def _check_field(name: str, value: object, shape: tuple[int, int, int]) -> np.ndarray:
    arr = as_real_array(name, value)
    if arr.shape != (*shape, 3):
        raise TomoreconError(f"{name} must have shape {(*shape, 3)} (one vector per grid point "
                             f"of x, y, z), got {arr.shape}")
    if np.any(np.isinf(arr)):
        raise TomoreconError(f"{name} must be finite or NaN (missing), found inf")
    return arr


def _nice(value: float) -> float:
    """A round number (1, 2 or 5 times a power of ten) at most ``value``."""
    exp = math.floor(math.log10(value))
    base = value / 10**exp
    return next(m for m in (5.0, 2.0, 1.0) if base >= m) * 10**exp


def plot_vector_slice(x, y, z, velocity, vorticity, path: str | Path | None = None, *,
                      axis: Literal["x", "y", "z"] = "z", index: int | None = None,
                      title: str | None = None, dpi: int = 110):
    """In-plane velocity arrows over filled contours of the vorticity normal to the plane.

    Parameters
    ----------
    x, y, z : array_like, shape (nx,), (ny,), (nz,)
        Grid coordinates along each axis, mm, strictly increasing.
    velocity : array_like, shape (nx, ny, nz, 3)
        Velocity, mm/s; NaN marks a missing vector (no arrow).
    vorticity : array_like, shape (nx, ny, nz, 3)
        Vorticity, 1/s (for example :attr:`tomorecon.piv.DerivedFields.vorticity`).
    path : str or Path, optional
        Where to save the PNG.
    axis : {"x", "y", "z"}
        The plane's normal. The plane's axes are the other two in order (x-y
        for ``"z"``, x-z for ``"y"``, y-z for ``"x"``).
    index : int, optional
        Index of the plane along ``axis``; by default the middle one.
    title : str, optional
        By default the plane's position, e.g. ``"plane z = 1.25 mm"``.
    dpi : int
        Resolution of the saved PNG.

    Returns
    -------
    matplotlib.figure.Figure
        One axes (equal aspect, mm) with the contours, a colour bar
        ``"omega_<axis> (1/s)"``, the arrows (a ``Quiver``; at most
        :data:`MAX_ARROWS` along each side, every n-th vector on larger grids)
        and their scale key in mm/s.

    Raises
    ------
    TomoreconError
        For a bad parameter (named in the message).
    """
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    coords = _check_coordinates(x, y, z)
    shape = tuple(c.size for c in coords)
    vel = _check_field("velocity", velocity, shape)
    vort = _check_field("vorticity", vorticity, shape)
    if axis not in AXES:
        raise TomoreconError(f"axis must be one of 'x', 'y', 'z', got {axis!r}")
    a = AXES.index(axis)
    if index is None:
        index = shape[a] // 2
    index = check_int("index", index, minimum=0, maximum=shape[a] - 1)
    if title is not None and not isinstance(title, str):
        raise TomoreconError(f"title must be a string or None, got {title!r}")
    p, q = (b for b in range(3) if b != a)  # the plane's axes, horizontal then vertical

    take = [slice(None)] * 3
    take[a] = index
    plane_v = vel[tuple(take)]  # (n_p, n_q, 3)
    plane_w = vort[tuple(take)][..., a]
    cp, cq = coords[p], coords[q]

    fig = Figure(figsize=(6.4, 5.2), layout="constrained")
    ax = fig.add_subplot()
    w = plane_w[np.isfinite(plane_w)]
    top = float(np.abs(w).max()) if w.size else 0.0
    top = top if top > 0 else 1.0  # a field without vorticity still gets a colour scale
    levels = np.linspace(-top, top, 21)
    if cp.size > 1 and cq.size > 1:
        filled = ax.contourf(cp, cq, np.ma.masked_invalid(plane_w).T, levels=levels,
                             cmap="RdBu_r", extend="neither")
        fig.colorbar(filled, ax=ax, label=f"omega_{axis} (1/s)", ticks=MaxNLocator(9))
    # every n-th vector: at most MAX_ARROWS along a side keeps the arrows readable
    sp, sq = (max(1, math.ceil(n / MAX_ARROWS)) for n in (cp.size, cq.size))
    P, Q = np.meshgrid(cp[::sp], cq[::sq], indexing="ij")
    U = plane_v[::sp, ::sq, p]
    V = plane_v[::sp, ::sq, q]
    speed = np.hypot(U, V)
    fast = float(np.nanmax(speed)) if np.any(np.isfinite(speed)) else 0.0
    steps = [float(np.min(np.diff(c))) * s for c, s in ((cp, sp), (cq, sq)) if c.size > 1]
    step = min(steps) if steps else 1.0
    # the fastest arrow spans 0.9 of the arrow spacing, so arrows never run into each other
    scale = fast / (0.9 * step) if fast > 0 else 1.0
    arrows = ax.quiver(P, Q, np.ma.masked_invalid(U), np.ma.masked_invalid(V), angles="xy",
                       scale_units="xy", scale=scale, width=0.003, color="black")
    key = _nice(fast) if fast > 0 else 1.0
    ax.quiverkey(arrows, 0.88, 1.02, key, f"{key:g} mm/s", labelpos="E", coordinates="axes")
    ax.set_xlabel(f"{AXES[p]} (mm)")
    ax.set_ylabel(f"{AXES[q]} (mm)")
    ax.set_aspect("equal")
    pad_p = step / 2 if cp.size == 1 else 0.0
    pad_q = step / 2 if cq.size == 1 else 0.0
    ax.set_xlim(cp[0] - pad_p, cp[-1] + pad_p)
    ax.set_ylim(cq[0] - pad_q, cq[-1] + pad_q)
    ax.set_title(title if title is not None else
                 f"plane {axis} = {coords[a][index]:.4g} mm", loc="left")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def vector_slice_figure(x, y, z, velocity, vorticity, path: str | Path, *,
                        axis: Literal["x", "y", "z"] = "z", index: int | None = None,
                        title: str | None = None, dpi: int = 110) -> Path:
    """Save :func:`plot_vector_slice` as a PNG (atomically) and return its path.

    Parameters are those of :func:`plot_vector_slice`; ``path`` is required.

    Returns
    -------
    Path
        ``path``.
    """
    if path is None:
        raise TomoreconError("path must name the PNG to write")
    plot_vector_slice(x, y, z, velocity, vorticity, path, axis=axis, index=index, title=title,
                      dpi=dpi)
    return Path(path)
