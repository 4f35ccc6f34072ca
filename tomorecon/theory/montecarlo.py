"""Monte-Carlo estimates of the reduced sizes for any projection matrix.

Each trial seeds k particles independently and uniformly on the cells, with
replacement (Petra, Schnörr and Schröder (2013), Remark 3.2), measures
``b = A x`` and counts the reduced sizes ``m_red = |R_b|`` and
``n_red = |C_b|`` exactly as :func:`reduce_system` does,
with the same zero-measurement tolerance. This works for perturbed and camera
matrices, where no closed form exists.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tomorecon.core.checks import RNGLike, as_generator, as_nonneg_sparse, check_float, check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import MAX_TRIALS, check_count, check_memory, format_count
from tomorecon.core.progress import task as progress_task
from tomorecon.core.projector import StoredProjector
from tomorecon.core.protocols import Projector


@dataclass(frozen=True, eq=False, repr=False)
class MonteCarloDims(CompactRepr):
    """Reduced sizes of seeded trials.

    Attributes
    ----------
    k : ndarray of int, shape (n_k,)
        Particle counts.
    m_red, n_red : ndarray of int, shape (n_k, n_trials)
        Reduced sizes of every trial.
    n_rays, n_cells : int
        Size of the full system.
    tol : float
        Zero-measurement tolerance used.
    """

    k: np.ndarray
    m_red: np.ndarray
    n_red: np.ndarray
    n_rays: int
    n_cells: int
    tol: float

    @property
    def n_trials(self) -> int:
        return int(self.m_red.shape[1])

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("n_rays", short_value(self.n_rays)), ("n_cells", short_value(self.n_cells)),
                ("k", short_value(np.asarray(self.k).tolist())),
                ("n_trials", short_value(self.n_trials)), ("tol", short_value(self.tol))]

    @property
    def zero_rays(self) -> np.ndarray:
        """Zero measurements of every trial, the paper's X, shape (n_k, n_trials)."""
        return self.n_rays - self.m_red

    @staticmethod
    def _sem(a: np.ndarray) -> np.ndarray:
        if a.shape[1] < 2:
            return np.full(a.shape[0], np.nan)
        return a.std(axis=1, ddof=1) / np.sqrt(a.shape[1])

    @property
    def m_red_mean(self) -> np.ndarray:
        return self.m_red.mean(axis=1)

    @property
    def m_red_sem(self) -> np.ndarray:
        """Standard error of the mean of ``m_red`` (NaN for a single trial)."""
        return self._sem(self.m_red)

    @property
    def n_red_mean(self) -> np.ndarray:
        return self.n_red.mean(axis=1)

    @property
    def n_red_sem(self) -> np.ndarray:
        """Standard error of the mean of ``n_red`` (NaN for a single trial)."""
        return self._sem(self.n_red)


# Working memory, calibrated with tracemalloc on cube4 d = 20, 40, hexagon3 d = 301,
# hexagon3-layers d = 61 and square d = 200, 400 (default k grid up to 4 n): 76-83 bytes
# per nonzero of A all told (its float copy, the CSC copy and the pattern's transpose,
# each with indices; the seeding of the largest k; the dense-seeding temporaries). The
# model, 2 to 13 % above those: 76 per nonzero, 8 per particle of the largest k, 8 per
# row and column, and the result arrays, 16 bytes per (k, trial).
_MC_PER_NNZ = 76
_MC_PER_RESULT = 16
_MC_PER_PARTICLE = 8


def monte_carlo_memory(A: object, k: object, n_trials: int) -> float:
    """Estimated working memory, bytes, of :func:`monte_carlo_dims` (beyond ``A`` itself)."""
    if isinstance(A, StoredProjector) or (isinstance(A, Projector) and not sp.issparse(A)):
        A = A.as_matrix()
    if sp.issparse(A):
        (m, n), nnz, dense = A.shape, int(A.nnz), 0.0
    else:
        shape = np.shape(A)
        m, n = (*shape, 1, 1)[:2]
        nnz = int(np.prod(shape, dtype=np.float64))
        dense = 8.0 * nnz
    ks = np.atleast_1d(np.asarray(k, dtype=np.float64))
    k_max = float(np.max(np.abs(ks), initial=0.0)) if ks.size else 0.0
    return (dense + float(_MC_PER_NNZ) * nnz + 8.0 * (m + n)
            + float(_MC_PER_RESULT) * ks.size * n_trials + _MC_PER_PARTICLE * k_max)


def monte_carlo_dims(A: object, k: object, n_trials: int, rng: RNGLike = None,
                     tol: float = 0.0,
                     progress: Callable[[int, int], None] | None = None, *,
                     max_memory: int | None = None) -> MonteCarloDims:
    """Mean and spread of ``m_red``, ``n_red`` over seeded trials.

    Parameters
    ----------
    A : LatticeGeometry, ImagingSystem or sparse/dense matrix, shape (m, n)
        Any nonnegative projection matrix.
    k : int or sequence of int
        Particle counts, each >= 0.
    n_trials : int
        Trials per particle count, 1 to :data:`tomorecon.core.memory.MAX_TRIALS`.
    rng : numpy.random.Generator, int seed or None
        The same seed gives the same trials.
    tol : float, default 0.0
        Zero-measurement tolerance, as in :func:`reduce_system`.
    progress : callable, optional
        Called as ``progress(done, total)`` after every particle count. The
        trials are also reported as a ``"Monte Carlo"`` task of
        :mod:`tomorecon.core.progress`, one unit per trial.
    max_memory : int, optional
        Bytes the trials may take, estimated first (:func:`monte_carlo_memory`);
        default the machine's memory.

    Returns
    -------
    MonteCarloDims

    Raises
    ------
    TomoreconError
        For bad counts, more trials than allowed, or an estimate above ``max_memory``.
    """
    if isinstance(A, StoredProjector) or (isinstance(A, Projector) and not sp.issparse(A)):
        A = A.as_matrix()  # a lattice geometry, a camera system or any stored projector
    ks = np.atleast_1d(np.asarray(k))
    whole = not isinstance(k, bool) and ks.dtype != np.bool_ and ks.ndim == 1 and ks.size > 0 and (
        np.issubdtype(ks.dtype, np.integer)
        or (np.issubdtype(ks.dtype, np.floating) and bool(np.all(np.mod(ks, 1) == 0)))
    )
    if not whole:
        raise TomoreconError(f"k must be a whole number or a list of whole numbers, got {k!r}")
    if np.any(np.abs(ks) > 2**53):
        raise TomoreconError(f"k must be below 2^53 particles, got {ks.max()!r}")
    ks = ks.astype(np.int64)
    if np.any(ks < 0):
        raise TomoreconError(f"k must be >= 0 (numbers of particles), got {ks.min()}")
    n_trials = check_int("n_trials", n_trials, minimum=1)
    check_count("n_trials", n_trials, MAX_TRIALS, "Monte-Carlo trials per particle count")
    nnz = int(A.nnz) if sp.issparse(A) else int(np.size(A))
    check_memory(monte_carlo_memory(A, ks, n_trials),
                 f"Monte Carlo of {ks.size} particle count(s) x {n_trials:,} trials", max_memory,
                 detail=f"{format_count(nnz)} nonzeros, {format_count(ks.size * n_trials)} "
                        f"trials, up to {format_count(int(ks.max()))} particles each")
    A_csr = as_nonneg_sparse("A", A)
    m, n = A_csr.shape
    tol = check_float("tol", tol, minimum=0.0)
    gen = as_generator(rng)
    A_csr.eliminate_zeros()  # the incidence relation is A_ij > 0
    A_csc = sp.csc_array(A_csr)
    # for dense seedings: the pattern's transpose and the column degrees
    PT = sp.csr_array(((A_csc.data > 0).astype(np.float64), A_csc.indices, A_csc.indptr),
                      shape=(n, m))
    degree = np.diff(A_csc.indptr)
    m_red = np.empty((ks.size, n_trials), dtype=np.int64)
    n_red = np.empty((ks.size, n_trials), dtype=np.int64)
    with progress_task("Monte Carlo", ks.size * n_trials, "trial") as task:
        for a, kk in enumerate(ks):
            for t in range(n_trials):
                cells = gen.integers(n, size=int(kk))
                m_red[a, t], n_red[a, t] = _trial_counts(A_csr, A_csc, PT, degree, cells, tol)
                task.advance()
            if progress is not None:
                progress(a + 1, ks.size)
    return MonteCarloDims(ks, m_red, n_red, m, n, tol)


def _segments(indptr: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of the stored entries of rows (CSR) or columns (CSC) ``ids``, and their
    segment starts within that list."""
    lengths = indptr[ids + 1] - indptr[ids]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    pos = np.arange(int(lengths.sum())) - np.repeat(starts - indptr[ids], lengths)
    return pos, starts


def _trial_counts(A_csr: sp.csr_array, A_csc: sp.csc_array, PT: sp.csr_array,
                  degree: np.ndarray, cells: np.ndarray, tol: float) -> tuple[int, int]:
    """``(m_red, n_red)`` of one seeding, touching only the entries it needs.

    b is summed from the occupied columns. For a sparse seeding the candidates
    for C_b are the cells on measured rays, kept when all their rays are
    measured (cost: the measured rows, not A); once the measured rows hold more
    than a quarter of A, one product with the pattern's transpose is cheaper.
    """
    m = A_csr.shape[0]
    if cells.size == 0:
        return 0, 0
    occ, counts = np.unique(cells, return_counts=True)
    pos, _ = _segments(A_csc.indptr, occ)
    weights = A_csc.data[pos] * np.repeat(counts, np.diff(A_csc.indptr)[occ])
    b = np.bincount(A_csc.indices[pos], weights=weights, minlength=m)
    measured = b > tol
    rows = np.flatnonzero(measured)
    if rows.size == 0:
        return 0, 0
    touched = int((A_csr.indptr[rows + 1] - A_csr.indptr[rows]).sum())
    if touched > A_csr.nnz // 4:
        hits = PT @ measured.astype(np.float64)
        return int(rows.size), int(np.count_nonzero((degree > 0) & (hits == degree)))
    pos, _ = _segments(A_csr.indptr, rows)
    cand = np.unique(A_csr.indices[pos])
    pos, starts = _segments(A_csc.indptr, cand)
    ok = np.minimum.reduceat(measured[A_csc.indices[pos]].astype(np.int8), starts)
    return int(rows.size), int(np.count_nonzero(ok))
