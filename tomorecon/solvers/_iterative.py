"""MART, SMART and nonnegative l1-regularised least squares (FISTA with restart).

Kernels take the (reduced) system as a projector and return ``(x, n_iter,
status, message, history, info)``; the dispatcher in :mod:`tomorecon.solvers.api`
wraps them. MART and SMART run their sweeps through
:func:`tomorecon.solvers._sweep_ops.sweep_ops`: compiled kernels
(:mod:`tomorecon.core.sparse_kernels`) over a stored matrix, the projector's
own products when it has them, else its ``forward`` and ``back``; all give the
same iterates to rounding.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, aslinearoperator

from tomorecon.core.errors import TomoreconError
from tomorecon.core.protocols import Projector
from tomorecon.core.threads import using_threads
from tomorecon.solvers.result import SolveStatus

# --- MART / SMART ------------------------------------------------------------------------


def greedy_ray_blocks(A: sp.csr_array) -> np.ndarray:
    """Colour the rays so that rays of one colour share no cell.

    Updating all rays of one colour at once is then exactly the same as updating
    them one after the other, so block MART over these colours *is* ray-by-ray
    MART (in the order of the colours). Greedy, in ray order.

    Returns
    -------
    ndarray of int, shape (m,)
        Block label of each ray.
    """
    m, n = A.shape
    labels = np.empty(m, dtype=np.int64)
    occupied = np.zeros((n, 4), dtype=bool)
    for r in range(m):
        cells = A.indices[A.indptr[r]:A.indptr[r + 1]]
        free = ~occupied[cells].any(axis=0)
        hit = np.flatnonzero(free)
        if hit.size == 0:
            occupied = np.concatenate([occupied, np.zeros_like(occupied)], axis=1)
            c = int(free.shape[0])
        else:
            c = int(hit[0])
        occupied[cells, c] = True
        labels[r] = c
    return labels


def _initial_volume(P: Projector, b: np.ndarray, start: str) -> np.ndarray:
    """The start of MART/SMART: a uniform volume, or MLOS.

    ``"uniform"``: one value c for every cell, with ``A (c 1)`` matching ``b``
    on average. ``"mlos"``: the geometric mean of the measurements along every
    cell's lines of sight, ``exp((A^T log b)_j / (A^T 1)_j)`` (the product of
    the camera images taken to the power 1/l, so that it keeps the units of b);
    a cell that a zero measurement sees starts at zero (multiplicative line of
    sight, Atkinson and Soria 2009).

    References
    ----------
    .. [1] C. Atkinson, J. Soria, "An efficient simultaneous reconstruction
       technique for tomographic particle image velocimetry", Exp. Fluids 47,
       553-568 (2009), doi:10.1007/s00348-009-0728-0
    """
    n = P.shape[1]
    colsum = P.back(np.ones(P.shape[0]))
    if start == "uniform":
        total = float(colsum.sum())
        c = float(b.sum()) / total if total > 0 else 0.0
        return np.full(n, c)
    dark = b <= 0
    with np.errstate(divide="ignore"):
        logb = np.where(dark, 0.0, np.log(np.where(dark, 1.0, b)))
    s = P.back(logb)
    zero = P.back(dark.astype(np.float64)) > 0
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        x0 = np.exp(s / colsum)
    x0[zero | (colsum == 0)] = 0.0
    return x0


def _run_sweeps(sweep, project, b: np.ndarray, n_sweeps: int, tol: float | None,
                record: bool):
    """Run ``sweep`` up to ``n_sweeps`` times; stop when ``||Ax - b|| <= tol ||b||``.

    ``project`` returns ``A x`` for the current x (only called when a residual
    is needed). Returns ``(sweeps run, status, message, history or None)``.
    """
    history = [] if record else None
    bnorm = float(np.linalg.norm(b)) or 1.0
    status, message, it = SolveStatus.COMPLETED, f"ran {n_sweeps} sweeps", 0
    for it in range(1, n_sweeps + 1):
        sweep()
        if record or tol is not None:
            res = float(np.linalg.norm(project() - b))
            if record:
                history.append(res)
            if tol is not None and res <= tol * bnorm:
                status, message = SolveStatus.CONVERGED, (
                    f"relative residual {res / bnorm:.2e} <= tol after {it} sweeps")
                break
    return it, status, message, history


def _multiplicative_sweeps(P: Projector, b: np.ndarray, sweep, x: np.ndarray, n_sweeps: int,
                           tol: float | None, record: bool):
    """:func:`_run_sweeps` with the residual taken in float64 through ``P``."""
    return _run_sweeps(sweep, lambda: P.forward(x.astype(np.float64)), b, n_sweeps, tol, record)


def mart(P: Projector, b: np.ndarray, *, n_sweeps: int, relaxation: float, start: str,
         blocks: np.ndarray | None, tol: float | None, record: bool,
         dtype: type = np.float64, threads: int | None = None):
    """Multiplicative ART: ``E_j *= (I_i / sum_j w_ij E_j)^(mu w_ij)``.

    Rays are processed block by block: within a block no two rays share a cell,
    so the simultaneous update equals the sequential one. ``blocks`` are the
    camera labels for lattice geometries; by default a greedy colouring, which
    needs a stored matrix.

    Each block B updates ``x_j *= exp(mu (A_B^T log(b_B / A_B x))_j)`` through
    its :class:`~tomorecon.solvers._sweep_ops.SweepOps`; a stored block whose
    cells lie on one ray each (a camera of a lattice, a colouring block) does
    ``x_j *= (b_i / (A_B x)_i)^(mu w_ij)`` in one compiled pass. ``threads``:
    the count for the compiled kernels (None: as set, see
    :func:`tomorecon.core.threads.using_threads`); the result does not depend on it.

    References
    ----------
    .. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
       "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
       doi:10.1007/s00348-006-0212-z
    """
    from tomorecon.solvers._sweep_ops import kernel, sweep_ops

    if blocks is None:
        if not P.has_matrix:
            raise TomoreconError("blocks: a projector without a stored matrix needs ray blocks "
                                 "(its cameras, or 'rays'); the greedy colouring needs A")
        blocks = greedy_ray_blocks(sp.csr_array(P.as_matrix()))
    dtype = np.dtype(dtype)
    labels = np.unique(blocks)
    with using_threads(threads) as n_threads:
        parts = []
        for lab in labels:
            rows = np.flatnonzero(blocks == lab).astype(np.int64)
            ops = sweep_ops(P, dtype, rows)
            bb = np.ascontiguousarray(b[rows], dtype=dtype)
            step = getattr(ops, "disjoint_step", None) if getattr(ops, "disjoint", False) \
                else None
            parts.append((ops, bb, step, np.empty(rows.size, dtype=dtype),
                          kernel("log_ratio", rows.size)))
        mu = np.full(P.shape[1], relaxation, dtype=dtype)
        x = np.ascontiguousarray(_initial_volume(P, b, start), dtype=dtype)

        def sweep() -> None:
            for ops, bb, step, logr, log_ratio in parts:
                if step is not None:
                    step(x, bb, relaxation)
                    continue
                fused = getattr(ops, "forward_log_ratio", None)
                if fused is not None:
                    fused(x, bb, logr)
                else:
                    ops.forward(x, logr)
                    log_ratio(bb, logr, logr)
                ops.update(x, logr, mu)

        it, status, message, history = _multiplicative_sweeps(P, b, sweep, x, n_sweeps, tol,
                                                              record)
    return x.astype(np.float64), it, status, message, history, {
        "n_blocks": int(labels.size), "start": start, "relaxation": relaxation,
        "dtype": dtype.name, "threads": n_threads}


def smart(P: Projector, b: np.ndarray, *, n_sweeps: int, relaxation: float, start: str,
          tol: float | None, record: bool, dtype: type = np.float64,
          threads: int | None = None):
    """Simultaneous MART: ``E_j *= prod_i (I_i / (A E)_i)^(mu w_ij / sum_i w_ij)``.

    One sweep is ``x *= exp(mu / colsum * A^T log(b / A x))`` through the
    projector's :class:`~tomorecon.solvers._sweep_ops.SweepOps` (compiled
    kernels for a stored matrix); cells no ray sees (colsum 0) stay as they
    are. ``threads`` as for :func:`mart`.

    References
    ----------
    .. [1] C. Atkinson, J. Soria, "An efficient simultaneous reconstruction
       technique for tomographic particle image velocimetry", Exp. Fluids 47,
       553-568 (2009), doi:10.1007/s00348-009-0728-0
    """
    from tomorecon.solvers._sweep_ops import kernel, sweep_ops

    dtype = np.dtype(dtype)
    with using_threads(threads) as n_threads:
        ops = sweep_ops(P, dtype)
        log_ratio = kernel("log_ratio", P.shape[0])
        colsum = np.asarray(ops.colsum(), dtype=np.float64)
        scale = np.where(colsum > 0, relaxation / np.where(colsum > 0, colsum, 1.0),
                         0.0).astype(dtype)
        bd = np.ascontiguousarray(b, dtype=dtype)
        logr = np.empty(P.shape[0], dtype=dtype)
        x = np.ascontiguousarray(_initial_volume(P, b, start), dtype=dtype)
        fused = getattr(ops, "forward_log_ratio", None)

        def sweep() -> None:
            if fused is not None:
                fused(x, bd, logr)
            else:
                ops.forward(x, logr)
                log_ratio(bd, logr, logr)  # b = 0 on a lit ray: -inf, its cells go to 0
            ops.update(x, logr, scale)

        it, status, message, history = _multiplicative_sweeps(P, b, sweep, x, n_sweeps, tol,
                                                              record)
    return x.astype(np.float64), it, status, message, history, {
        "start": start, "relaxation": relaxation, "dtype": dtype.name, "threads": n_threads}


# --- nonnegative l1-regularised least squares ----------------------------------------------


def _op(A) -> LinearOperator:
    return A if isinstance(A, LinearOperator) else aslinearoperator(A)


def lipschitz(A, n_iter: int = 50, rng: int = 0) -> float:
    """``||A||_2^2`` by power iteration on ``A^T A`` (an upper estimate, +2 %)."""
    op = _op(A)
    v = np.random.default_rng(rng).standard_normal(op.shape[1])
    v /= np.linalg.norm(v)
    lam = 0.0
    for _ in range(n_iter):
        w = op.rmatvec(op.matvec(v))
        lam_new = float(np.linalg.norm(w))
        if lam_new == 0:
            return 1.0
        v = w / lam_new
        if abs(lam_new - lam) <= 1e-6 * lam_new:
            lam = lam_new
            break
        lam = lam_new
    return 1.02 * lam


def default_lambda(A, b: np.ndarray, noise_std: float | None) -> float:
    """The regularisation weight used when none is given.

    * With a known noise level sigma: ``sigma sqrt(2 log n) max_j ||a_j||``, the
      universal threshold of Donoho and Johnstone scaled to the columns, which
      keeps pure noise out of the solution with high probability.
    * Without: ``1e-4 ||A^T b||_inf``. ``||A^T b||_inf`` is the smallest lambda
      whose solution is x = 0; a ten-thousandth of it leaves a negligible
      shrinkage bias on noiseless data, which the debiasing step then removes.
    """
    op = _op(A)
    if noise_std is not None:
        n = op.shape[1]
        if sp.issparse(A) or isinstance(A, np.ndarray):
            M = sp.csc_array(A)
            col = float(np.sqrt(np.asarray(M.multiply(M).sum(axis=0))).max())
        else:  # a LinearOperator: every column norm is at most ||A||_2
            col = math.sqrt(lipschitz(A))
        return float(noise_std) * math.sqrt(2.0 * math.log(max(n, 2))) * col
    return 1e-4 * float(np.max(np.abs(op.rmatvec(b)))) if b.size else 0.0


def l1_nonneg(A, b: np.ndarray, *, lam: float | None, noise_std: float | None,
              max_iter: int, tol: float, debias: bool, record: bool):
    """FISTA with adaptive restart for ``min 1/2 ||Ax - b||^2 + lam sum(x)``, ``x >= 0``.

    FISTA is Beck and Teboulle's (2009) accelerated proximal gradient method.

    Stopping rule: the projected-gradient (fixed-point) residual
    ``L ||x - P(x - grad/L)||`` relative to ``||A^T b||`` falls below ``tol``.
    Restart (O'Donoghue and Candès, 2015) whenever the momentum points uphill.
    With ``debias``, the support found is refit by nonnegative least squares
    (projected gradient on the support only, lam = 0), which removes the
    shrinkage bias on noiseless data.

    References
    ----------
    .. [1] A. Beck, M. Teboulle, "A fast iterative shrinkage-thresholding algorithm
       for linear inverse problems", SIAM J. Imaging Sci. 2, 183-202 (2009),
       doi:10.1137/080716542
    .. [2] B. O'Donoghue, E. Candès, "Adaptive restart for accelerated gradient
       schemes", Found. Comput. Math. 15, 715-732 (2015),
       doi:10.1007/s10208-013-9150-3
    """
    op = _op(A)
    n = op.shape[1]
    if lam is None:
        lam = default_lambda(A, b, noise_std)
    L = lipschitz(A)
    scale = float(np.max(np.abs(op.rmatvec(b)))) if b.size else 1.0
    scale = scale or 1.0
    x = np.zeros(n)
    y = x.copy()
    t = 1.0
    history = [] if record else None
    status, message = SolveStatus.ITERATION_LIMIT, f"iteration limit {max_iter} reached"
    it = 0
    for it in range(1, max_iter + 1):
        grad = op.rmatvec(op.matvec(y) - b) + lam
        x_new = np.maximum(y - grad / L, 0.0)
        step = x_new - y
        # gradient-based restart: momentum opposes the descent direction
        if float(np.dot(step, x_new - x)) > 0:
            t = 1.0
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        y = x_new + ((t - 1.0) / t_new) * (x_new - x)
        # optimality measure at x_new
        g_x = op.rmatvec(op.matvec(x_new) - b) + lam
        pg = L * np.linalg.norm(x_new - np.maximum(x_new - g_x / L, 0.0))
        x, t = x_new, t_new
        if record:
            history.append(float(np.linalg.norm(op.matvec(x) - b)))
        if pg <= tol * scale:
            status, message = SolveStatus.CONVERGED, (
                f"projected-gradient residual {pg / scale:.2e} <= tol after {it} iterations")
            break
    info = {"lambda": float(lam), "lipschitz": L, "debiased": False}
    if debias and status is SolveStatus.CONVERGED:
        support = x > 1e-6 * max(float(x.max()), 1e-300)
        if support.any():
            x = _nnls_on_support(op, b, x, support, L, tol)
            info["debiased"] = True
    return x, it, status, message, history, info


def _nnls_on_support(op: LinearOperator, b: np.ndarray, x: np.ndarray, support: np.ndarray,
                     L: float, tol: float, max_iter: int = 5000) -> np.ndarray:
    """Nonnegative least squares restricted to ``support`` by accelerated projected gradient."""
    z = np.where(support, x, 0.0)
    y = z.copy()
    t = 1.0
    scale = float(np.max(np.abs(op.rmatvec(b)))) or 1.0
    for _ in range(max_iter):
        g = op.rmatvec(op.matvec(y) - b)
        g[~support] = 0.0
        z_new = np.maximum(y - g / L, 0.0)
        z_new[~support] = 0.0
        if float(np.dot(z_new - y, z_new - z)) > 0:
            t = 1.0
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        y = z_new + ((t - 1.0) / t_new) * (z_new - z)
        done = L * np.linalg.norm(z_new - z) <= 0.01 * tol * scale
        z, t = z_new, t_new
        if done:
            break
    return z
