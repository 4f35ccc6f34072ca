"""Reconstruction quality and ghost counts against ground truth (lattice mode)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tomorecon.core.checks import as_real_array, check_float
from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError


def _pair(x_rec: object, x_true: object) -> tuple[np.ndarray, np.ndarray]:
    """Both volumes as float arrays of one shape, finite, or an error naming the bad one."""
    a = as_real_array("x_rec", x_rec)
    t = as_real_array("x_true", x_true)
    if a.shape != t.shape:
        raise TomoreconError(f"x_rec and x_true must have the same shape, got {a.shape} and "
                             f"{t.shape}")
    for name, v in (("x_rec", a), ("x_true", t)):
        if not np.all(np.isfinite(v)):
            raise TomoreconError(f"{name} must have finite entries only (found NaN or inf)")
    return a, t


def reconstruction_quality(x_rec: object, x_true: object) -> float:
    """Normalised correlation Q of a reconstruction with the truth.

    ``Q = sum(E1 E0) / sqrt(sum(E1^2) sum(E0^2))`` (Elsinga et al. 2006); 1 is a
    perfect reconstruction, Q > 0.75 the customary acceptance level. Where
    the formula is 0 / 0 Q is still defined: 1 when both volumes are empty
    (all zero, or no cells: an empty volume reconstructed as empty is
    perfect) and 0 when only one of them is.

    Parameters
    ----------
    x_rec, x_true : array_like, same shape
        Reconstructed and true intensities (cells or voxels), finite.

    Returns
    -------
    float
        In [-1, 1], never NaN.

    Raises
    ------
    TomoreconError
        If the shapes differ or an entry is NaN, inf or complex.
    TypeError
        If either is not an array of numbers.

    References
    ----------
    .. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
       "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
       doi:10.1007/s00348-006-0212-z
    """
    a, t = _pair(x_rec, x_true)
    ta, tt = (float(np.max(np.abs(v))) if v.size else 0.0 for v in (a, t))
    if ta == 0.0 or tt == 0.0:
        return 1.0 if ta == tt else 0.0
    if not 1e-150 < min(ta, tt) <= max(ta, tt) < 1e150:
        # Q does not change when either volume is scaled: bring both to max 1
        # so that the sums of squares neither overflow nor underflow
        a, t = a / ta, t / tt
    a, t = a.ravel(), t.ravel()
    # sums in numpy's own pairwise order, not BLAS dot products: those depend on how
    # many threads OpenBLAS runs (Dask workers run one), and Q must not
    den = float(np.sqrt(fixed_order_dot(a, a) * fixed_order_dot(t, t)))
    return float(np.clip(fixed_order_dot(a, t) / den, -1.0, 1.0))


#: Elements per chunk of :func:`fixed_order_dot` (its temporaries are a chunk each).
_DOT_CHUNK = 1 << 22


def fixed_order_dot(a: np.ndarray, b: np.ndarray) -> float:
    """``sum(a * b)`` in float64, summed in an order that no thread count changes.

    ``np.dot`` hands the sum to BLAS, whose result varies in the last bits with
    its thread count; this sums each chunk with numpy's pairwise sum and the
    chunks in order, so the same arrays give the same bits in any process.
    """
    a, b = np.ravel(a), np.ravel(b)
    total = 0.0
    for s in range(0, a.size, _DOT_CHUNK):
        x = a[s:s + _DOT_CHUNK].astype(np.float64, copy=False)
        y = b[s:s + _DOT_CHUNK].astype(np.float64, copy=False)
        total += float(np.sum(x * y))
    return total


@dataclass(frozen=True, repr=False)
class LatticeGhosts(CompactRepr):
    """Ghost and missed cells of a lattice reconstruction.

    Attributes
    ----------
    n_ghosts : int
        Cells reconstructed above ``threshold`` that hold no particle.
    n_missed : int
        Cells holding a particle reconstructed at or below ``threshold``.
    ghost_cells, missed_cells : ndarray of int
    ghost_intensity : float
        Total reconstructed intensity on ghost cells.
    ghost_fraction : float
        ``ghost_intensity`` over the total reconstructed intensity.
    threshold : float
    """

    n_ghosts: int
    n_missed: int
    ghost_cells: np.ndarray
    missed_cells: np.ndarray
    ghost_intensity: float
    ghost_fraction: float
    threshold: float

    _repr_fields = ("n_ghosts", "n_missed", "ghost_intensity", "ghost_fraction", "threshold")


def lattice_ghosts(x_rec: object, x_true: object, threshold: float = 0.1) -> LatticeGhosts:
    """Count ghost particles and misses of a reconstruction on the lattice.

    Parameters
    ----------
    x_rec, x_true : array_like, shape (n,)
        Reconstructed and true cell intensities.
    threshold : float, default 0.1
        Intensity above which a cell counts as occupied, in the units of x
        (particles of intensity 1, or 0.5 to 1.5 for uniform intensities);
        finite and >= 0.

    Returns
    -------
    LatticeGhosts
        Empty volumes give no ghosts, no misses and ``ghost_fraction`` 0.

    Raises
    ------
    TomoreconError
        If the shapes differ, an entry is NaN, inf or complex, or
        ``threshold`` is negative or not finite.
    """
    a, t = _pair(x_rec, x_true)
    a, t = a.ravel(), t.ravel()  # cells are flat indices, whatever the shape
    threshold = check_float("threshold", threshold, minimum=0.0)
    occupied = t > 0
    seen = a > threshold
    ghosts = np.flatnonzero(seen & ~occupied)
    missed = np.flatnonzero(occupied & ~seen)
    gi = float(a[ghosts].sum())
    top = float(a.max()) if a.size else 0.0
    # the fraction from intensities scaled to max 1: finite even if the sums overflow
    total = float((a[a > 0] / top).sum()) if top > 0 else 0.0
    fraction = float((a[ghosts] / top).sum()) / total if total > 0 else 0.0
    return LatticeGhosts(int(ghosts.size), int(missed.size), ghosts, missed, gi, fraction,
                         threshold)
