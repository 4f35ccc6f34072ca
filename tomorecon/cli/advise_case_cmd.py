"""``tomorecon advise --case CASE.toml``: measured seeding advice for the user's own rig."""

from __future__ import annotations

import argparse
import sys

from tomorecon.cli._common import UsageError, dump_json, format_grid, memory_limit
from tomorecon.core.errors import TomoreconError

#: Exit status of a ladder with failed seedings (as ``phase`` and ``piv``).
RUN_FAILED = 3
#: Options of the lattice form only, and how the user names them.
_LATTICE_ONLY = (("name", "NAME"), ("d", "--d"), ("cameras", "--cameras"),
                 ("layers", "--layers"))
_LATTICE_FLAGS = (("perturbed", "--perturbed"), ("measure", "--measure"))
#: Options of the case form only.
CASE_ONLY = (("ppp", "--ppp"), ("require", "--require"), ("store", "--store"),
             ("scheduler", "--scheduler"), ("refine", "--refine"), ("out", "-o/--out"))
CASE_FLAGS = (("piv", "--piv"), ("overwrite", "--overwrite"), ("no_thresholds",
                                                              "--no-thresholds"))
_PARAMS = {"require": "--require", "ppp": "--ppp", "trials": "--trials", "refine": "--refine"}


def add_case_arguments(a: argparse.ArgumentParser) -> None:
    """The options of ``advise --case`` (the lattice form ignores none of them silently)."""
    from tomorecon.pipeline.seeding_ladder import (
        DEFAULT_PPP,
        DEFAULT_REFINE,
        DEFAULT_REQUIRE,
        DEFAULT_TRIALS,
    )

    g = a.add_argument_group("measured advice for a rig (--case)")
    g.add_argument("--case", default=None, metavar="CASE.toml",
                   help="simulate this case's rig, volume and imaging at a ladder of seeding "
                        "densities and report the largest ppp meeting --require")
    g.add_argument("--ppp", default=None, metavar="A:B:STEP",
                   help=f"the ladder of seedings in particles per pixel, START:STOP:STEP or a "
                        f"list (default {DEFAULT_PPP})")
    g.add_argument("--require", default=None, metavar="REQ",
                   help=f"requirements on the means over the seedings, from Q (>=), ghosts, "
                        f"missed, position, piv (<=) (default {DEFAULT_REQUIRE!r})")
    g.add_argument("--refine", type=int, default=None, metavar="R",
                   help=f"rounds that add one ppp each near the answer (default "
                        f"{DEFAULT_REFINE}; 0: the ladder only)")
    g.add_argument("--piv", action="store_true",
                   help="also reconstruct the displaced frame and measure the PIV error "
                        "(requirement piv<=VOXELS); doubles the cost")
    g.add_argument("--store", default=None, metavar="FILE.sqlite",
                   help="keep every seeding's row here; a rerun resumes, and a longer ladder "
                        "extends it (default: a temporary store, discarded)")
    g.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="run on this Dask scheduler (default: a local cluster, --workers)")
    g.add_argument("-o", "--out", default=None, metavar="DIR",
                   help="write advice.md, ladder.csv, ladder.png, advice.json and "
                        "manifest.json to DIR, whole or not at all")
    g.add_argument("--overwrite", action="store_true",
                   help="replace DIR whole even if it is not an earlier advise output")
    g.add_argument("--no-thresholds", action="store_true",
                   help="skip the rig's Monte-Carlo thresholds (they need the full weight "
                        "matrix)")
    a.set_defaults(trials_default=DEFAULT_TRIALS)


def check_lattice_form(args: argparse.Namespace) -> None:
    """Refuse the case form's options in the lattice form."""
    for dest, name in CASE_ONLY:
        if getattr(args, dest, None) is not None:
            raise UsageError(f"argument {name}: only with --case CASE.toml")
    for dest, name in CASE_FLAGS:
        if getattr(args, dest, False):
            raise UsageError(f"argument {name}: only with --case CASE.toml")


def _spec_error(exc: TomoreconError) -> TomoreconError:
    option = _PARAMS.get(getattr(exc, "parameter", None))
    if option is None:
        return exc
    return UsageError(f"argument {option}: {exc.detail}")


def run_case_advice(args: argparse.Namespace) -> int:
    from tomorecon.io.cases import load_case
    from tomorecon.io.ladder_store import LadderStore
    from tomorecon.pipeline.seeding_ladder import (
        DEFAULT_PPP,
        DEFAULT_REFINE,
        DEFAULT_REQUIRE,
        LadderSpec,
        MemoryLadderStore,
        parse_ppp_ladder,
        parse_requirements,
        run_ladder,
    )
    from tomorecon.report.advice import ladder_text, write_advice
    from tomorecon.solvers import METHODS

    for dest, name in _LATTICE_ONLY:
        if getattr(args, dest, None) is not None:
            raise UsageError(f"argument {name}: not with --case (the case file sets the rig)")
    if args.plot is not None:
        raise UsageError("argument --plot: not with --case; -o DIR writes the figure "
                         "(ladder.png)")
    for dest, name in _LATTICE_FLAGS:
        if getattr(args, dest, False):
            raise UsageError(f"argument {name}: not with --case; it belongs to the lattice "
                             f"form (advise NAME --d D {name})")
    if args.method is not None and args.method not in METHODS:
        raise UsageError(f"argument --method: with --case, a reconstruction method "
                         f"({', '.join(METHODS)}), got {args.method!r}")
    trials = args.trials if args.trials is not None else args.trials_default
    try:
        requirements = parse_requirements(args.require or DEFAULT_REQUIRE, "require")
        ladder = parse_ppp_ladder(args.ppp or DEFAULT_PPP, "ppp")
    except TomoreconError as exc:
        raise _spec_error(exc) from None
    if trials < 2:
        raise UsageError(f"argument --trials: an interval needs at least 2 seedings per ppp, "
                         f"got {trials}")
    if trials > 100:
        raise UsageError(f"argument --trials: at most 100 seedings per ppp, got {trials}")
    refine = DEFAULT_REFINE if args.refine is None else args.refine
    if not 0 <= refine <= 20:
        raise UsageError(f"argument --refine: must be 0 to 20 rounds, got {refine}")
    if any(r.name == "piv" for r in requirements) and not args.piv:
        raise UsageError("argument --require: piv<=... needs --piv (the PIV error is measured "
                         "only then)")
    workers = args.workers
    if args.scheduler is not None:
        if workers is not None:
            raise UsageError("argument --workers: not with --scheduler (the cluster has its "
                             "own)")
        from tomorecon.pipeline.cluster import check_scheduler

        check_scheduler(args.scheduler)  # before anything is created
    if args.out is not None:
        from tomorecon.io.output_set import check_target

        check_target(args.out, "advise", overwrite=args.overwrite, option="argument -o/--out",
                     overwrite_option="--overwrite")
    elif args.overwrite:
        raise UsageError("argument --overwrite: only with -o/--out")
    case = load_case(args.case)
    method = args.method or case.reconstruction.method
    spec = LadderSpec(case, method, trials=trials,
                      seed=case.seed if args.seed is None else args.seed, piv=args.piv)
    limit = memory_limit(args)
    store = (MemoryLadderStore() if args.store is None
             else LadderStore(args.store, label="argument --store"))
    with store:
        result = run_ladder(spec, ladder, requirements, store, refine=refine,
                            scheduler=args.scheduler, n_workers=workers,
                            max_memory=limit, thresholds=not args.no_thresholds)
        rows = store.rows()
    text = ladder_text(result, format_grid)
    written = None
    if not result.interrupted and not result.errors and args.out is not None:
        written = write_advice(result, rows, args.out, text, overwrite=args.overwrite)
    if args.json:
        from tomorecon.report.advice import verdict_text

        print(dump_json({**result.to_dict(), "verdict": verdict_text(result)}))
    else:
        print(text)
        where = (f"rows kept in {args.store}" if args.store is not None
                 else "rows not kept: --store FILE.sqlite makes the ladder resumable")
        print(f"\n{result.computed} seedings computed, {result.skipped} already stored, in "
              f"{result.seconds:.0f} s; {where}")
        if written is not None:
            print(f"figure: {written['figure']} (with advice.md, ladder.csv, advice.json)")
        elif args.out is None:
            print("figure: -o DIR writes it (ladder.png, with advice.md, ladder.csv and "
                  "advice.json)")
    if result.interrupted:
        print("tomorecon: interrupted; run the same command with --store to resume",
              file=sys.stderr)
        return 130
    if result.errors:
        print(f"tomorecon: {len(result.errors)} seeding(s) failed and were not stored; the "
              f"first: {result.errors[0]}", file=sys.stderr)
        return RUN_FAILED
    return 0
