"""Figures of volume self-calibration: disparity maps as arrows over the volume.

Every function imports matplotlib when called, never at import, and writes its
PNG atomically (a hidden temporary file beside the target, renamed onto it).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tomorecon.core.errors import TomoreconError
from tomorecon.viz.figures import save_figure


def plot_disparity_maps(maps, path: str | Path | None = None, *,
                        names: Sequence[str] | None = None, title: str = "",
                        scale_px: float | None = None, dpi: int = 110):
    """One panel per camera and Z layer: each sub-volume's disparity as an arrow over X-Y.

    Arrows start at the sub-volume centres (X, Y in mm); their length is the
    disparity magnified so that ``scale_px`` (default the largest disparity)
    spans about one sub-volume, and their colour is its magnitude in px (one
    colour scale for the figure). Sub-volumes without a disparity show a
    grey cross.

    Parameters
    ----------
    maps : tomorecon.camera.selfcal.DisparityMap
    path : str or Path, optional
        Where to save the PNG.
    names : sequence of str, optional
        Camera names for the panel titles.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    disp = np.asarray(maps.disparity)
    n_cam, nx, ny, nz = disp.shape[:4]
    if names is not None and len(names) != n_cam:
        raise TomoreconError(f"names must hold {n_cam} camera names, got {len(names)}")
    names = list(names) if names is not None else [f"camera {c}" for c in range(n_cam)]
    mag = np.linalg.norm(disp, axis=-1)
    finite = mag[np.isfinite(mag)]
    vmax = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    scale = float(scale_px) if scale_px is not None else vmax
    centres = maps.centers
    cell = min((maps.hi[0] - maps.lo[0]) / nx, (maps.hi[1] - maps.lo[1]) / ny)
    gain = 0.9 * cell / scale  # mm of arrow per px of disparity
    fig = Figure(figsize=(2.6 * nz + 1.0, 2.5 * n_cam + 0.6), layout="constrained")
    axes = np.asarray(fig.subplots(n_cam, nz, squeeze=False))
    quiv = None
    for c in range(n_cam):
        for k in range(nz):
            ax = axes[c, k]
            X = centres[:, :, k, 0].ravel()
            Y = centres[:, :, k, 1].ravel()
            d = disp[c, :, :, k].reshape(-1, 2)
            m = mag[c, :, :, k].ravel()
            ok = np.isfinite(m)
            if np.any(ok):
                quiv = ax.quiver(X[ok], Y[ok], d[ok, 0] * gain, -d[ok, 1] * gain, m[ok],
                                 angles="xy", scale_units="xy", scale=1.0, cmap="viridis",
                                 clim=(0.0, vmax), width=0.012)
            if np.any(~ok):
                ax.plot(X[~ok], Y[~ok], "x", color="0.6", markersize=4)
            z = centres[0, 0, k, 2]
            ax.set_title(f"{names[c]}, z = {z:.3g} mm", fontsize="small")
            ax.set_xlim(maps.lo[0], maps.hi[0])
            ax.set_ylim(maps.lo[1], maps.hi[1])
            ax.set_aspect("equal")
            ax.tick_params(labelsize="x-small")
            if c == n_cam - 1:
                ax.set_xlabel("x (mm)", fontsize="small")
            if k == 0:
                ax.set_ylabel("y (mm)", fontsize="small")
    if quiv is not None:
        fig.colorbar(quiv, ax=axes, shrink=0.6, label="disparity (px)")
    fig.suptitle((title + ": " if title else "")
                 + f"arrows {scale:.2g} px per sub-volume (u right, v down)",
                 fontsize="medium")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_disparity_history(result, path: str | Path | None = None, *,
                           names: Sequence[str] | None = None, dpi: int = 110):
    """RMS disparity per camera against the pass of a self-calibration (log scale).

    Parameters
    ----------
    result : tomorecon.camera.selfcal.SelfCalibration
    path : str or Path, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    its = list(result.iterations)
    rms = np.array([it.rms_px for it in its])
    n_cam = rms.shape[1]
    names = list(names) if names is not None else [f"camera {c}" for c in range(n_cam)]
    fig = Figure(figsize=(5.5, 3.8), layout="constrained")
    ax = fig.add_subplot()
    for c in range(n_cam):
        ax.semilogy([it.iteration for it in its], rms[:, c], marker="o", label=names[c])
    ax.set_xlabel("pass")
    ax.set_ylabel("RMS disparity (px)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize="small")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


__all__ = ["plot_disparity_history", "plot_disparity_maps"]
