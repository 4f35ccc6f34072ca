"""A seeding ladder for a case: Q of SMART against ppp, to choose the case's seeding.

For each ppp of the ladder, a copy of the case with that seeding
(``dataclasses.replace`` of its ``seeding``) is synthesised and reconstructed
with ``tomorecon.pipeline.case.reconstruct_case(case, "smart",
thresholds=False)``, each rung in its own subprocess, whose peak resident
memory the parent reads from the operating system (``os.wait4``) even when the
rung fails. The table lists, per rung: the ppp asked for, the particles seeded,
the mean ppp the images record (particles whose centre lands on each image),
Q, the ghost and missed particles of the peak matching, the synthesis and
total times and the peak RSS. The seeding to use is the densest ppp at which
SMART still reaches Q >= 0.75 (the customary acceptance level), but never
below the floor (0.025 ppp): ``data_synth/lab1024.toml`` takes its seeding
from this ladder.

Run (the default is the lab-size case; a small case runs in seconds)::

    python benchmarks/lab_seeding_ladder.py
    python benchmarks/lab_seeding_ladder.py data_synth/benchmark4.toml --ppp 0.03,0.05,0.08
    python benchmarks/lab_seeding_ladder.py --json ladder.json --threads 2

``--projector`` and ``--threads`` are handed to ``reconstruct_case`` only when
given (its lab-size options).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CASE = ROOT / "data_synth" / "lab1024.toml"
DEFAULT_LADDER = (0.025, 0.03, 0.035, 0.04, 0.05)
TARGET_Q = 0.75
FLOOR_PPP = 0.025


def run_rung(case_path: str, ppp: float, options: dict) -> dict:
    """One rung, in this process: the case at ``ppp``, synthesised and reconstructed."""
    from dataclasses import replace

    import numpy as np

    from tomorecon.io.cases import load_case
    from tomorecon.pipeline.case import reconstruct_case
    from tomorecon.synthesis.case import run_case

    case = load_case(case_path)
    case = replace(case, seeding=replace(case.seeding, ppp=ppp, count=None))
    t0 = time.perf_counter()
    exp = run_case(case)
    synth = time.perf_counter() - t0
    rec = reconstruct_case(case, "smart", experiment=exp, thresholds=False, **options)
    info = rec.to_dict()
    return {"ppp": ppp, "particles": info["particles"],
            "image_ppp": float(np.mean(info["ppp"])),
            "source_density": float(np.mean(info["source_density"])),
            "quality": info["quality"], "n_ghosts": info.get("n_ghosts"),
            "n_missed": info.get("n_missed"), "status": info.get("status"),
            "path": info.get("path"), "synth_seconds": synth,
            "weight_seconds": info.get("weight_seconds"),
            "solve_seconds": info.get("solve_seconds"),
            "seconds": time.perf_counter() - t0}


def spawn_rung(case_path: str, ppp: float, args: argparse.Namespace) -> dict:
    """One rung in a subprocess: its result and its peak RSS (or the reason it failed)."""
    cmd = [sys.executable, str(Path(__file__).resolve()), case_path, "--rung", repr(ppp)]
    if args.projector is not None:
        cmd += ["--projector", args.projector]
    if args.threads is not None:
        cmd += ["--threads", str(args.threads)]
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as errfile:  # a file: a full pipe cannot stall the child
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errfile, text=True)
        out = proc.stdout.read()
        proc.stdout.close()
        _, status, usage = os.wait4(proc.pid, 0)  # reap it here, for its own rusage
        proc.returncode = os.waitstatus_to_exitcode(status)
        errfile.seek(0)
        err = errfile.read()
    row = {"ppp": ppp, "wall_seconds": time.perf_counter() - t0,
           "peak_rss_mb": usage.ru_maxrss / 1024,  # ru_maxrss is in kilobytes on Linux
           "returncode": proc.returncode}
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    if proc.returncode == 0 and lines:
        row.update(json.loads(lines[-1]))
    else:
        tail = err.strip().splitlines()[-1:] or [f"exit status {proc.returncode}"]
        row["error"] = tail[0]
    return row


def choose(rows: list[dict], target: float = TARGET_Q, floor: float = FLOOR_PPP) -> tuple:
    """The densest ppp reaching Q >= target (None if none did), and the seeding to use."""
    ok = [r["ppp"] for r in rows if r.get("quality") is not None and r["quality"] >= target]
    best = max(ok) if ok else None
    return best, max(best if best is not None else floor, floor)


def table(rows: list[dict]) -> str:
    head = ("| ppp | particles | image ppp | Q | ghosts | missed | synthesis (s) | total (s) "
            "| peak RSS (MB) |\n|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['ppp']:g} | failed: {r['error'][:60]} | | | | | | "
                         f"{r['wall_seconds']:.1f} | {r['peak_rss_mb']:.0f} |")
            continue
        lines.append(f"| {r['ppp']:g} | {r['particles']:,} | {r['image_ppp']:.4f} | "
                     f"{r['quality']:.3f} | {_count(r['n_ghosts'])} | {_count(r['n_missed'])} | "
                     f"{r['synth_seconds']:.1f} | {r['seconds']:.1f} | "
                     f"{r['peak_rss_mb']:.0f} |")
    return "\n".join(lines)


def _count(n: int | None) -> str:
    return "-" if n is None else f"{n:,}"


def parse_ladder(text: str) -> list[float]:
    values = [float(v) for v in text.split(",") if v.strip()]
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError("--ppp: a comma-separated list of positive numbers")
    return sorted(set(values))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default=str(DEFAULT_CASE), help="a TOML case file")
    ap.add_argument("--ppp", type=parse_ladder, default=list(DEFAULT_LADDER),
                    help="the ladder, comma-separated (default %(default)s)")
    ap.add_argument("--target", type=float, default=TARGET_Q, help="Q to reach (0.75)")
    ap.add_argument("--floor", type=float, default=FLOOR_PPP,
                    help="the least seeding to choose, ppp (0.025)")
    ap.add_argument("--projector", default=None, help="reconstruct_case(projector=...)")
    ap.add_argument("--threads", type=int, default=None, help="reconstruct_case(threads=...)")
    ap.add_argument("--json", default=None, help="also write the rows and the choice here")
    ap.add_argument("--rung", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.rung is not None:  # the child: one rung, one JSON line on stdout
        options = {k: v for k, v in (("projector", args.projector), ("threads", args.threads))
                   if v is not None}
        print(json.dumps(run_rung(args.case, args.rung, options)), flush=True)
        return 0

    rows = []
    for ppp in args.ppp:
        row = spawn_rung(args.case, ppp, args)
        rows.append(row)
        q = row.get("quality")
        print(f"ppp {ppp:g}: " + (f"Q = {q:.3f}" if q is not None else row["error"])
              + f", {row['wall_seconds']:.1f} s, peak RSS {row['peak_rss_mb']:.0f} MB",
              file=sys.stderr, flush=True)
    best, use = choose(rows, args.target, args.floor)
    print(f"## Seeding ladder: {Path(args.case).name}, SMART\n")
    print(table(rows))
    print()
    if best is None:
        print(f"No rung reached Q >= {args.target:g}; the floor applies: seed at {use:g} ppp.")
    else:
        print(f"Densest ppp with Q >= {args.target:g}: {best:g}"
              + (f" (below the floor; seed at {use:g} ppp)" if use != best else
                 f"; seed at {use:g} ppp."))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"case": args.case, "target": args.target, "floor": args.floor, "rows": rows,
             "densest_ppp_reaching_target": best, "seeding_ppp": use}, indent=2) + "\n")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
