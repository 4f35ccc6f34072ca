"""Finding a calibration target's dots in an image, and which dot is which.

Detection (:func:`detect_dots`)
-------------------------------
1. **Background**: per block of about ``background_block`` pixels, the mean
   of the background noise read from the block's 5th and 20th percentiles
   (so that up to four fifths of a block may be dots and their blurred rims),
   interpolated bilinearly over the image, and subtracted.
2. **Threshold**: Otsu's (1979) threshold of the background-subtracted
   histogram by default, or the given number of counts above background.
3. **Components**: 8-connected components of the thresholded image
   (:func:`scipy.ndimage.label`); every pixel belongs to its nearest
   component, so no dot's window reaches into a neighbour's.
4. **Centroids**: intensity-weighted, of the background-subtracted image
   (negative values kept, so that noise does not pull the centroid), over a
   soft-edged disc of radius ``sqrt(area / pi) + grow_px`` re-centred on the
   centroid four times: a window symmetric about the dot takes in its blurred
   rim below the threshold without biasing the centroid, and its soft edge
   (1 px wide) keeps the centroid a smooth function of the dot's position.
   Pixel convention of :mod:`tomorecon.camera.pinhole` (pixel ``(row, col)``
   centred at ``(u, v) = (col, row)``). Rejected: blobs whose window or
   component reaches the frame (dots cut by its edge, whose centroids are
   biased), blobs below ``min_area_px`` and blobs of more than
   ``max_area_ratio`` times the median area (merged dots, reflections).

Correspondence (:func:`match_target`)
-------------------------------------
1. **Fiducial**: for ``fiducial = "large"``, the dot of the largest flux
   (background-subtracted sum, which blur and threshold do not change) over
   the median flux of its 8 nearest neighbours, if its diameter ratio
   (the square root of the flux ratio) exceeds ``1 + (fiducial_scale - 1) / 2``.
   For ``"missing"``, the grid is grown from the dot nearest the image centre
   and the fiducial is its hole: the unmatched node whose four neighbours are
   matched. With several holes (dots missing or not detected), the one at
   ``fiducial_index`` from the grid's edges if the whole plate is in view;
   otherwise the match is refused (a hole is a hole).
2. **Grid directions**: the shortest two non-parallel vectors from the
   fiducial to its neighbours that are translations of the dot pattern (in
   the fiducial's neighbourhood, at least 30 % of the dots with a dot at
   ``+v`` also have one at ``-v``; on a two-level plate the vectors between
   the levels fail that test unless the levels' parallax is small). On a
   two-level plate both the basis found and its diagonals are tried, and the
   one that explains the most dots with both levels populated is kept. The
   plate's +Y is the direction closest to ``up`` in the image, and +X the
   perpendicular one that makes the mapping orientation-preserving for a
   camera that sees the plate's front (``mirrored=False``: the camera looks at
   the dotted face, as every camera of a tomorecon rig does).
3. **Growth**: grid nodes are matched outwards from the fiducial, each
   predicted by a homography (an affine map while fewer than 6 neighbours
   are matched) fitted to the nearest matched nodes, and accepted if a dot
   lies within ``tolerance`` grid spacings of the prediction; a node without
   one is left out (missing dot, a dot cut by the frame) and growth goes on
   around it. Local fits follow perspective, lens distortion and a rotated
   plate.
4. **Second level**: each remaining dot is mapped to the first level's grid
   coordinates by the homography of its 12 nearest matched first-level dots;
   its offset from the nearest cell centre is the parallax of the depth step
   (the second level seen through the first level's plane), which varies
   slowly across the image: the offsets' circular mean, then for each dot the
   median over its 8 nearest, fix the cell, and dots more than ``tolerance``
   spacings from that are left out. The parallax ``|level_step| tan(theta)``
   (viewing angle ``theta``) must stay well below half a pitch: tested to a
   fifth of a pitch; at 0.4 pitch the two levels together form nearly one
   lattice and cannot be told apart.

References
----------
.. [1] N. Otsu, "A threshold selection method from gray-level histograms",
   IEEE Trans. Syst. Man Cybern. 9, 62-66 (1979), doi:10.1109/TSMC.1979.4310076
.. [2] R. Hartley, A. Zisserman, *Multiple View Geometry in Computer Vision*,
   2nd ed., Cambridge University Press (2004), doi:10.1017/CBO9780511811685
   (the normalised DLT for homographies, section 4.4)
.. [3] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from tomorecon.camera.targets import CalibrationTarget, TargetMatch
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError

__all__ = ["DotDetections", "apply_homography", "detect_dots", "find_target_points",
           "fit_homography", "match_target", "otsu_threshold"]


@dataclass(frozen=True, eq=False, repr=False)
class DotDetections(CompactRepr):
    """The dots found in one image.

    Attributes
    ----------
    centroids : ndarray, shape (N, 2)
        ``(u, v)``, px.
    areas : ndarray, shape (N,)
        Pixels above the threshold.
    fluxes : ndarray, shape (N,)
        Background-subtracted sum over the grown component, counts.
    threshold : float
        Counts above background.
    background : float
        Median background, counts.
    n_rejected_edge, n_rejected_size : int
        Blobs left out for touching the frame, and for their size.
    image_shape : (int, int)
    """

    centroids: np.ndarray
    areas: np.ndarray
    fluxes: np.ndarray
    threshold: float
    background: float
    n_rejected_edge: int
    n_rejected_size: int
    image_shape: tuple[int, int]

    _repr_fields = ("n_dots", "threshold", "background", "n_rejected_edge", "n_rejected_size")

    @property
    def n_dots(self) -> int:
        return int(self.centroids.shape[0])


def otsu_threshold(values: np.ndarray, n_bins: int = 256) -> float:
    """Otsu's threshold of ``values``: the split that maximises the between-class variance."""
    v = np.asarray(values, dtype=np.float64).ravel()
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        return lo
    hist, edges = np.histogram(v, bins=n_bins, range=(lo, hi))
    centres = 0.5 * (edges[:-1] + edges[1:])
    w0 = np.cumsum(hist).astype(np.float64)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = m0 / np.maximum(w0, 1)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = (w0 * w1 * (mu0 - mu1) ** 2)[:-1]
    # an empty valley between the classes is a plateau of the criterion: its middle
    top = np.flatnonzero(between >= between.max() * (1.0 - 1e-9))
    k = int(top[len(top) // 2]) if top[-1] - top[0] + 1 == len(top) else int(top[0])
    return float(edges[k + 1])


def _background_map(img: np.ndarray, block: int) -> np.ndarray:
    """Background level per block, interpolated bilinearly to every pixel.

    The level of a block is read from its 5th and 20th percentiles as the mean
    of a normal distribution, so that up to 80 % of the block may carry dots
    and their blurred rims (a median fails once half of it does).
    """
    h, w = img.shape
    nby, nbx = max(1, round(h / block)), max(1, round(w / block))
    ys = np.linspace(0, h, nby + 1).astype(int)
    xs = np.linspace(0, w, nbx + 1).astype(int)
    med = np.empty((nby, nbx))
    for i in range(nby):
        for j in range(nbx):
            p5, p20 = np.percentile(img[ys[i]:ys[i + 1], xs[j]:xs[j + 1]], [5.0, 20.0])
            # the lowest fifth of a block is background noise: its 20th percentile
            # lies 0.842 standard deviations below the mean, its 5th 1.645
            med[i, j] = p20 + 0.842 * (p20 - p5) / 0.803
    if nby == 1 and nbx == 1:
        return np.full(img.shape, med[0, 0])
    cy = 0.5 * (ys[:-1] + ys[1:]) - 0.5
    cx = 0.5 * (xs[:-1] + xs[1:]) - 0.5
    ry = np.interp(np.arange(h), cy, np.arange(nby)) if nby > 1 else np.zeros(h)
    rx = np.interp(np.arange(w), cx, np.arange(nbx)) if nbx > 1 else np.zeros(w)
    yy, xx = np.meshgrid(ry, rx, indexing="ij")
    return ndimage.map_coordinates(med, [yy, xx], order=1, mode="nearest")


def detect_dots(image: np.ndarray, *, threshold: float | None = None,
                min_area_px: int = 3, max_area_ratio: float = 6.0, grow_px: int = 2,
                background_block: int = 64, background: float | None = None) -> DotDetections:
    """Bright dots of a target image: sub-pixel centroids, areas and fluxes.

    The steps are described in :mod:`tomorecon.camera.target_detection`.

    Parameters
    ----------
    image : ndarray, shape (height, width)
        Grey image, any real dtype.
    threshold : float, optional
        Counts above background a dot pixel must exceed; default Otsu's
        threshold of the background-subtracted image.
    min_area_px : int, default 3
        Blobs of fewer pixels above the threshold are noise.
    max_area_ratio : float, default 6
        Blobs of more than this times the median area are rejected (merged
        dots). The large fiducial (1.6 times the diameter: 2.6 times the area)
        stays below it.
    grow_px : int, default 2
        Margin of the centroid window beyond the dot's equivalent radius
        ``sqrt(area / pi)``, pixels: the blurred rim below the threshold (2.7
        standard deviations of a 0.75 px blur).
    background_block : int, default 64
        Block size of the background estimate, pixels.
    background : float, optional
        A known uniform background, counts, instead of the estimate.

    Returns
    -------
    DotDetections

    Raises
    ------
    TomoreconError
        If the image is not 2-D or holds non-finite values, or for an argument
        out of range.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise TomoreconError(f"image must be 2-D (height, width), got shape {img.shape}")
    if img.dtype.kind not in "biuf":
        raise TypeError(f"image must hold real numbers, got dtype {img.dtype}")
    img = img.astype(np.float64)
    if not np.all(np.isfinite(img)):
        raise TomoreconError("image must be finite")
    min_area_px = check_int("min_area_px", min_area_px, minimum=1)
    max_area_ratio = check_float("max_area_ratio", max_area_ratio, minimum=1.0, strict=True)
    grow_px = check_int("grow_px", grow_px, minimum=0, maximum=20)
    block = check_int("background_block", background_block, minimum=8)
    if background is None:
        bg = _background_map(img, block)
    else:
        bg = np.full(img.shape, check_float("background", background))
    sub = img - bg
    if threshold is None:
        thr = otsu_threshold(sub)
    else:
        thr = check_float("threshold", threshold, minimum=0.0, strict=True)
    mask = sub > thr
    labels, n = ndimage.label(mask, structure=np.ones((3, 3), dtype=bool))
    shape = img.shape
    empty = DotDetections(np.zeros((0, 2)), np.zeros(0), np.zeros(0), thr, float(np.median(bg)),
                          0, 0, shape)
    if n == 0:
        return empty
    areas = np.bincount(labels.ravel(), minlength=n + 1)[1:].astype(np.float64)
    flat = labels.ravel()
    rows, cols = np.indices(shape)
    f0 = np.bincount(flat, weights=sub.ravel(), minlength=n + 1)[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        cent = np.column_stack([
            np.bincount(flat, weights=(sub * cols).ravel(), minlength=n + 1)[1:] / f0,
            np.bincount(flat, weights=(sub * rows).ravel(), minlength=n + 1)[1:] / f0])
    # every pixel belongs to its nearest component: windows never reach into a neighbour
    _, (iy, ix) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    owner = labels[iy, ix]
    radius = np.sqrt(areas / np.pi) + grow_px
    half = math.ceil(float(radius.max())) + 1
    off = np.arange(-half, half + 1)
    h, w = shape
    edge = np.zeros(n, dtype=bool)
    ids = np.arange(1, n + 1)
    fin = np.all(np.isfinite(cent), axis=1)
    cent[~fin] = 0.0
    for _ in range(4):  # re-centre a soft circular window on the centroid
        base = np.rint(cent).astype(np.int64)
        rr = base[:, 1, None, None] + off[None, :, None]
        cc = base[:, 0, None, None] + off[None, None, :]
        outside = (rr < 0) | (rr >= h) | (cc < 0) | (cc >= w)
        rq, cq = np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)
        rho = np.hypot(cc - cent[:, 0, None, None], rr - cent[:, 1, None, None])
        wt = np.clip(radius[:, None, None] + 0.5 - rho, 0.0, 1.0)
        edge = np.any(outside & (wt > 0), axis=(1, 2))
        wt = np.where(outside | (owner[rq, cq] != ids[:, None, None]), 0.0, wt)
        val = wt * sub[rq, cq]
        flux = val.sum(axis=(1, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            new = np.column_stack([(val * cc).sum(axis=(1, 2)) / flux,
                                   (val * rr).sum(axis=(1, 2)) / flux])
        ok = np.all(np.isfinite(new), axis=1) & (flux > 0)
        cent = np.where(ok[:, None], new, cent)
        fin &= ok
    # a component on the frame is a dot cut by it, too
    border = np.zeros(shape, dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    on_border = np.zeros(n + 1, dtype=bool)
    on_border[np.unique(labels[border])] = True
    edge |= on_border[1:]
    ok_size = areas >= min_area_px
    if np.any(ok_size & ~edge):
        med = float(np.median(areas[ok_size & ~edge]))
        ok_size &= areas <= max_area_ratio * med
    good = ok_size & ~edge & fin
    return DotDetections(centroids=cent[good], areas=areas[good], fluxes=flux[good],
                         threshold=thr, background=float(np.median(bg)),
                         n_rejected_edge=int(np.count_nonzero(edge)),
                         n_rejected_size=int(np.count_nonzero(~ok_size & ~edge)),
                         image_shape=shape)


# --- local maps from grid indices to the image -----------------------------------------------


def _normaliser(pts: np.ndarray) -> np.ndarray:
    c = pts.mean(axis=0)
    s = math.sqrt(2.0) / max(float(np.sqrt(((pts - c) ** 2).sum(axis=1)).mean()), 1e-12)
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 3 x 3 homography taking ``src`` (N, 2) to ``dst`` (N, 2), N >= 4: normalised DLT."""
    Ts, Td = _normaliser(src), _normaliser(dst)
    s = src @ Ts[:2, :2].T + Ts[:2, 2]
    d = dst @ Td[:2, :2].T + Td[:2, 2]
    n = s.shape[0]
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = s, 1.0
    A[0::2, 6:8], A[0::2, 8] = -d[:, :1] * s, -d[:, 0]
    A[1::2, 3:5], A[1::2, 5] = s, 1.0
    A[1::2, 6:8], A[1::2, 8] = -d[:, 1:] * s, -d[:, 1]
    H = np.linalg.svd(A)[2][-1].reshape(3, 3)
    H = np.linalg.solve(Td, H @ Ts)
    return H / H[2, 2] if abs(H[2, 2]) > 1e-300 else H


def apply_homography(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``H`` applied to points (N, 2)."""
    p = np.asarray(pts, dtype=np.float64).reshape(-1, 2) @ H[:, :2].T + H[:, 2]
    return p[:, :2] / p[:, 2:]


def _fit_local(src: np.ndarray, dst: np.ndarray):
    """A map from grid coordinates to the image: homography, affine or translation."""
    n = src.shape[0]
    centred = src - src.mean(axis=0)
    rank = np.linalg.matrix_rank(centred, tol=1e-6) if n >= 3 else 0
    if n >= 6 and rank == 2:
        H = fit_homography(src, dst)
        return lambda q: apply_homography(H, q)
    if n >= 3 and rank == 2:
        X = np.column_stack([src, np.ones(n)])
        A = np.linalg.lstsq(X, dst, rcond=None)[0]
        return lambda q: np.column_stack([q, np.ones(len(q))]) @ A
    return None


class _Grid:
    """Grid nodes ``(i, j)`` matched to dots, grown outwards from one dot."""

    def __init__(self, pts: np.ndarray, tree: cKDTree, tolerance: float, taken: set):
        self.pts, self.tree, self.tol = pts, tree, tolerance
        self.node: dict[tuple[int, int], int] = {}
        self.taken = taken  # dots matched anywhere (this grid or another level)

    def _neighbours(self, c: tuple[int, int], radius: int) -> list[tuple[int, int]]:
        return [(c[0] + di, c[1] + dj) for di in range(-radius, radius + 1)
                for dj in range(-radius, radius + 1)
                if (di or dj) and (c[0] + di, c[1] + dj) in self.node]

    def predict(self, c: tuple[int, int], ex: np.ndarray, ey: np.ndarray):
        """Predicted image position of node ``c`` and the local grid spacing, px."""
        for radius in (2, 3):
            nb = self._neighbours(c, radius)
            if len(nb) >= 8 or radius == 3:
                break
        src = np.array(nb, dtype=np.float64)
        fit = _fit_local(src, self.pts[[self.node[k] for k in nb]]) if len(nb) >= 3 else None
        if fit is None:  # one or two neighbours, or collinear ones: step along the basis
            k = min(nb, key=lambda k: abs(k[0] - c[0]) + abs(k[1] - c[1]))
            p = self.pts[self.node[k]] + (c[0] - k[0]) * ex + (c[1] - k[1]) * ey
            return p, min(np.linalg.norm(ex), np.linalg.norm(ey))
        q = fit(np.array([c, (c[0] + 1, c[1]), (c[0], c[1] + 1)], dtype=np.float64))
        spacing = min(np.linalg.norm(q[1] - q[0]), np.linalg.norm(q[2] - q[0]))
        return q[0], spacing

    def grow(self, seed: int, ex: np.ndarray, ey: np.ndarray, shape: tuple[int, int]) -> None:
        self.node[(0, 0)] = seed
        self.taken.add(seed)
        failed: set[tuple[int, int]] = set()
        h, w = shape
        while True:
            frontier = {}
            for (i, j) in self.node:
                for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1),
                               (-1, -1)):
                    c = (i + di, j + dj)
                    if c not in self.node and c not in failed:
                        frontier[c] = frontier.get(c, 0) + 1
            if not frontier:
                return
            best = max(frontier.values())
            # the most constrained first: nodes with most matched neighbours
            todo = sorted((c for c, k in frontier.items() if k >= min(best, 3)),
                          key=lambda c: (-frontier[c], abs(c[0]) + abs(c[1])))
            added = False
            for c in todo:
                p, spacing = self.predict(c, ex, ey)
                if not (np.all(np.isfinite(p)) and -spacing < p[0] < w - 1 + spacing
                        and -spacing < p[1] < h - 1 + spacing):
                    failed.add(c)
                    continue
                dist, k = self.tree.query(p)
                if dist <= self.tol * spacing and int(k) not in self.taken:
                    self.node[c] = int(k)
                    self.taken.add(int(k))
                    added = True
                else:
                    failed.add(c)
            if not added and all(c in failed for c in frontier):
                return

    def holes(self) -> list[tuple[int, int]]:
        """Unmatched nodes whose four axial neighbours are matched."""
        out = set()
        for (i, j) in self.node:
            for c in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
                if c not in self.node and all(
                        n in self.node for n in ((c[0] + 1, c[1]), (c[0] - 1, c[1]),
                                                 (c[0], c[1] + 1), (c[0], c[1] - 1))):
                    out.add(c)
        return sorted(out)


def _lattice_vectors(pts: np.ndarray, tree: cKDTree, f: int) -> list[np.ndarray]:
    """Vectors from dot ``f`` to its neighbours that translate the local dot pattern."""
    k = min(len(pts), 17)
    _, nb = tree.query(pts[f], k=k)
    nb = [int(j) for j in np.atleast_1d(nb) if int(j) != f]
    vecs = pts[nb] - pts[f]
    lengths = np.linalg.norm(vecs, axis=1)
    tol = 0.2 * float(lengths.min())
    _, local = tree.query(pts[f], k=min(len(pts), 30))
    local = pts[np.atleast_1d(local)]
    out = []
    for v in vecs:
        dp, _ = tree.query(local + v)
        dm, _ = tree.query(local - v)
        plus, minus = dp <= tol, dm <= tol
        either = np.count_nonzero(plus | minus)
        if either and np.count_nonzero(plus & minus) >= 0.3 * either:
            out.append(v)
    return sorted(out, key=lambda v: float(np.linalg.norm(v)))


def _basis(vectors: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray] | None:
    if not vectors:
        return None
    a = vectors[0]
    for b in vectors[1:]:
        sin = abs(a[0] * b[1] - a[1] * b[0]) / (np.linalg.norm(a) * np.linalg.norm(b))
        if sin > 0.5:
            return a, b
    return None


def _orient(a: np.ndarray, b: np.ndarray, up: np.ndarray, mirrored: bool):
    """Image vectors of +1 in ix (ex) and in iy (ey) from an unsigned, unordered basis."""
    cands = [a, -a, b, -b]
    scores = [float(c @ up) / float(np.linalg.norm(c)) for c in cands]
    k = int(np.argmax(scores))
    ey = cands[k]
    ex = b if k < 2 else a
    det = ex[0] * ey[1] - ex[1] * ey[0]
    if (det > 0) == mirrored:
        ex = -ex
    return ex, ey


def _second_level(pts: np.ndarray, grid: _Grid, tolerance: float) -> dict:
    """Dots of the second level: cell (i, j) -> dot, from the first level's local maps."""
    free = np.array([k for k in range(len(pts)) if k not in grid.taken], dtype=np.int64)
    if free.size == 0 or len(grid.node) < 6:
        return {}
    keys = list(grid.node)
    ij = np.array(keys, dtype=np.float64)
    xy = pts[[grid.node[k] for k in keys]]
    tree1 = cKDTree(xy)
    t = np.full((free.size, 2), np.nan)
    for n, k in enumerate(free):
        _, near = tree1.query(pts[k], k=min(len(keys), 12))
        near = np.atleast_1d(near)
        if near.size < 6:
            continue
        H = fit_homography(xy[near], ij[near])  # image -> grid coordinates
        t[n] = apply_homography(H, pts[k][None, :])[0] - 0.5
    ok = np.all(np.isfinite(t), axis=1)
    free, t = free[ok], t[ok]
    if free.size == 0:
        return {}
    frac = t - np.rint(t)
    # the parallax: circular mean of the offsets from the cell centres, per axis
    ang = 2.0 * np.pi * frac
    delta = np.arctan2(np.sin(ang).mean(axis=0), np.cos(ang).mean(axis=0)) / (2.0 * np.pi)
    cells = np.rint(t - delta)
    resid = t - delta - cells
    # follow a slowly varying parallax: each dot against the median of its neighbours
    keep = np.linalg.norm(resid, axis=1) <= 2.0 * tolerance
    if np.count_nonzero(keep) >= 4:
        tree2 = cKDTree(pts[free[keep]])
        off = (t - cells)[keep]
        _, near = tree2.query(pts[free], k=min(int(np.count_nonzero(keep)), 8))
        local = np.median(off[np.atleast_2d(near)], axis=1)
        cells = np.rint(t - local)
        resid = t - local - cells
    out: dict[tuple[int, int], tuple[int, float]] = {}
    for k, c, r in zip(free, cells.astype(int), np.linalg.norm(resid, axis=1), strict=True):
        if r > tolerance:
            continue
        key = (int(c[0]), int(c[1]))
        if key not in out or r < out[key][1]:
            out[key] = (int(k), float(r))
    return {key: k for key, (k, _) in out.items()}


def _find_large_fiducial(dots: DotDetections, target: CalibrationTarget,
                         camera_name: str) -> int:
    pts, flux = dots.centroids, dots.fluxes
    tree = cKDTree(pts)
    _, nb = tree.query(pts, k=min(len(pts), 9))
    med = np.median(flux[nb[:, 1:]], axis=1)
    ratio = np.sqrt(np.maximum(flux, 0) / np.maximum(med, 1e-300))
    need = 1.0 + 0.5 * (target.fiducial_scale - 1.0)
    k = int(np.argmax(ratio))
    if ratio[k] < need:
        raise TomoreconError(
            f"camera {camera_name!r}: no dot is {need:.2g}x larger than the median of its "
            f"neighbours (the largest is {ratio[k]:.2f}x, of {len(pts)} dots); is the "
            f"fiducial in view?")
    return k


def match_target(dots: DotDetections, target: CalibrationTarget, view: int = 0, *,
                 camera_name: str = "camera", up: Sequence[float] = (0.0, -1.0),
                 mirrored: bool = False, tolerance: float = 0.3) -> TargetMatch:
    """Which detected dot is which dot of the target: world-image correspondences.

    The method is described in :mod:`tomorecon.camera.target_detection`.

    Parameters
    ----------
    dots : DotDetections
        From :func:`detect_dots`.
    target : CalibrationTarget
    view : int
        Which view (Z position) of the target the image shows.
    camera_name : str
        Named in the errors.
    up : 2 floats, default (0, -1)
        Image direction ``(du, dv)`` along which the plate's +Y axis appears,
        to within 45 degrees (default: upwards in the image).
    mirrored : bool, default False
        True for a camera that sees the plate from behind (its image is
        mirrored).
    tolerance : float, default 0.3
        How far a dot may lie from its predicted position, in grid spacings.

    Returns
    -------
    TargetMatch

    Raises
    ------
    TomoreconError
        Naming the camera: too few dots, no fiducial, no grid.
    """
    if not isinstance(dots, DotDetections):
        raise TypeError(f"dots must be DotDetections (see detect_dots), got "
                        f"{type(dots).__name__}")
    if not isinstance(target, CalibrationTarget):
        raise TypeError(f"target must be a CalibrationTarget, got {type(target).__name__}")
    view = check_int("view", view, minimum=0, maximum=target.n_views - 1)
    tolerance = check_float("tolerance", tolerance, minimum=0.0, strict=True, maximum=0.45)
    upv = np.asarray(up, dtype=np.float64).reshape(-1)
    if upv.shape != (2,) or not np.all(np.isfinite(upv)) or not np.any(upv):
        raise TomoreconError(f"up must be 2 finite numbers, not both 0, got {up!r}")
    pts = dots.centroids
    if len(pts) < 9:
        raise TomoreconError(
            f"camera {camera_name!r}: only {len(pts)} dot(s) found (threshold "
            f"{dots.threshold:.4g} counts above a background of {dots.background:.4g}); "
            f"a target needs at least 3 x 3 in view")
    tree = cKDTree(pts)
    h, w = dots.image_shape
    two = target.n_levels == 2
    if target.fiducial == "large":
        seed = _find_large_fiducial(dots, target, camera_name)
    else:
        seed = int(tree.query([(w - 1) / 2.0, (h - 1) / 2.0])[1])
    basis = _basis(_lattice_vectors(pts, tree, seed))
    if basis is None:
        raise TomoreconError(f"camera {camera_name!r}: the dots around the fiducial at "
                             f"({pts[seed][0]:.1f}, {pts[seed][1]:.1f}) px form no grid")
    a, b = basis
    hypotheses = [(a, b)] + ([(a + b, a - b)] if two else [])
    best = None
    for a_, b_ in hypotheses:
        ex, ey = _orient(a_, b_, upv, mirrored)
        g1 = _Grid(pts, tree, tolerance, set())
        g1.grow(seed, ex, ey, (h, w))
        l2 = _second_level(pts, g1, tolerance) if two else {}
        n1, n2 = len(g1.node), len(l2)
        score = n1 + n2 if (not two or n2 >= 0.25 * n1) else 0.5 * n1
        if best is None or score > best[0]:
            best = (score, g1, l2)
    _, g1, l2 = best
    first, second = dict(g1.node), dict(l2)
    if len(first) < 9:
        raise TomoreconError(
            f"camera {camera_name!r}: only {len(first)} dot(s) fit a grid around the dot at "
            f"({pts[seed][0]:.1f}, {pts[seed][1]:.1f}) px, of {len(pts)} found; is the target "
            f"in focus and the grid regular?")
    if target.fiducial == "missing":
        first, second = _place_missing_fiducial(first, second, target, camera_name, two)
    fx, fy = target.fiducial_index
    rows = [(i + fx, j + fy, 0, k) for (i, j), k in first.items()]
    rows += [(i + fx, j + fy, 1, k) for (i, j), k in second.items()]
    ids = np.array([r[:3] for r in rows], dtype=np.int64).reshape(-1, 3)
    idx = np.array([r[3] for r in rows], dtype=np.int64)
    nx, ny = target.n_dots
    lim = np.where(ids[:, 2] == 1, 1, 0)
    inside = ((ids[:, 0] >= 0) & (ids[:, 0] < nx - lim) & (ids[:, 1] >= 0)
              & (ids[:, 1] < ny - lim))
    if target.fiducial == "missing":
        inside &= ~target.is_fiducial(ids)
    ids, idx = ids[inside], idx[inside]
    order = np.lexsort((ids[:, 0], ids[:, 1], ids[:, 2]))
    ids, idx = ids[order], idx[order]
    world_all, ids_all = target.world_points(view)
    lookup = {tuple(r): n for n, r in enumerate(ids_all.tolist())}
    world = world_all[[lookup[tuple(r)] for r in ids.tolist()]]
    return TargetMatch(world=world, image=pts[idx], ids=ids, level=ids[:, 2], view=view,
                       camera_name=camera_name,
                       plane=view * target.n_levels + ids[:, 2])


def _place_missing_fiducial(first: dict, second: dict, target: CalibrationTarget,
                            camera_name: str, two: bool) -> tuple[dict, dict]:
    """Shift the grid indices so that the hole that is the fiducial is (0, 0)."""
    def holes_of(nodes: dict) -> list[tuple[int, int]]:
        g = _Grid(np.zeros((0, 2)), None, 0.0, set())
        g.node = nodes
        return g.holes()

    def pick(nodes: dict, holes: list) -> tuple[int, int] | None:
        if len(holes) == 1:
            return holes[0]
        if not holes:
            return None
        i = [c[0] for c in nodes]
        j = [c[1] for c in nodes]
        nx, ny = target.n_dots
        if max(i) - min(i) + 1 == nx and max(j) - min(j) + 1 == ny:  # the whole plate
            c = (min(i) + target.fiducial_index[0], min(j) + target.fiducial_index[1])
            if c in holes:
                return c
        return None

    holes1 = holes_of(first)
    hole = pick(first, holes1)
    if hole is not None:
        shifted1 = {(i - hole[0], j - hole[1]): k for (i, j), k in first.items()}
        shifted2 = {(i - hole[0], j - hole[1]): k for (i, j), k in second.items()}
        return shifted1, shifted2
    if two and second:
        holes2 = holes_of(second)
        hole = pick(second, holes2)
        if hole is not None:  # the grid was grown on the second level: swap the levels
            new1 = {(i - hole[0], j - hole[1]): k for (i, j), k in second.items()}
            new2 = {(i - hole[0] - 1, j - hole[1] - 1): k for (i, j), k in first.items()}
            return new1, new2
        holes1 = holes1 + holes2
    if not holes1:
        raise TomoreconError(f"camera {camera_name!r}: no hole in the grid of {len(first)} "
                             f"matched dots could be the missing fiducial; is it in view?")
    raise TomoreconError(f"camera {camera_name!r}: {len(holes1)} holes in the grid of "
                         f"{len(first)} matched dots could each be the missing fiducial "
                         f"(dots missing or not detected); is the whole plate in view?")


def find_target_points(image: np.ndarray, target: CalibrationTarget, view: int = 0, *,
                       camera_name: str = "camera", up: Sequence[float] = (0.0, -1.0),
                       mirrored: bool = False, tolerance: float = 0.3,
                       **detect_options) -> TargetMatch:
    """:func:`detect_dots` then :func:`match_target`: one image's correspondences.

    ``detect_options`` go to :func:`detect_dots`; the rest to :func:`match_target`.
    """
    dots = detect_dots(image, **detect_options)
    return match_target(dots, target, view, camera_name=camera_name, up=up, mirrored=mirrored,
                        tolerance=tolerance)
