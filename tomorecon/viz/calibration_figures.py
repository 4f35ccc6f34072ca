"""Figures of a camera calibration: where on the image the fit misses, and by how much.

Every function imports matplotlib when called, never at import, and draws on
its own :class:`matplotlib.figure.Figure` (no pyplot state, so it runs headless).
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

import numpy as np

from tomorecon.camera.calibration import CameraCalibration
from tomorecon.core.errors import TomoreconError

__all__ = ["residual_figure"]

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


def _atomic_savefig(fig, path: Path, dpi: int) -> None:
    """Save as PNG under a temporary name beside ``path``, then rename it into place."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp.png")
    try:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
        _atomic_savefig(fig, path, dpi)
    return fig
