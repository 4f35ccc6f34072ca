"""Weight matrices of camera rigs: pixels x voxels, the standard TomoPIV weighting.

Elsinga et al. (2006, doi:10.1007/s00348-006-0212-z) weight voxel j in pixel i
by the overlap of the pixel's line of sight with the voxel; tomorecon
linearises the voxel's projection instead, as follows.

Footprint model
---------------
Voxel j contributes to pixel i of camera c the fraction of the voxel that the
camera images onto that pixel. The projection of the voxel's cube is
linearised at its centre, ``(u, v) ~ (u_j, v_j) + J xi`` for offsets xi in
``[-s/2, s/2]^3`` (J, 2 x 3, by central differences through
``cv2.projectPoints``, lens distortion included). Along each image axis the
projected cube is then a sum of three uniform variables; tomorecon replaces
that marginal by one with the same mean and variance ``s^2 |J_row|^2 / 12``:

* ``footprint="box"`` (default): uniform over a width ``s |J_row|``; the
  weight is the product of the two axes' overlaps of that interval with the
  pixel, divided by the widths;
* ``footprint="gaussian"``: a Gaussian with that variance, integrated over the
  pixel (``erf``), truncated at 3 sigma and renormalised.

Each voxel's weights in one camera sum to one when its footprint lies inside
the image, so a voxel of intensity E adds E to every camera's image total,
as a rendered particle does (:mod:`tomorecon.synthesis.render`).

The matrix is built in chunks of voxels, all numpy, holding only the
nonzeros: memory is proportional to ``nnz``. Each footprint is clipped to the
image before its weights are computed, and weights are computed in batches
of a bounded number of entries, so a footprint of hundreds of pixels (a
camera far too close, a magnification far too high) costs its nonzeros
inside the image, not its whole extent. The nonzeros are estimated from a
sample of voxels before anything is built (:func:`weight_matrix_memory`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.special import erf

from tomorecon.camera.rig import CameraRig
from tomorecon.core.checks import check_int
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.core.projector import StoredProjector
from tomorecon.geometry.volume import VoxelGrid, rays_hit, region_contains

Footprint = Literal["box", "gaussian"]


@dataclass(frozen=True, eq=False, repr=False)
class ImagingSystem(StoredProjector):
    """A camera rig looking at a voxel grid: ``b = W x``.

    Attributes
    ----------
    A : scipy.sparse.csr_array, shape (n_rays, n_cells)
        The weight matrix W over the active pixels (rows) and active voxels
        (columns). Named ``A`` like a lattice geometry's matrix, so solvers,
        reduction and Monte Carlo take either.
    rig : CameraRig
    grid : VoxelGrid
    ray_camera, ray_pixel : ndarray of int, shape (n_rays,)
        Camera of each row, and its flat pixel index in that camera's image.
    voxel_index : ndarray of int, shape (n_cells,)
        Flat grid index of each column.
    image_shapes : tuple of (int, int)
        ``(height, width)`` per camera.
    footprint : str
    build_seconds : float
    """

    A: sp.csr_array
    rig: CameraRig
    grid: VoxelGrid
    ray_camera: np.ndarray
    ray_pixel: np.ndarray
    voxel_index: np.ndarray
    image_shapes: tuple[tuple[int, int], ...]
    footprint: str
    build_seconds: float = 0.0
    info: dict = field(default_factory=dict)

    def measurements(self, images) -> np.ndarray:
        """The measurement vector b from one image per camera (active pixels only)."""
        imgs = list(images)
        if len(imgs) != self.n_cameras:
            raise TomoreconError(f"images must hold one image per camera ({self.n_cameras}), "
                                 f"got {len(imgs)}")
        b = np.empty(self.n_rays)
        for c, (img, shape) in enumerate(zip(imgs, self.image_shapes, strict=True)):
            arr = np.asarray(img, dtype=np.float64)
            if arr.shape != shape:
                raise TomoreconError(f"images[{c}] must have shape {shape}, got {arr.shape}")
            rows = self.ray_camera == c
            b[rows] = arr.ravel()[self.ray_pixel[rows]]
        return b

    def images(self, b: np.ndarray) -> list[np.ndarray]:
        """Full camera images from a measurement vector (zero on masked pixels)."""
        arr = np.asarray(b, dtype=np.float64)
        if arr.shape != (self.n_rays,):
            raise TomoreconError(f"b must be a vector of length {self.n_rays}, got {arr.shape}")
        out = []
        for c, shape in enumerate(self.image_shapes):
            img = np.zeros(shape[0] * shape[1])
            rows = self.ray_camera == c
            img[self.ray_pixel[rows]] = arr[rows]
            out.append(img.reshape(shape))
        return out

    def volume(self, x: np.ndarray) -> np.ndarray:
        """The voxel grid array, shape ``grid.shape``, from a column vector (0 off the mask)."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape != (self.n_cells,):
            raise TomoreconError(f"x must be a vector of length {self.n_cells}, got {arr.shape}")
        vol = np.zeros(self.grid.n_voxels)
        vol[self.voxel_index] = arr
        return vol.reshape(self.grid.shape)

    def columns(self, volume: np.ndarray) -> np.ndarray:
        """The column vector of a voxel grid array (the inverse of :meth:`volume`)."""
        vol = np.asarray(volume, dtype=np.float64)
        if vol.shape != self.grid.shape:
            raise TomoreconError(f"volume must have shape {self.grid.shape}, got {vol.shape}")
        return vol.ravel()[self.voxel_index].copy()

    def __repr__(self) -> str:
        grid = "x".join(str(v) for v in self.grid.shape)
        return (f"ImagingSystem({self.n_cameras} cameras, grid {grid} of {self.grid.voxel_size:g} "
                f"mm: {self.n_rays:,} rays x {self.n_cells:,} voxels, {self.nnz:,} nonzeros, "
                f"{self.footprint} footprint)")

    def summary(self) -> dict:
        return {
            "n_cameras": self.n_cameras, "n_rays": self.n_rays, "n_cells": self.n_cells,
            "nnz": self.nnz, "image_shapes": [list(s) for s in self.image_shapes],
            "grid_shape": list(self.grid.shape), "voxel_size_mm": self.grid.voxel_size,
            "footprint": self.footprint, "build_seconds": self.build_seconds,
            "matrix_megabytes": (self.A.data.nbytes + self.A.indices.nbytes
                                 + self.A.indptr.nbytes) / 1e6,
        }


# Weight entries (voxels x window rows x window columns) computed at once: bounds the
# temporaries (about 40 bytes an entry, 170 MB) whatever the footprint size.
_BATCH_ENTRIES = 1 << 22
# Peak memory per nonzero of the build: the (row, column, value) parts, their
# concatenation, the row renumbering and the COO -> CSR conversion. Measured with
# tracemalloc 76 bytes per nonzero (benchmark4: 10^7 nonzeros), 82 (inline3), 150 for
# tiny (2.3e5 nonzeros, where the per-chunk temporaries weigh in; counted separately).
_BUILD_PER_NNZ = 80
_KEPT_PER_NNZ = 17  # the CSR matrix (8 + 4 or 8 bytes an entry) and its row bookkeeping


def _footprint_bounds(center: np.ndarray, sd: np.ndarray,
                      footprint: str) -> tuple[np.ndarray, np.ndarray]:
    """Interval ``[lo, hi]`` of a footprint along one image axis, pixels."""
    # box: a uniform of width 2 half has variance sd^2; gaussian: cut at 3 sigma
    half = np.maximum((np.sqrt(3.0) if footprint == "box" else 3.0) * sd, 1e-9)
    return center - half, center + half


def _pixel_range(lo: np.ndarray, hi: np.ndarray,
                 size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First and last pixel in ``[0, size)`` overlapping ``[lo, hi]``, and whether there is one.

    Pixel p covers ``[p - 1/2, p + 1/2]``; a footprint far outside the image
    (or a huge one) gives clipped ranges, never huge windows.
    """
    first = np.floor(lo + 0.5)
    last = np.ceil(hi - 0.5)
    seen = (last >= 0) & (first <= size - 1) & (last >= first)
    return (np.clip(first, 0, size - 1).astype(np.int64),
            np.clip(last, 0, size - 1).astype(np.int64), seen)


def _axis_weights(center: np.ndarray, sd: np.ndarray, footprint: str, first: np.ndarray,
                  window: int) -> np.ndarray:
    """Per-axis weights of a footprint over pixels ``first .. first + window - 1``, (k, window).

    Normalised by the footprint's whole integral (the telescoped sum of all its
    pixel overlaps), so the pixels cut off by the image edge simply drop out.
    """
    lo, hi = _footprint_bounds(center, sd, footprint)
    p = first[:, None] + np.arange(window)[None, :]
    a, b = p - 0.5, p + 0.5
    if footprint == "box":
        w = np.clip(np.minimum(b, hi[:, None]) - np.maximum(a, lo[:, None]), 0.0, None)
        total = hi - lo
    else:
        s = np.maximum(sd, 1e-9) * np.sqrt(2.0)
        c = center[:, None]
        w = 0.5 * (erf((np.minimum(b, hi[:, None]) - c) / s[:, None])
                   - erf((np.maximum(a, lo[:, None]) - c) / s[:, None]))
        w = np.clip(w, 0.0, None)
        total = 0.5 * (erf((hi - center) / s) - erf((lo - center) / s))
    return w / total[:, None]


def _footprints(cam, X: np.ndarray, s: float, footprint: str):
    """Projected centres and per-axis footprint spreads of voxels at ``X``, for one camera."""
    k = X.shape[0]
    pts = np.concatenate([X] + [X + d for d in
                                (np.eye(3) * s / 2).tolist() + (-np.eye(3) * s / 2).tolist()])
    uv = cam.project(pts).reshape(7, k, 2)
    center = uv[0]
    J = (uv[1:4] - uv[4:7]) / s  # (3, k, 2): d(u, v)/d(x, y, z)
    sd = s * np.sqrt((J**2).sum(axis=0) / 12.0)  # (k, 2)
    ok = np.all(np.isfinite(center), axis=1) & np.all(np.isfinite(sd), axis=1)
    return center, sd, ok


def _visible_ranges(cam, X: np.ndarray, s: float, footprint: str):
    """Voxels (indices into X) whose footprint meets camera ``cam``'s image, with their
    centres, spreads and clipped pixel ranges ``(first_u, last_u, first_v, last_v)``."""
    center, sd, ok = _footprints(cam, X, s, footprint)
    sel = np.flatnonzero(ok)
    center, sd = center[sel], sd[sel]
    fu, lu, su = _pixel_range(*_footprint_bounds(center[:, 0], sd[:, 0], footprint), cam.width)
    fv, lv, sv = _pixel_range(*_footprint_bounds(center[:, 1], sd[:, 1], footprint),
                              cam.height)
    keep = su & sv
    return sel[keep], center[keep], sd[keep], (fu[keep], lu[keep], fv[keep], lv[keep])


def weight_matrix_memory(rig: CameraRig, grid: VoxelGrid, *, footprint: Footprint = "box",
                         chunk: int = 1 << 15, n_samples: int = 4096) -> tuple[float, float]:
    """Estimated nonzeros and peak memory (bytes) of :func:`weight_matrix`, building nothing.

    A regular sample of up to ``n_samples`` voxels (evenly spaced flat indices,
    first and last included) is projected into every camera; each voxel's
    nonzeros are the pixels its footprint overlaps inside the image, and the
    sample's mean, times the voxels inside the region, gives the nonzeros
    (within 2 % of the built matrices of ``data_synth/*.toml``).
    The peak adds the build's cost per nonzero (measured), the per-pixel and
    per-voxel bookkeeping, and the bounded per-batch temporaries.

    Returns
    -------
    (float, float)
        ``(nnz, bytes)``.
    """
    n_vox = grid.n_voxels
    n_s = int(min(n_vox, n_samples))
    idx = np.unique(np.linspace(0, n_vox - 1, n_s).round().astype(np.int64))
    fraction = 1.0
    if grid.region is not None:
        inside = region_contains(grid.region, grid.centers(idx))
        fraction = float(inside.mean())
        idx = idx[inside] if inside.any() else idx
    X = grid.centers(idx)
    nnz_per_voxel, window = 0.0, 1
    for cam in rig:
        _, _, _, (fu, lu, fv, lv) = _visible_ranges(cam, X, grid.voxel_size, footprint)
        nu, nv = lu - fu + 1, lv - fv + 1
        nnz_per_voxel += float((nu * nv).sum()) / idx.size
        if nu.size:
            window = max(window, int(nu.max()) * int(nv.max()))
    n_active = fraction * n_vox
    nnz = nnz_per_voxel * n_active
    n_pix = float(sum(cam.n_pixels for cam in rig))
    per_voxel = 9.0 + 8.0  # mask, active index; the column map of the result
    n_chunk = min(chunk, n_active)
    # per chunk: 7 projected points per voxel (with their camera coordinates), and one
    # batch of weight entries (the weights, pixel indices, masks and selections)
    per_chunk = n_chunk * 7 * 3 * 8 * 3 + 48.0 * min(_BATCH_ENTRIES, n_chunk * window)
    nbytes = float(_BUILD_PER_NNZ) * nnz + 17.0 * n_pix + per_voxel * n_vox + per_chunk
    return nnz, nbytes


def weight_matrix(rig: CameraRig, grid: VoxelGrid, *, footprint: Footprint = "box",
                  chunk: int = 1 << 15, mask_pixels: bool = True,
                  progress: Callable[[int, int], None] | None = None,
                  max_memory: int | None = None) -> ImagingSystem:
    """Build the weight matrix of a rig for a voxel grid.

    Parameters
    ----------
    rig : CameraRig
    grid : VoxelGrid
        Voxels outside ``grid.region`` are left out.
    footprint : {"box", "gaussian"}
        See the module docstring.
    chunk : int
        Voxels per vectorised chunk (memory of the temporaries).
    mask_pixels : bool
        Leave out pixels whose lines of sight miss the region (ray casting)
        and pixels no voxel reaches.
    progress : callable, optional
        ``progress(done, total)`` in voxels, after every chunk.
    max_memory : int, optional
        Bytes the build may take, estimated first from a sample of voxels
        (:func:`weight_matrix_memory`); default the machine's memory.

    Returns
    -------
    ImagingSystem

    Raises
    ------
    TomoreconError
        If a camera sees none of the volume (naming it), for bad parameters, or
        when the estimate exceeds ``max_memory``.
    """
    t0 = time.perf_counter()
    if footprint not in ("box", "gaussian"):
        raise TomoreconError(f"footprint must be 'box' or 'gaussian', got {footprint!r}")
    chunk = check_int("chunk", chunk, minimum=1)
    nnz_estimate, nbytes = weight_matrix_memory(rig, grid, footprint=footprint, chunk=chunk)
    check_memory(nbytes, f"the weight matrix of {len(rig)} cameras x "
                         f"{' x '.join(map(str, grid.shape))} voxels", max_memory,
                 detail=f"about {format_count(nnz_estimate)} nonzeros")
    active = np.flatnonzero(grid.mask())
    if active.size == 0:
        raise TomoreconError("region: no voxel centre lies inside the region")
    s = grid.voxel_size
    shapes = tuple(cam.shape for cam in rig)
    offsets = np.concatenate([[0], np.cumsum([cam.n_pixels for cam in rig])])
    rows_parts, cols_parts, vals_parts = [], [], []
    window = 0
    for start in range(0, active.size, chunk):
        X = grid.centers(active[start:start + chunk])
        for c, cam in enumerate(rig):
            sel, center, sd, (fu, lu, fv, lv) = _visible_ranges(cam, X, s, footprint)
            if sel.size == 0:
                continue
            nu, nv = lu - fu + 1, lv - fv + 1
            window = max(window, int(nu.max()), int(nv.max()))
            batch = max(1, _BATCH_ENTRIES // int(nu.max() * nv.max()))
            for b0 in range(0, sel.size, batch):
                b = slice(b0, b0 + batch)
                wn_u, wn_v = int(nu[b].max()), int(nv[b].max())
                wu = _axis_weights(center[b, 0], sd[b, 0], footprint, fu[b], wn_u)
                wv = _axis_weights(center[b, 1], sd[b, 1], footprint, fv[b], wn_v)
                w = wu[:, None, :] * wv[:, :, None]  # (k, v, u)
                pu = fu[b, None, None] + np.arange(wn_u)[None, None, :]
                pv = fv[b, None, None] + np.arange(wn_v)[None, :, None]
                inside = (w > 0) & (pu < cam.width) & (pv < cam.height)
                cols = np.broadcast_to(sel[b, None, None] + start, w.shape)
                rows_parts.append(offsets[c] + (pv * cam.width + pu)[inside])
                cols_parts.append(cols[inside])
                vals_parts.append(w[inside])
        if progress is not None:
            progress(min(start + chunk, active.size), active.size)
    rows = np.concatenate(rows_parts) if rows_parts else np.zeros(0, np.int64)
    cols = np.concatenate(cols_parts) if cols_parts else np.zeros(0, np.int64)
    vals = np.concatenate(vals_parts) if vals_parts else np.zeros(0)
    del rows_parts, cols_parts, vals_parts

    # pixels: reached by some voxel and (optionally) looking through the region
    used = np.zeros(offsets[-1], bool)
    used[rows] = True
    if mask_pixels:
        mesh = grid.region_mesh()
        for c, cam in enumerate(rig):
            pix = np.flatnonzero(used[offsets[c]:offsets[c + 1]])
            if pix.size == 0:
                continue
            v, u = np.divmod(pix, cam.width)
            o, d = cam.back_project(np.column_stack([u, v]).astype(float))
            used[offsets[c] + pix[~rays_hit(mesh, o, d)]] = False
    for c, cam in enumerate(rig):
        if not used[offsets[c]:offsets[c + 1]].any():
            raise TomoreconError(f"camera {cam.name!r} (camera {c}) sees none of the measurement "
                                 f"volume")
    keep_rows = np.flatnonzero(used)
    row_map = np.full(offsets[-1], -1, np.int64)
    row_map[keep_rows] = np.arange(keep_rows.size)
    r = row_map[rows]
    sel = r >= 0
    W = sp.csr_array(sp.coo_array((vals[sel], (r[sel], cols[sel])),
                                  shape=(keep_rows.size, active.size)))
    W.sum_duplicates()
    ray_camera = np.searchsorted(offsets, keep_rows, side="right") - 1
    ray_pixel = keep_rows - offsets[ray_camera]
    return ImagingSystem(W, rig, grid, ray_camera, ray_pixel, active, shapes, footprint,
                         time.perf_counter() - t0, {"window": window})
