"""The reduced system straight from the images: active voxels and rays, no matrix.

A pixel that measured zero proves empty every voxel whose footprint reaches it
(Proposition 2.2 of Petra, Schnörr and Schröder 2013; the multiplicative line
of sight, MLOS, of Atkinson and Soria 2009). So the reduced system's columns,
``C_b``, and rows, ``R_b``, follow from the images and the camera model alone:

* ``R_b``: the pixels above the zero threshold that are rows of the weight
  matrix (their line of sight meets the measurement region and some voxel's
  footprint reaches them);
* ``C_b``: the voxels inside the region whose footprints reach no pixel that
  measured zero and some pixel that measured something.

:func:`find_active_set` computes both slab by slab with compiled kernels
(:mod:`tomorecon.projection.kernels`): every voxel centre and footprint is
projected, and two integral images per camera (of the zero and of the lit
pixels) answer "does this footprint touch one?" in four lookups. Memory is
proportional to the images and the active set, never to the voxels; the
answer equals ``reduce_system(weight_matrix(rig, grid), b, tol)``'s rows and
columns exactly (``tests/projection/test_active.py``).

References
----------
.. [1] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to experimental
   fluid dynamics", Fundam. Inform. 125, 285-312 (2013), doi:10.3233/FI-2013-865
.. [2] C. Atkinson, J. Soria, "An efficient simultaneous reconstruction
   technique for tomographic particle image velocimetry", Exp. Fluids 47,
   553-568 (2009), doi:10.1007/s00348-009-0728-0
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core import progress
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory, format_count
from tomorecon.geometry.volume import VoxelGrid, rays_hit, region_contains

__all__ = ["ActiveSet", "active_set_memory", "find_active_set"]

#: Voxels per slab of the active-set pass (bounds its per-voxel temporaries).
SLAB_VOXELS = 1 << 24


@dataclass(frozen=True, eq=False, repr=False)
class ActiveSet(CompactRepr):
    """The rows and columns of the reduced system of one set of camera images.

    Attributes
    ----------
    rig : CameraRig
    grid : VoxelGrid
    footprint : str
        ``"box"`` or ``"gaussian"`` (:mod:`tomorecon.projection.weights`).
    cols : ndarray of int64, shape (n_red,)
        ``C_b``: flat grid indices of the active voxels, ascending.
    ray_camera, ray_pixel : ndarray of int64, shape (m_red,)
        ``R_b``: camera and flat pixel index of every active ray, camera by
        camera, pixels ascending.
    b : ndarray of float64, shape (m_red,)
        The measurements on ``R_b``.
    row_offsets : ndarray of int64, shape (C + 1,)
        Camera ``c``'s rays are ``row_offsets[c]:row_offsets[c + 1]``.
    rowid : tuple of ndarray of int32
        Per camera, one entry per pixel: its index among the camera's active
        rays, or -1.
    zero_threshold : float
    n_region : int
        Voxels inside the region (the full system's columns).
    n_rows_full : int
        Pixels that are rows of the full weight matrix.
    seconds : float
    """

    rig: CameraRig
    grid: VoxelGrid
    footprint: str
    cols: np.ndarray
    ray_camera: np.ndarray
    ray_pixel: np.ndarray
    b: np.ndarray
    row_offsets: np.ndarray
    rowid: tuple
    zero_threshold: float
    n_region: int
    n_rows_full: int
    seconds: float
    info: dict = field(default_factory=dict)

    @property
    def n_red(self) -> int:
        return int(self.cols.shape[0])

    @property
    def m_red(self) -> int:
        return int(self.ray_camera.shape[0])

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]:
        return tuple(cam.shape for cam in self.rig)

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("grid", shape_text(self.grid.shape)), ("cameras", str(len(self.rig))),
                ("m_red", f"{self.m_red:,} of {self.n_rows_full:,}"),
                ("n_red", f"{self.n_red:,} of {self.n_region:,}"),
                ("zero_threshold", short_value(self.zero_threshold)),
                ("seconds", short_value(self.seconds))]

    def summary(self) -> dict:
        return {"m_red": self.m_red, "n_red": self.n_red, "n_rows_full": self.n_rows_full,
                "n_region": self.n_region, "fraction_active": self.n_red / max(self.n_region, 1),
                "zero_threshold": self.zero_threshold, "footprint": self.footprint,
                "seconds": self.seconds, **self.info}


def _padded_integral(mask: np.ndarray, height: int, width: int) -> np.ndarray:
    out = np.zeros((height + 1, width + 1), dtype=np.int32)
    out[1:mask.shape[0] + 1, 1:mask.shape[1] + 1] = np.cumsum(
        np.cumsum(mask, axis=0, dtype=np.int32), axis=1, dtype=np.int32)
    # pixels beyond a smaller camera's image: the last row/column repeated (none there)
    out[mask.shape[0] + 1:, :] = out[mask.shape[0], :]
    out[:, mask.shape[1] + 1:] = out[:, mask.shape[1]][:, None]
    return out


def _sight_lines_hit(cam, mesh) -> np.ndarray:
    """Per pixel (flat, row-major), whether its line of sight meets the region."""
    v, u = np.divmod(np.arange(cam.n_pixels), cam.width)
    out = np.empty(cam.n_pixels, bool)
    step = 1 << 18
    for s in range(0, cam.n_pixels, step):
        sl = slice(s, s + step)
        o, d = cam.back_project(np.column_stack([u[sl], v[sl]]).astype(float))
        out[sl] = rays_hit(mesh, o, d)
    return out


def _shell(shape: tuple[int, int, int]) -> np.ndarray:
    """Flat indices of the grid's outer shell of voxels (its six faces), ascending."""
    nx, ny, nz = shape
    ix, iy, iz = np.arange(nx), np.arange(ny), np.arange(nz)
    parts = []
    for a in sorted({0, nx - 1}):  # the two x faces, whole
        parts.append(((a * ny + iy[:, None]) * nz + iz[None, :]).ravel())
    inner_x = ix[1:-1]
    for b in sorted({0, ny - 1}):  # the y faces between them
        parts.append(((inner_x[:, None] * ny + b) * nz + iz[None, :]).ravel())
    inner_y = iy[1:-1]
    for c in sorted({0, nz - 1}):  # the z faces between those
        parts.append(((inner_x[:, None] * ny + inner_y[None, :]) * nz + c).ravel())
    return np.unique(np.concatenate(parts)).astype(np.int64)


def active_set_memory(rig: CameraRig, grid: VoxelGrid, slab_voxels: int = SLAB_VOXELS) -> float:
    """Peak memory, bytes, of :func:`find_active_set` before its output: images and slabs.

    Per camera pixel: the image, two masks, two integral images and the
    per-part footprint counts (:data:`~tomorecon.projection.kernels.N_PARTS`
    int32 images) and the line-of-sight test's temporaries; per slab voxel,
    the answer and the region mask. The active voxels' indices (8 bytes each)
    come on top, :func:`find_active_set` checks them as they grow.
    """
    n_parts = 8
    h = max(cam.height for cam in rig) + 1
    w = max(cam.width for cam in rig) + 1
    per_camera_pad = float(h * w)
    n_pix = float(sum(cam.n_pixels for cam in rig))
    slab = float(min(grid.n_voxels, slab_voxels))
    sight_chunk = float(min(1 << 18, max(cam.n_pixels for cam in rig)))
    return (len(rig) * per_camera_pad * (4 * (3 + n_parts) + 1) + n_pix * (8 + 8 + 3 + 4)
            + sight_chunk * 160.0 + slab * (1 + 1 + 8))


def find_active_set(rig: CameraRig, grid: VoxelGrid, images, zero_threshold: float, *,
                    footprint: str = "box", slab_voxels: int = SLAB_VOXELS,
                    max_memory: int | None = None) -> ActiveSet:
    """The active voxels and rays of a set of camera images, without any matrix.

    Parameters
    ----------
    rig : CameraRig
    grid : VoxelGrid
        Voxels outside ``grid.region`` are never active.
    images : sequence of ndarray
        One image per camera, background-subtracted (counts above the
        background, as :func:`tomorecon.preprocess.preprocess` gives).
    zero_threshold : float
        Pixels at or below it measured zero.
    footprint : {"box", "gaussian"}
    slab_voxels : int
        Voxels per slab of the pass (memory of its temporaries).
    max_memory : int, optional
        Bytes the pass may take (default the machine's memory).

    Returns
    -------
    ActiveSet

    Raises
    ------
    TomoreconError
        For images of the wrong number or shape, a bad threshold or footprint, a
        camera that sees none of the volume, or an estimate above ``max_memory``.
    """
    from tomorecon.projection import kernels as K

    t0 = time.perf_counter()
    if footprint not in ("box", "gaussian"):
        raise TomoreconError(f"footprint must be 'box' or 'gaussian', got {footprint!r}")
    zt = check_float("zero_threshold", zero_threshold, minimum=0.0)
    slab_voxels = check_int("slab_voxels", slab_voxels, minimum=1)
    imgs = list(images)
    if len(imgs) != len(rig):
        raise TomoreconError(f"images must hold one image per camera ({len(rig)}), "
                             f"got {len(imgs)}")
    for c, (img, cam) in enumerate(zip(imgs, rig, strict=True)):
        if np.shape(img) != cam.shape:
            raise TomoreconError(f"images[{c}] must have shape {cam.shape}, got "
                                 f"{np.shape(img)}")
    check_memory(active_set_memory(rig, grid, slab_voxels),
                 f"the active set of {len(rig)} cameras x "
                 f"{' x '.join(map(str, grid.shape))} voxels", max_memory)
    kind = K.BOX if footprint == "box" else K.GAUSSIAN
    params, sizes = K.camera_table(rig)
    hmax = max(cam.height for cam in rig)
    wmax = max(cam.width for cam in rig)
    mesh = grid.region_mesh()
    n_cam = len(rig)
    zero_int = np.empty((n_cam, hmax + 1, wmax + 1), np.int32)
    lit_int = np.empty_like(zero_int)
    lit_masks, hits = [], []
    for c, (img, cam) in enumerate(zip(imgs, rig, strict=True)):
        arr = np.asarray(img, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise TomoreconError(f"images[{c}] must be finite (no NaN or inf)")
        hit = _sight_lines_hit(cam, mesh).reshape(cam.shape)
        lit = arr > zt
        zero_int[c] = _padded_integral(~lit & hit, hmax, wmax)
        lit_int[c] = _padded_integral(lit & hit, hmax, wmax)
        lit_masks.append(lit & hit)
        hits.append(hit)
    used = np.zeros((K.N_PARTS, n_cam, hmax + 1, wmax + 1), np.int32)
    nx, ny, nz = grid.shape
    plane = ny * nz
    planes = max(1, slab_voxels // plane)
    origin = np.asarray(grid.origin, dtype=np.float64)
    shape = np.array(grid.shape, dtype=np.int64)
    culled = grid.region is None
    if culled:
        # the box's outer shell first: its footprints cover the image of the box, so
        # the pass below counts other footprints only where they might reach further
        half = np.zeros((K.N_PARTS, n_cam, 2))
        K.mark_rects(params, sizes, origin, float(grid.voxel_size), shape, _shell(grid.shape),
                     kind, used, half)
        reach = 1.25 * half.max(axis=0) + 0.25
        covered = np.cumsum(np.cumsum(used.sum(axis=0, dtype=np.int64), axis=1), axis=2) > 0
        uncovered_int = np.empty_like(zero_int)
        zero_mask = np.zeros((n_cam, hmax, wmax), np.uint8)
        for c, cam in enumerate(rig):
            un = ~covered[c, :cam.height, :cam.width]
            uncovered_int[c] = _padded_integral(un, hmax, wmax)
            zero_mask[c, :cam.height, :cam.width] = ~lit_masks[c] & hits[c]
        del covered
    parts, n_region, n_active = [], 0, 0
    with progress.task("active set", total=nx, unit="plane") as bar:
        for ix0 in range(0, nx, planes):
            ix1 = min(nx, ix0 + planes)
            n_slab = (ix1 - ix0) * plane
            use_region = grid.region is not None
            if use_region:
                idx = np.arange(ix0 * plane, ix1 * plane)
                region = region_contains(grid.region, grid.centers(idx)).astype(np.uint8)
                n_region += int(region.sum())
            else:
                region = np.zeros(1, np.uint8)
                n_region += n_slab
            active = np.empty(n_slab, np.uint8)
            if culled:
                K.active_pass_culled(params, sizes, origin, float(grid.voxel_size), shape,
                                     ix0, ix1, zero_mask, zero_int, lit_int, uncovered_int,
                                     reach, kind, active, used)
            else:
                K.active_pass(params, sizes, origin, float(grid.voxel_size), shape, ix0, ix1,
                              zero_int, lit_int, kind, region, use_region, active, used)
            found = np.flatnonzero(active).astype(np.int64) + ix0 * plane
            n_active += found.size
            check_memory(8.0 * n_active + active_set_memory(rig, grid, slab_voxels),
                         "the active set", max_memory,
                         detail=f"{format_count(n_active)} active voxels so far")
            parts.append(found)
            bar.advance(ix1 - ix0)
    cols = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    counts = used.sum(axis=0, dtype=np.int64)
    del used
    ray_camera, ray_pixel, b, rowid = [], [], [], []
    offsets = [0]
    n_rows_full = 0
    for c, cam in enumerate(rig):
        reached = np.cumsum(np.cumsum(counts[c], axis=0), axis=1)[:cam.height, :cam.width] > 0
        rows_full = reached & hits[c]
        if not rows_full.any():
            raise TomoreconError(f"camera {cam.name!r} (camera {c}) sees none of the "
                                 f"measurement volume")
        n_rows_full += int(rows_full.sum())
        pix = np.flatnonzero((lit_masks[c] & reached).ravel())
        ids = np.full(cam.n_pixels, -1, np.int32)
        ids[pix] = np.arange(pix.size, dtype=np.int32)
        rowid.append(ids)
        ray_camera.append(np.full(pix.size, c, np.int64))
        ray_pixel.append(pix.astype(np.int64))
        b.append(np.asarray(imgs[c], dtype=np.float64).ravel()[pix])
        offsets.append(offsets[-1] + pix.size)
    return ActiveSet(rig, grid, footprint, cols, np.concatenate(ray_camera),
                     np.concatenate(ray_pixel), np.concatenate(b),
                     np.asarray(offsets, np.int64), tuple(rowid), zt, n_region, n_rows_full,
                     time.perf_counter() - t0)
