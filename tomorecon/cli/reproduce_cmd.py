"""``tomorecon reproduce FIGURE``: the paper's experiments, one command per figure."""

from __future__ import annotations

import argparse
import shlex
import sys

from tomorecon.cli._common import UsageError, pos_int


def add_reproduce_command(sub: argparse._SubParsersAction, **common) -> None:
    from tomorecon.pipeline.paper import FIGURE_NAMES

    p = sub.add_parser(
        "reproduce", **common,
        help="regenerate one of the paper's figures (4, 5, 8, 9, 10) or the measured "
             "transitions",
        description=(
            "Run one of the experiments of Section 5 of Petra, Schnörr and Schröder (2013) on "
            "Dask (local workers or --scheduler), keep its raw results in OUT/stores/FIGURE "
            "(a rerun resumes), write the summary OUT/FIGURE/FIGURE.csv (per d and k: trials, "
            "successes, 95 %% Wilson intervals), OUT/FIGURE/FIGURE.json (command, seed, scale, "
            "time) and draw the figure from the CSV. fig4: hexagon, 3 cameras; fig5: mean "
            "reduced-system fraction against the analytic curves; fig8: square, 6 cameras; "
            "fig9: cube at d = 30 and 40, plain against perturbed; fig10: the cube over d; "
            "transitions: the 50 %% point of certified uniqueness by bisection on k, for the "
            "cube and the square with 3 to 8 cameras. all: every one, in this order. The full "
            "scale of each, and how it compares with the paper's, is in docs/paper.md; "
            "--quick runs each in seconds."
        ),
    )
    p.add_argument("figure", choices=(*FIGURE_NAMES, "all"), metavar="FIGURE",
                   help=f"{', '.join(FIGURE_NAMES)} or all")
    p.add_argument("--quick", action="store_true",
                   help="the tiny version (seconds; what the test suite runs)")
    p.add_argument("-o", "--out", default="paper", metavar="DIR",
                   help="output folder (default ./paper)")
    p.add_argument("--redraw", action="store_true",
                   help="only redraw the figure from DIR/FIGURE/FIGURE.csv; run nothing")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="an existing Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=pos_int, default=None, metavar="N",
                   help="local workers (default: one per core)")
    p.set_defaults(func=run_reproduce)


def run_reproduce(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tomorecon.pipeline.paper import FIGURE_NAMES
    from tomorecon.report.paper import figure_files, redraw, reproduce

    names = FIGURE_NAMES if args.figure == "all" else (args.figure,)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"argument -o/--out: {args.out!r} is not a folder")
    if args.redraw and (args.scheduler or args.workers or args.quick):
        raise UsageError("argument --redraw: runs nothing, so it takes no --quick, "
                         "--scheduler or --workers")
    command = "tomorecon " + " ".join(shlex.quote(a) for a in sys.argv[1:]) \
        if sys.argv and sys.argv[0].endswith("tomorecon") else \
        f"tomorecon reproduce {args.figure}" + (" --quick" if args.quick else "")
    for name in names:
        if args.redraw:
            paths = redraw(name, out)
            print(f"{name}: redrawn {', '.join(str(p) for p in paths)}")
            continue
        info = reproduce(name, out, quick=args.quick, scheduler=args.scheduler,
                         n_workers=args.workers, command=command)
        files = ", ".join(str(out / name / f) for f in (f"{name}.csv", *figure_files(name)))
        print(f"{name}: {info['scale']} run in {info['seconds']:.0f} s -> {files}")
    return 0
