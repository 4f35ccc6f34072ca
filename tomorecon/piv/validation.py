"""Validation of a displacement field: the normalised median test and outlier replacement."""

from __future__ import annotations

import warnings

import numpy as np

from tomorecon.core.checks import check_float
from tomorecon.core.errors import TomoreconError


def _check_field(field) -> np.ndarray:
    field = np.asarray(field, dtype=np.float64)
    if field.ndim != 4 or field.shape[-1] != 3:
        raise TomoreconError(f"field must have shape (nx, ny, nz, 3), got {field.shape}")
    return field

def _pad_linear(field: np.ndarray) -> np.ndarray:
    """Pad the grid axes by one layer extrapolated from the two layers behind the edge.

    The layer before index 0 is ``3 u[1] - 2 u[2]`` (the line through indices 1 and 2,
    evaluated at -1), likewise at the far end, axis by axis, so a padded value never
    depends on the edge vector it neighbours and the completed 3x3x3 neighbourhood of
    an edge vector is exact for any field linear along each axis. Axes with fewer
    than 3 points are padded with NaN (no neighbour). NaN propagates.
    """
    out = field
    for axis in range(3):
        n = out.shape[axis]
        layers = [np.take(out, [i], axis=axis) for i in (1, 2, n - 2, n - 3)] if n >= 3 else []
        if layers:
            before = 3.0 * layers[0] - 2.0 * layers[1]
            after = 3.0 * layers[2] - 2.0 * layers[3]
        else:
            before = after = np.full_like(np.take(out, [0], axis=axis), np.nan)
        out = np.concatenate([before, out, after], axis=axis)
    return out

def normalized_median_test(field, threshold: float = 2.0, eps: float = 0.1) -> np.ndarray:
    """Flag outliers with the normalised median test.

    Parameters
    ----------
    field : array_like, shape (nx, ny, nz, 3)
        Displacement field, voxels. NaN marks missing vectors, which are flagged and
        left out of their neighbours' statistics.
    threshold : float
        Outlier threshold on the normalised residual, > 0 (2 is customary).
    eps : float
        Acceptable fluctuation level, voxels, >= 0 (about 0.1 voxel).

    Returns
    -------
    ndarray of bool, shape (nx, ny, nz)
        True where any component fails the test.

    Raises
    ------
    TomoreconError
        If ``field`` has the wrong shape or ``threshold`` or ``eps`` is out of range.

    Notes
    -----
    Westerweel & Scarano (2005): per component, with ``u_i`` the valid vectors among
    the 26 neighbours of the 3x3x3 neighbourhood,
    ``r = |u - median(u_i)| / (median(|u_i - median(u_i)|) + eps)``, and the vector is
    an outlier if ``r > threshold``. A vector with no valid neighbour is not tested.

    At the grid edge the missing neighbours are extrapolated linearly from the two
    layers behind the edge (``3 u[1] - 2 u[2]`` before index 0), never from the vector
    under test. With a one-sided neighbourhood instead, the median of a smooth field
    with a gradient sits half a grid step away from the edge vector while the
    neighbours' spread about it can be near zero, so a correct edge vector in a
    gradient of a few tenths of a voxel per grid step is flagged (every edge vector
    of an exact solid-body rotation with 0.7 voxel per step, tried here).

    References
    ----------
    .. [1] J. Westerweel, F. Scarano, "Universal outlier detection for PIV data",
       Exp. Fluids 39, 1096-1100 (2005), doi:10.1007/s00348-005-0016-6
    """
    field = _check_field(field)
    threshold = check_float("threshold", threshold, minimum=0.0, strict=True)
    eps = check_float("eps", eps, minimum=0.0)
    nx, ny, nz = field.shape[:3]
    padded = _pad_linear(field)
    outlier = np.empty((nx, ny, nz), dtype=bool)
    # Planes of the grid at a time: the 26-neighbour stacks (78 values per vector) of
    # a slab stay within about 16 MiB whatever the grid.
    thick = max(1, (16 << 20) // (8 * 78 * max(1, ny * nz)))
    for x0 in range(0, nx, thick):
        x1 = min(nx, x0 + thick)
        nb = _neighbours_of(padded, x0, x1, ny, nz)
        med = _nan_median(nb)
        rmed = _nan_median(np.abs(nb - med[:, :, :, None, :]))
        part = field[x0:x1]
        with np.errstate(invalid="ignore", divide="ignore"):
            r = np.abs(part - med) / (rmed + eps)
        tested = np.isfinite(r)
        outlier[x0:x1] = np.any(tested & (r > threshold), axis=-1)
    return outlier | np.any(~np.isfinite(field), axis=-1)


def _neighbours_of(padded: np.ndarray, x0: int, x1: int, ny: int, nz: int) -> np.ndarray:
    """The 26 neighbours of every vector of grid planes x0..x1, (x1 - x0, ny, nz, 26, c),
    from the field padded by :func:`_pad_linear` (so completed at the grid edge)."""
    views = [padded[1 + x0 + i:1 + x1 + i, 1 + j:1 + j + ny, 1 + k:1 + k + nz]
             for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
             if (i, j, k) != (0, 0, 0)]
    return np.stack(views, axis=3)


def _nan_median(nb: np.ndarray) -> np.ndarray:
    """The median along axis 3 over the non-NaN values (NaN where there is none):
    ``np.nanmedian(nb, axis=3)`` bit for bit, by one sort (the median test on the
    lab grid of 253,028 vectors: 1.0 s instead of 12.5 s)."""
    v = np.where(np.isnan(nb), np.inf, nb)
    v.sort(axis=3)
    count = np.count_nonzero(~np.isnan(nb), axis=3)
    lo = np.maximum(count - 1, 0) // 2
    hi = count // 2
    a = np.take_along_axis(v, lo[:, :, :, None, :], axis=3)[:, :, :, 0, :]
    b = np.take_along_axis(v, np.minimum(hi, nb.shape[3] - 1)[:, :, :, None, :],
                           axis=3)[:, :, :, 0, :]
    with np.errstate(invalid="ignore"):
        med = (a + b) / 2.0
    return np.where(count > 0, med, np.nan)


def replace_outliers(field, mask) -> np.ndarray:
    """Replace flagged vectors by the mean of their valid neighbours.

    Parameters
    ----------
    field : array_like, shape (nx, ny, nz, 3)
        Displacement field, voxels. NaN vectors count as flagged.
    mask : array_like of bool, shape (nx, ny, nz)
        Vectors to replace.

    Returns
    -------
    ndarray, shape (nx, ny, nz, 3)
        A new field. Flagged vectors with valid neighbours in their 3x3x3
        neighbourhood take those neighbours' mean; the replaced vectors then count as
        valid and the step repeats until none is left. Vectors that can never be
        reached (no valid vector at all) stay NaN. At the grid edge the neighbourhood
        is completed by linear extrapolation as in :func:`normalized_median_test`
        (an extrapolated neighbour is valid when both its sources are), so an edge
        vector of a linear field is replaced exactly rather than biased toward the
        interior.

    Raises
    ------
    TomoreconError
        If ``field`` or ``mask`` has the wrong shape.
    """
    field = _check_field(field).copy()
    mask = np.asarray(mask)
    if mask.shape != field.shape[:3] or mask.dtype != np.bool_:
        raise TomoreconError(f"mask must be a boolean array of shape {field.shape[:3]}, "
                             f"got {mask.dtype} {mask.shape}")
    todo = mask | np.any(~np.isfinite(field), axis=-1)
    field[todo] = np.nan
    offsets = [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
               if (i, j, k) != (0, 0, 0)]
    while np.any(todo):
        # The neighbours of the vectors to replace only (memory and time grow with the
        # outliers, not the grid), all from the same state of the field.
        padded = _pad_linear(field)
        at = np.nonzero(todo)
        nb = np.stack([padded[at[0] + 1 + i, at[1] + 1 + j, at[2] + 1 + k]
                       for i, j, k in offsets], axis=1)  # (n, 26, 3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # no valid neighbour yet
            mean = np.nanmean(nb, axis=1)
        fill = np.all(np.isfinite(mean), axis=-1)
        if not np.any(fill):
            break
        done = tuple(a[fill] for a in at)
        field[done] = mean[fill]
        todo[done] = False
    return field
