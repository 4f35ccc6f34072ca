"""Iterative Particle Reconstruction on rays: IPR's candidate-and-remove logic for ``A x = b``.

IPR (Wieneke 2013) reconstructs particles, not voxels: it finds candidates
in the residual images, triangulates them, refines their intensities against
the images and removes the weak ones (the ghosts), in outer iterations on the
residual. On a lattice (or any nonnegative ray matrix ``A``) the same logic
needs no peak finder and no triangulation: a ray *is* a pixel, and a cell can
hold a particle only if every ray through it measures light. The cells with
that property are the columns ``C_b`` that survive the reduction of
Proposition 2.2 of Petra, Schnörr and Schröder (2013); this module runs IPR's
particle-space loop on them, so that it can be compared with the LP on the
same instances (``benchmarks/bench_ipr_lattice.py``).

References
----------
.. [1] B. Wieneke, "Iterative reconstruction of volumetric particle
   distribution", Meas. Sci. Technol. 24, 024008 (2013),
   doi:10.1088/0957-0233/24/2/024008
.. [2] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to
   experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
   doi:10.3233/FI-2013-865
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from tomorecon.core.checks import (
    RNGLike,
    as_generator,
    as_measurements,
    as_nonneg_sparse,
    check_float,
    check_int,
)
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.projector import StoredProjector
from tomorecon.core.protocols import Projector
from tomorecon.solvers.result import SolveStatus

#: Particle sets up to this size are refined by the exact active-set NNLS of
#: Lawson and Hanson (``scipy.optimize.nnls``, dense); larger ones by the
#: bounded trust-region solver of ``scipy.optimize.lsq_linear`` on the sparse
#: columns.
DENSE_NNLS_MAX = 400


@dataclass(frozen=True)
class IPRStep:
    """What one outer iteration did.

    Attributes
    ----------
    candidates : int
        Cells (not yet particles) whose every ray had residual ``> zero_tol``.
    added : int
        Candidates that became particles in the greedy pass.
    removed : int
        Particles removed below ``min_intensity`` in the refinement rounds.
    particles : int
        Particles after the iteration.
    residual_norm : float
        ``||b - A x||_2`` after the iteration.
    """

    candidates: int
    added: int
    removed: int
    particles: int
    residual_norm: float


@dataclass(frozen=True, eq=False, repr=False)
class IPRRaysResult(CompactRepr):
    """Result of :func:`ipr_rays`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Cell intensities, ``>= 0``; nonzero exactly on ``particles``.
    particles : ndarray of int
        Indices of the cells that hold a particle, increasing.
    status : SolveStatus
        ``CONVERGED`` (an outer iteration left the particle set unchanged) or
        ``ITERATION_LIMIT`` (``n_outer`` iterations ran out first).
    n_outer : int
        Outer iterations run.
    residual_norm : float
        ``||b - A x||_2``.
    history : tuple of IPRStep
        One entry per outer iteration.
    seconds : float
        Wall time.
    message : str
    """

    x: np.ndarray
    particles: np.ndarray
    status: SolveStatus
    n_outer: int
    residual_norm: float
    history: tuple[IPRStep, ...]
    seconds: float
    message: str

    @property
    def converged(self) -> bool:
        return self.status is SolveStatus.CONVERGED

    @property
    def residual_history(self) -> np.ndarray:
        """``||b - A x||_2`` after every outer iteration."""
        return np.array([s.residual_norm for s in self.history], dtype=float)

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("particles", short_value(int(self.particles.size))),
                ("status", self.status.value), ("n_outer", str(self.n_outer)),
                ("residual_norm", short_value(self.residual_norm)),
                ("seconds", f"{self.seconds:.3g}")]


def _column_min(values: np.ndarray, indptr: np.ndarray, empty: float) -> np.ndarray:
    """Minimum of ``values`` over each CSC column's entries (``empty`` for no entries)."""
    n = indptr.size - 1
    out = np.full(n, empty)
    counts = np.diff(indptr)
    has = counts > 0
    if values.size:
        starts = indptr[:-1][has]
        out[has] = np.minimum.reduceat(values, starts)
    return out


def _nnls(A_csc: sp.csc_array, b: np.ndarray, cols: np.ndarray, n_iter: int) -> np.ndarray:
    """Nonnegative least squares of ``b`` on the columns ``cols`` (rows they touch only)."""
    from scipy.optimize import lsq_linear, nnls

    sub = A_csc[:, cols].tocsr()
    rows = np.flatnonzero(np.diff(sub.indptr))
    sub = sub[rows]
    rhs = b[rows]
    if cols.size <= DENSE_NNLS_MAX:
        sol, _ = nnls(sub.toarray(), rhs, maxiter=max(3 * cols.size, 50))
        return sol
    res = lsq_linear(sub, rhs, bounds=(0.0, np.inf), method="trf", lsq_solver="lsmr",
                     tol=1e-13, lsmr_tol=1e-14, max_iter=max(n_iter, 1) * 100)
    return np.maximum(res.x, 0.0)


def _trim(A_csr: sp.csr_array, A_csc: sp.csc_array, b: np.ndarray, x: np.ndarray,
          tol: float) -> None:
    """Lower intensities, weakest particle first, until no ray's residual is below ``-tol``."""
    r = b - A_csr @ x
    over = np.flatnonzero(r < -tol)
    if over.size == 0:
        return
    touched = np.unique(A_csr[over].indices)
    touched = touched[x[touched] > 0]
    indptr, rows_of, vals = A_csc.indptr, A_csc.indices, A_csc.data
    for j in touched[np.argsort(x[touched], kind="stable")]:
        rr, aa = rows_of[indptr[j]:indptr[j + 1]], vals[indptr[j]:indptr[j + 1]]
        cut = min(x[j], float(np.max(-r[rr] / aa)))
        if cut > 0:
            x[j] -= cut
            r[rr] += cut * aa


def ipr_rays(A: object, b: object, *, n_outer: int = 20, n_refine: int = 4,
             min_intensity: float = 0.1, zero_tol: float = 0.0, max_dark: int = 0,
             rng: RNGLike = None) -> IPRRaysResult:
    """Iterative Particle Reconstruction on the rays of a nonnegative matrix.

    Wieneke's IPR [1]_ transposed from camera images to rays: the residual of
    a ray plays the part of a residual image pixel, a cell the part of a
    triangulated candidate. Starting from ``x = 0`` and no particles, every
    outer iteration does:

    1. **Candidates.** ``r = b - A x``. A cell that is not yet a particle is a
       candidate iff every ray through it has ``r > zero_tol`` (on a CSC copy
       of ``A``: the minimum of ``r`` over the column's rows). In the first
       iteration these are exactly the cells ``C_b`` that survive the
       reduction of Proposition 2.2 of [2]_; a cell no ray crosses is never a
       candidate (nothing would constrain it).
    2. **Greedy addition.** Candidates are taken in order of their capacity
       ``c_j = min_i r_i / a_ij`` (the largest intensity the cell can take
       without driving any of its rays negative; on 0/1 lattices the
       min-ray residual), largest first, ties by cell index (or in a random
       order drawn from ``rng`` when one is given). Each is recomputed
       against the *current* residual when its turn comes, added with
       intensity ``c_j`` and subtracted from its rays at once, so later
       candidates see the earlier additions. This sequential update is what
       keeps ghosts out at low particle counts: a ghost cell's rays are
       usually emptied by the true particles before its turn, as IPR's
       residual images lose the particles already found. A candidate whose
       capacity has fallen to ``<= zero_tol`` or below ``min_intensity`` is
       skipped (it would be removed as a ghost in step 4 at once).
    3. **Refinement** of the intensities of all particles: nonnegative least
       squares ``min ||A_P x_P - b||_2, x_P >= 0`` on the particle columns
       ``P`` and the rays they touch (IPR's "shaking" with fixed positions:
       on a lattice a particle cannot move off its cell, only its intensity
       is free). Exact active-set NNLS (Lawson-Hanson, ``scipy.optimize.nnls``)
       for up to :data:`DENSE_NNLS_MAX` particles, the bounded trust-region
       solver of ``scipy.optimize.lsq_linear`` on the sparse columns above.
       Least squares, not MART: it reaches the exact intensities in one call
       when the true particles are in ``P`` and ``A_P`` has full column rank,
       which MART only approaches.
    4. **Removal** of the particles with intensity ``< min_intensity`` (the
       ghosts, which the refinement starves once the true particles carry
       the light), then refinement again on the particles left; up to
       ``n_refine`` rounds of refine-and-remove, until a round removes none.

    The outer iterations stop when one leaves the particle set unchanged
    (status ``CONVERGED``) or after ``n_outer`` (``ITERATION_LIMIT``).
    The least-squares fit may overshoot rays where ghosts share them with
    true particles; a final trim lowers intensities, weakest particle first,
    until no ray's residual ``b - A x`` is below ``-1e-9 max(b)`` (the
    returned x never puts more light on a ray than it measured), and drops
    what falls below ``min_intensity``. Trimming inside the loop was tried
    and rejected: it takes light from the true particles the least squares
    had just restored, and cut the exact rate of ``max_dark=1`` on cube4
    d = 20, k = 400 from 4/6 to 0/6.

    With ``max_dark > 0``, once an outer iteration leaves the set unchanged
    while light is left (residual above ``zero_tol``), the candidate rule is
    relaxed for the remaining iterations, the lattice analogue of Wieneke's
    growing allowed triangulation error: a cell of ``C_b`` is a candidate
    when at most ``max_dark`` of its rays have been emptied by the particles
    found (a true particle whose ray a ghost took), with the capacity of its
    lit rays; the least squares then share the light between it and the
    ghost, and the ghost falls below ``min_intensity``.

    Parameters
    ----------
    A : LatticeGeometry, ImagingSystem, stored projector or matrix, shape (m, n)
        Nonnegative (sparse or dense).
    b : array_like, shape (m,)
        Nonnegative measurements.
    n_outer : int, default 20
        Outer iterations, >= 1.
    n_refine : int, default 4
        Refine-and-remove rounds per outer iteration, >= 1.
    min_intensity : float, default 0.1
        Particles weaker than this (in the units of ``x``) are ghosts and
        removed; > 0. 0.1 suits particles of intensity about 1 (the lattice
        instances: binary, or uniform in (0.5, 1.5)); scale it with the
        expected particle intensity.
    zero_tol : float, default 0.0
        A ray with residual ``<= zero_tol`` counts as dark; >= 0.
    max_dark : int, default 0
        Dark rays a candidate may have in the relaxed iterations (see above);
        0 keeps the strict rule throughout.
    rng : Generator, int, SeedSequence or None
        Only breaks ties between candidates of equal capacity in a random
        order; None breaks them by cell index (deterministic).

    Returns
    -------
    IPRRaysResult

    Raises
    ------
    TomoreconError
        For bad ``A`` or ``b`` (shape, negative or non-finite entries), or an
        option out of range, each named as written here.
    TypeError
        If ``A`` is not a matrix of numbers.

    References
    ----------
    .. [1] B. Wieneke, "Iterative reconstruction of volumetric particle
       distribution", Meas. Sci. Technol. 24, 024008 (2013),
       doi:10.1088/0957-0233/24/2/024008
    .. [2] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
       reconstruction properties of discrete tomography: application to
       experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
       doi:10.3233/FI-2013-865
    """
    t0 = time.perf_counter()
    n_outer = check_int("n_outer", n_outer, minimum=1)
    n_refine = check_int("n_refine", n_refine, minimum=1)
    min_intensity = check_float("min_intensity", min_intensity, minimum=0.0, strict=True)
    zero_tol = check_float("zero_tol", zero_tol, minimum=0.0)
    max_dark = check_int("max_dark", max_dark, minimum=0)
    gen = None if rng is None else as_generator(rng)
    if isinstance(A, StoredProjector) or (isinstance(A, Projector) and not sp.issparse(A)):
        A = A.as_matrix()
    A_csr = as_nonneg_sparse("A", A)
    A_csr.eliminate_zeros()
    m, n = A_csr.shape
    b = as_measurements("b", b, m)
    A_csc = A_csr.tocsc()
    A_csc.sort_indices()
    indptr, rows_of, vals = A_csc.indptr, A_csc.indices, A_csc.data
    crossed = np.diff(indptr) > 0
    tol = 1e-9 * float(b.max(initial=0.0))  # rounding of the least squares, not light

    x = np.zeros(n)
    in_set = np.zeros(n, dtype=bool)
    history: list[IPRStep] = []
    status = SolveStatus.ITERATION_LIMIT
    lit_b = (b > zero_tol)[rows_of]
    dark_b = np.add.reduceat(~lit_b, indptr[:-1][crossed]) if rows_of.size else np.zeros(0)
    in_cb = np.zeros(n, dtype=bool)
    in_cb[np.flatnonzero(crossed)[dark_b == 0]] = True  # C_b of Proposition 2.2
    relaxed = False
    for _ in range(n_outer):
        before = in_set.copy()
        r = b - A_csr @ x
        # 1. candidates: every ray through the cell still measures light
        lit = r[rows_of] > zero_tol
        if relaxed:
            # a cell of C_b with at most max_dark rays emptied by the particles found
            dark = np.zeros(n, dtype=int)
            dark[crossed] = np.add.reduceat(~lit, indptr[:-1][crossed])
            cand = np.flatnonzero(in_cb & ~in_set & (dark <= max_dark) & (dark < np.diff(indptr)))
            rv = np.where(lit, r[rows_of] / vals, np.inf)
        else:
            ray_min = _column_min(r[rows_of], indptr, -np.inf)
            cand = np.flatnonzero(crossed & ~in_set & (ray_min > zero_tol))
            rv = r[rows_of] / vals
        # 2. greedy addition, largest capacity first, each against the current residual
        cap = _column_min(rv, indptr, 0.0)[cand]
        if gen is not None:
            perm = gen.permutation(cand.size)
            cand, cap = cand[perm], cap[perm]
        order = cand[np.argsort(-cap, kind="stable")]
        added = 0
        for j in order:
            lo, hi = indptr[j], indptr[j + 1]
            rr, aa = rows_of[lo:hi], vals[lo:hi]
            rj = r[rr]
            on = rj > zero_tol
            if not on.any() or (not relaxed and not on.all()):
                continue
            c = float(np.min(rj[on] / aa[on]))
            if c < min_intensity:
                continue
            x[j] = c
            in_set[j] = True
            r[rr] = rj - c * aa * on if relaxed else rj - c * aa
            added += 1
        # 3.-4. refine all particles, remove the weak ones, refine again
        removed = 0
        for _ in range(n_refine):
            P = np.flatnonzero(in_set)
            x[:] = 0.0
            if P.size == 0:
                break
            x[P] = _nnls(A_csc, b, P, n_refine)
            weak = P[x[P] < min_intensity]
            if weak.size == 0:
                break
            x[weak] = 0.0
            in_set[weak] = False
            removed += int(weak.size)
        else:
            P = np.flatnonzero(in_set)
            x[:] = 0.0
            if P.size:
                x[P] = _nnls(A_csc, b, P, n_refine)
            x[x < min_intensity] = 0.0
            in_set &= x > 0
        res_norm = float(np.linalg.norm(b - A_csr @ x))
        history.append(IPRStep(int(cand.size), added, removed, int(in_set.sum()), res_norm))
        if np.array_equal(before, in_set):
            if max_dark == 0 or relaxed or res_norm <= zero_tol:
                status = SolveStatus.CONVERGED
                break
            relaxed = True  # light is left that no strict candidate explains
    _trim(A_csr, A_csc, b, x, tol)
    x[x < min_intensity] = 0.0
    particles = np.flatnonzero(x > 0)
    res_norm = float(np.linalg.norm(b - A_csr @ x))
    msg = (f"{particles.size} particles after {len(history)} outer iterations"
           + ("" if status is SolveStatus.CONVERGED else
              f" (the particle set still changed in iteration {n_outer})"))
    return IPRRaysResult(x, particles, status, len(history), res_norm, tuple(history),
                         time.perf_counter() - t0, msg)
