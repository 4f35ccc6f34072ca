"""``solve``: one entry point for every reconstruction method.

Like :func:`scipy.optimize.linprog`: one public dispatcher, private backends,
one result type (:class:`SolveResult`) and one status table.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from scipy.sparse.linalg import LinearOperator

from tomorecon.core.checks import (
    as_measurements,
    as_real_array,
    check_bool,
    check_float,
    check_int,
)
from tomorecon.core.errors import TomoreconError
from tomorecon.core.threads import available_cores
from tomorecon.projection.matrix import as_projector
from tomorecon.projection.reduce import ReducedSystem, reduce_system
from tomorecon.solvers._highs import ALGORITHMS, MAX_TOLERANCE, MIN_TOLERANCE, _pow2_scale
from tomorecon.solvers.result import SolveResult, SolveStatus

Method = Literal["lp", "l1", "mart", "smart", "ipr"]
METHODS: tuple[str, ...] = ("lp", "l1", "mart", "smart", "ipr")

_OPTIONS = {
    "lp": {"objective": None, "box": False, "algorithm": "ipm", "time_limit": None,
           "lp_tol": None},
    "l1": {"lam": None, "noise_std": None, "max_iter": 5000, "tol": 1e-8, "debias": True,
           "record_history": False},
    "mart": {"n_sweeps": 50, "relaxation": 1.0, "start": "uniform", "blocks": None,
             "tol": None, "record_history": False, "dtype": "float64", "threads": None},
    "smart": {"n_sweeps": 50, "relaxation": 1.0, "start": "uniform", "tol": None,
              "record_history": False, "dtype": "float64", "threads": None},
    "ipr": {"n_outer": 20, "n_refine": 4, "min_intensity": 0.1, "max_dark": 1, "rng": None},
}


def method_options(method: str) -> dict:
    """The options of a method with their defaults.

    Raises
    ------
    TomoreconError
        For a method that is not one of :data:`METHODS`, named in the message.
    """
    if not isinstance(method, str) or method not in _OPTIONS:
        raise TomoreconError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    return dict(_OPTIONS[method])


def _check_options(method: str, options: dict) -> dict:
    allowed = method_options(method)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise TomoreconError(
            f"unknown option{'s' if len(unknown) > 1 else ''} {', '.join(unknown)} for method "
            f"{method!r}; allowed: {', '.join(sorted(allowed))}"
        )
    allowed.update(options)
    return allowed


def _optional(name: str, value: object, **bounds) -> float | None:
    return None if value is None else check_float(name, value, **bounds)


def _validated_options(method: str, opts: dict, m: int, n: int) -> dict:
    """Every option of ``method`` checked and named, before anything is solved.

    The checks do not depend on the data, so an empty or all-zero system
    refuses a bad option exactly as a full one does.
    """
    out = dict(opts)
    if method == "lp":
        if opts["objective"] is not None:
            c = as_real_array("objective", opts["objective"])
            if c.shape != (n,):
                raise TomoreconError(f"objective must have one cost per cell ({n}), "
                                     f"got shape {c.shape}")
            if not np.all(np.isfinite(c)):
                raise TomoreconError("objective must be finite (found NaN or inf)")
            out["objective"] = c
        out["box"] = check_bool("box", opts["box"])
        if not isinstance(opts["algorithm"], str) or opts["algorithm"] not in ALGORITHMS:
            raise TomoreconError(f"algorithm must be one of {', '.join(ALGORITHMS)}; "
                                 f"got {opts['algorithm']!r}")
        out["time_limit"] = _optional("time_limit", opts["time_limit"], minimum=0.0,
                                      strict=True)
        out["lp_tol"] = _optional("lp_tol", opts["lp_tol"], minimum=MIN_TOLERANCE,
                                  maximum=MAX_TOLERANCE)
        return out
    if method == "ipr":
        out["n_outer"] = check_int("n_outer", opts["n_outer"], minimum=1)
        out["n_refine"] = check_int("n_refine", opts["n_refine"], minimum=1)
        out["min_intensity"] = check_float("min_intensity", opts["min_intensity"], minimum=0.0)
        out["max_dark"] = check_int("max_dark", opts["max_dark"], minimum=0)
        return out
    out["record_history"] = check_bool("record_history", opts["record_history"])
    if method == "l1":
        out["max_iter"] = check_int("max_iter", opts["max_iter"], minimum=1)
        out["tol"] = check_float("tol", opts["tol"], minimum=0.0)
        out["lam"] = _optional("lam", opts["lam"], minimum=0.0)
        out["noise_std"] = _optional("noise_std", opts["noise_std"], minimum=0.0)
        out["debias"] = check_bool("debias", opts["debias"])
        return out
    out["n_sweeps"] = check_int("n_sweeps", opts["n_sweeps"], minimum=1)
    out["relaxation"] = check_float("relaxation", opts["relaxation"], minimum=0.0, strict=True)
    if opts["start"] not in ("uniform", "mlos"):
        raise TomoreconError(f"start must be 'uniform' or 'mlos', got {opts['start']!r}")
    out["tol"] = _optional("tol", opts["tol"], minimum=0.0)
    if opts["dtype"] not in ("float64", "float32"):
        raise TomoreconError(f"dtype must be 'float64' or 'float32', got {opts['dtype']!r}")
    if opts["threads"] is not None:
        out["threads"] = check_int("threads", opts["threads"], minimum=1,
                                   maximum=available_cores())
    if method == "mart":
        blocks = opts["blocks"]
        if isinstance(blocks, str):
            if blocks != "rays":
                raise TomoreconError(f"blocks must be 'rays', an array of ray labels or None, "
                                     f"got {blocks!r}")
        elif blocks is not None:
            blocks = as_real_array("blocks", blocks, None)
            if blocks.shape != (m,):
                raise TomoreconError(f"blocks must hold one label per ray of the full system "
                                     f"({m}), got shape {blocks.shape}")
            if not np.all(np.isfinite(blocks)):
                raise TomoreconError("blocks must hold finite labels (found NaN or inf)")
            out["blocks"] = blocks
    return out


def solve(A: object, b: object, method: str = "lp", *, reduce: bool = True,
          zero_tol: float = 0.0, **options) -> SolveResult:
    """Reconstruct ``x >= 0`` from ``A x = b``.

    Parameters
    ----------
    A : Projector, sparse or dense matrix, shape (m, n)
        Nonnegative projection: a lattice geometry, a camera ImagingSystem, a
        matrix, or any projector of the :class:`~tomorecon.core.protocols.Projector`
        protocol, stored or matrix-free (:class:`~tomorecon.projection.OperatorProjector`;
        every method but ``"lp"``). A projector with cameras supplies its camera
        blocks to MART. A bare ``scipy.sparse.linalg.LinearOperator``, which
        may have negative entries, is accepted by ``"l1"`` with ``reduce=False``
        only.
    b : array_like, shape (m,)
        Nonnegative measurements.
    method : {"lp", "l1", "mart", "smart", "ipr"}
        ``"lp"``: HiGHS (highspy) over ``{x >= 0, A x = b}`` or the box
        ``[0, 1]^n``; ``"l1"``: ``min 1/2 ||Ax - b||^2 + lam ||x||_1``, x >= 0,
        by FISTA (Beck and Teboulle 2009) with adaptive restart (O'Donoghue and
        Candès 2015); ``"mart"``: multiplicative ART (Elsinga et al. 2006);
        ``"smart"``: simultaneous MART (Atkinson and Soria 2009); ``"ipr"``:
        Iterative Particle Reconstruction on the rays (Wieneke 2013): particles
        added where every ray is lit, refined by nonnegative least squares and
        removed when weak (:func:`tomorecon.solvers.ipr_rays.ipr_rays`); on
        camera images :func:`tomorecon.camera.ipr.ipr` works in particle space.
    reduce : bool, default True
        Solve the reduced system of Proposition 2.2 and lift the solution back;
        False solves the full system (for comparison).
    zero_tol : float, default 0.0
        Measurements ``<= zero_tol`` count as zero in the reduction. A ray that
        measures more although every cell it crosses is proven empty makes the
        data inconsistent: status ``infeasible`` for every method when
        ``zero_tol == 0`` (exact data) and for ``"lp"`` always; with a positive
        ``zero_tol`` (noisy camera data) the iterative methods keep their status
        and the count is in the message and ``info["dark_rays"]``.
    **options
        ``lp``: ``objective`` (length-n finite costs, default all ones:
        minimum l1 norm), ``box`` (bool: x in [0, 1]^n), ``algorithm`` ("ipm",
        "simplex", "choose", "pdlp"), ``time_limit`` (s, > 0), ``lp_tol``
        (HiGHS's feasibility tolerance relative to max b, from 1e-10 to 0.1).
        ``l1``: ``lam`` (default :func:`default_lambda`), ``noise_std``,
        ``max_iter`` (5000), ``tol`` (1e-8), ``debias`` (True),
        ``record_history``.
        ``mart``: ``n_sweeps`` (50), ``relaxation`` mu (1.0), ``start``
        ("uniform" or "mlos"), ``blocks`` (ray block labels; default the
        cameras of a LatticeGeometry, else a greedy colouring into blocks of
        disjoint rays, which makes block MART equal to ray-by-ray MART; the
        string "rays" processes one ray at a time), ``tol`` (stop when
        ``||Ax - b|| <= tol ||b||``), ``record_history``, ``dtype``
        ("float64", or "float32" for speed at single precision), ``threads``
        (threads of the compiled kernels, from 1 to the cores available;
        default None: :func:`tomorecon.core.threads.get_threads`; the result
        is the same, to the bit, for any count).
        ``smart``: as mart without ``blocks``.
        ``ipr``: ``n_outer`` (20), ``n_refine`` (4), ``min_intensity`` (0.1, in
        the units of b: particles weaker than this are removed as ghosts),
        ``max_dark`` (1: rays a candidate may have emptied once the strict rule
        stalls; 0 is the strict rule), ``rng`` (ties only).

    Returns
    -------
    SolveResult
        Always with a status: a backend that fails (HiGHS refusing the model,
        an overflow) gives ``numerical_trouble`` or ``unknown`` and says why
        in ``message``, with ``x`` zero where it produced no finite values.
        An empty or all-zero system gives ``x = 0`` with status ``optimal``
        (lp) or ``converged``; rays that measure light but cross no cell
        make it ``infeasible``.

    Raises
    ------
    TomoreconError
        For an unknown method or option, an option out of its range, or bad
        ``A`` or ``b`` (wrong shape, negative, NaN, inf or complex entries),
        each named as written here. Options are checked before anything is
        solved, whatever the data.
    TypeError
        If ``A`` or ``b`` is not a matrix, projector or array of numbers.

    Notes
    -----
    MART, SMART and l1 solve for ``b / s``, with ``s`` the power of two that
    brings ``max b`` into [1, 2), and scale back: exact in floating point, it
    leaves their iterates unchanged (scaled) and keeps measurements from
    1e-300 to 1e300 away from overflow. The LP backend scales ``A``, ``b``,
    the costs and the box bound the same way before HiGHS sees them.

    References
    ----------
    .. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden, "Tomographic
       particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
       doi:10.1007/s00348-006-0212-z
    .. [2] C. Atkinson, J. Soria, "An efficient simultaneous reconstruction
       technique for tomographic particle image velocimetry", Exp. Fluids 47,
       553-568 (2009), doi:10.1007/s00348-009-0728-0
    .. [3] A. Beck, M. Teboulle, "A fast iterative shrinkage-thresholding algorithm
       for linear inverse problems", SIAM J. Imaging Sci. 2, 183-202 (2009),
       doi:10.1137/080716542
    .. [4] B. O'Donoghue, E. Candès, "Adaptive restart for accelerated gradient
       schemes", Found. Comput. Math. 15, 715-732 (2015),
       doi:10.1007/s10208-013-9150-3
    .. [5] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
       reconstruction properties of discrete tomography: application to
       experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
       doi:10.3233/FI-2013-865
    """
    t0 = time.perf_counter()
    opts = _check_options(method, options)
    reduce = check_bool("reduce", reduce)
    if isinstance(A, LinearOperator):
        # a general operator may have negative entries, which the reduction cannot read
        if method != "l1" or reduce:
            raise TomoreconError("A as a LinearOperator works only with method 'l1' and "
                                 "reduce=False; wrap a nonnegative one in "
                                 "tomorecon.projection.OperatorProjector for the others")
        if np.dtype(A.dtype).kind not in "biuf":
            raise TomoreconError(f"A must be a real operator, got dtype {A.dtype}")
        P = None
        m, n = A.shape
    else:
        P = as_projector(A)
        m, n = P.shape
    if method == "lp" and P is not None and not P.has_matrix:
        raise TomoreconError("method 'lp' needs a stored matrix; this projector computes "
                             "A x on the fly (use 'l1', 'mart' or 'smart')")
    b_full = as_measurements("b", b, m).copy()
    zero_tol = check_float("zero_tol", zero_tol, minimum=0.0)
    opts = _validated_options(method, opts, m, n)
    blocks_full = P.ray_camera if P is not None and P.has_cameras else None

    red: ReducedSystem | None = None
    if reduce:
        red = reduce_system(P, b_full, tol=zero_tol)
        P_s, b_s = red.projector, red.b
        cols, rows = red.cols, red.rows
    else:
        P_s, b_s = (P if P is not None else A), b_full
        cols, rows = None, None

    # the iterative methods solve for b / scale, scale the power of two that
    # brings max b into [1, 2): exact, the same iterates scaled, and far from
    # overflow in squares and float32; the LP backend scales A, b, the costs
    # and the box bound itself (see _highs)
    # (IPR's min_intensity is in the units of b: it is not scaled either)
    scale = 1.0 if method in ("lp", "ipr") else _pow2_scale(b_s)
    x_s, n_iter, status, message, history, objective, info = _dispatch(
        method, P_s, b_s / scale, _scaled_options(method, opts, scale), m, n, cols, rows,
        blocks_full)
    if scale != 1.0:
        x_s = np.asarray(x_s, dtype=np.float64) * scale
        history = None if history is None else np.asarray(history, dtype=np.float64) * scale
        if objective is not None:  # quadratic for l1; inf if it leaves float64
            with np.errstate(over="ignore"):
                objective = float(np.float64(objective) * scale * (scale if method == "l1"
                                                                   else 1.0))
        if "lambda" in info:
            info = {**info, "lambda": info["lambda"] * scale}
    x = red.lift(x_s) if red is not None else np.asarray(x_s, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        bad = int(np.count_nonzero(~np.isfinite(x)))
        x = np.zeros_like(x)
        status, message = SolveStatus.NUMERICAL_TROUBLE, (
            f"{method} produced {bad} non-finite value(s) (overflow or underflow); x is set "
            f"to zero")
        info = {**info, "non_finite": bad}
        objective = None
    with np.errstate(over="ignore", invalid="ignore"):
        residual = _safe_norm((P.forward(x) if P is not None else A.matvec(x)) - b_full)
    if red is not None:
        # a ray that measured light although every cell it crosses is proven empty
        # by a zero measurement: no x >= 0 explains b, whatever the method
        dark = int(np.count_nonzero(red.projector.forward(np.ones(red.n_red)) == 0))
        info = {**info, "dark_rays": dark}
        if dark and (method == "lp" or zero_tol == 0.0):
            status, message = SolveStatus.INFEASIBLE, (
                f"infeasible: {dark} ray(s) measure light but every cell they cross is proven "
                f"empty by a zero measurement (inconsistent data)")
        elif dark:
            # with a positive zero tolerance the data are declared noisy: such rays
            # are noise above the threshold, and the iterative methods fit the rest
            message += (f"; {dark} ray(s) above zero_tol cross only cells proven empty "
                        f"(noise), left unexplained")
    return SolveResult(
        x=x, status=status, message=message, method=method, n_iter=int(n_iter),
        residual_norm=residual, seconds=time.perf_counter() - t0,
        history=None if history is None else np.asarray(history, dtype=np.float64),
        reduced=red, objective=objective, info=info,
    )


def _dispatch(method, P, b, opts, m_full, n_full, cols, rows, geom_blocks):
    m, n = P.shape
    if n == 0 or (m == 0 and method != "lp"):
        # nothing to reconstruct: x = 0 is the answer; with cells but no rays the
        # LP still has to look at its costs (the backend does), the others keep 0
        lit = int(np.count_nonzero(b > 0))
        if lit:
            status, message = SolveStatus.INFEASIBLE, (
                f"infeasible: {lit} ray(s) measure light but cross no cell")
        else:
            status = SolveStatus.OPTIMAL if method == "lp" else SolveStatus.CONVERGED
            message = "empty system: nothing to reconstruct (x = 0)"
        objective = {"lp": 0.0 if not lit else None,
                     "l1": 0.5 * float(b @ b)}.get(method)
        info = ({"algorithm": opts["algorithm"], "box": opts["box"],
                 "highs_status": "not run (empty system)"} if method == "lp" else {})
        return np.zeros(n), 0, status, message, None, objective, info
    if method == "lp":
        return _run_lp(P.as_matrix(), b, opts, n_full, cols)
    if method == "ipr":
        from tomorecon.solvers.ipr_rays import ipr_rays

        res = ipr_rays(P, b, n_outer=opts["n_outer"], n_refine=opts["n_refine"],
                       min_intensity=opts["min_intensity"], max_dark=opts["max_dark"],
                       rng=opts["rng"])
        info = {"particles": int(res.particles.size), "steps": [
            {"candidates": st.candidates, "added": st.added, "removed": st.removed,
             "particles": st.particles} for st in res.history]}
        return res.x, res.n_outer, res.status, res.message, res.residual_history, None, info
    from tomorecon.solvers import _iterative as it

    record = opts["record_history"]
    if method == "l1":
        if isinstance(P, LinearOperator):
            A = P
        elif P.has_matrix:
            A = P.as_matrix()
        else:
            A = LinearOperator(P.shape, matvec=P.forward, rmatvec=P.back, dtype=np.float64)
        x, k, status, msg, hist, info = it.l1_nonneg(
            A, b, lam=opts["lam"], noise_std=opts["noise_std"], max_iter=opts["max_iter"],
            tol=opts["tol"], debias=opts["debias"], record=record)
        op = A if isinstance(A, LinearOperator) else None
        r = (op.matvec(x) if op is not None else A @ x) - b
        obj = 0.5 * float(r @ r) + info["lambda"] * float(x.sum())
        return x, k, status, msg, hist, obj, info
    mu, start, tol = opts["relaxation"], opts["start"], opts["tol"]
    dtype = np.float64 if opts["dtype"] == "float64" else np.float32
    if method == "smart":
        x, k, status, msg, hist, info = it.smart(P, b, n_sweeps=opts["n_sweeps"], relaxation=mu,
                                                 start=start, tol=tol, record=record,
                                                 dtype=dtype, threads=opts["threads"])
        return x, k, status, msg, hist, None, info
    blocks = opts["blocks"]
    if isinstance(blocks, str):  # "rays", checked
        blocks = np.arange(m)
    else:
        if blocks is None:
            blocks = geom_blocks
        if blocks is not None:
            blocks = np.asarray(blocks)
            if rows is not None:
                blocks = blocks[rows]
    x, k, status, msg, hist, info = it.mart(P, b, n_sweeps=opts["n_sweeps"], relaxation=mu,
                                            start=start, blocks=blocks, tol=tol,
                                            record=record, dtype=dtype,
                                            threads=opts["threads"])
    return x, k, status, msg, hist, None, info


def _run_lp(A, b, opts, n_full, cols):
    from tomorecon.solvers._highs import solve_lp_split

    c = opts["objective"]
    n = A.shape[1]
    if c is None:
        c = np.ones(n)
    elif cols is not None:
        c = c[cols]
    upper = 1.0 if opts["box"] else None
    sol = solve_lp_split(A, b, c, upper=upper, algorithm=opts["algorithm"],
                         time_limit=opts["time_limit"], tol=opts["lp_tol"])
    x = sol.x if upper is None else np.minimum(sol.x, upper)
    info = {"algorithm": opts["algorithm"], "box": opts["box"],
            "highs_status": sol.highs_status}
    return x, sol.n_iter, sol.status, sol.message, None, sol.objective, info


def _scaled_options(method: str, opts: dict, scale: float) -> dict:
    """The options for ``b / scale``: l1's lam and noise_std are in the units of b."""
    if method != "l1" or scale == 1.0:
        return opts
    out = dict(opts)
    for key in ("lam", "noise_std"):
        if out[key] is not None:
            out[key] = out[key] / scale
    return out


def _safe_norm(v: np.ndarray) -> float:
    """``||v||_2`` without overflow for entries near the float64 limit."""
    top = float(np.max(np.abs(v))) if v.size else 0.0
    if top == 0.0 or not np.isfinite(top):
        return top
    return top * float(np.linalg.norm(v / top))
