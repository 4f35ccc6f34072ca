"""Window deformation: volumes resampled along a predictor field, block by block.

The predictor is given on the grid of window centres; every voxel's displacement is
its trilinear interpolation (extrapolated linearly beyond the outer centres), and
the deformed volumes are float32 arrays the caller owns. The work runs over blocks
of whole planes along axis 0 (rows of one plane when a plane is too large), each
block's temporaries bounded by a byte count, on ``workers`` threads (scipy's
spline sampling releases the GIL). Every voxel's value is computed on its own, so
neither the block size nor the thread count changes a bit of the result.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy import ndimage

# Spline order used to sample the deformed volumes (cubic B-spline, prefiltered once).
_DEFORM_ORDER = 3

# Bytes per voxel of a block: the half displacement and the sample coordinates (3
# float64 each, 48 bytes) and two float64 planes while a component is interpolated
# (16 bytes, freed before the coordinates are allocated; counted for margin).
_VOXEL_BYTES = 64

# The blocks in flight are also kept within this many bytes together even when the
# budget allows more: the sampling costs the same per voxel in blocks of any size
# beyond a few thousand voxels, so larger blocks would only take memory.
_BLOCK_TARGET = 32 << 20


def _axis_weights(n_vox: int, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation along one axis: for every voxel the two centre indices and
    the weight of the second, extrapolating linearly beyond the end centres (a single
    centre gives a constant)."""
    m = centres.size
    if m == 1:
        zero = np.zeros(n_vox, dtype=np.intp)
        return zero, zero, np.zeros(n_vox)
    step = centres[1] - centres[0]
    g = (np.arange(n_vox) - centres[0]) / step
    lo = np.clip(np.floor(g).astype(np.intp), 0, m - 2)
    return lo, lo + 1, g - lo


def _block_bytes(shape: tuple[int, int, int], grid_shape: tuple[int, int, int]) -> float:
    """Bytes per voxel of a block, including the predictor interpolated along axes 0
    and 1 (3 float64 per point of a ``rows x grid_shape[2]`` array; it and the two
    products that make it)."""
    return _VOXEL_BYTES + 72.0 * grid_shape[2] / shape[2]


def _blocks(shape: tuple[int, int, int], voxels: int) -> list[tuple[int, int, int, int]]:
    """Blocks ``(s0, s1, r0, r1)``: planes s0..s1 of axis 0, rows r0..r1 of axis 1, of
    at most ``voxels`` voxels each (at least one row of axis 2)."""
    n0, n1, n2 = shape
    plane = n1 * n2
    if voxels >= plane:
        thick = min(n0, voxels // plane)
        return [(s, min(n0, s + thick), 0, n1) for s in range(0, n0, thick)]
    rows = max(1, voxels // n2)
    return [(s, s + 1, r, min(n1, r + rows)) for s in range(n0) for r in range(0, n1, rows)]


def _block_plan(shape: tuple[int, int, int], grid_shape: tuple[int, int, int], budget: int,
                workers: int) -> list[tuple[int, int, int, int]]:
    """The blocks of :func:`_deform`: ``workers`` of them in flight take at most about
    ``min(budget, 32 MiB)`` bytes together, and with several workers there are at least
    two blocks per worker (so that they share the work evenly)."""
    workers = max(1, workers)
    voxels = int(min(budget, _BLOCK_TARGET) / (_block_bytes(shape, grid_shape) * workers))
    if workers > 1:
        voxels = min(voxels, -(-int(np.prod(shape)) // (2 * workers)))
    return _blocks(shape, max(1, voxels))


def _deform(coef_a: np.ndarray, coef_b: np.ndarray, field: np.ndarray,
            centres: list[np.ndarray], out_a: np.ndarray, out_b: np.ndarray, *,
            budget: int, order: int = _DEFORM_ORDER, workers: int = 1,
            advance: Callable[[], object] | None = None) -> None:
    """Sample vol_a at p - s(p)/2 into ``out_a`` and vol_b at p + s(p)/2 into ``out_b``.

    ``coef_a``, ``coef_b`` are the spline coefficients of the volumes (the volumes
    themselves for ``order`` 1); ``s`` is the trilinear interpolation of ``field``
    (nx, ny, nz, 3) between the window centres, extrapolated linearly beyond the
    outer centres (which lie half a window inside the volume edge): holding it
    constant there would leave the outer half of every edge window undeformed in a
    velocity gradient. The blocks in flight (``workers`` of them) take at most about
    ``min(budget, 32 MiB)`` bytes together; ``advance()`` is called (in the calling
    thread) after each block.
    """
    shape = coef_a.shape
    weights = [_axis_weights(n, c) for n, c in zip(shape, centres, strict=True)]
    blocks = _block_plan(shape, field.shape[:3], budget, workers)
    field = np.asarray(field, dtype=np.float64)

    def run(block: tuple[int, int, int, int]) -> None:
        s0, s1, r0, r1 = block
        lo0, hi0, f0 = (x[s0:s1] for x in weights[0])
        lo1, hi1, f1 = (x[r0:r1] for x in weights[1])
        lo2, hi2, f2 = weights[2]
        f0 = f0[:, None, None, None]
        part = field[lo0] * (1.0 - f0) + field[hi0] * f0  # (t, g1, g2, 3)
        f1 = f1[None, :, None, None]
        part = part[:, lo1] * (1.0 - f1) + part[:, hi1] * f1  # (t, r, g2, 3)
        half = np.empty((3, s1 - s0, r1 - r0, shape[2]))
        for d in range(3):
            comp = part[:, :, :, d]
            np.multiply(comp[:, :, lo2], 1.0 - f2, out=half[d])
            half[d] += comp[:, :, hi2] * f2
        del part
        half *= 0.5
        index = (np.arange(s0, s1)[:, None, None], np.arange(r0, r1)[None, :, None],
                 np.arange(shape[2])[None, None, :])
        coords = np.empty_like(half)
        for coef, out, sign in ((coef_a, out_a, -1.0), (coef_b, out_b, 1.0)):
            for d in range(3):
                if sign < 0:
                    np.subtract(index[d], half[d], out=coords[d])
                else:
                    np.add(index[d], half[d], out=coords[d])
            ndimage.map_coordinates(coef, coords, output=out[s0:s1, r0:r1], order=order,
                                    mode="nearest", prefilter=False)

    advance = advance or (lambda: None)
    if workers > 1 and len(blocks) > 1:
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for _ in pool.map(run, blocks):
                advance()
    else:
        for block in blocks:
            run(block)
            advance()


def _prefilter(vols: list[np.ndarray], owned: list[bool], order: int,
               workers: int = 1) -> list[np.ndarray]:
    """Cubic B-spline coefficients of float32 volumes (the volumes for ``order`` 1).

    A volume this module's caller owns (``owned``) is filtered in place; any other
    gets a new float32 array. One thread per volume when ``workers`` > 1.
    """
    if order <= 1:
        return list(vols)

    def one(k: int) -> np.ndarray:
        out = vols[k] if owned[k] else np.float32
        return ndimage.spline_filter(vols[k], order=order, output=out, mode="nearest")

    if workers > 1:
        with ThreadPoolExecutor(max_workers=min(workers, len(vols))) as pool:
            return list(pool.map(one, range(len(vols))))
    return [one(k) for k in range(len(vols))]
