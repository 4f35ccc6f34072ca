"""Camera mode ghost detection: 3D peaks in a reconstructed volume, matched to the truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import label, maximum_filter
from scipy.spatial import cKDTree

from tomorecon.core.checks import as_real_array, check_float, check_origin, check_points
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError


def detect_peaks(volume: np.ndarray, *, origin, voxel_size: float,
                 threshold: float, return_index: bool = False):
    """Local maxima above ``threshold`` with sub-voxel centroids.

    A voxel is a peak when it is the maximum of its 3 x 3 x 3 neighbourhood and
    exceeds ``threshold``. Its position is refined per axis by the three-point
    Gaussian fit ``delta = (ln a - ln c) / (2 (ln a - 2 ln b + ln c))`` (a, b, c
    the values before, at and after the peak), falling back to the parabolic fit
    where a neighbour is not positive.

    Parameters
    ----------
    volume : array_like, shape (nx, ny, nz)
        Finite intensities.
    origin : array_like, shape (3,)
        Corner of the volume, mm.
    voxel_size : float
        mm, > 0.
    threshold : float
        Finite.

    Returns
    -------
    positions : ndarray, shape (p, 3)
        mm, voxel centres at ``origin + (i + 1/2) voxel_size``.
    heights : ndarray, shape (p,)
    index : ndarray of int, shape (p, 3)
        The peak voxels' grid indices, only with ``return_index``.

    Raises
    ------
    TomoreconError
        For a volume that is not 3-D or has NaN, inf or complex entries, a
        bad origin, or a voxel size that is not a positive finite number.
    TypeError
        If ``volume`` is not an array of numbers.
    """
    vol = as_real_array("volume", volume)
    if vol.ndim != 3:
        raise TomoreconError(f"volume must be a 3-D array, got shape {vol.shape}")
    if not np.all(np.isfinite(vol)):
        raise TomoreconError("volume must be finite (no NaN or inf)")
    origin = check_origin(origin)
    voxel_size = check_float("voxel_size", voxel_size, minimum=0.0, strict=True)
    threshold = check_float("threshold", threshold)
    if vol.size == 0:
        empty = (np.zeros((0, 3)), np.zeros(0))
        return (*empty, np.zeros((0, 3), np.int64)) if return_index else empty
    peak = (vol == maximum_filter(vol, size=3, mode="constant", cval=-np.inf)) & (vol > threshold)
    # a plateau of equal maxima (a particle centred between voxels, a flat
    # region) is one peak: keep the first voxel of every connected plateau
    labels, _ = label(peak, structure=np.ones((3, 3, 3)))
    flat = labels.ravel()
    _, first = np.unique(flat, return_index=True)
    first = first[flat[first] > 0]
    idx = np.column_stack(np.unravel_index(first, vol.shape))
    heights = vol.ravel()[first]
    pos = idx.astype(np.float64)
    padded = np.pad(vol, 1, mode="constant")
    for axis in range(3):
        e = np.zeros(3, dtype=int)
        e[axis] = 1
        centre = idx + 1
        b = padded[tuple(centre.T)]
        a = padded[tuple((centre - e).T)]
        c = padded[tuple((centre + e).T)]
        with np.errstate(divide="ignore", invalid="ignore"):
            la, lb, lc = np.log(a), np.log(b), np.log(c)
            gauss = (la - lc) / (2 * (la - 2 * lb + lc))
            parab = (a - c) / (2 * (a - 2 * b + c))
        delta = np.where((a > 0) & (c > 0) & np.isfinite(gauss), gauss, parab)
        delta = np.clip(np.nan_to_num(delta), -0.5, 0.5)
        pos[:, axis] += delta
    if return_index:
        return origin + (pos + 0.5) * voxel_size, heights, idx
    return origin + (pos + 0.5) * voxel_size, heights


@dataclass(frozen=True, repr=False)
class ParticleMatch(CompactRepr):
    """Detected peaks matched to true particles within a radius."""

    _repr_fields = ("n_true", "n_detected", "n_matched", "n_ghosts", "n_split", "n_missed",
                    "rms_error", "radius")

    n_true: int
    n_detected: int
    n_matched: int
    n_ghosts: int
    n_missed: int
    position_errors: np.ndarray  # mm, one per matched particle
    ghost_positions: np.ndarray
    radius: float
    true_matched: np.ndarray | None = None  # bool per true particle
    detected_matched: np.ndarray | None = None  # bool per detection
    n_split: int = 0  # unmatched detections within the radius of a matched particle

    @property
    def rms_error(self) -> float:
        """RMS position error of the matches, mm; NaN when nothing matched (undefined)."""
        e = self.position_errors
        return float(np.sqrt(np.mean(e**2))) if e.size else float("nan")

    def to_dict(self) -> dict:
        """Plain values; the RMS error stays NaN when nothing matched (``--json`` prints null)."""
        return {"n_true": self.n_true, "n_detected": self.n_detected,
                "n_matched": self.n_matched, "n_ghosts": self.n_ghosts,
                "n_split": self.n_split, "n_missed": self.n_missed,
                "rms_position_error_mm": self.rms_error,
                "match_radius_mm": self.radius}


def match_particles(detected: np.ndarray, truth: np.ndarray, radius: float,
                    heights: np.ndarray | None = None) -> ParticleMatch:
    """Match detected positions to true ones (each at most once) within ``radius``.

    Brightest detections choose first; each takes the nearest unmatched true
    particle within the radius (a KD-tree query). An unmatched detection is a
    ghost when no true particle lies within the radius, and a split peak (a
    second maximum of a particle already found, as an elongated reconstructed
    particle gives) when one does; unmatched true particles are missed.

    Parameters
    ----------
    detected, truth : array_like, shape (p, 3) and (q, 3)
        Finite positions, mm; empty input is no particles.
    radius : float
        mm, > 0.
    heights : array_like, shape (p,), optional
        Finite peak heights of the detections.

    Raises
    ------
    TomoreconError
        For positions that are not (N, 3) or not finite, a radius that is not
        a positive finite number, or heights of the wrong length or not finite.
    """
    det = check_points("detected", detected)
    tru = check_points("truth", truth)
    radius = check_float("radius", radius, minimum=0.0, strict=True)
    if heights is not None:
        h = as_real_array("heights", heights)
        if h.shape != (len(det),):
            raise TomoreconError(f"heights must hold one value per detection ({len(det)}), "
                                 f"got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise TomoreconError("heights must be finite (no NaN or inf)")
    order = np.argsort(-h, kind="stable") if heights is not None else np.arange(len(det))
    taken = np.zeros(len(tru), bool)
    hit = np.zeros(len(det), bool)
    errors, ghosts = [], []
    n_split = 0
    if len(tru):
        tree = cKDTree(tru)
        for i in order:
            near = np.asarray(tree.query_ball_point(det[i], radius), dtype=np.intp)
            if near.size and taken[near].all():
                n_split += 1  # only found particles nearby: a second peak of one of them
                continue
            near = near[~taken[near]]
            if near.size:
                dist = np.linalg.norm(tru[near] - det[i], axis=1)
                best = near[np.argmin(dist)]
                taken[best] = True
                hit[i] = True
                errors.append(float(dist.min()))
            else:
                ghosts.append(det[i])
    else:
        ghosts = list(det)
    n_matched = int(taken.sum())
    return ParticleMatch(len(tru), len(det), n_matched, len(det) - n_matched - n_split,
                         len(tru) - n_matched, np.asarray(errors),
                         np.asarray(ghosts).reshape(-1, 3), radius, taken, hit, n_split)
