"""``tomorecon demo``: the main job, a report of the whole pipeline on a built-in case."""

from __future__ import annotations

import argparse
import sys
import time


def add_demo_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "demo", **common,
        help="run the built-in 4-camera demo and write report.html / report.md",
        description=(
            "Synthesise a small 4-camera experiment, render the camera images, reduce the "
            "system, reconstruct with SMART, MART and l1, count ghosts, then reconstruct the "
            "paper's cube on both sides of its critical sparsities with LP (certified), l1, "
            "MART and SMART, place the seeding against the thresholds, and write "
            "DIR/report.html (self-contained) and DIR/report.md with the pictures. DIR is "
            "written whole with manifest.json, or not at all; it may be new, empty or an "
            "earlier demo output, which is replaced whole."
        ),
    )
    p.add_argument("-o", "--out", default="tomorecon-demo", metavar="DIR",
                   help="output folder (default ./tomorecon-demo)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace DIR whole even if it is not an earlier demo output")
    p.add_argument("--quick", action="store_true", help="a smaller, faster run")
    p.set_defaults(func=run_demo_cmd)


def _note(message: str) -> None:
    """Something the user should know even in a log: always on stderr."""
    print(message, file=sys.stderr, flush=True)


def run_demo_cmd(args: argparse.Namespace) -> int:
    from tomorecon.core.progress import task
    from tomorecon.io.output_set import check_target
    from tomorecon.pipeline.demo import run_demo
    from tomorecon.report.demo import write_demo

    t0 = time.perf_counter()
    check_target(args.out, "demo", overwrite=args.overwrite, option="argument -o/--out",
                 overwrite_option="--overwrite")  # before the run, not after it
    result = run_demo(quick=args.quick)  # its steps are progress tasks (cli.progress)
    with task("demo 6/6: figures, 3D scenes and the report"):
        files = write_demo(result, args.out, overwrite=args.overwrite, say=_note, started=t0)
    smart = result.camera["smart"]
    print(f"demo: {result.experiment.particles[0].n} particles, SMART quality Q = "
          f"{smart.quality:.3f} (correlation with the true volume) "
          f"({smart.match.n_ghosts} ghosts, {smart.match.n_missed} missed); cube4 "
          f"d={result.lattice_d}: {result.advice_plain.message.split(':')[0]}")
    print(f"report: {files['html']} and {files['markdown']} ({time.perf_counter() - t0:.1f} s)")
    return 0
