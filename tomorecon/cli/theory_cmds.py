"""``tomorecon thresholds`` and ``tomorecon advise``: the theory at the command line."""

from __future__ import annotations

import argparse
import math
import os

from tomorecon.cli._common import (
    UsageError,
    add_geometry_arguments,
    add_memory_argument,
    dump_json,
    format_grid,
    format_table,
    memory_limit,
    nonneg_int,
    parse_d_list,
    parse_int,
    pos_int,
)
from tomorecon.cli.advise_case_cmd import (
    add_case_arguments,
    check_lattice_form,
    run_case_advice,
)
from tomorecon.core.memory import MAX_TRIALS, check_count
from tomorecon.core.progress import task
from tomorecon.geometry import build_geometry, check_geometry_memory
from tomorecon.io.writers import atomic_path
from tomorecon.pipeline.uniqueness_point import DEFAULT_TRIALS, measure_uniqueness_point
from tomorecon.theory import THRESHOLD_NAMES, CriticalSparsities, critical_sparsities
from tomorecon.theory.advice import seeding_advice
from tomorecon.theory.critical import THRESHOLD_LABELS, THRESHOLD_SOURCES

METHODS = ("closed", "exact", "mc")
METHOD_LABELS = {"closed": "the paper's closed form", "exact": "exact evaluation from A",
                 "mc": "Monte Carlo"}


def add_theory_commands(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "thresholds",
        **common,
        help="critical sparsities (k_delta, tilde k_delta, k_crit, k_opt, k_1/delta)",
        description=(
            "Critical sparsities of a lattice geometry: where the expected reduced sizes "
            "N_R(k)/N_C(k) cross the paper's levels, in particles, relative sparsity "
            "k/d^(D-1), particles per pixel (ppp) and particles per cell. A criterion the ratio "
            "never reaches is reported as absent, with the reason."
        ),
    )
    add_geometry_arguments(p, d_help="resolution: a number, a list 10,20,30 or START:STOP:STEP "
                                     "(STOP included)")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="closed form (hexagon3, cube4; the default there), exact from the matrix "
                        "(default elsewhere) or Monte Carlo")
    p.add_argument("--trials", type=pos_int, default=200, metavar="T",
                   help="Monte-Carlo trials per particle count (default 200)")
    p.add_argument("--seed", type=nonneg_int, default=0, metavar="S",
                   help="Monte-Carlo seed (default 0)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object (a list of them for several d)")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="draw k/d^(D-1) against d for every criterion")
    add_memory_argument(p)
    p.set_defaults(func=run_thresholds)

    a = sub.add_parser(
        "advise",
        **common,
        help="seeding advice: guarantees for a lattice, measured advice for a rig (--case)",
        description=(
            "Lattice form (NAME --d D): the largest seeding for which unique recovery is "
            "guaranteed, in particles, particles per pixel and particles per cell: tilde "
            "k_delta (Proposition 3.6) for the plain matrix, k_crit (Proposition 3.7) for the "
            "perturbed one; k_opt and k_1/delta are the limits beyond which no guarantee "
            "holds. With --measure, also where half of random seedings are certified unique. "
            "Rig form (--case CASE.toml): simulate the case's rig, volume and imaging at a "
            "ladder of seeding densities, several independent seedings each, on Dask; "
            "reconstruct and score each against its truth, and report the largest ppp that "
            "meets --require, with an interval, a table per ppp and, with -o, a figure of "
            "each measure against ppp with the rig's Monte-Carlo thresholds."
        ),
    )
    add_geometry_arguments(a, d_help="resolution parameter d (lattice form)", optional=True)
    a.add_argument("--perturbed", action="store_true",
                   help="advice for the perturbed matrix (rests on k_crit)")
    a.add_argument("--method", default=None, metavar="M",
                   help="lattice form: how N_R, N_C are computed, closed, exact or mc "
                        "(default: closed form where one exists); --case: the reconstruction "
                        "method, lp, l1, mart or smart (default: the case's)")
    a.add_argument("--measure", action="store_true",
                   help="also measure where half of random seedings are certified unique "
                        "(bisection on k), for the plain and the perturbed matrix")
    a.add_argument("--trials", type=pos_int, default=None, metavar="T",
                   help="Monte-Carlo trials per particle count (default 200); with --measure, "
                        f"instances per evaluated k (default {DEFAULT_TRIALS}, at least 2); "
                        "with --case, independent seedings per ppp (default 3, at least 2)")
    a.add_argument("--seed", type=nonneg_int, default=None, metavar="S",
                   help="Monte-Carlo seed; with --measure, the seed of every instance "
                        "(default 0); with --case, of every seeding (default: the case's)")
    a.add_argument("--workers", type=nonneg_int, default=None, metavar="N",
                   help="with --measure or --case, processes working side by side (default: "
                        "every core; --case 0: in this process); the answer does not "
                        "depend on it")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    a.add_argument("--plot", default=None, metavar="FILE.png",
                   help="with --measure, draw the certified-unique fraction against k with "
                        "the 50 %% point and the guarantee (with --case the figure goes to -o)")
    add_case_arguments(a)
    add_memory_argument(a)
    a.set_defaults(func=run_advise)


def _check_sizes(args: argparse.Namespace, d_max: int) -> int | None:
    """The ``--max-memory`` limit, after refusing ``--trials`` and the largest geometry."""
    limit = memory_limit(args)
    if args.method == "mc":
        check_count("argument --trials", args.trials, MAX_TRIALS,
                    "Monte-Carlo trials per particle count")
    check_geometry_memory(args.name, d_max, n_cameras=args.cameras, n_layers=args.layers,
                          max_memory=limit)
    return limit


def _compute(args: argparse.Namespace, d: int, limit: int | None = None) -> CriticalSparsities:
    geom = build_geometry(args.name, d, n_cameras=args.cameras, n_layers=args.layers,
                          max_memory=limit)
    if args.method == "closed" and args.name not in ("hexagon3", "cube4"):
        raise UsageError(f"argument --method: 'closed' exists only for hexagon3 and cube4, "
                         f"not {args.name}; use exact or mc")
    if args.method == "mc" and args.trials < 2:
        raise UsageError("argument --trials: Monte Carlo needs at least 2 trials")
    return critical_sparsities(geom, args.method, n_trials=args.trials, rng=args.seed,
                               max_memory=limit)


def _fmt(value: float | None, digits: int = 4) -> str:
    return "—" if value is None else f"{value:.{digits}g}"


def _single_table(c: CriticalSparsities) -> str:
    g = c.geometry
    dim_exp = g["dim"] - 1
    head = (f"{g['name']} d={g['d']}: {g['n_cameras']} cameras, {g['n_rays']:,} rays, "
            f"{g['n_cells']:,} cells, {c.pixels_per_camera:,.0f} pixels per camera "
            f"({METHOD_LABELS[c.method]})")
    rows, notes = [], []
    for name in THRESHOLD_NAMES:
        t = c[name]
        rows.append([THRESHOLD_LABELS[name], "—" if t.level is None else f"{t.level:.4g}",
                     "—" if t.k is None else f"{t.k:.1f}", _fmt(t.relative), _fmt(t.ppp),
                     _fmt(t.per_cell), THRESHOLD_SOURCES[name]])
        if t.k is None:
            notes.append(f"{THRESHOLD_LABELS[name]} absent: {t.reason}")
    header = ["criterion", "level", "k", f"k/d^{dim_exp}", "ppp", "per cell", "definition"]
    grid = format_grid(header, rows)
    return "\n".join([head, "", grid, *(["", *notes] if notes else [])])


def _multi_table(results: list[CriticalSparsities]) -> str:
    g = results[0].geometry
    dim_exp = g["dim"] - 1
    labels = [THRESHOLD_LABELS[n] for n in THRESHOLD_NAMES]
    k_rows = [[str(c.geometry["d"])] + ["—" if c[n].k is None else f"{c[n].k:.1f}"
                                        for n in THRESHOLD_NAMES] for c in results]
    rel_rows = [[str(c.geometry["d"])] + [_fmt(c[n].relative) for n in THRESHOLD_NAMES]
                for c in results]
    ppp_rows = [[str(c.geometry["d"])] + [_fmt(c[n].ppp) for n in THRESHOLD_NAMES]
                for c in results]
    head = (f"{g['name']}, {g['n_cameras']} cameras ({METHOD_LABELS[results[0].method]}); "
            "— marks a criterion the ratio N_R/N_C never reaches")
    return "\n\n".join([
        head,
        "particles k\n" + format_grid(["d", *labels], k_rows),
        f"relative sparsity k/d^{dim_exp}\n" + format_grid(["d", *labels], rel_rows),
        "particles per pixel\n" + format_grid(["d", *labels], ppp_rows),
    ])


def run_thresholds(args: argparse.Namespace) -> int:
    ds = parse_d_list(args.d)
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UsageError(f"argument --plot: must name a .png file, got {args.plot!r}")
    limit = _check_sizes(args, max(ds))
    results = []
    with task(f"thresholds of {args.name}", len(ds), "d") as t:
        for d in ds:
            results.append(_compute(args, d, limit))
            t.advance()
    if args.plot is not None:
        from tomorecon.viz.figures import plot_critical_curves

        with atomic_path(args.plot) as tmp:  # never a half-written picture
            plot_critical_curves(results, tmp)
    if args.json:
        payload = [c.to_dict() for c in results]
        print(dump_json(payload[0] if len(payload) == 1 else payload))
    else:
        print(_single_table(results[0]) if len(results) == 1 else _multi_table(results))
        if args.plot is not None:
            print(f"\nplot written to {args.plot}")
    return 0


def _measured_advice(args: argparse.Namespace, d: int) -> int:
    """``advise --measure``: the guarantee and the measured 50 % point, both matrices."""
    trials = DEFAULT_TRIALS if args.trials is None else args.trials
    if trials < 2:
        raise UsageError("argument --trials: --measure needs at least 2 instances per k")
    check_count("argument --trials", trials, MAX_TRIALS, "instances per evaluated k")
    args.trials = 200
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UsageError(f"argument --plot: must name a .png file, got {args.plot!r}")
    limit = _check_sizes(args, d)
    crit = _compute(args, d, limit)
    out = []
    for perturbed in (False, True):
        kind = "perturbed" if perturbed else "plain"
        point = measure_uniqueness_point(args.name, d, perturbed=perturbed,
                                         n_cameras=args.cameras, trials=trials,
                                         seed=args.seed, max_memory=limit,
                                         n_workers=args.workers or os.cpu_count() or 1,
                                         progress=f"uniqueness point, {kind} matrix")
        out.append((seeding_advice(crit, perturbed=perturbed), point))
    if args.plot is not None:
        from tomorecon.viz.advice_figures import plot_uniqueness_points

        with atomic_path(args.plot) as tmp:  # never a half-written picture
            plot_uniqueness_points(out, tmp)
    if args.json:
        print(dump_json({**crit.geometry, "matrices": [
            {"matrix": "perturbed" if adv.perturbed else "plain", "guarantee": adv.to_dict(),
             "measured": pt.to_dict()} for adv, pt in out]}))
        return 0
    g = crit.geometry
    rows = []
    for adv, pt in out:
        lo, hi = pt.k_interval
        rows.append([
            "perturbed" if adv.perturbed else "plain",
            "no limit" if adv.k is None
            else f"{math.floor(adv.k)} ({THRESHOLD_LABELS[adv.criterion]})",
            "—" if pt.k50 is None else f"{pt.k50:.0f}",
            f"{'—' if lo is None else lo} to {'—' if hi is None else hi}",
            f"{pt.n_instances} ({len(pt.rows)} k's)", f"{pt.seconds:.0f} s"])
    header = ["matrix", "guarantee k (guarantee)", "measured 50 % k (certificate)",
              f"interval ({pt.confidence:.0%} Wilson)", "instances", "time"]
    print(f"{g['name']} d={d}: {g['n_cameras']} cameras, {g['n_cells']:,} cells; seed "
          f"{args.seed}, {trials} instances per k in the bisection")
    print()
    print(format_grid(header, rows))
    print()
    print("The two answer different questions and do not contradict each other. The "
          "guarantee (Propositions 3.6, 3.7) is a bound that holds with high probability: "
          "seed below it to be safe. The measurement is where half of random seedings are "
          "certified unique by the uniqueness certificate: beyond it ghosts are the rule. "
          "When you must choose, believe the measurement for what typically happens and "
          "the guarantee for what is safe; both assume exact, noise-free data (for noise and "
          "your camera rig, use advise --case).")
    if args.plot is not None:
        print(f"\nfigure: {args.plot}")
    return 0


def run_advise(args: argparse.Namespace) -> int:
    if args.case is not None:
        return run_case_advice(args)
    check_lattice_form(args)
    for value, name in ((args.name, "NAME"), (args.d, "--d")):
        if value is None:
            raise UsageError(f"argument {name}: required (or give --case CASE.toml for "
                             f"measured advice on a rig)")
    if args.method is not None and args.method not in METHODS:
        raise UsageError(f"argument --method: invalid choice: {args.method!r} (choose from "
                         f"{', '.join(METHODS)}; lp, l1, mart and smart go with --case)")
    if args.workers == 0:
        raise UsageError("argument --workers: must be >= 1 with --measure")
    if args.plot is not None and not args.measure:
        raise UsageError("argument --plot: only with --measure (or -o DIR with --case)")
    if args.seed is None:
        args.seed = 0
    d = parse_int("--d", args.d)
    if args.measure:
        return _measured_advice(args, d)
    if args.trials is None:
        args.trials = 200
    advice = seeding_advice(_compute(args, d, _check_sizes(args, d)), perturbed=args.perturbed)
    if args.json:
        print(dump_json(advice.to_dict()))
        return 0
    rows = [("geometry", f"{advice.geometry['name']} d={d}, {advice.geometry['n_cameras']} "
                         f"cameras, {'perturbed' if advice.perturbed else 'plain'} matrix"),
            ("rests on", f"{THRESHOLD_LABELS[advice.criterion]} "
                         f"({THRESHOLD_SOURCES[advice.criterion]})"),
            ("evidence", "guarantee" if args.method != "mc" else "Monte Carlo")]
    if advice.k is None:
        rows.append(("largest seeding", "no limit from this criterion"))
    else:
        rows += [("largest seeding", f"{math.floor(advice.k)} particles "
                                     f"({THRESHOLD_LABELS[advice.criterion]} = {advice.k:.1f})"),
                 ("particles/pixel", f"{advice.ppp:.4g} ppp"),
                 ("particles/cell", f"{advice.per_cell:.4g}")]
    for name, t in advice.limits.items():
        rows.append((f"limit {THRESHOLD_LABELS[name]}",
                     "absent" if t.k is None else f"{t.k:.0f} particles ({t.ppp:.4g} ppp)"))
    print(format_table(rows))
    print()
    print(advice.message)
    print()
    print("This is a guarantee for exact, noise-free data; advise NAME --d D --measure adds "
          "where half of random seedings are certified unique, and advise --case measures a "
          "camera rig with its noise.")
    return 0
