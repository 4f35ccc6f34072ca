"""Iterative Particle Reconstruction (IPR, Wieneke 2013).

IPR reconstructs a particle field in particle space: a list of positions (mm)
and intensities (counts), with no voxel volume, so its memory grows with the
particle count and the image size, never with the voxel count. Each outer
iteration

1. renders the current particles through the particle image model (the
   pixel-integrated Gaussian spot of :mod:`tomorecon.synthesis.render`,
   ``d_tau = 4 sigma``) into every camera and subtracts them from the images:
   the residual images ``R_c = I_c - sum_p S_c(x_p, I_p)``;
2. detects the 2D peaks of every residual image
   (:func:`~tomorecon.camera.selfcal.detect_particles`);
3. triangulates them across the cameras within the iteration's allowed error
   ``epsilon_px`` (:func:`~tomorecon.camera.selfcal.triangulate_particles`, an
   epipolar search through a grid index of the detections, no quadratic cost),
   the allowed error growing from one outer iteration to the next (as Wieneke
   describes: the first iterations take the unambiguous particles, later ones
   the particles whose images overlap others);
4. drops candidates that lie within 1 px, in every camera, of a particle
   already there or of a better candidate (smaller triangulation error), and
   starts each candidate's intensity from its detections' residual peak
   heights: the mean over the cameras of ``height / w0^2``, ``w0`` the
   fraction of a pixel-integrated Gaussian spot's flux in its central pixel
   along one axis (the pixel-integrated version of the ``2 pi sigma^2`` peak to
   flux ratio of a Gaussian);
5. "shakes" every particle (:func:`shake_particles`): for each axis the local
   image cost ``sum_c sum_window (R_c + own_c - new_own_c)^2`` is evaluated at
   ``x - d, x, x + d``, a parabola through the three values gives the move
   (clamped to ``[-d, d]``), and the intensity becomes the 1D least-squares fit
   of the particle's spot to ``R_c + own_c`` over its windows in all cameras
   (clipped at 0); the step ``d`` shrinks from shake to shake;
6. removes the particles whose intensity falls below ``min_intensity`` times
   the median intensity (the ghosts: true particles explain their images, so
   the least-squares fits drive the ghosts' intensities towards zero) and the
   particles that left the volume (plus its margin).

A final round of shaking follows the last removal.

Overlapping particles
---------------------
The shake is vectorised across particles with numpy (windows of
``(2 h + 1)^2`` pixels, ``h = ceil(3 sigma) + 1``, the renderer's window): the
particles of one batch are moved and refitted simultaneously against the same
residual images (Jacobi style), and the residual is recomputed after every
batch (Gauss-Seidel between batches). The particles are dealt to
``n_batches`` batches by their index, so neighbours (triangulated in raster
order of the first camera's detections) mostly fall in different batches and
two overlapping particles rarely both absorb the same residual at once.

References
----------
Wieneke, B. (2013). Iterative reconstruction of volumetric particle
distribution. Meas. Sci. Technol. 24, 024008.
doi:10.1088/0957-0233/24/2/024008

Schanz, D., Gesemann, S., Schröder, A. (2016). Shake-The-Box: Lagrangian
particle tracking at high particle image densities. Exp. Fluids 57, 70.
doi:10.1007/s00348-016-2157-1
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.camera.psf import render_spots
from tomorecon.camera.selfcal import _bounds, detect_particles, triangulate_particles
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory
from tomorecon.core.progress import task

__all__ = ["IPRIteration", "IPRResult", "ipr", "ipr_memory", "shake_particles"]

#: Window entries (particles x window pixels) handled at once by the shake.
_CHUNK_ENTRIES = 1 << 21


# --- the particle image model -----------------------------------------------------------


def _half(sigma: float) -> int:
    """Half-width of a spot's window, px: the renderer's ``ceil(3 sigma) + 1``."""
    return math.ceil(3.0 * sigma) + 1


def _axis_weights(centre: np.ndarray, first: np.ndarray, n_win: int,
                  sigma: float) -> np.ndarray:
    """Pixel-integrated Gaussian weights on windows starting at ``first``, sum 1, (n, n_win)."""
    from scipy.special import ndtr

    edges = (first[:, None] + (np.arange(n_win + 1) - 0.5)[None, :] - centre[:, None]) / sigma
    cdf = ndtr(edges)
    w = np.diff(cdf, axis=1)
    return w / np.maximum(cdf[:, -1:] - cdf[:, :1], 1e-300)


def _render(uv: np.ndarray, intensities: np.ndarray, shape: tuple[int, int],
            sigma: float) -> np.ndarray:
    """Particle images as the synthetic cases draw them (``psf.render_spots``)."""
    return render_spots(uv, intensities, shape, sigma)


def _peak_fraction(sigma: float) -> float:
    """Flux fraction of a centred pixel-integrated Gaussian spot in its central pixel."""
    w0 = math.erf(0.5 / (sigma * math.sqrt(2.0)))
    return w0 * w0


# --- inputs ------------------------------------------------------------------------------


def _volume_bounds(bounds: object) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` mm from a voxel grid or a pair of corners (errors name ``bounds``)."""
    return _bounds(bounds, "bounds")


def _cameras(rig: object) -> list:
    cams = list(getattr(rig, "cameras", rig))
    if len(cams) < 2:
        raise TomoreconError(f"rig must hold at least two cameras, got {len(cams)}")
    return cams


def _images(images: Sequence, cams: list) -> list[np.ndarray]:
    if len(images) != len(cams):
        raise TomoreconError(f"images must hold one image per camera ({len(cams)}), got "
                             f"{len(images)}")
    out = []
    for c, (img, cam) in enumerate(zip(images, cams, strict=True)):
        a = np.asarray(img, dtype=np.float64)
        if a.shape != (cam.height, cam.width):
            raise TomoreconError(f"images[{c}] must have camera {c}'s shape "
                                 f"({cam.height}, {cam.width}), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise TomoreconError(f"images[{c}] must be finite")
        out.append(a)
    return out


def _sigmas(sigma_px: object, n_cam: int) -> list[float]:
    if np.ndim(sigma_px) == 0:
        values = [sigma_px] * n_cam
    else:
        values = list(np.asarray(sigma_px).reshape(-1))
        if len(values) != n_cam:
            raise TomoreconError(f"sigma_px must be one value or one per camera ({n_cam}), "
                                 f"got {len(values)}")
    return [check_float("sigma_px", v, minimum=0.05, maximum=100.0) for v in values]


def _schedule(epsilon_px: object, n_outer: int) -> list[float]:
    """One allowed error per outer iteration; a shorter schedule goes on at its last value."""
    if np.ndim(epsilon_px) == 0:
        values = [epsilon_px] * n_outer
    else:
        values = list(np.asarray(epsilon_px, dtype=object).reshape(-1))
        if not values or len(values) > n_outer:
            raise TomoreconError(f"epsilon_px must be one value or at most one per outer "
                                 f"iteration (n_outer={n_outer}), got {len(values)}")
        values += [values[-1]] * (n_outer - len(values))
    eps = [check_float("epsilon_px", v, minimum=0.0, strict=True) for v in values]
    if any(b < a for a, b in itertools.pairwise(eps)):
        raise TomoreconError(f"epsilon_px must not decrease from one outer iteration to the "
                             f"next, got {eps}")
    return eps


def _mm_per_px(cam, point: np.ndarray) -> float:
    """World size of one pixel at ``point``, mm (two lines of sight one pixel apart)."""
    uv = cam.project(point[None, :])[0]
    o, d = cam.back_project(np.array([uv, uv + np.array([1.0, 0.0])]))
    dist = float(np.linalg.norm(point - o[0]))
    return max(dist * float(np.linalg.norm(d[1] - d[0])), 1e-12)


# --- the shake ---------------------------------------------------------------------------


class _Model:
    """Cameras, images, spot widths and padded residual buffers of one reconstruction."""

    def __init__(self, images: list[np.ndarray], cams: list, sigmas: list[float]):
        self.images, self.cams, self.sigmas = images, cams, sigmas
        self.halves = [_half(s) for s in sigmas]
        self.pads = [2 * h + 2 for h in self.halves]
        self.masks = []
        for img, p in zip(images, self.pads, strict=True):
            m = np.zeros((img.shape[0] + 2 * p, img.shape[1] + 2 * p))
            m[p:-p, p:-p] = 1.0
            self.masks.append(m)

    def residuals(self, X: np.ndarray, inten: np.ndarray) -> list[np.ndarray]:
        out = []
        for img, cam, s in zip(self.images, self.cams, self.sigmas, strict=True):
            if X.shape[0]:
                out.append(img - _render(cam.project(X), inten, img.shape, s))
            else:
                out.append(img.copy())
        return out

    def padded(self, R: list[np.ndarray]) -> list[np.ndarray]:
        return [np.pad(r, p) for r, p in zip(R, self.pads, strict=True)]

    def windows(self, c: int, X: np.ndarray):
        """Window origin (frame px), padded patch indices and projections of ``X`` in camera c."""
        cam, h, p = self.cams[c], self.halves[c], self.pads[c]
        height, width = self.images[c].shape
        uv = cam.project(X)
        bad = ~np.all(np.isfinite(uv), axis=1)
        uv = np.where(bad[:, None], -1e6, uv)
        near = np.floor(uv + 0.5).astype(np.int64)
        first = near - h
        # windows beyond the padded frame are moved onto its (empty, masked) border
        first[:, 0] = np.clip(first[:, 0], -p, width + p - (2 * h + 1))
        first[:, 1] = np.clip(first[:, 1], -p, height + p - (2 * h + 1))
        return uv, first


def _patches(Rp: np.ndarray, mask: np.ndarray, first: np.ndarray, n_win: int,
             pad: int) -> tuple[np.ndarray, np.ndarray]:
    rows = first[:, 1, None] + pad + np.arange(n_win)[None, :]
    cols = first[:, 0, None] + pad + np.arange(n_win)[None, :]
    return Rp[rows[:, :, None], cols[:, None, :]], mask[rows[:, :, None], cols[:, None, :]]


def _spots(uv: np.ndarray, first: np.ndarray, n_win: int, sigma: float) -> np.ndarray:
    """Unit-flux spots of projections ``uv`` on windows starting at ``first``, (n, w, w)."""
    wx = _axis_weights(uv[:, 0], first[:, 0].astype(np.float64), n_win, sigma)
    wy = _axis_weights(uv[:, 1], first[:, 1].astype(np.float64), n_win, sigma)
    return wy[:, :, None] * wx[:, None, :]


def _shake_block(model: _Model, Rp: list[np.ndarray], X: np.ndarray, inten: np.ndarray,
                 step: float) -> tuple[np.ndarray, np.ndarray]:
    """One shake of particles ``X`` against padded residuals ``Rp`` (their own spots in it)."""
    n = X.shape[0]
    offsets = [np.zeros(3)] + [s * step * np.eye(3)[a] for a in range(3) for s in (-1.0, 1.0)]
    cost = np.zeros((n, 7))
    P, M, F = [], [], []
    for c in range(len(model.cams)):
        h, s, pad = model.halves[c], model.sigmas[c], model.pads[c]
        n_win = 2 * h + 1
        uv, first = model.windows(c, X)
        r, m = _patches(Rp[c], model.masks[c], first, n_win, pad)
        own = inten[:, None, None] * _spots(uv, first, n_win, s)
        p = (r + own) * m  # the image the particle's own spot is to explain
        P.append(p)
        M.append(m)
        F.append(first)
        for k, off in enumerate(offsets):
            uv_k = uv if k == 0 else model.cams[c].project(X + off)
            uv_k = np.where(np.isfinite(uv_k), uv_k, -1e6)
            g = inten[:, None, None] * _spots(uv_k, first, n_win, s) * m
            cost[:, k] += np.sum((p - g) ** 2, axis=(1, 2))
    # parabola through (-d, 0, +d) per axis, its minimum clamped to [-d, d]
    move = np.zeros((n, 3))
    c0 = cost[:, 0]
    for a in range(3):
        cm, cp = cost[:, 1 + 2 * a], cost[:, 2 + 2 * a]
        den = cm - 2.0 * c0 + cp
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 0, 0.5 * (cm - cp) / den, 0.0)
        t = np.where(np.isfinite(t), np.clip(t, -1.0, 1.0), 0.0)
        # no curvature: go downhill by a full step, if either side is lower
        t = np.where(den > 0, t, np.where(cm < np.minimum(c0, cp), -1.0,
                                          np.where(cp < c0, 1.0, 0.0)))
        move[:, a] = t * step
    Xn = X + move
    # intensity: 1D least squares of the spot at the new position, all cameras together
    num = np.zeros(n)
    den = np.zeros(n)
    for c in range(len(model.cams)):
        h, s = model.halves[c], model.sigmas[c]
        uv = model.cams[c].project(Xn)
        uv = np.where(np.isfinite(uv), uv, -1e6)
        g = _spots(uv, F[c], 2 * h + 1, s) * M[c]
        num += np.sum(P[c] * g, axis=(1, 2))
        den += np.sum(g * g, axis=(1, 2))
    In = np.where(den > 0, num / np.maximum(den, 1e-300), inten)
    return Xn, np.maximum(In, 0.0)


def _shake(model: _Model, X: np.ndarray, inten: np.ndarray, *, n_shake: int, step: float,
           shrink: float, n_batches: int) -> tuple[np.ndarray, np.ndarray]:
    X, inten = X.copy(), inten.copy()
    n = X.shape[0]
    if n == 0:
        return X, inten
    n_win = max(2 * h + 1 for h in model.halves)
    chunk = max(1, _CHUNK_ENTRIES // (n_win * n_win * 8))
    batches = [np.arange(b, n, n_batches) for b in range(min(n_batches, n))]
    d = step
    for _ in range(n_shake):
        for sel in batches:
            Rp = model.padded(model.residuals(X, inten))
            for s in range(0, sel.size, chunk):
                idx = sel[s:s + chunk]
                X[idx], inten[idx] = _shake_block(model, Rp, X[idx], inten[idx], d)
        d *= shrink
    return X, inten


def shake_particles(images: Sequence[np.ndarray], rig, positions: np.ndarray,
                    intensities: np.ndarray, *, sigma_px: float | Sequence[float],
                    n_shake: int = 6, shake_step: float | None = None,
                    shake_shrink: float = 0.75, n_batches: int = 4
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Refine particle positions and intensities against images ("shaking", Wieneke 2013).

    Each shake evaluates, for every particle and axis, the image cost
    ``sum_c sum_window (R_c + own_c - new_own_c)^2`` at ``x - d, x, x + d``
    (``R_c`` the residual of all particles, ``own_c`` the particle's spot
    now, ``new_own_c`` its spot moved), moves the particle to the minimum of
    the parabola through the three values (clamped to ``[-d, d]``, every axis
    at once) and refits its intensity by 1D least squares over its windows in
    all cameras, clipped at 0. The particles of one batch are shaken at once
    against the same residual (Jacobi style); the residual is recomputed after
    every batch. ``d`` starts at ``shake_step`` and is multiplied by
    ``shake_shrink`` after every shake.

    Parameters
    ----------
    images : sequence of ndarray
        Background-free images, one per camera, counts.
    rig : CameraRig or sequence of cameras
    positions : ndarray, shape (N, 3)
        mm.
    intensities : ndarray, shape (N,)
        Integrated counts of each particle's image.
    sigma_px : float or sequence of float
        Spot standard deviation, px (``d_tau / 4``), one or one per camera.
    n_shake : int
        Shakes, >= 0.
    shake_step : float, optional
        First step, mm, > 0; default 0.1 px at the particles' centroid.
    shake_shrink : float
        Factor on the step after each shake, in (0, 1].
    n_batches : int
        Batches of particles shaken one after the other, >= 1.

    Returns
    -------
    positions, intensities : ndarray
        The refined copies.

    References
    ----------
    Wieneke, B. (2013). Meas. Sci. Technol. 24, 024008. doi:10.1088/0957-0233/24/2/024008
    """
    cams = _cameras(rig)
    imgs = _images(images, cams)
    sigmas = _sigmas(sigma_px, len(cams))
    X = np.asarray(positions, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 or not np.all(np.isfinite(X)):
        raise TomoreconError(f"positions must be a finite (N, 3) array, got shape {X.shape}")
    inten = np.asarray(intensities, dtype=np.float64).reshape(-1)
    if inten.shape != (X.shape[0],) or not np.all(np.isfinite(inten)):
        raise TomoreconError(f"intensities must hold one finite value per particle "
                             f"({X.shape[0]}), got shape {inten.shape}")
    n_shake = check_int("n_shake", n_shake, minimum=0)
    shrink = check_float("shake_shrink", shake_shrink, minimum=0.0, strict=True, maximum=1.0)
    n_batches = check_int("n_batches", n_batches, minimum=1)
    if shake_step is None:
        centre = X.mean(axis=0) if X.shape[0] else np.zeros(3)
        step = 0.1 * _mm_per_px(cams[0], centre)
    else:
        step = check_float("shake_step", shake_step, minimum=0.0, strict=True)
    return _shake(_Model(imgs, cams, sigmas), X, inten, n_shake=n_shake, step=step,
                  shrink=shrink, n_batches=n_batches)


# --- the result --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class IPRIteration(CompactRepr):
    """One outer iteration of :func:`ipr`.

    Attributes
    ----------
    epsilon_px : float
        The allowed triangulation error.
    detections : tuple of int
        2D peaks found in each camera's residual image.
    candidates : int
        Triangulated matches.
    added : int
        Candidates kept as new particles (not within 1 px of another).
    removed : int
        Particles removed after the shake (too dim, or out of the volume).
    n_particles : int
        Particles after the removal.
    residual_norm : float
        RMS of all residual pixels after the iteration, counts.
    """

    epsilon_px: float
    detections: tuple[int, ...]
    candidates: int
    added: int
    removed: int
    n_particles: int
    residual_norm: float

    def to_dict(self) -> dict:
        return {"epsilon_px": self.epsilon_px, "detections": list(self.detections),
                "candidates": self.candidates, "added": self.added, "removed": self.removed,
                "n_particles": self.n_particles, "residual_norm": self.residual_norm}


@dataclass(frozen=True, eq=False, repr=False)
class IPRResult(CompactRepr):
    """Particles reconstructed by :func:`ipr`.

    Attributes
    ----------
    positions : ndarray, shape (N, 3)
        mm.
    intensities : ndarray, shape (N,)
        Integrated counts of each particle's image (the same in every camera).
    residual_per_particle : ndarray, shape (N,)
        RMS of the final residual over the particle's windows in all cameras,
        relative to the particle's peak pixel value (``intensity * w0^2``).
    residual_images : list of ndarray
        The final residual image of every camera, counts.
    history : tuple of IPRIteration
        One per outer iteration.
    seconds : float
        Run time.
    """

    positions: np.ndarray
    intensities: np.ndarray
    residual_per_particle: np.ndarray
    residual_images: list
    history: tuple
    seconds: float

    _repr_fields = ("n_particles", "positions", "seconds")

    @property
    def n_particles(self) -> int:
        return int(self.positions.shape[0])

    def to_dict(self) -> dict:
        """Summary values, no arrays."""
        inten = self.intensities
        return {"method": "ipr", "n_particles": self.n_particles,
                "median_intensity": float(np.median(inten)) if inten.size else float("nan"),
                "median_residual": (float(np.median(self.residual_per_particle))
                                    if inten.size else float("nan")),
                "residual_norm": (self.history[-1].residual_norm if self.history
                                  else float("nan")),
                "iterations": [h.to_dict() for h in self.history],
                "seconds": self.seconds}


# --- IPR ---------------------------------------------------------------------------------


def ipr_memory(image_shapes: Sequence[tuple[int, int]], max_particles: int,
               sigma_px: float = 0.75) -> float:
    """Estimated peak memory of :func:`ipr`, bytes.

    Per camera: the image, its residual, the padded residual and mask and the
    renderer's padded frame and bincount (about 56 bytes a pixel); per
    particle: positions, intensities, projections and candidates' bookkeeping
    (counted as 400 bytes); the shake's window arrays (patches, masks, spots of
    7 positions, about 12 arrays of the window size per camera, bounded by its
    chunk); and the triangulation's blocks (bounded by
    ``selfcal._SAMPLES_PER_BLOCK``, counted as 300 MB at most, scaled by the
    detections).
    """
    n_win = 2 * _half(sigma_px) + 1
    pixels = sum(h * w for h, w in image_shapes)
    chunk = min(max_particles, max(1, _CHUNK_ENTRIES // (n_win * n_win * 8)))
    shake = 12.0 * 8.0 * n_win * n_win * chunk * len(image_shapes)
    tri = min(3.0e8, 2.0e4 * max_particles)
    return 56.0 * pixels + 400.0 * max_particles + shake + tri


def _close_in_all(cams: list, A: np.ndarray, B: np.ndarray, radius_mm: float,
                  radius_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, j)`` of A[i] and B[j] within ``radius_px`` of each other in every camera."""
    from scipy.spatial import cKDTree

    if A.shape[0] == 0 or B.shape[0] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    m = cKDTree(A).sparse_distance_matrix(cKDTree(B), radius_mm, output_type="ndarray")
    i, j = m["i"].astype(np.int64), m["j"].astype(np.int64)
    ok = np.ones(i.size, bool)
    for cam in cams:
        if not ok.any():
            break
        d = np.linalg.norm(cam.project(A[i]) - cam.project(B[j]), axis=1)
        ok &= d <= radius_px
    return i[ok], j[ok]


def ipr(images: Sequence[np.ndarray], rig, bounds: object, *,
        sigma_px: float | Sequence[float], n_outer: int = 16,
        epsilon_px: float | Sequence[float] = (0.5, 0.7, 0.9, 1.0, 1.2, 1.2, 1.5),
        converged: float = 0.002,
        n_shake: int = 6,
        shake_step: float | None = None, shake_shrink: float = 0.75, n_batches: int = 4,
        min_intensity: float = 0.15, threshold: float | Sequence[float] | None = None,
        margin: float = 0.05, max_particles: int | None = None,
        max_memory: int | None = None) -> IPRResult:
    """Reconstruct particles from camera images by Iterative Particle Reconstruction.

    The procedure (residual images, 2D detection, triangulation within a
    growing allowed error, shaking, removal of dim particles) is described in
    :mod:`tomorecon.camera.ipr`; the shake in :func:`shake_particles`. Memory
    is proportional to the particle count and the image pixels: no voxel grid
    is built (a :class:`~tomorecon.geometry.VoxelGrid` passed as ``bounds``
    gives its bounds only).

    Parameters
    ----------
    images : sequence of ndarray
        Background-subtracted images (counts >= 0 as a rule), one per camera of
        ``rig``, each of its camera's shape.
    rig : CameraRig or sequence of cameras
    bounds : VoxelGrid or (lo, hi)
        The measurement volume, mm.
    sigma_px : float or sequence of float
        Particle image standard deviation, px (``d_tau / 4``), one or one per camera.
    n_outer : int
        Most outer iterations, >= 1. Default 16: on benchmark4 at 0.05 ppp 4
        outer iterations find 90 % of the particles at 0.36 voxel RMS error and
        8 find 97 % at 0.19 voxel; at 0.1 ppp 8 find 82 % at 0.58 voxel and 16
        find 87 % at 0.40 (each later iteration takes the particles whose images
        overlapped others, once their neighbours are subtracted).
    epsilon_px : float or sequence of float
        Allowed triangulation error, px: one value, or a schedule of at most
        ``n_outer`` (not decreasing) that goes on at its last value. Default
        0.5, 0.7, 0.9, 1.0, 1.2, 1.2, then 1.5 px.
    converged : float
        Stop early once an iteration at the schedule's last error adds and
        removes at most this fraction of the particles (and at most one when
        that is less); 0 runs every outer iteration.
    n_shake : int
        Shakes per outer iteration, >= 0.
    shake_step : float, optional
        First shake step of each outer iteration, mm; default 0.1 px (the pixel
        of the first camera at the volume's centre).
    shake_shrink : float
        Factor on the step after each shake, in (0, 1].
    n_batches : int
        Batches of particles shaken one after another (see the module notes).
    min_intensity : float
        Particles whose intensity falls below this fraction of the median
        intensity are removed after every outer iteration, in [0, 1).
    threshold : float or sequence of float, optional
        Peak detection threshold on the residual images, counts (one, or one per
        camera); default per camera :func:`detect_particles`' default on the
        input image (5 noise standard deviations or a tenth of the 99.9th
        percentile, the larger), kept for every outer iteration.
    margin : float
        Fraction of the volume's size added on every side for triangulation
        and for the removal of particles that left the volume, >= 0.
    max_particles : int, optional
        Most particles held at once; default 0.3 per pixel of the largest image.
        Candidates beyond it are dropped (largest triangulation error first).
    max_memory : int, optional
        Bytes allowed; default the machine's memory (:func:`check_memory`).

    Returns
    -------
    IPRResult

    References
    ----------
    Wieneke, B. (2013). Iterative reconstruction of volumetric particle
    distribution. Meas. Sci. Technol. 24, 024008. doi:10.1088/0957-0233/24/2/024008
    """
    t0 = time.perf_counter()
    cams = _cameras(rig)
    imgs = _images(images, cams)
    n_cam = len(cams)
    sigmas = _sigmas(sigma_px, n_cam)
    lo, hi = _volume_bounds(bounds)
    n_outer = check_int("n_outer", n_outer, minimum=1)
    eps = _schedule(epsilon_px, n_outer)
    converged = check_float("converged", converged, minimum=0.0, maximum=1.0)
    n_shake = check_int("n_shake", n_shake, minimum=0)
    shrink = check_float("shake_shrink", shake_shrink, minimum=0.0, strict=True, maximum=1.0)
    n_batches = check_int("n_batches", n_batches, minimum=1)
    min_int = check_float("min_intensity", min_intensity, minimum=0.0, maximum=1.0)
    margin = check_float("margin", margin, minimum=0.0)
    centre = (lo + hi) / 2.0
    mm_px = _mm_per_px(cams[0], centre)
    step = (0.1 * mm_px if shake_step is None
            else check_float("shake_step", shake_step, minimum=0.0, strict=True))
    if threshold is None:
        thr = [None] * n_cam
    elif np.ndim(threshold) == 0:
        thr = [check_float("threshold", threshold, minimum=0.0)] * n_cam
    else:
        vals = list(np.asarray(threshold).reshape(-1))
        if len(vals) != n_cam:
            raise TomoreconError(f"threshold must be one value or one per camera ({n_cam}), "
                                 f"got {len(vals)}")
        thr = [check_float("threshold", v, minimum=0.0) for v in vals]
    thr = [_default_threshold(img) if t is None else t for img, t in zip(imgs, thr, strict=True)]
    if max_particles is None:
        max_particles = max(16, int(0.3 * max(img.size for img in imgs)))
    max_particles = check_int("max_particles", max_particles, minimum=1)
    check_memory(ipr_memory([img.shape for img in imgs], max_particles, max(sigmas)),
                 f"IPR of {n_cam} cameras, up to {max_particles} particles", max_memory,
                 detail=f"{max_particles} particles, "
                        f"{sum(img.size for img in imgs)} pixels")

    pad = margin * (hi - lo)
    lo_m, hi_m = lo - pad, hi + pad
    model = _Model(imgs, cams, sigmas)
    peak = [_peak_fraction(s) for s in sigmas]
    X = np.zeros((0, 3))
    inten = np.zeros(0)
    history = []
    with task("ipr", total=n_outer, unit="iteration") as progress:
        for it in range(n_outer):
            R = model.residuals(X, inten)
            dets = [detect_particles(r, threshold=t, background=0.0)
                    for r, t in zip(R, thr, strict=True)]
            tri = triangulate_particles(cams, [d[0] for d in dets], (lo, hi),
                                        epsilon_px=eps[it], margin=margin)
            cand = tri.points
            # best candidates first: smallest worst-camera triangulation error
            err = (np.linalg.norm(tri.disparity, axis=2).max(axis=1) if cand.shape[0]
                   else np.zeros(0))
            order = np.argsort(err, kind="stable")
            cand, idx = cand[order], tri.indices[order]
            heights = (np.mean([dets[c][1][idx[:, c]] / peak[c] for c in range(n_cam)], axis=0)
                       if cand.shape[0] else np.zeros(0))
            keep = np.ones(cand.shape[0], bool)
            # not within 1 px (every camera) of a particle already there
            _, j = _close_in_all(cams, X, cand, 3.0 * mm_px, 1.0)
            keep[j] = False
            # nor of a better candidate (greedy, best first)
            ci, cj = _close_in_all(cams, cand, cand, 3.0 * mm_px, 1.0)
            sel = ci < cj
            ci, cj = ci[sel], cj[sel]
            if ci.size:
                srt = np.argsort(ci, kind="stable")
                ci, cj = ci[srt], cj[srt]
                starts = np.searchsorted(ci, np.arange(cand.shape[0] + 1))
                for a in range(cand.shape[0]):
                    if keep[a]:
                        keep[cj[starts[a]:starts[a + 1]]] = False
            new = np.nonzero(keep)[0][:max(0, max_particles - X.shape[0])]
            X = np.concatenate([X, cand[new]])
            inten = np.concatenate([inten, np.maximum(heights[new], 0.0)])
            X, inten = _shake(model, X, inten, n_shake=n_shake, step=step, shrink=shrink,
                              n_batches=n_batches)
            n_before = X.shape[0]
            X, inten = _prune(X, inten, min_int, lo_m, hi_m)
            last = it == n_outer - 1
            if last and X.shape[0] < n_before:
                X, inten = _shake(model, X, inten, n_shake=n_shake, step=step * shrink ** 2,
                                  shrink=shrink, n_batches=n_batches)
                X, inten = _prune(X, inten, min_int, lo_m, hi_m)
            R = model.residuals(X, inten)
            history.append(IPRIteration(
                epsilon_px=eps[it], detections=tuple(int(d[0].shape[0]) for d in dets),
                candidates=int(tri.n_matches), added=int(new.size),
                removed=int(n_before - X.shape[0]), n_particles=int(X.shape[0]),
                residual_norm=float(np.sqrt(np.mean(np.concatenate(
                    [r.ravel() ** 2 for r in R]))))))
            progress.advance()
            # at the largest allowed error, an iteration that changes (almost) nothing
            # leaves the next one the same residual: stop
            if (converged > 0 and eps[it] == eps[-1] and not last
                    and max(new.size, n_before - X.shape[0])
                    <= max(1.0, converged * X.shape[0])):
                progress.set(n_outer, n_outer)
                break
    res_pp = _residual_per_particle(model, R, X, inten, peak)
    return IPRResult(positions=X, intensities=inten, residual_per_particle=res_pp,
                     residual_images=R, history=tuple(history),
                     seconds=time.perf_counter() - t0)


def _default_threshold(image: np.ndarray) -> float:
    """:func:`detect_particles`' default threshold on a background-free image, counts."""
    dark = image[image <= 0.0]
    noise = 1.4826 * float(np.median(np.abs(dark))) if dark.size else 0.0
    return max(5.0 * noise, 0.1 * float(np.percentile(image, 99.9)), 1e-12)


def _prune(X: np.ndarray, inten: np.ndarray, min_int: float, lo: np.ndarray,
           hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if X.shape[0] == 0:
        return X, inten
    level = min_int * float(np.median(inten))
    ok = (inten > level) & (inten > 0) & np.all((X >= lo) & (X <= hi), axis=1)
    return X[ok], inten[ok]


def _residual_per_particle(model: _Model, R: list[np.ndarray], X: np.ndarray,
                           inten: np.ndarray, peak: list[float]) -> np.ndarray:
    n = X.shape[0]
    if n == 0:
        return np.zeros(0)
    Rp = model.padded(R)
    ss = np.zeros(n)
    cnt = np.zeros(n)
    for c in range(len(model.cams)):
        h, pad = model.halves[c], model.pads[c]
        _, first = model.windows(c, X)
        r, m = _patches(Rp[c], model.masks[c], first, 2 * h + 1, pad)
        ss += np.sum((r * m) ** 2, axis=(1, 2))
        cnt += np.sum(m, axis=(1, 2))
    rms = np.sqrt(ss / np.maximum(cnt, 1.0))
    ref = inten * float(np.mean(peak))
    return np.where(ref > 0, rms / np.maximum(ref, 1e-300), np.inf)
