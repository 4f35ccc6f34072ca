"""Volume self-calibration on particle images (Wieneke 2008).

A calibration from a target is good to a few tenths of a pixel at best; a
tomographic reconstruction needs its cameras to agree to about 0.1 px
(Elsinga et al. 2006). Volume self-calibration corrects the cameras from the
particle images themselves:

1. detect the particle images in every camera (:func:`detect_particles`);
2. triangulate them across the cameras within an allowed triangulation error
   epsilon (:func:`triangulate_particles`), the epipolar search bounded by a
   grid index of the detections (no quadratic cost);
3. collect, per camera, the disparity (detected minus reprojected position) of
   every triangulated particle in sub-volumes of the measurement volume, over
   many frames;
4. take each sub-volume's disparity as the peak of its 2D disparity histogram,
   which the true matches pile up at and ghost matches spread around
   (:func:`disparity_map`);
5. refit every camera to virtual correspondences, the old projection plus the
   interpolated disparity (:func:`correct_rig`);
6. repeat with the corrected rig and a smaller epsilon until the disparity
   stops falling (:func:`self_calibrate`).

Gauge
-----
Disparities are relative: moving the whole world (every camera by the same
rigid motion and scale, or any smooth deformation of the volume seen alike
by all cameras) changes none of them. No particle image can fix that
freedom; a calibration target does. The triangulation already distributes
the error (the 3D point of a match is the least-squares intersection of its
lines of sight, so its disparities are the residuals no shift of the point
can remove), but the refits drift a little along the free directions. So
after every correction the corrected cameras are moved together, by the
common motion that brings their projections of the volume closest to the
starting rig's (:func:`hold_gauge`): the corrected rig keeps the starting
rig's world frame, the "minimal change" gauge. Which motions are free
depends on the model: a rig of pinhole cameras can follow a similarity
``X -> sigma Q X + s`` only, and is moved by the best one; a rig of
polynomial cameras follows any smooth deformation of the world (every refit
absorbs it: on benchmark4_miscal the world drifts by 0.20 mm over 8 passes
with no gauge held, by 0.14 mm with a similarity held), and is held point
by point (0.01 mm, the starting rig's own). A common
error of all cameras (the whole rig shifted by the same amount) therefore
stays in the corrected rig, as it does in a laboratory, where the target
alone fixes it. :func:`consistency_disparity` compares two rigs up to that
freedom; :func:`projection_disparity` compares them point by point.

References
----------
Wieneke, B. (2008). Volume self-calibration for 3D particle image velocimetry.
Experiments in Fluids 45, 549-556. doi:10.1007/s00348-008-0521-5

Elsinga, G. E., Scarano, F., Wieneke, B., van Oudheusden, B. W. (2006).
Tomographic particle image velocimetry. Experiments in Fluids 41, 933-947.
doi:10.1007/s00348-006-0212-z
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.checks import as_generator, check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError

__all__ = [
    "DisparityMap",
    "SelfCalIteration",
    "SelfCalibration",
    "Triangulation",
    "consistency_disparity",
    "correct_rig",
    "detect_particles",
    "disparity_map",
    "hold_gauge",
    "projection_disparity",
    "self_calibrate",
    "triangulate_particles",
]


# --- bounds ------------------------------------------------------------------------------


def _bounds(grid_or_bounds: object, name: str = "grid_or_bounds"
            ) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` mm from a voxel grid (anything with ``bounds``) or a pair of corners.

    ``name`` is the parameter the caller took them as, for its errors.
    """
    b = getattr(grid_or_bounds, "bounds", grid_or_bounds)
    try:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in b)
    except (TypeError, ValueError):
        raise TomoreconError(f"{name} must be a voxel grid or (lo, hi), two corners "
                             f"of 3 numbers (mm), got {grid_or_bounds!r}") from None
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise TomoreconError(f"{name}: hi must exceed lo on every axis, got {lo}, {hi}")
    return lo, hi


def _volume_points(lo: np.ndarray, hi: np.ndarray, n: Sequence[int]) -> np.ndarray:
    axes = [np.linspace(lo[a], hi[a], n[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


# --- comparing rigs ----------------------------------------------------------------------


def projection_disparity(rig_a: Sequence, rig_b: Sequence, grid_or_bounds: object, *,
                         n_points: tuple[int, int, int] = (11, 11, 5)
                         ) -> tuple[np.ndarray, np.ndarray]:
    """RMS and max of ``|project_a(X) - project_b(X)|`` over the volume, per camera, px.

    ``X`` runs over a regular lattice of ``n_points`` spanning the volume's
    box, corners included. Points that either camera cannot project are left
    out.

    Returns
    -------
    rms, max : ndarray, shape (n_cameras,)
    """
    if len(rig_a) != len(rig_b):
        raise TomoreconError(f"rig_b must have as many cameras as rig_a ({len(rig_a)}), got "
                             f"{len(rig_b)}")
    lo, hi = _bounds(grid_or_bounds)
    X = _volume_points(lo, hi, n_points)
    rms, mx = [], []
    for a, b in zip(rig_a, rig_b, strict=True):
        d = np.linalg.norm(a.project(X) - b.project(X), axis=1)
        d = d[np.isfinite(d)]
        rms.append(float(np.sqrt(np.mean(d * d))) if d.size else math.nan)
        mx.append(float(d.max()) if d.size else math.nan)
    return np.array(rms), np.array(mx)


def _intersect_lines(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Least-squares intersection of lines, ``(M, C, 3)`` origins and unit directions.

    The point minimising the sum of squared distances to the C lines of each
    row: ``sum_c (I - d_c d_c^T) (X - o_c) = 0``, i.e. ``A X = b`` with
    ``A = C I - sum_c d_c d_c^T`` and ``b = sum_c o_c - d_c (d_c . o_c)``.
    NaN where the lines are (nearly) parallel.
    """
    n_lines = directions.shape[1]
    A = -np.einsum("mci,mcj->mij", directions, directions)
    A[:, [0, 1, 2], [0, 1, 2]] += n_lines
    dot = np.einsum("mci,mci->mc", directions, origins)
    b = origins.sum(axis=1) - np.einsum("mci,mc->mi", directions, dot)
    # the adjugate: a closed-form 3 x 3 inverse for every row at once
    c00 = A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1]
    c01 = A[:, 1, 2] * A[:, 2, 0] - A[:, 1, 0] * A[:, 2, 2]
    c02 = A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]
    det = A[:, 0, 0] * c00 + A[:, 0, 1] * c01 + A[:, 0, 2] * c02
    adj = np.empty_like(A)
    adj[:, 0, 0], adj[:, 1, 0], adj[:, 2, 0] = c00, c01, c02
    adj[:, 0, 1] = A[:, 0, 2] * A[:, 2, 1] - A[:, 0, 1] * A[:, 2, 2]
    adj[:, 0, 2] = A[:, 0, 1] * A[:, 1, 2] - A[:, 0, 2] * A[:, 1, 1]
    adj[:, 1, 1] = A[:, 0, 0] * A[:, 2, 2] - A[:, 0, 2] * A[:, 2, 0]
    adj[:, 1, 2] = A[:, 0, 2] * A[:, 1, 0] - A[:, 0, 0] * A[:, 1, 2]
    adj[:, 2, 1] = A[:, 0, 1] * A[:, 2, 0] - A[:, 0, 0] * A[:, 2, 1]
    adj[:, 2, 2] = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    ok = np.abs(det) > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        X = np.einsum("mij,mj->mi", adj, b) / det[:, None]
    X[~ok] = np.nan
    return X


def _triangulate_pixels(rig: Sequence, uv: np.ndarray) -> np.ndarray:
    """Least-squares 3D points of pixel positions ``uv`` (M, C, 2) in every camera."""
    n = uv.shape[0]
    orig = np.empty((n, len(rig), 3))
    dirs = np.empty((n, len(rig), 3))
    for c, cam in enumerate(rig):
        orig[:, c], dirs[:, c] = cam.back_project(uv[:, c])
    return _intersect_lines(orig, dirs)


def consistency_disparity(rig: Sequence, reference: Sequence, grid_or_bounds: object, *,
                          n_points: tuple[int, int, int] = (11, 11, 5)
                          ) -> tuple[np.ndarray, np.ndarray, float]:
    """How far ``rig`` is from ``reference`` up to the gauge freedom of self-calibration.

    Every lattice point ``X`` of the volume is projected with ``reference``
    (perfect detections), triangulated with ``rig`` (least-squares
    intersection of its lines of sight) to ``X'``, and reprojected with
    ``rig``: the disparity ``|rig_c(X') - reference_c(X)|`` is what
    self-calibration on images rendered by ``reference`` sees and can remove.
    A rig that differs from the reference by a common motion of all cameras
    scores zero; ``|X' - X|`` (the shift of the world between the two rigs)
    is returned beside it.

    Returns
    -------
    rms, max : ndarray, shape (n_cameras,)
        Per camera, px.
    shift_max : float
        Largest ``|X' - X|`` over the lattice, mm.
    """
    if len(rig) != len(reference):
        raise TomoreconError(f"reference must have as many cameras as rig ({len(rig)}), got "
                             f"{len(reference)}")
    lo, hi = _bounds(grid_or_bounds)
    X = _volume_points(lo, hi, n_points)
    uv = np.stack([cam.project(X) for cam in reference], axis=1)
    keep = np.all(np.isfinite(uv), axis=(1, 2))
    X, uv = X[keep], uv[keep]
    Xp = _triangulate_pixels(rig, uv)
    rms, mx = [], []
    for c, cam in enumerate(rig):
        d = np.linalg.norm(cam.project(Xp) - uv[:, c], axis=1)
        rms.append(float(np.sqrt(np.mean(d * d))))
        mx.append(float(d.max()))
    return np.array(rms), np.array(mx), float(np.linalg.norm(Xp - X, axis=1).max())


# --- 1. particle detection ---------------------------------------------------------------


def detect_particles(image: np.ndarray, *, threshold: float | None = None,
                     background: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Particle image centres: local maxima above a threshold, sub-pixel by a Gaussian fit.

    A pixel is a particle image when it is the maximum of its 3 x 3
    neighbourhood and exceeds the background by more than ``threshold``
    counts. Its sub-pixel position is the 3-point Gaussian fit along each
    image axis (the peak of the parabola through the logarithms of the pixel
    and its two neighbours), the usual estimator of PIV for Gaussian particle
    images (Raffel et al. 2018, Sect. 6.1).

    Parameters
    ----------
    image : ndarray, shape (height, width)
        Counts.
    threshold : float, optional
        Counts above the background; default 5 noise standard deviations (the
        noise from the median absolute deviation of the darker half of the
        pixels), or a tenth of the brightest particle images (99.9th
        percentile) if that is higher.
    background : float, optional
        Counts; default the median of the image.

    Returns
    -------
    uv : ndarray, shape (N, 2)
        ``(u, v)`` = (column, row) pixel coordinates, the pixel centres at
        integers, row-major order of the peak pixels.
    heights : ndarray, shape (N,)
        Peak pixel values above the background, counts.

    References
    ----------
    Raffel, M., Willert, C. E., Scarano, F., Kähler, C. J., Wereley, S. T.,
    Kompenhans, J. (2018). Particle Image Velocimetry, 3rd ed. Springer.
    doi:10.1007/978-3-319-68852-7
    """
    from scipy import ndimage

    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2 or min(img.shape) < 3:
        raise TomoreconError(f"image must be a 2D array of at least 3 x 3 pixels, got shape "
                             f"{img.shape}")
    bg = float(np.median(img)) if background is None else check_float("background",
                                                                       background)
    a = img - bg
    if threshold is None:
        dark = a[a <= 0.0]
        noise = 1.4826 * float(np.median(np.abs(dark))) if dark.size else 0.0
        threshold = max(5.0 * noise, 0.1 * float(np.percentile(a, 99.9)), 1e-12)
    thr = check_float("threshold", threshold, minimum=0.0)
    peak = (a == ndimage.maximum_filter(a, size=3, mode="constant", cval=-np.inf)) & (a > thr)
    peak[0, :] = peak[-1, :] = peak[:, 0] = peak[:, -1] = False  # the fit needs neighbours
    r, c = np.nonzero(peak)
    if r.size == 0:
        return np.zeros((0, 2)), np.zeros(0)
    tiny = 1e-3 * max(thr, 1.0)
    la = np.log(np.maximum(a, tiny))
    du = _gauss3(la[r, c - 1], la[r, c], la[r, c + 1])
    dv = _gauss3(la[r - 1, c], la[r, c], la[r + 1, c])
    return np.column_stack([c + du, r + dv]), a[r, c].copy()


def _gauss3(lm: np.ndarray, l0: np.ndarray, lp: np.ndarray) -> np.ndarray:
    den = 2.0 * (lm - 2.0 * l0 + lp)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (lm - lp) / den
    return np.where(np.isfinite(d) & (den < 0), np.clip(d, -0.5, 0.5), 0.0)


# --- 2. triangulation --------------------------------------------------------------------


class _GridIndex:
    """Points of one image binned in square cells, for neighbour queries without N^2 cost."""

    def __init__(self, uv: np.ndarray, cell: float):
        self.uv, self.cell = uv, float(cell)
        if uv.shape[0]:
            self.lo = np.floor(uv.min(axis=0) / self.cell).astype(np.int64) - 1
            span = np.floor(uv.max(axis=0) / self.cell).astype(np.int64) - self.lo + 2
        else:
            self.lo, span = np.zeros(2, np.int64), np.ones(2, np.int64)
        self.nx, self.ny = int(span[0]), int(span[1])
        cid = self._cells(uv)[0]
        self.order = np.argsort(cid, kind="stable")
        self.starts = np.searchsorted(cid[self.order], np.arange(self.nx * self.ny + 1))

    def _cells(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with np.errstate(invalid="ignore"):
            ij = np.floor(q / self.cell)
        ok = np.all(np.isfinite(ij), axis=1)
        ij = np.where(ok[:, None], ij, 0).astype(np.int64) - self.lo
        return ij[:, 1] * self.nx + ij[:, 0], ij, ok

    def neighbours(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(query, point)`` index pairs of every point in the 3 x 3 cells around each query.

        Every point within one cell size of a query is among them.
        """
        _, ij, ok = self._cells(q)
        qs, ps = [], []
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                i, j = ij[:, 0] + dx, ij[:, 1] + dy
                inside = ok & (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
                qi = np.nonzero(inside)[0]
                cell = j[qi] * self.nx + i[qi]
                s, e = self.starts[cell], self.starts[cell + 1]
                n = e - s
                total = int(n.sum())
                if total == 0:
                    continue
                rep = np.repeat(np.arange(qi.size), n)
                first = np.cumsum(n) - n
                pos = np.arange(total) - first[rep] + s[rep]
                qs.append(qi[rep])
                ps.append(self.order[pos])
        if not qs:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(qs), np.concatenate(ps)

    def nearest_within(self, q: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Index of the nearest point within ``radius`` (<= cell) of each query, -1 if none."""
        qi, pi = self.neighbours(q)
        best = np.full(q.shape[0], -1, np.int64)
        dist = np.full(q.shape[0], np.inf)
        if qi.size == 0:
            return best, dist
        d = np.linalg.norm(self.uv[pi] - q[qi], axis=1)
        keep = d <= radius
        qi, pi, d = qi[keep], pi[keep], d[keep]
        order = np.lexsort((pi, d, qi))  # by query, then distance (ties: lower index)
        qi, pi, d = qi[order], pi[order], d[order]
        first = np.ones(qi.size, bool)
        first[1:] = qi[1:] != qi[:-1]
        best[qi[first]], dist[qi[first]] = pi[first], d[first]
        return best, dist


@dataclass(frozen=True, eq=False, repr=False)
class Triangulation(CompactRepr):
    """Particles matched across every camera of a rig.

    Attributes
    ----------
    points : ndarray, shape (M, 3)
        Least-squares intersections of the lines of sight, mm.
    indices : ndarray, shape (M, n_cameras), int
        The detection of each camera in each match.
    detected : ndarray, shape (M, n_cameras, 2)
        Those detections' positions, px.
    reprojected : ndarray, shape (M, n_cameras, 2)
        ``points`` projected by each camera, px.
    epsilon_px : float
        The allowed triangulation error the matches satisfy in every camera.
    """

    points: np.ndarray
    indices: np.ndarray
    detected: np.ndarray
    reprojected: np.ndarray
    epsilon_px: float

    _repr_fields = ("n_matches", "epsilon_px")

    @property
    def n_matches(self) -> int:
        return int(self.points.shape[0])

    @property
    def disparity(self) -> np.ndarray:
        """Detected minus reprojected, shape (M, n_cameras, 2), px."""
        return self.detected - self.reprojected


def _ray_box(origins: np.ndarray, directions: np.ndarray, lo: np.ndarray,
             hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit line parameters of rays through the box; NaN where they miss it."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origins) / directions
        t2 = (hi - origins) / directions
    tmin = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
    tmax = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2))
    inside_slab = (directions != 0) | ((origins >= lo) & (origins <= hi))
    t0 = np.max(np.where(inside_slab, tmin, np.inf), axis=1)
    t1_ = np.min(np.where(inside_slab, tmax, -np.inf), axis=1)
    t0 = np.maximum(t0, 0.0)
    miss = ~(t1_ > t0)
    return np.where(miss, np.nan, t0), np.where(miss, np.nan, t1_)


def _mm_per_px(cam, point: np.ndarray) -> float:
    """World size of one pixel at ``point``, mm (from two lines of sight one pixel apart)."""
    uv = cam.project(point[None, :])[0]
    o, d = cam.back_project(np.array([uv, uv + np.array([1.0, 0.0])]))
    dist = float(np.linalg.norm(point - o[0]))
    return max(dist * float(np.linalg.norm(d[1] - d[0])), 1e-12)


def _pair(rig: Sequence) -> tuple[int, int]:
    """The first camera and the one whose optical axis is farthest from it (longest baseline)."""
    axes = [np.asarray(cam.optical_axis, float) for cam in rig]
    cos = [float(np.dot(axes[0], a)) for a in axes[1:]]
    return 0, 1 + int(np.argmin(cos))


def _rig_geometry(rig: Sequence, lo: np.ndarray, hi: np.ndarray) -> tuple[int, int, float]:
    """The pair of cameras that starts the matches and the first one's pixel size, mm."""
    a, b = _pair(rig)
    return a, b, _mm_per_px(rig[0], (lo + hi) / 2)


#: Epipolar samples, and detections of the first camera, of one block of
#: :func:`triangulate_particles`: they bound its memory (measured on 1024 px images
#: at 0.06 ppp, epsilon 2 px: 4.3 GB in one block of 33,800 detections, most of it the
#: extension of 2 million candidate pairs to the other cameras).
_SAMPLES_PER_BLOCK = 1 << 21
_DETECTIONS_PER_BLOCK = 4096


def triangulate_particles(rig: Sequence, detections: Sequence[np.ndarray],
                          grid_or_bounds: object, *, epsilon_px: float = 2.0,
                          margin: float = 0.05, max_samples: int = 400,
                          _geometry: tuple[int, int, float] | None = None) -> Triangulation:
    """Match detected particle images across all cameras and triangulate them.

    For every detection of the first camera its line of sight
    (``back_project``) is cut to the measurement volume (enlarged by
    ``margin`` of its size on each side) and sampled; the samples projected
    into a second camera (the one viewing from farthest away) trace the
    epipolar line, and that camera's detections near it (found through a grid
    index of cell ``2 epsilon``, so that only nearby cells are searched) are
    the candidates. Each pair is intersected, kept when both reproject within
    ``epsilon_px`` and the point lies in the enlarged volume, and projected
    into the remaining cameras one by one: every detection there within
    ``2 epsilon_px`` of the point's projection extends the match, the point
    becomes the least-squares intersection of the lines of sight so far, and
    the match survives while it reprojects within ``epsilon_px`` in every
    camera so far. Every match that survives is kept, ghosts (detections of
    different particles) included: with a calibration error a ghost can fit
    better than the true match, and only the disparity histograms tell them
    apart (:func:`disparity_map`). Any camera model with ``project`` and
    ``back_project`` works.

    Parameters
    ----------
    rig : CameraRig or sequence of cameras
    detections : sequence of ndarray (N_c, 2)
        Detected ``(u, v)`` per camera, px.
    grid_or_bounds : VoxelGrid or (lo, hi)
        The measurement volume, mm.
    epsilon_px : float
        Allowed triangulation error, px, > 0.
    margin : float
        Fraction of the volume's size added on every side, >= 0.
    max_samples : int
        Most samples along one line of sight.

    Returns
    -------
    Triangulation
    """
    eps = check_float("epsilon_px", epsilon_px, minimum=0.0, strict=True)
    margin = check_float("margin", margin, minimum=0.0)
    max_samples = check_int("max_samples", max_samples, minimum=2)
    n_cam = len(rig)
    if n_cam < 2:
        raise TomoreconError("rig: triangulation needs at least two cameras")
    if len(detections) != n_cam:
        raise TomoreconError(f"detections must hold one array per camera ({n_cam}), got "
                             f"{len(detections)}")
    dets = []
    for c, d in enumerate(detections):
        d = np.asarray(d, dtype=np.float64).reshape(-1, 2)
        if not np.all(np.isfinite(d)):
            raise TomoreconError(f"detections[{c}] must be finite")
        dets.append(d)
    lo, hi = _bounds(grid_or_bounds)
    pad = margin * (hi - lo)
    lo_m, hi_m = lo - pad, hi + pad
    # the search runs in a box larger by 4 epsilon (in mm at the volume) still: a pair's
    # intersection errs along the depth by several times its image error
    # (the pair of cameras and the pixel size depend on the rig only: a caller triangulating
    # many frames with one rig passes them in, ``_rig_geometry``)
    a, b, mm_per_px = _rig_geometry(rig, lo, hi) if _geometry is None else _geometry
    lo_s, hi_s = lo_m - 4.0 * eps * mm_per_px, hi_m + 4.0 * eps * mm_per_px
    empty = Triangulation(np.zeros((0, 3)), np.zeros((0, n_cam), np.int64),
                          np.zeros((0, n_cam, 2)), np.zeros((0, n_cam, 2)), eps)
    if dets[a].shape[0] == 0 or any(d.shape[0] == 0 for d in dets):
        return empty
    cam_a, cam_b = rig[a], rig[b]
    cell = 2.0 * eps
    index = [_GridIndex(d, cell) for d in dets]
    rays = [cam.back_project(d) for cam, d in zip(rig, dets, strict=True)]  # once per detection

    def intersect(cams: list[int], rows: np.ndarray) -> np.ndarray:
        return _intersect_lines(np.stack([rays[k][0][rows[:, k]] for k in cams], axis=1),
                                np.stack([rays[k][1][rows[:, k]] for k in cams], axis=1))

    # lines of sight of camera a through the volume, sampled along the epipolar line in b
    oa, da = rays[a]
    s0, s1 = _ray_box(oa, da, lo_s, hi_s)
    hit = np.nonzero(np.isfinite(s0))[0]
    if hit.size == 0:
        return empty
    e0 = cam_b.project(oa[hit] + s0[hit, None] * da[hit])
    e1 = cam_b.project(oa[hit] + s1[hit, None] * da[hit])
    length = np.linalg.norm(e1 - e0, axis=1)
    length = np.where(np.isfinite(length), length, 0.0)
    # samples at most 2 epsilon apart in b: a detection within epsilon of the line lies
    # within 2 epsilon (one cell) of a sample
    n_s = int(min(max_samples, max(2, math.ceil(float(length.max(initial=0.0)) / cell) + 1)))
    f = np.linspace(0.0, 1.0, n_s)

    def match_block(hit: np.ndarray):
        """The matches whose camera-a detection is in ``hit`` (ascending indices)."""
        s = s0[hit, None] + (s1[hit] - s0[hit])[:, None] * f[None, :]
        pts = oa[hit, None, :] + s[..., None] * da[hit, None, :]
        q = cam_b.project(pts.reshape(-1, 3))
        qi, pj = index[b].neighbours(q)
        if qi.size == 0:
            return np.zeros((0, n_cam), np.int64), np.zeros((0, 3))
        keys = np.unique(hit[qi // n_s] * dets[b].shape[0] + pj)
        ia, ib = keys // dets[b].shape[0], keys % dets[b].shape[0]
        # pairs: intersect, reproject, keep those within epsilon inside the volume
        ob, db = rays[b][0][ib], rays[b][1][ib]
        X = _intersect_lines(np.stack([oa[ia], ob], 1), np.stack([da[ia], db], 1))
        ok = np.all(np.isfinite(X), axis=1) & np.all((X >= lo_s) & (X <= hi_s), axis=1)
        ia, ib, X = ia[ok], ib[ok], X[ok]
        keep = ((np.linalg.norm(cam_a.project(X) - dets[a][ia], axis=1) <= eps)
                & (np.linalg.norm(cam_b.project(X) - dets[b][ib], axis=1) <= eps))
        ia, ib, X = ia[keep], ib[keep], X[keep]
        # the other cameras one by one: every detection within 2 epsilon of the current
        # point's projection extends the match; the point is re-intersected with the new line
        # of sight and the match kept while it reprojects within epsilon in every camera so far
        idx = np.full((ia.size, n_cam), -1, np.int64)
        idx[:, a], idx[:, b] = ia, ib
        used = [a, b]
        for c in range(n_cam):
            if c in (a, b) or idx.shape[0] == 0:
                continue
            q = rig[c].project(X)
            qi, pj = index[c].neighbours(q)
            near = np.linalg.norm(dets[c][pj] - q[qi], axis=1) <= cell
            qi, pj = qi[near], pj[near]
            idx = idx[qi]
            idx[:, c] = pj
            used.append(c)
            uv = np.stack([dets[k][idx[:, k]] for k in used], axis=1)
            X = intersect(used, idx)
            rep = np.stack([rig[k].project(X) for k in used], axis=1)
            ok = np.all(np.linalg.norm(rep - uv, axis=2) <= eps, axis=1) & np.all(
                np.isfinite(X), axis=1)
            idx, X = idx[ok], X[ok]
        return idx, X

    # in blocks of camera a's detections, so that the epipolar samples of one block
    # (24 + 16 bytes each, and their neighbours) and its candidate matches stay bounded
    # whatever the seeding; the matches sorted by their detections, so that the result
    # does not depend on the blocks (a test holds one block and many to the same arrays)
    step = max(1, min(_SAMPLES_PER_BLOCK // n_s, _DETECTIONS_PER_BLOCK))
    parts = [match_block(hit[i:i + step]) for i in range(0, hit.size, step)]
    idx = np.concatenate([p[0] for p in parts])
    X = np.concatenate([p[1] for p in parts])
    order = np.lexsort(idx.T[::-1])
    idx, X = idx[order], X[order]
    inside = np.all((X >= lo_m) & (X <= hi_m), axis=1)
    idx, X = idx[inside], X[inside]
    if idx.shape[0] == 0:
        return empty
    uv = np.stack([dets[c][idx[:, c]] for c in range(n_cam)], axis=1)
    rep = np.stack([rig[c].project(X) for c in range(n_cam)], axis=1)
    return Triangulation(X, idx, uv, rep, eps)


# --- 3./4. disparity maps ----------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class DisparityMap(CompactRepr):
    """Per camera, the disparity of every sub-volume: the peak of its disparity histogram.

    Attributes
    ----------
    lo, hi : ndarray, shape (3,)
        The measurement volume's corners, mm.
    bins : (int, int, int)
        Sub-volumes along x, y, z.
    disparity : ndarray, shape (n_cameras, nx, ny, nz, 2)
        Detected minus reprojected position at the histogram peak, px; NaN in
        sub-volumes with too few matches.
    counts : ndarray, shape (nx, ny, nz), int
        Matches whose point lies in each sub-volume.
    peak_counts : ndarray, shape (n_cameras, nx, ny, nz), int
        Matches within the peak radius of each camera's peak.
    confidence : ndarray, shape (n_cameras, nx, ny, nz)
        ``peak_counts / counts`` (0 where empty): near 1 when the matches agree,
        low when ghosts dominate.
    radius_px : float
        The peak radius, px.
    """

    lo: np.ndarray
    hi: np.ndarray
    bins: tuple[int, int, int]
    disparity: np.ndarray
    counts: np.ndarray
    peak_counts: np.ndarray
    confidence: np.ndarray
    radius_px: float

    _repr_fields = ("bins", "n_matches", "rms_px", "max_px")

    @property
    def n_cameras(self) -> int:
        return int(self.disparity.shape[0])

    @property
    def n_matches(self) -> int:
        return int(self.counts.sum())

    @property
    def valid(self) -> np.ndarray:
        """``(n_cameras, nx, ny, nz)``: sub-volumes with a disparity."""
        return np.all(np.isfinite(self.disparity), axis=-1)

    @property
    def centers(self) -> np.ndarray:
        """Sub-volume centres, shape (nx, ny, nz, 3), mm."""
        axes = [self.lo[a] + (np.arange(n) + 0.5) * (self.hi[a] - self.lo[a]) / n
                for a, n in enumerate(self.bins)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    @property
    def magnitude(self) -> np.ndarray:
        """``|disparity|``, shape (n_cameras, nx, ny, nz), px (NaN where invalid)."""
        return np.linalg.norm(self.disparity, axis=-1)

    @property
    def rms_px(self) -> np.ndarray:
        """Per camera, the RMS over sub-volumes of ``|disparity|``, weighted by their matches."""
        out = []
        for c in range(self.n_cameras):
            v = self.valid[c]
            w = self.counts[v].astype(np.float64)
            m = self.magnitude[c][v]
            out.append(float(np.sqrt(np.sum(w * m * m) / w.sum())) if w.sum() else math.nan)
        return np.array(out)

    @property
    def max_px(self) -> np.ndarray:
        """Per camera, the largest ``|disparity|`` over the sub-volumes, px."""
        return np.array([float(np.max(self.magnitude[c][self.valid[c]], initial=0.0))
                         if np.any(self.valid[c]) else math.nan
                         for c in range(self.n_cameras)])

    def interpolate(self, points: np.ndarray) -> np.ndarray:
        """Disparities at world points, shape (n_cameras, N, 2), px.

        Trilinear between sub-volume centres, constant beyond the outer
        centres; sub-volumes without a disparity take their nearest valid
        neighbour's (zero if a camera has none).
        """
        from scipy import ndimage

        P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros((self.n_cameras, P.shape[0], 2))
        for c in range(self.n_cameras):
            valid = self.valid[c]
            if not np.any(valid):
                continue
            d = self.disparity[c]
            if not np.all(valid):
                near = ndimage.distance_transform_edt(~valid, return_distances=False,
                                                      return_indices=True)
                d = d[tuple(near)]
            out[c] = _trilinear(d, self.lo, self.hi, self.bins, P)
        return out


def _trilinear(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, bins: Sequence[int],
               P: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of cell-centred ``values`` (nx, ny, nz, k) at points P."""
    idx, wts = [], []
    for a, n in enumerate(bins):
        t = (P[:, a] - lo[a]) / (hi[a] - lo[a]) * n - 0.5  # fractional centre index
        t = np.clip(t, 0.0, n - 1.0)
        i0 = np.minimum(np.floor(t).astype(np.int64), max(n - 2, 0))
        f = t - i0 if n > 1 else np.zeros_like(t)
        idx.append((i0, np.minimum(i0 + 1, n - 1)))
        wts.append((1.0 - f, f))
    out = np.zeros((P.shape[0], values.shape[-1]))
    for ix in (0, 1):
        for iy in (0, 1):
            for iz in (0, 1):
                w = wts[0][ix] * wts[1][iy] * wts[2][iz]
                out += w[:, None] * values[idx[0][ix], idx[1][iy], idx[2][iz]]
    return out


def _histogram_peak(d: np.ndarray, extent: float, radius: float) -> tuple[np.ndarray, int]:
    """The peak of a 2D disparity histogram, refined to the mean of its neighbourhood.

    A histogram of bin ``radius / 2`` over ``[-extent, extent]^2``, smoothed
    by a Gaussian of one bin, gives the peak; mean shift (the mean of the
    disparities within ``radius`` of the estimate, repeated) refines it.
    """
    from scipy import ndimage

    h = radius / 2.0
    nb = max(3, math.ceil(2.0 * extent / h))
    edges = np.linspace(-extent, extent, nb + 1)
    hist, _, _ = np.histogram2d(d[:, 0], d[:, 1], bins=(edges, edges))
    hist = ndimage.gaussian_filter(hist, 1.0, mode="constant")
    i, j = np.unravel_index(int(np.argmax(hist)), hist.shape)
    centre = np.array([(edges[i] + edges[i + 1]) / 2, (edges[j] + edges[j + 1]) / 2])
    near = np.zeros(d.shape[0], bool)
    for _ in range(20):
        near = np.linalg.norm(d - centre, axis=1) <= radius
        if not np.any(near):
            break
        new = d[near].mean(axis=0)
        if np.linalg.norm(new - centre) < 1e-4 * radius:
            centre = new
            break
        centre = new
    near = np.linalg.norm(d - centre, axis=1) <= radius
    return centre, int(near.sum())


def disparity_map(triangulations: Triangulation | Sequence[Triangulation],
                  grid_or_bounds: object, *, bins: tuple[int, int, int] = (5, 5, 3),
                  radius_px: float | None = None, min_count: int = 5) -> DisparityMap:
    """Bin the disparities of triangulated particles by sub-volume and take each bin's peak.

    Parameters
    ----------
    triangulations : Triangulation or sequence of them
        One per frame, all of the same rig; their matches are pooled.
    grid_or_bounds : VoxelGrid or (lo, hi)
        The measurement volume, mm; points outside are binned in the nearest
        sub-volume.
    bins : (int, int, int)
        Sub-volumes along x, y, z; 5 x 5 x 3 as Wieneke (2008).
    radius_px : float, optional
        Radius of the peak's neighbourhood, px; default a quarter of the
        largest epsilon of the triangulations, clipped to [0.2, 0.5] px.
    min_count : int
        Sub-volumes with fewer matches, or fewer within the peak radius, get
        no disparity (NaN).

    Returns
    -------
    DisparityMap
    """
    tris = [triangulations] if isinstance(triangulations, Triangulation) else list(
        triangulations)
    if not tris:
        raise TomoreconError("triangulations must hold at least one Triangulation")
    bins = _check_bins(bins)
    min_count = check_int("min_count", min_count, minimum=1)
    lo, hi = _bounds(grid_or_bounds)
    eps = max(t.epsilon_px for t in tris)
    radius = (float(np.clip(eps / 4.0, 0.2, 0.5)) if radius_px is None
              else check_float("radius_px", radius_px, minimum=0.0, strict=True))
    n_cam = tris[0].indices.shape[1]
    X = np.concatenate([t.points for t in tris])
    D = np.concatenate([t.disparity for t in tris]) if X.shape[0] else np.zeros((0, n_cam, 2))
    return _pooled_map(X, D, lo, hi, bins, eps, radius, min_count)


def _pooled_map(X: np.ndarray, D: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                bins: tuple[int, int, int], eps: float, radius: float,
                min_count: int) -> DisparityMap:
    """:func:`disparity_map` of pooled points (M, 3) and disparities (M, n_cameras, 2),
    float32 or float64 (each bin's histogram is taken in float64)."""
    n_cam = D.shape[1]
    ijk = np.floor((X - lo) / (hi - lo) * np.array(bins)).astype(np.int64)
    ijk = np.clip(ijk, 0, np.array(bins) - 1)
    flat = np.ravel_multi_index(ijk.T, bins) if X.shape[0] else np.zeros(0, np.int64)
    n_bins = int(np.prod(bins))
    counts = np.bincount(flat, minlength=n_bins)
    disp = np.full((n_cam, n_bins, 2), np.nan)
    peak = np.zeros((n_cam, n_bins), np.int64)
    order = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[order], np.arange(n_bins + 1))
    extent = eps * 1.05
    for k in range(n_bins):
        if counts[k] < min_count:
            continue
        sel = order[starts[k]:starts[k + 1]]
        for c in range(n_cam):
            centre, n_peak = _histogram_peak(D[sel, c].astype(np.float64), extent, radius)
            peak[c, k] = n_peak
            if n_peak >= min_count:
                disp[c, k] = centre
    shape = tuple(bins)
    counts3 = counts.reshape(shape)
    conf = np.where(counts3 > 0, peak.reshape((n_cam, *shape)) / np.maximum(counts3, 1), 0.0)
    return DisparityMap(lo, hi, shape, disp.reshape((n_cam, *shape, 2)), counts3,
                        peak.reshape((n_cam, *shape)), conf, radius)


def _check_bins(bins: object) -> tuple[int, int, int]:
    if not isinstance(bins, Sequence | np.ndarray) or len(bins) != 3:
        raise TomoreconError(f"bins must be 3 integers (x, y, z), got {bins!r}")
    return tuple(check_int("bins", b, minimum=1) for b in bins)


# --- 5. correction -----------------------------------------------------------------------


def _pinhole_params(cam) -> np.ndarray:
    return np.concatenate([cam.rvec, cam.tvec, cam.focal_px, cam.principal_point])


def _pinhole_from(cam, p: np.ndarray):
    return dataclasses.replace(cam, rvec=p[0:3], tvec=p[3:6], focal_px=(p[6], p[7]),
                               principal_point=(p[8], p[9]))


# Weight of the pull towards the starting parameters, per parameter step that moves the
# image by about one pixel: small enough to leave the fit's residuals unchanged (1e-3 px
# per pixel-sized step), large enough to settle the directions the thin volume cannot
# tell apart (distance against focal length, principal point against rotation).
_PRIOR_WEIGHT = 1e-3


def _refit_pinhole(cam, X: np.ndarray, target: np.ndarray):
    """Least squares over (rvec, tvec, fx, fy, cx, cy) from ``cam``; distortion kept."""
    from scipy.optimize import least_squares

    p0 = _pinhole_params(cam)
    fx = float(cam.focal_px[0])
    depth = float(np.median(np.linalg.norm(X - np.asarray(cam.center), axis=1)))
    half = 0.5 * float(max(cam.image_size))
    # parameter steps that move the image by about one pixel
    scale = np.array([1 / fx] * 3 + [depth / fx] * 3 + [fx / half] * 2 + [1.0, 1.0])

    def residual(z: np.ndarray) -> np.ndarray:
        p = p0 + z * scale
        uv = _pinhole_from(cam, p).project(X)
        r = (uv - target).ravel()
        r = np.where(np.isfinite(r), r, 1e6)
        return np.concatenate([r, _PRIOR_WEIGHT * math.sqrt(X.shape[0]) * z])

    sol = least_squares(residual, np.zeros(p0.size), method="lm", xtol=1e-12, ftol=1e-12)
    return _pinhole_from(cam, p0 + sol.x * scale)


def _refit_camera(cam, X: np.ndarray, target: np.ndarray):
    model = getattr(cam, "model", "pinhole")
    if model == "polynomial":
        return type(cam).fit(X, target, cam.image_size, name=cam.name,
                             pixel_pitch=cam.pixel_pitch)
    if not hasattr(cam, "rvec"):
        raise TomoreconError(f"rig: self-calibration cannot refit camera {cam.name!r} of "
                             f"model {model!r}")
    return _refit_pinhole(cam, X, target)


def correct_rig(rig, maps: DisparityMap, *, n_points: int = 500, rng=None):
    """Refit every camera so that it projects where its disparity map says the particles are.

    Virtual correspondences: ``n_points`` points ``X`` drawn uniformly in the
    map's volume, each with the target ``project(X) + d(X)``, ``d``
    interpolated from the camera's map (:meth:`DisparityMap.interpolate`). A
    pinhole camera is refit by ``scipy.optimize.least_squares`` over rotation,
    translation, focal lengths and principal point, from the current values
    (distortion and any sensor tilt kept); a polynomial camera is refit by
    least squares (``PolynomialCamera.fit``). A camera whose map has no
    disparity is kept.

    Returns
    -------
    The rig with its cameras replaced (same type, other fields kept).
    """
    n_points = check_int("n_points", n_points, minimum=20)
    gen = as_generator(rng)
    X = maps.lo + gen.random((n_points, 3)) * (maps.hi - maps.lo)
    d = maps.interpolate(X)
    cams = []
    for c, cam in enumerate(rig):
        if not np.any(maps.valid[c]):
            cams.append(cam)
            continue
        uv = cam.project(X)
        ok = np.all(np.isfinite(uv), axis=1)
        cams.append(_refit_camera(cam, X[ok], uv[ok] + d[c][ok]))
    return _with_cameras(rig, cams)


def _with_cameras(rig, cams: list):
    if dataclasses.is_dataclass(rig) and any(f.name == "cameras"
                                             for f in dataclasses.fields(rig)):
        return dataclasses.replace(rig, cameras=tuple(cams))
    return type(rig)(cams) if not isinstance(rig, list | tuple) else tuple(cams)


def _similarity(z: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Rotation, shift and scale of the gauge parameters ``z`` (7, in mm at ``size``)."""
    from scipy.spatial.transform import Rotation

    Q = Rotation.from_rotvec(z[:3] / size).as_matrix()
    return Q, np.asarray(z[3:6], dtype=np.float64), math.exp(z[6] / size)


def _moved_pinhole(cam, Q: np.ndarray, s: np.ndarray, sigma: float):
    """The pinhole camera ``cam'`` with ``cam'(X) = cam(sigma Q X + s)``.

    In camera coordinates ``R (sigma Q X + s) + t = sigma (R Q X + (R s + t) / sigma)``,
    and the projection ignores a common scale of the camera coordinates.
    """
    from scipy.spatial.transform import Rotation

    R = np.asarray(cam.R)
    return dataclasses.replace(cam, rvec=Rotation.from_matrix(R @ Q).as_rotvec(),
                               tvec=(R @ s + np.asarray(cam.tvec)) / sigma)


#: Lattice of a polynomial camera's calibrated volume its moved copy is refit on, per
#: axis: the terms are cubic in x and y and quadratic in z.
_POLYNOMIAL_LATTICE = (13, 13, 7)


def _moved_polynomial(cam, motion: Callable[[np.ndarray], np.ndarray]):
    """The polynomial camera nearest ``X -> cam(motion(X))`` over its calibrated volume.

    The composition of the cubic with a motion of the world is not one of the
    model's cubics (a rotation brings Z^3 terms, a deformation more), so it
    is refit by least squares on a lattice of the camera's calibrated volume
    (``origin +- scale``), with the camera's own normalisation.
    """
    X = _volume_points(cam.origin - cam.scale, cam.origin + cam.scale, _POLYNOMIAL_LATTICE)
    return type(cam).fit(X, cam.project(motion(X)), cam.image_size, name=cam.name,
                         pixel_pitch=cam.pixel_pitch, origin=cam.origin, scale=cam.scale)


def _common_motion(rig: Sequence, reference: Sequence, X: np.ndarray, *,
                   tol_mm: float = 1e-9, max_iter: int = 20) -> np.ndarray:
    """Per point, the ``X'`` minimising ``sum_c |rig_c(X') - reference_c(X)|^2``, (N, 3).

    Gauss-Newton on the 3 x 3 normal equations of every point at once, from
    ``X``; points the reference cannot project, or whose system is singular,
    stay where they are.
    """
    target = [cam.project(X) for cam in reference]
    keep = np.all(np.isfinite(np.stack(target, axis=1)), axis=(1, 2))
    Y = np.array(X, dtype=np.float64)
    for _ in range(max_iter):
        A = np.zeros((Y.shape[0], 3, 3))
        b = np.zeros((Y.shape[0], 3))
        for cam, t in zip(rig, target, strict=True):
            uv, J = cam.project_jacobian(Y)
            A += np.einsum("nai,naj->nij", J, J)
            b += np.einsum("nai,na->ni", J, t - uv)
        ok = keep & np.all(np.isfinite(b), axis=1) & (np.abs(np.linalg.det(A)) > 1e-300)
        step = np.zeros_like(Y)
        step[ok] = np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]
        Y += step
        if not np.any(np.abs(step) > tol_mm):
            break
    return Y


def _movable(cam) -> bool:
    return hasattr(cam, "rvec") or getattr(cam, "model", None) == "polynomial"


def hold_gauge(rig, reference, grid_or_bounds: object, *,
               n_points: tuple[int, int, int] = (5, 5, 3), motion: str = "auto"):
    """Move all cameras of ``rig`` together to where they change ``reference`` the least.

    Self-calibration cannot see a motion of the world common to every camera:
    it changes no disparity. This picks the common motion ``T`` that brings
    ``rig`` closest to ``reference`` and replaces every camera ``rig_c`` by
    ``X -> rig_c(T(X))``: the disparities between the cameras stay as they
    are, and the world frame stays the reference's.

    ``motion`` says which motions are free:

    ``"similarity"``
        ``T: X -> sigma Q X + s`` (rotation, shift, scale; 7 parameters),
        by least squares over a lattice of ``n_points`` spanning the volume
        and all cameras, minimising ``sum |rig_c(T(X)) - reference_c(X)|^2``.
        What a rig of pinhole cameras can follow, and all it can.
    ``"deformation"``
        Any smooth ``T``, fixed point by point: ``T(X)`` minimises
        ``sum_c |rig_c(T(X)) - reference_c(X)|^2`` (the point ``rig``
        triangulates the reference's images of ``X`` to). A rig of polynomial
        cameras can follow any smooth deformation of the world, seen alike by
        all cameras (each refit absorbs it), and drifts along those too;
        the corrected rig then triangulates the reference's images of every
        point to where the reference puts it.
    ``"auto"`` (default)
        ``"deformation"`` when every camera is polynomial, else ``"similarity"``.

    A pinhole camera is moved exactly (its pose, and the scale through its
    translation; a pinhole rig takes ``"similarity"`` only); a polynomial camera is
    refit to ``rig_c(T(X))`` on a lattice of its calibrated volume, with its own
    normalisation. A rig with a camera of another model is returned as it is.
    """
    from scipy.optimize import least_squares

    if motion not in ("auto", "similarity", "deformation"):
        raise TomoreconError(f"motion must be 'auto', 'similarity' or 'deformation', got "
                             f"{motion!r}")
    if len(reference) != len(rig):
        raise TomoreconError(f"reference must have as many cameras as rig ({len(rig)}), got "
                             f"{len(reference)}")
    if any(not _movable(cam) for cam in rig):
        return rig
    polynomial = all(getattr(cam, "model", None) == "polynomial" for cam in rig)
    if motion == "deformation" and not polynomial:
        raise TomoreconError("motion='deformation' needs a rig of polynomial cameras (a "
                             "pinhole camera follows a similarity only)")
    if motion == "deformation" or (motion == "auto" and polynomial):
        done: dict[bytes, np.ndarray] = {}  # cameras calibrated on one volume share a lattice

        def common(P: np.ndarray) -> np.ndarray:
            key = P.tobytes()
            if key not in done:
                done[key] = _common_motion(rig, reference, P)
            return done[key]

        return _with_cameras(rig, [_moved_polynomial(cam, common) for cam in rig])
    lo, hi = _bounds(grid_or_bounds)
    X = _volume_points(lo, hi, n_points)
    target = np.concatenate([cam.project(X) for cam in reference])
    size = float(np.linalg.norm(hi - lo))

    def moved(z: np.ndarray) -> np.ndarray:
        Q, s, sigma = _similarity(z, size)
        return sigma * X @ Q.T + s

    def residual(z: np.ndarray) -> np.ndarray:
        TX = moved(z)
        uv = np.concatenate([cam.project(TX) for cam in rig])
        r = (uv - target).ravel()
        return np.where(np.isfinite(r), r, 1e6)

    # parameters in mm of motion at the volume's scale, so that all are alike
    sol = least_squares(residual, np.zeros(7), method="lm", xtol=1e-12, ftol=1e-12)
    Q, s, sigma = _similarity(sol.x, size)
    return _with_cameras(rig, [
        _moved_pinhole(cam, Q, s, sigma) if hasattr(cam, "rvec")
        else _moved_polynomial(cam, lambda P: sigma * P @ Q.T + s) for cam in rig])


# --- 6. the iteration --------------------------------------------------------------------


@dataclass(frozen=True, repr=False)
class SelfCalIteration(CompactRepr):
    """One pass: triangulation with the rig of that pass, and its disparity map.

    ``rms_px`` and ``max_px`` per camera (over sub-volumes, see
    :class:`DisparityMap`), ``n_matches`` over all frames.
    """

    iteration: int
    epsilon_px: float
    n_matches: int
    rms_px: tuple[float, ...]
    max_px: tuple[float, ...]

    def to_dict(self) -> dict:
        return {"iteration": self.iteration, "epsilon_px": self.epsilon_px,
                "n_matches": self.n_matches, "rms_px": list(self.rms_px),
                "max_px": list(self.max_px)}


@dataclass(frozen=True, eq=False, repr=False)
class SelfCalibration(CompactRepr):
    """The result of :func:`self_calibrate`.

    Attributes
    ----------
    rig : the corrected rig (the pass with the lowest disparity)
    initial_rig : the rig it started from
    iterations : tuple of SelfCalIteration
        Every pass, the first with the initial rig.
    before, after : DisparityMap
        The maps of the initial rig and of the corrected one.
    n_frames : int
    n_detected : tuple of int
        Detections per camera, all frames.
    best_iteration : int
        The pass whose rig is ``rig``.
    """

    rig: object
    initial_rig: object
    iterations: tuple[SelfCalIteration, ...]
    before: DisparityMap
    after: DisparityMap
    n_frames: int
    n_detected: tuple[int, ...]
    best_iteration: int

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("n_frames", short_value(self.n_frames)),
                ("iterations", short_value(len(self.iterations))),
                ("rms_before_px", short_value(float(np.nanmax(self.before.rms_px)))),
                ("rms_after_px", short_value(float(np.nanmax(self.after.rms_px)))),
                ("matches", short_value(self.after.n_matches)),
                ("bins", shape_text(self.after.bins))]

    def to_dict(self) -> dict:
        """Plain values: the history and the before/after disparity per camera."""
        return {"n_frames": self.n_frames, "n_detected": list(self.n_detected),
                "best_iteration": self.best_iteration,
                "bins": list(self.after.bins),
                "rms_before_px": self.before.rms_px.tolist(),
                "max_before_px": self.before.max_px.tolist(),
                "rms_after_px": self.after.rms_px.tolist(),
                "max_after_px": self.after.max_px.tolist(),
                "iterations": [it.to_dict() for it in self.iterations]}


def self_calibrate(rig, images_per_frame: Sequence[Sequence[np.ndarray]],
                   grid_or_bounds: object, *, epsilon_px: float = 2.0,
                   bins: tuple[int, int, int] = (5, 5, 3), max_iterations: int = 8,
                   threshold: float | None = None, min_epsilon_px: float = 0.75,
                   shrink: float = 0.75, tolerance: float = 0.05, min_count: int = 5,
                   n_points: int = 500, rng=None,
                   callback: Callable[[SelfCalIteration], None] | None = None
                   ) -> SelfCalibration:
    """Volume self-calibration of a rig on particle images (Wieneke 2008).

    Detect the particles once (:func:`detect_particles`); then, pass after
    pass, triangulate every frame with the current rig
    (:func:`triangulate_particles`), pool the disparities in sub-volumes
    (:func:`disparity_map`) and refit the cameras to them
    (:func:`correct_rig`). The allowed triangulation error starts at
    ``epsilon_px`` and shrinks by ``shrink`` per pass down to
    ``min_epsilon_px``, but only once the RMS disparity is below a quarter of
    it: a smaller epsilon would cut the true matches' disparity distribution
    and bias its peak towards zero.
    It stops when the RMS disparity (over all cameras) has fallen by less
    than ``tolerance`` (relative) from one pass to the next in two passes in a
    row, or after ``max_iterations`` corrections; the rig of the pass with the lowest RMS
    disparity is returned. After every correction the gauge (the common
    motion of all cameras that no disparity shows) is brought back to the
    starting rig's (:func:`hold_gauge`; see the module docstring).

    Parameters
    ----------
    rig : CameraRig
        The rig to correct (any camera model with ``project`` and
        ``back_project``; pinhole and polynomial cameras can be refit).
    images_per_frame : sequence over frames of sequences over cameras of 2D arrays
        Particle images, counts, each of its camera's ``shape``.
    grid_or_bounds : VoxelGrid or (lo, hi)
        The measurement volume, mm.
    epsilon_px : float
        Starting allowed triangulation error, px (1 to 2 px, or the expected
        calibration error).
    bins : (int, int, int)
        Sub-volumes along x, y, z.
    max_iterations : int
        Most corrections, >= 0 (0 measures the disparity and changes nothing).
    threshold : float, optional
        Detection threshold, counts above background (see
        :func:`detect_particles`).
    min_epsilon_px, shrink, tolerance, min_count, n_points
        The schedule of epsilon, the stopping rule, the fewest matches a
        sub-volume needs, the virtual correspondences per camera.
    rng : numpy Generator or seed, optional
        Draws the virtual correspondences; the same ``rng`` gives the same result.
    callback : callable, optional
        Called with every :class:`SelfCalIteration` as it completes.

    Returns
    -------
    SelfCalibration

    References
    ----------
    Wieneke, B. (2008). Volume self-calibration for 3D particle image
    velocimetry. Experiments in Fluids 45, 549-556.
    doi:10.1007/s00348-008-0521-5
    """
    eps0 = check_float("epsilon_px", epsilon_px, minimum=0.0, strict=True)
    eps_min = check_float("min_epsilon_px", min_epsilon_px, minimum=0.0, strict=True)
    shrink = check_float("shrink", shrink, minimum=0.0, maximum=1.0, strict=True)
    tolerance = check_float("tolerance", tolerance, minimum=0.0)
    max_iterations = check_int("max_iterations", max_iterations, minimum=0)
    bins = _check_bins(bins)
    gen = as_generator(rng)
    n_cam = len(rig)
    frames = list(images_per_frame)
    if not frames:
        raise TomoreconError("images_per_frame must hold at least one frame")
    detections: list[list[np.ndarray]] = []
    for f, imgs in enumerate(frames):
        imgs = list(imgs)
        if len(imgs) != n_cam:
            raise TomoreconError(f"images_per_frame[{f}] must hold one image per camera "
                                 f"({n_cam}), got {len(imgs)}")
        row = []
        for c, (img, cam) in enumerate(zip(imgs, rig, strict=True)):
            arr = np.asarray(img)
            if arr.shape != tuple(cam.shape):
                raise TomoreconError(f"images_per_frame[{f}][{c}] has shape {arr.shape}, "
                                     f"camera {cam.name!r} records {tuple(cam.shape)}")
            row.append(detect_particles(arr, threshold=threshold)[0])
        detections.append(row)
    n_detected = tuple(int(sum(d[c].shape[0] for d in detections)) for c in range(n_cam))
    current = rig
    history: list[SelfCalIteration] = []
    rigs, maps = [], []
    eps = eps0
    stalled = 0
    for k in range(max_iterations + 1):
        if k > 0 and _score(maps[-1]) < eps / 4.0:
            # the matches are now far inside epsilon: shrink it, fewer ghosts
            eps = max(eps * shrink, min(eps_min, eps0))
        geometry = _rig_geometry(current, *_bounds(grid_or_bounds))
        # frame by frame, each kept only as its points and disparities in float32
        # (44 bytes a match against 184 for a Triangulation: at 0.06 ppp on 1024 px
        # images, 2.4 million matches a frame, mostly ghosts, at the first epsilon)
        points, disparities = [], []
        for d in detections:
            t = triangulate_particles(current, d, grid_or_bounds, epsilon_px=eps,
                                      _geometry=geometry)
            points.append(t.points.astype(np.float32))
            disparities.append(t.disparity.astype(np.float32))
            del t
        lo, hi = _bounds(grid_or_bounds)
        m = _pooled_map(np.concatenate(points), np.concatenate(disparities), lo, hi,
                        _check_bins(bins), eps, float(np.clip(eps / 4.0, 0.2, 0.5)),
                        min_count)
        del points, disparities
        it = SelfCalIteration(k, eps, m.n_matches, tuple(m.rms_px.tolist()),
                              tuple(m.max_px.tolist()))
        history.append(it)
        rigs.append(current)
        maps.append(m)
        if callback is not None:
            callback(it)
        score = _score(m)
        if not math.isfinite(score):
            break
        if k > 0 and score > (1.0 - tolerance) * _score(maps[k - 1]):
            stalled += 1
            if stalled >= 2:  # a single stalled pass may precede a fall (ghost-led bins)
                break
        else:
            stalled = 0
        if k == max_iterations:
            break
        current = hold_gauge(correct_rig(current, m, n_points=n_points, rng=gen), rig,
                             grid_or_bounds)
    scores = [_score(m) for m in maps]
    finite = [s if math.isfinite(s) else math.inf for s in scores]
    best = int(np.argmin(finite))
    return SelfCalibration(rigs[best], rig, tuple(history), maps[0], maps[best], len(frames),
                           n_detected, best)


def _score(m: DisparityMap) -> float:
    """The RMS disparity over all cameras (NaN if a camera has none)."""
    r = m.rms_px
    return float(np.sqrt(np.mean(r * r))) if np.all(np.isfinite(r)) else math.nan
