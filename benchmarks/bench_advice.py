"""Seeding advice: time to an answer, and the answers beside the guarantees.

Two questions every TomoPIV user asks before an experiment, answered the way
``tomorecon advise`` answers them, each configuration in its own subprocess
(wall time, and the peak RSS of its whole process tree, Dask workers included):

    rig       ``advise --case data_synth/benchmark4.toml`` with the default ladder
              (6 seedings, 3 seedings each, 3 refinement rounds, the rig's
              Monte-Carlo thresholds), on ``--workers 0`` (this process), 1 and 2
              (a Dask local cluster); the answer (largest ppp meeting Q >= 0.75,
              ghosts <= 0.2, missed <= 0.2) with its interval, beside the
              rig's Monte-Carlo k_crit in ppp; whether the three answers agree
    lattice   ``advise cube4 --d 30 --measure``: the certificate's 50 % uniqueness
              point by bisection, plain and perturbed, beside the guarantees
              ~k_delta and k_crit (Propositions 3.6, 3.7)

No peer answers either question (FIELD notes: TomoPIV packages leave seeding to
rules of thumb), so the comparison is with the guarantees, as ratios.

Usage::

    python benchmarks/bench_advice.py rig lattice [--md-out benchmarks/results/advice.md]
    python benchmarks/bench_advice.py rig --quick     # tiny case, seconds

Run it on an idle machine: other work distorts the times (it waits, up to two
minutes, for the load to fall).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _rss import format_bytes as _b  # noqa: E402
from _rss import format_seconds as _s  # noqa: E402
from _rss import machine_facts, run_tree, wait_for_load  # noqa: E402

B4 = ROOT / "data_synth/benchmark4.toml"
TINY = ROOT / "data_synth/tiny.toml"
PARTS = ("rig", "lattice")


def _advise(args: list[str], timeout: float) -> dict:
    cmd = [sys.executable, "-m", "tomorecon", "advise", *args, "--json"]
    load = wait_for_load()
    run = run_tree(cmd, timeout=timeout, cwd=str(ROOT))
    run["load"] = load
    if run["returncode"] != 0:
        raise SystemExit(f"bench_advice: {' '.join(cmd)} failed ({run['returncode']}):\n"
                         f"{run['stderr'][-2000:]}")
    run["result"] = json.loads(run["stdout"])
    run.pop("stdout")
    return run


def rig(quick: bool, timeout: float) -> dict:
    case = TINY if quick else B4
    extra = ["--ppp", "0.01,0.02,0.04", "--trials", "2", "--refine", "1"] if quick else []
    out = {"case": case.name, "runs": []}
    for workers in (0, 1, 2):
        print(f"rig: {case.name}, --workers {workers}", file=sys.stderr)
        run = _advise(["--case", str(case), "--workers", str(workers), *extra], timeout)
        r = run["result"]
        print(f"  {run['wall_seconds']:.1f} s, answer {r['answer_ppp']}, tree "
              f"{_b(run['tree_peak_bytes'])}", file=sys.stderr)
        out["runs"].append({"workers": workers, "wall_seconds": run["wall_seconds"],
                            "tree_peak_bytes": run["tree_peak_bytes"],
                            "max_processes": run["max_processes"], "load": run["load"],
                            "answer_ppp": r["answer_ppp"], "interval_ppp": r["interval_ppp"],
                            "seedings": sum(p["seedings"] for p in r["points"]),
                            "points": r["points"], "thresholds": r["thresholds"],
                            "requirements": r["requirements"], "verdict": r["verdict"]})
    answers = {json.dumps([x["answer_ppp"], x["interval_ppp"]]) for x in out["runs"]}
    out["identical_answers"] = len(answers) == 1
    return out


def lattice(quick: bool, timeout: float) -> dict:
    d = "10" if quick else "30"
    print(f"lattice: cube4 d={d} --measure", file=sys.stderr)
    run = _advise(["cube4", "--d", d, "--measure"], timeout)
    return {"d": int(d), "wall_seconds": run["wall_seconds"],
            "tree_peak_bytes": run["tree_peak_bytes"], "load": run["load"],
            "matrices": run["result"]["matrices"]}


def markdown(res: dict) -> str:
    m = res["machine"]
    lines = ["# Seeding advice: time to an answer", "",
             f"Measured {m.get('date')} on {m.get('cpus')} cores, "
             f"{_b(m.get('memory_bytes'))}, Python {m.get('python')}, commit {m.get('git')}, "
             f"by `python benchmarks/bench_advice.py "
             f"{' '.join(res['parts'])}`. Each configuration ran in its own process; the "
             f"memory is the sampled peak RSS of its process tree (Dask workers included).", ""]
    if "rig" in res:
        r = res["rig"]
        base = r["runs"][0]["wall_seconds"]
        thr = (r["runs"][0]["thresholds"] or {}).get("thresholds", {})
        kc = thr.get("k_crit", {})
        td = thr.get("tilde_k_delta", {})
        lines += [f"## `advise --case` on {r['case']} (default ladder)", "",
                  "| workers | time | time / workers 0 | peak memory | seedings | answer (ppp) "
                  "| 95 % interval (ppp) |", "|---|---|---|---|---|---|---|"]
        for x in r["runs"]:
            lo, hi = x["interval_ppp"]
            lines.append(f"| {x['workers']} | {_s(x['wall_seconds'])} | "
                         f"{x['wall_seconds'] / base:.2f} | {_b(x['tree_peak_bytes'])} | "
                         f"{x['seedings']} | {x['answer_ppp']:.4g} | {lo:.4g} to {hi:.4g} |"
                         if isinstance(x["answer_ppp"], float) else
                         f"| {x['workers']} | {_s(x['wall_seconds'])} | "
                         f"{x['wall_seconds'] / base:.2f} | {_b(x['tree_peak_bytes'])} | "
                         f"{x['seedings']} | {x['answer_ppp']} | {lo} to {hi} |")
        a = r["runs"][0]["answer_ppp"]
        lines += ["", f"Requirements {', '.join(r['runs'][0]['requirements'])}; the three "
                      f"answers are {'identical' if r['identical_answers'] else 'NOT identical'}."]
        if kc.get("ppp") and isinstance(a, float):
            lines += ["", "| evidence | largest seeding (ppp) | measured / it |", "|---|---|---|",
                      f"| measured simulation (this benchmark) | {a:.4g} | 1 |",
                      f"| Monte Carlo k_crit of the rig (perturbed weights) | {kc['ppp']:.4g} | "
                      f"{a / kc['ppp']:.3g} |"]
            if td.get("ppp"):
                lines.append(f"| Monte Carlo ~k_delta of the rig | {td['ppp']:.4g} | "
                             f"{a / td['ppp']:.3g} |")
        lines += ["", r["runs"][0]["verdict"], ""]
    if "lattice" in res:
        L = res["lattice"]
        lines += [f"## `advise cube4 --d {L['d']} --measure`", "",
                  f"Time {_s(L['wall_seconds'])}, peak memory {_b(L['tree_peak_bytes'])}.", "",
                  "| matrix | guarantee k | measured 50 % k | interval | measured / guarantee |",
                  "|---|---|---|---|---|"]
        for mm in L["matrices"]:
            g, pt = mm["guarantee"], mm["measured"]
            k = g.get("k")
            k50 = pt.get("k50")
            lo, hi = pt.get("k_interval", [None, None])
            ratio = "—" if not (k and k50) else f"{k50 / k:.2f}"
            lines.append(f"| {mm['matrix']} | {'no limit' if k is None else f'{k:.0f}'} | "
                         f"{'—' if k50 is None else f'{k50:.0f}'} | {lo} to {hi} | {ratio} |")
        lines.append("")
    return "\n".join(lines)


def _rewrite(json_in: str, md_out: str | None) -> int:
    """The Markdown again from a stored JSON result (no measuring)."""
    md = markdown(json.loads(Path(json_in).read_text()))
    print(md)
    if md_out:
        Path(md_out).write_text(md + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("parts", nargs="*", metavar="PART", help="rig, lattice")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="rewrite the Markdown of a stored result instead of measuring")
    p.add_argument("--quick", action="store_true", help="tiny case and cube4 d=10")
    p.add_argument("--timeout", type=float, default=3600.0, metavar="S")
    p.add_argument("--json-out", default=None, metavar="FILE")
    p.add_argument("--md-out", default=None, metavar="FILE")
    args = p.parse_args(argv)
    if args.from_json:
        return _rewrite(args.from_json, args.md_out)
    if not args.parts or any(x not in PARTS for x in args.parts):
        p.error(f"name parts among {', '.join(PARTS)}, got {args.parts}")
    res = {"date": time.strftime("%Y-%m-%d"), "parts": args.parts, "quick": args.quick,
           "machine": machine_facts(ROOT)}
    for part in args.parts:
        res[part] = {"rig": rig, "lattice": lattice}[part](args.quick, args.timeout)
    md = markdown(res)
    print(md)
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(res, indent=2, default=str) + "\n")
    if args.md_out:
        Path(args.md_out).write_text(md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
