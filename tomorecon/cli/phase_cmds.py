"""``tomorecon phase`` (a sweep on Dask into SQLite) and ``tomorecon phase-plot``."""

from __future__ import annotations

import argparse
import sys

from tomorecon.cli._common import (
    UsageError,
    add_geometry_arguments,
    add_memory_argument,
    memory_limit,
    nonneg_int,
    parse_d_list,
    pos_int,
)
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import MAX_LIST_VALUES, MAX_SWEEP_INSTANCES, check_count
from tomorecon.io.writers import atomic_path


def parse_rho(text: str) -> tuple[float, ...]:
    """``START:STOP:STEP`` (STOP included) or a comma-separated list."""
    try:
        if ":" in text:
            start, stop, step = (float(p) for p in text.split(":"))
            if step <= 0 or stop < start:
                raise UsageError(f"argument --rho: need STEP > 0 and STOP >= START, got {text!r}")
            check_count("argument --rho", (stop - start) / step + 1, MAX_LIST_VALUES, "values")
            n = round((stop - start) / step) + 1
            return tuple(round(start + i * step, 10) for i in range(n))
        check_count("argument --rho", text.count(",") + 1, MAX_LIST_VALUES, "values")
        return tuple(float(p) for p in text.split(",") if p.strip())
    except TomoreconError:  # a list too long (a ValueError too): its own message
        raise
    except ValueError:
        raise UsageError(f"argument --rho: START:STOP:STEP or a list of numbers, got {text!r}") \
            from None


def add_phase_commands(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "phase", **common,
        help="phase-transition sweep over (d, rho) on Dask, stored in SQLite",
        description=(
            "Sweep the grid of the paper's Section 5: for every d and rho, TRIALS instances of "
            "k = rho d^(D-1) binary particles; record the reduced sizes, full column rank, "
            "uniqueness in the orthant and in [0,1]^n (certified) and exact recovery by each "
            "method. Runs on a local Dask cluster (one worker per core) or --scheduler; rows "
            "are committed as they arrive, and re-running the same command resumes. The "
            "whole sweep is checked before the store is opened. Exit status 0 when every "
            "instance is stored, 3 when some failed (they are not stored: the same command "
            "again retries them), 2 for bad input, 130 when interrupted. The store is "
            "complete in FILE.sqlite once the command ends; to copy it while a sweep is "
            "writing, use SQLite's backup (sqlite3 FILE.sqlite \".backup copy.sqlite\", or "
            "Python's sqlite3.Connection.backup), not cp."
        ),
    )
    # a sweep's spec has no layer count: hexagon3-layers sweeps use its default (d)
    add_geometry_arguments(p, d_help="d values: 10,20 or 10:30:10", d_metavar="LIST",
                           layers=False)
    p.add_argument("--rho", required=True, metavar="START:STOP:STEP",
                   help="relative sparsities rho (k = rho d^(D-1)), STOP included")
    p.add_argument("--trials", type=pos_int, required=True, metavar="T", help="instances per point")
    p.add_argument("--perturbed", action="store_true", help="perturbed matrices")
    p.add_argument("--methods", default="", metavar="M,M",
                   help="reconstruction methods to test: lp,l1,mart,smart (default none)")
    p.add_argument("--seed", type=nonneg_int, default=0, metavar="S", help="sweep seed (default 0)")
    p.add_argument("--store", required=True, metavar="FILE.sqlite", help="the results store")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=pos_int, default=None, metavar="N",
                   help="local workers (default: one per core)")
    p.add_argument("--no-box", action="store_true", help="skip the [0,1]^n certificate")
    add_memory_argument(p)
    p.set_defaults(func=run_phase_cmd)

    q = sub.add_parser(
        "phase-plot", **common,
        help="figures from a phase-transition store",
        description=(
            "Heat maps of the empirical probability of uniqueness (and of recovery) over "
            "(d, rho) with tilde k_delta, k_crit, k_opt and k_1/delta drawn over them, the "
            "mean m_red/n_red with contour lines, and probability against k at the largest d."
        ),
    )
    q.add_argument("store", metavar="FILE.sqlite", help="a store written by tomorecon phase")
    q.add_argument("-o", "--out", required=True, metavar="FIG.png", help="output image")
    q.set_defaults(func=run_phase_plot)

    c = sub.add_parser(
        "compare", **common,
        help="compare reconstruction methods on identical instances",
        description=(
            "Run every method on the same synthetic lattice instances (one seed per seeding "
            "and trial) and write a table (Markdown and CSV) of the exact-recovery rate, "
            "quality Q (correlation of the reconstruction with the truth), ghost cells, "
            "missed particles and time per method and seeding, with a figure."
        ),
    )
    add_geometry_arguments(c, d_help="resolution parameter d")
    c.add_argument("--particles", required=True, metavar="LIST", help="seedings, e.g. 50,100,200")
    c.add_argument("--methods", default="lp,l1,mart,smart", metavar="M,M",
                   help="methods (default lp,l1,mart,smart)")
    c.add_argument("--trials", type=pos_int, default=5, metavar="T", help="instances per seeding")
    c.add_argument("--perturbed", action="store_true", help="perturbed matrix")
    c.add_argument("--seed", type=nonneg_int, default=0, metavar="S", help="seed (default 0)")
    c.add_argument("-o", "--out", default="compare", metavar="DIR",
                   help="folder for compare.md, compare.csv, compare.png and manifest.json, "
                        "written whole or not at all (default ./compare)")
    c.add_argument("--overwrite", action="store_true",
                   help="replace DIR whole even if it is not an earlier compare output")
    add_memory_argument(c)
    c.set_defaults(func=run_compare)


#: Exit status of a sweep that ended with failed instances: the same status, and name,
#: as a failed PIV run (``piv_cmd.RUN_FAILED``); distinct from 2 (bad input), 1 (a bug).
RUN_FAILED = 3
#: The option that sets each PhaseSpec parameter, to name it in messages.
SPEC_OPTIONS = {"name": "NAME", "ds": "--d", "rhos": "--rho", "trials": "--trials",
                "methods": "--methods", "seed": "--seed", "n_cameras": "--cameras"}


def checked_spec(args: argparse.Namespace):
    """The sweep of a ``phase`` command line, checked whole (before any store or worker)."""
    from tomorecon.core.errors import TomoreconError
    from tomorecon.pipeline.phase import PhaseSpec, check_sweep

    methods = tuple(m for m in args.methods.split(",") if m)
    try:
        spec = PhaseSpec(args.name, tuple(parse_d_list(args.d)), parse_rho(args.rho),
                         args.trials, n_cameras=args.cameras, perturbed=args.perturbed,
                         methods=methods, seed=args.seed, box=not args.no_box)
        check_sweep(spec)
    except TomoreconError as exc:
        option = SPEC_OPTIONS.get(getattr(exc, "parameter", None))
        if option is None:
            raise
        raise TomoreconError(f"argument {option}: {exc.detail}") from None
    return spec


def run_phase_cmd(args: argparse.Namespace) -> int:
    from tomorecon.io.phase_store import PhaseStore
    from tomorecon.pipeline.phase import check_sweep_memory, run_phase

    spec = checked_spec(args)
    if args.workers is not None and args.workers < 1:
        raise UsageError("argument --workers: must be >= 1")
    check_sweep_memory(spec, args.scheduler, args.workers, memory_limit(args))  # no store yet
    with PhaseStore(args.store, label="argument --store") as store:  # progress: a task
        report = run_phase(spec, store, scheduler=args.scheduler, n_workers=args.workers,
                           max_memory=memory_limit(args))
    state = "interrupted" if report.interrupted else "incomplete" if report.errors else "done"
    print(f"{state}: {report.skipped + report.computed}/{report.total} instances in "
          f"{args.store} ({report.skipped} already stored, {report.computed} computed in "
          f"{report.seconds:.1f} s)")
    if report.interrupted:
        print("tomorecon: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    if report.errors:
        print(f"tomorecon: {len(report.errors)} instance(s) failed and were not stored; the "
              f"first: {report.errors[0]}", file=sys.stderr)
        print("tomorecon: run the same command again to retry them (the stored instances "
              "are kept and skipped)", file=sys.stderr)
        return RUN_FAILED
    return 0


def run_phase_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tomorecon.core.errors import TomoreconError
    from tomorecon.io.phase_store import PhaseStore
    from tomorecon.pipeline.phase import PhaseSpec
    from tomorecon.viz.figures import plot_phase

    folder = Path(args.out).parent
    if not folder.is_dir():
        raise UsageError(f"argument -o/--out: no such folder {str(folder)!r}")
    # read-only: phase-plot never creates, changes or converts a file
    with PhaseStore(args.store, read_only=True, label="argument store") as db:
        text, rows = db.spec_json(), db.rows()
    try:
        spec = PhaseSpec.from_json(text)
        spec.check_rows(rows)
    except TomoreconError as exc:
        raise TomoreconError(f"argument store: {args.store!r} holds a damaged sweep ({exc})") \
            from None
    if not rows:
        raise UsageError(f"argument store: {args.store} holds no instances yet")
    with atomic_path(args.out) as tmp:  # never a half-written picture
        plot_phase(spec, rows, tmp)
    print(f"figure written to {args.out} ({len(rows)} instances)")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    import numpy as np

    from tomorecon.cli._common import parse_int
    from tomorecon.geometry import build_geometry
    from tomorecon.io.output_set import check_target
    from tomorecon.pipeline.compare import compare_methods
    from tomorecon.report.comparison import write_comparison
    from tomorecon.solvers import METHODS

    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise UsageError(f"argument --methods: choose from {', '.join(METHODS)}, got "
                         f"{args.methods!r}")
    particles = parse_d_list(args.particles, "--particles")
    check_count("argument --trials", len(particles) * args.trials, MAX_SWEEP_INSTANCES,
                f"instances ({len(particles)} seedings x {args.trials:,} trials)")
    limit = memory_limit(args)
    check_target(args.out, "compare", overwrite=args.overwrite, option="argument -o/--out",
                 overwrite_option="--overwrite")  # before the run, not after it
    geom = build_geometry(args.name, parse_int("--d", args.d), n_cameras=args.cameras,
                          n_layers=args.layers, max_memory=limit)
    if args.perturbed:
        geom = geom.perturbed_copy(np.random.default_rng(args.seed), max_memory=limit)
    rows = compare_methods(geom, particles, methods, args.trials, seed=args.seed)
    kind = "perturbed" if args.perturbed else "plain"
    title = f"{geom.name} d={geom.d}, {geom.n_cameras} cameras, {kind}, {args.trials} trials"
    files = write_comparison(rows, args.out, title, overwrite=args.overwrite)
    print(title)
    print(files["table"])
    print(f"\nwrote {files['markdown']}, {files['csv']}, {files['figure']}, "
          f"{files['manifest']}")
    return 0
