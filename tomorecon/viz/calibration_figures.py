"""Figures of a camera calibration: where on the image the fit misses, and by how much.

Every function imports matplotlib when called, never at import, and draws on
its own :class:`matplotlib.figure.Figure` (no pyplot state, so it runs headless).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tomorecon.camera.calibration import CameraCalibration
from tomorecon.core.errors import TomoreconError
from tomorecon.viz.figures import save_figure

__all__ = ["residual_figure", "target_figure"]

# Longest drawn residual arrow, as a fraction of the image width, for the default scale.
_ARROW_FRACTION = 0.06


def _nice(value: float) -> float:
    """The largest of 1, 2 or 5 times a power of ten not above ``value``."""
    if not value > 0:
        return 1.0
    exp = np.floor(np.log10(value))
    for m in (5.0, 2.0, 1.0):
        if m * 10 ** exp <= value:
            return float(m * 10 ** exp)
    return float(10 ** exp)


def residual_figure(calibration: CameraCalibration, path: str | Path | None = None, *,
                    scale: float | None = None, dpi: int = 120):
    """The residuals of one camera's calibration, on its image and per plane.

    Left: the image frame with each target point's residual (measured minus
    model) drawn as an arrow from the measured point, magnified ``scale``
    times, coloured by plane, with a scale arrow; the points the robust fit
    dropped are marked with grey crosses. Right: the residuals ``(du, dv)``
    per plane as a scatter, with a circle at the RMS. The title gives the
    camera, the model and the RMS.

    Parameters
    ----------
    calibration : CameraCalibration
        From :func:`tomorecon.camera.calibration.calibrate_camera`.
    path : str or Path, optional
        Where to write the PNG (atomically: a complete file or none).
    scale : float, optional
        Arrow magnification (image px per px of residual); by default the
        95th percentile residual is drawn as 6 % of the image width.
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Rectangle

    if not isinstance(calibration, CameraCalibration):
        raise TomoreconError(f"calibration must be a CameraCalibration, got "
                             f"{type(calibration).__name__}")
    if path is not None:
        path = Path(path)
        if path.suffix.lower() != ".png":
            raise TomoreconError(f"path must name a .png file, got {str(path)!r}")
    cam, cal = calibration.camera, calibration
    width, height = cam.image_size
    r, uv, inl = cal.residuals, cal.image, cal.inliers
    length = np.linalg.norm(r, axis=1)
    typical = float(np.percentile(length[inl], 95)) if np.any(inl) else 0.0
    if scale is None:
        scale = _ARROW_FRACTION * width / typical if typical > 0 else 1.0
    elif not (np.isfinite(scale) and scale > 0):
        raise TomoreconError(f"scale must be a positive number, got {scale!r}")
    key_px = _nice(typical) if typical > 0 else 1.0

    fig = Figure(figsize=(11.0, 4.8), layout="constrained")
    ax_img, ax_res = fig.subplots(1, 2, width_ratios=[1.35, 1.0])
    ax_img.add_patch(Rectangle((-0.5, -0.5), width, height, fill=False, color="0.3", lw=1.0))
    labels = list(cal.rms_per_plane)
    colours = [f"C{k % 10}" for k in range(len(labels))]
    quiver = None
    for label, colour in zip(labels, colours, strict=True):
        sel = (cal.planes == label) & inl
        if not np.any(sel):
            continue
        quiver = ax_img.quiver(uv[sel, 0], uv[sel, 1], r[sel, 0], r[sel, 1], color=colour,
                               angles="xy", scale_units="xy", scale=1.0 / scale, width=0.003)
        ax_res.scatter(r[sel, 0], r[sel, 1], s=8, color=colour, alpha=0.7,
                       label=f"{label}: {cal.rms_per_plane[label]:.3f} px")
    if np.any(~inl):
        ax_img.scatter(uv[~inl, 0], uv[~inl, 1], marker="x", color="0.5", s=18,
                       label=f"{int(np.count_nonzero(~inl))} outliers dropped")
        ax_img.legend(loc="lower right", fontsize="small")
    if quiver is not None:
        ax_img.quiverkey(quiver, 0.80, 1.03, key_px, f"{key_px:g} px", labelpos="E",
                         coordinates="axes", color="0.2")
    ax_img.set_xlim(-0.05 * width, 1.05 * width)
    ax_img.set_ylim(1.05 * height, -0.05 * height)  # v grows downwards, as in the image
    ax_img.set_aspect("equal")
    ax_img.set_xlabel("u (px)")
    ax_img.set_ylabel("v (px)")
    ax_img.set_title(f"residuals x {scale:.3g} on the image", fontsize="medium", loc="left")

    ax_res.add_patch(Circle((0.0, 0.0), cal.rms_px, fill=False, color="0.2", ls="--",
                            label=f"RMS {cal.rms_px:.3f} px"))
    lim = max(float(np.max(np.abs(r[inl]))) if np.any(inl) else 0.0, cal.rms_px, 1e-6) * 1.15
    ax_res.set_xlim(-lim, lim)
    ax_res.set_ylim(lim, -lim)
    ax_res.set_aspect("equal")
    ax_res.axhline(0.0, color="0.8", lw=0.8)
    ax_res.axvline(0.0, color="0.8", lw=0.8)
    ax_res.set_xlabel("du (px)")
    ax_res.set_ylabel("dv (px)")
    ax_res.set_title("residuals per plane (measured minus model)", fontsize="medium")
    ax_res.legend(loc="upper right", fontsize="x-small", title="plane: RMS",
                  title_fontsize="x-small")
    fig.suptitle(f"{cam.name}: {cal.model} fit, RMS {cal.rms_px:.3f} px over "
                 f"{int(np.count_nonzero(inl))} points, {len(labels)} planes")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def target_figure(image: np.ndarray, match, path: str | Path | None = None, *,
                  title: str | None = None, dpi: int = 120):
    """A target image with the dots as the calibration matched them.

    Every matched dot is ringed (level 0 and level 1 of a two-level plate in
    two colours); the dot at the world origin (the fiducial, or the hole where
    a missing fiducial would be) is marked, and arrows to its neighbours show
    the world's +X and +Y on the image: the check a user makes before trusting
    a calibration (a grid matched one row off shows here at once).

    Parameters
    ----------
    image : ndarray, shape (height, width)
        The recorded target image.
    match : TargetMatch
        From :func:`tomorecon.camera.target_detection.find_target_points`.
    """
    from matplotlib.figure import Figure

    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise TomoreconError(f"image must be 2-D, got shape {img.shape}")
    world = np.asarray(match.world, float)
    uv = np.asarray(match.image, float)
    level = np.asarray(match.level)
    h, w = img.shape
    fig = Figure(figsize=(6.4, 6.4 * h / max(w, 1) + 0.6), layout="constrained")
    ax = fig.subplots()
    ax.imshow(img, cmap="gray", interpolation="nearest")
    for lev, colour in ((0, "tab:orange"), (1, "tab:cyan")):
        sel = level == lev
        if np.any(sel):
            ax.scatter(uv[sel, 0], uv[sel, 1], s=28, facecolors="none", edgecolors=colour,
                       linewidths=0.8, label=f"level {lev}: {int(sel.sum())} dots")
    z0 = world[level == 0, 2].min() if np.any(level == 0) else None
    if z0 is not None:
        on0 = (level == 0) & (world[:, 2] == z0)
        xy = world[on0, :2]
        pts = uv[on0]
        origin = np.flatnonzero(np.all(np.abs(xy) < 1e-9, axis=1))
        spacing = np.sort(np.unique(np.abs(xy[:, 0][np.abs(xy[:, 0]) > 1e-9])))
        if origin.size and spacing.size:
            o = pts[origin[0]]
            ax.plot(*o, marker="*", markersize=14, color="tab:red", linestyle="none",
                    label="origin (fiducial)")
            for axis, name in ((0, "+X"), (1, "+Y")):
                step = np.zeros(2)
                step[axis] = spacing[0]
                nb = np.flatnonzero(np.all(np.abs(xy - step) < 1e-9, axis=1))
                if nb.size:
                    d = (pts[nb[0]] - o) * 2.5
                    ax.annotate("", xy=o + d, xytext=o,
                                arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.5})
                    ax.text(*(o + 1.15 * d), name, color="tab:red", fontsize=10,
                            ha="center", va="center")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    name = getattr(match, "camera_name", "")
    ax.set_title(title or f"{name}: {len(uv)} dots matched (view {getattr(match, 'view', 0)})")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig
