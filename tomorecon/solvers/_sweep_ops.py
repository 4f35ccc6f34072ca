"""The products MART and SMART need, behind one small interface.

A sweep of the multiplicative methods needs, per block of rays, ``A x`` and
the update ``x_j *= exp(scale_j (A^T logr)_j)``, plus ``A^T 1`` once. A
projector that can do these itself (a matrix-free camera projector) provides
``P.sweep_ops(dtype, rows)``; a projector with a stored matrix gets
:class:`CSRSweepOps` (compiled kernels of :mod:`tomorecon.core.sparse_kernels`
over ``A`` and ``A^T`` in CSR); any other goes through ``P.forward`` and
``P.back`` (:class:`NumpySweepOps`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp

from tomorecon.core.protocols import Projector

_INT32_MAX = np.iinfo(np.int32).max

#: Below this many nonzeros (elements for ``kernel("log_ratio", n)``) the solvers
#: run the serial twins of the kernels: a parallel launch would cost more than
#: it saves, and on a machine with a busy core far more (SMART on cube4 d = 30,
#: 108,000 nonzeros: 1.3x faster on two threads when idle, 3.8x slower with one
#: core taken by another process). The results are the same to the bit.
PARALLEL_MIN_WORK = 1 << 18


def _parallel(work: int) -> bool:
    from tomorecon.core.threads import get_threads

    return work >= PARALLEL_MIN_WORK and get_threads() > 1


def kernel(name: str, work: int, parallel: bool = True):
    """The kernel ``name`` of :mod:`tomorecon.core.sparse_kernels`, or its serial twin.

    The parallel kernel for ``work`` of at least :data:`PARALLEL_MIN_WORK` on more
    than one thread, unless ``parallel`` is False.
    """
    from tomorecon.core import sparse_kernels as K

    return getattr(K, name if parallel and _parallel(work) else name + "_serial")


#: Above this fraction of the cache lines of x written by two threads, the
#: disjoint MART step runs serially (see :func:`shared_line_fraction`).
MAX_SHARED_LINES = 0.05


def shared_line_fraction(A: sp.csr_array, threads: int, itemsize: int) -> float:
    """The share of x's 64-byte cache lines that two threads write in a parallel MART step.

    The parallel step gives each thread a contiguous range of rays (numba's
    static split); a cache line holding cells of rays of two threads moves
    between their cores on every write (false sharing). On the cube4 lattice
    the rays of a camera run diagonally through rows of 55 cells, and about
    47 % of the lines are shared: the parallel step then takes longer on two
    cores than the serial one on one.
    """
    m, n = A.shape
    if threads <= 1 or m == 0 or n == 0:
        return 0.0
    owner = np.full(n, -1, dtype=np.int64)
    ray = np.repeat(np.arange(m, dtype=np.int64), np.diff(A.indptr))
    owner[A.indices] = ray * threads // m
    per_line = max(64 // itemsize, 1)
    pad = (-n) % per_line
    lines = np.concatenate([owner, np.full(pad, -1)]).reshape(-1, per_line)
    hi = lines.max(axis=1)
    lo = np.where(lines < 0, np.iinfo(np.int64).max, lines).min(axis=1)
    used = hi >= 0
    return float(np.count_nonzero(used & (lo != hi))) / max(int(np.count_nonzero(used)), 1)


class SweepOps(Protocol):
    """One block of rays (all rays for SMART, one block for MART) in one dtype."""

    n_rays: int
    n_cells: int
    dtype: np.dtype

    def forward(self, x: np.ndarray, out: np.ndarray) -> None:
        """``out = A x`` (``x``, ``out`` of :attr:`dtype`)."""
        ...

    def update(self, x: np.ndarray, logr: np.ndarray, scale: np.ndarray) -> None:
        """``x_j *= exp(scale_j (A^T logr)_j)`` in place; a ``-inf`` sum sets ``x_j = 0``."""
        ...

    def colsum(self) -> np.ndarray:
        """``A^T 1``, float64."""
        ...


def sweep_ops(P: Projector, dtype: type | np.dtype, rows: np.ndarray | None = None) -> SweepOps:
    """The sweep products of ``P`` (its rays ``rows``, int64, or all) in ``dtype``.

    ``P.sweep_ops(dtype, rows)`` when the projector has it and it returns
    something; else :class:`CSRSweepOps` for a stored matrix; else
    :class:`NumpySweepOps` through ``forward`` and ``back``.
    """
    dtype = np.dtype(dtype)
    own = getattr(P, "sweep_ops", None)
    if callable(own):
        ops = own(dtype, rows)
        if ops is not None:
            return ops
    if P.has_matrix:
        A = sp.csr_array(P.as_matrix())
        return CSRSweepOps(A if rows is None else A[np.asarray(rows, dtype=np.int64)], dtype)
    return NumpySweepOps(P if rows is None else P.restrict(rows=rows), dtype)


def _compressed(M: sp.csr_array, dtype: np.dtype,
                unit: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(indptr, indices, data)`` of a CSR matrix, int32 indices when they fit.

    ``unit``: every weight is 1, and ``data`` is left empty (the kernels'
    convention for unit weights: they then neither read nor multiply them).
    """
    fits = M.nnz <= _INT32_MAX and max(M.shape) <= _INT32_MAX
    idx = np.int32 if fits else np.int64
    data = np.empty(0, dtype=dtype) if unit else np.ascontiguousarray(M.data, dtype=dtype)
    return (np.ascontiguousarray(M.indptr, dtype=idx), np.ascontiguousarray(M.indices, dtype=idx),
            data)


class CSRSweepOps:
    """Sweep products of a stored matrix: compiled gathers over A and A^T (both CSR).

    Beyond :class:`SweepOps`: :meth:`forward_log_ratio` (the forward
    projection and the log ratio in one pass), and, when every cell lies on at
    most one ray (:attr:`disjoint`: a camera of a lattice, a colouring block),
    :meth:`disjoint_step`, the whole MART block update in one pass without
    ``A^T``; on one thread when a parallel step would write the same cache
    lines from two (:func:`shared_line_fraction`). ``A^T`` is built on the
    first :meth:`update`.
    """

    def __init__(self, A: sp.csr_array, dtype: np.dtype):
        self.dtype = np.dtype(dtype)
        self.n_rays, self.n_cells = (int(s) for s in A.shape)
        self._A64 = A
        self.unit = bool(np.all(A.data == 1))  # a binary matrix: no weights to read
        self._a = _compressed(A, self.dtype, self.unit)
        self._at: tuple | None = None
        counts = np.bincount(A.indices, minlength=self.n_cells)
        self.disjoint = bool(counts.max(initial=0) <= 1)
        # the thread count is read here: build the ops inside using_threads
        nnz = int(A.nnz)
        self._gather, self._fwd_log, self._update = (
            kernel(name, nnz) for name in
            ("gather_matvec", "forward_log_ratio", "multiplicative_update"))
        self._step = None
        if self.disjoint:
            from tomorecon.core.threads import get_threads

            shared = shared_line_fraction(A, get_threads(), self.dtype.itemsize)
            self._step = kernel("mart_disjoint_step", nnz, parallel=shared <= MAX_SHARED_LINES)

    def _transpose(self) -> tuple:
        if self._at is None:
            self._at = _compressed(sp.csr_array(self._A64.T), self.dtype, self.unit)
        return self._at

    def forward(self, x: np.ndarray, out: np.ndarray) -> None:
        self._gather(*self._a, x, out)

    def forward_log_ratio(self, x: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
        """``out = log(b / (A x))`` as :func:`~tomorecon.core.sparse_kernels.log_ratio` has it."""
        self._fwd_log(*self._a, x, b, out)

    def update(self, x: np.ndarray, logr: np.ndarray, scale: np.ndarray) -> None:
        self._update(*self._transpose(), logr, scale, x)

    def disjoint_step(self, x: np.ndarray, b: np.ndarray, mu: float) -> None:
        """MART on this block (rays sharing no cell): ``x_j *= (b_i / (A x)_i)^(mu w_ij)``."""
        self._step(*self._a, b, self.dtype.type(mu), x)

    def colsum(self) -> np.ndarray:
        return np.bincount(self._A64.indices, weights=self._A64.data,
                           minlength=self.n_cells).astype(np.float64)


class NumpySweepOps:
    """Sweep products through ``P.forward`` and ``P.back`` (any projector)."""

    def __init__(self, P: Projector, dtype: np.dtype):
        self.P = P
        self.dtype = np.dtype(dtype)
        self.n_rays, self.n_cells = P.shape

    def forward(self, x: np.ndarray, out: np.ndarray) -> None:
        out[...] = self.P.forward(x)

    def update(self, x: np.ndarray, logr: np.ndarray, scale: np.ndarray) -> None:
        # a -inf (zero measurement on a lit ray) would meet the zero weights of
        # a matrix-free back projection as 0 * -inf: project it separately
        dark = np.isneginf(logr)
        s = self.P.back(np.where(dark, 0.0, logr) if dark.any() else logr)
        with np.errstate(over="ignore", invalid="ignore"):
            x *= np.exp(scale * s.astype(self.dtype, copy=False)).astype(self.dtype, copy=False)
        if dark.any():
            x[self.P.back(dark.astype(np.float64)) > 0] = 0

    def colsum(self) -> np.ndarray:
        return np.asarray(self.P.back(np.ones(self.n_rays)), dtype=np.float64)
