"""IPR on lattice rays against the LP's uniqueness transition (issue 17, point 4).

On identical instances (``make_lattice_instance(geom, k, rng)`` with
``SeedSequence([seed, k, trial])``, the seeds of the measured uniqueness point),
for cube4 at each ``--d``, a ladder of k in units of tilde k_delta: per k, the
exact-recovery rate of IPR (strict candidates, ``max_dark=0``, and with the
relaxed candidates of later iterations, ``max_dark=1``), of the LP, the
certified-unique rate, IPR's ghost cells per particle and the mean times.
Then the 1/2 crossings (``metrics.phase.half_crossing`` of the isotonic fits)
against tilde k_delta and k_crit.

    python benchmarks/bench_ipr_lattice.py [--d 20,30] [--trials 8] [--md-out FILE]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from tomorecon.geometry import cube4
from tomorecon.metrics.phase import half_crossing, monotone_fit
from tomorecon.pipeline.lattice import make_lattice_instance
from tomorecon.solvers import solve
from tomorecon.solvers.certificate import certify_unique
from tomorecon.solvers.ipr_rays import ipr_rays
from tomorecon.theory import critical_sparsities

EXACT_TOL = 1e-6
FACTORS = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 6.0)
VARIANTS = {"ipr": {"max_dark": 0}, "ipr_relax": {"max_dark": 1}}


def run_d(d: int, trials: int, seed: int, factors) -> tuple[list[dict], dict]:
    geom = cube4(d)
    crit = critical_sparsities(geom)
    tk, kc = crit["tilde_k_delta"].k, crit["k_crit"].k
    rows = []
    for f in factors:
        k = round(f * tk)
        acc = {"k": k, "factor": f, "lp": 0, "unique": 0, "t_lp": 0.0, "t_cert": 0.0}
        for v in VARIANTS:
            acc.update({v: 0, f"ghosts_{v}": 0, f"missed_{v}": 0, f"t_{v}": 0.0})
        for t in range(trials):
            inst = make_lattice_instance(
                geom, k, np.random.default_rng(np.random.SeedSequence([seed, k, t])))
            truth = inst.x > 0
            for v, opts in VARIANTS.items():
                res = ipr_rays(geom, inst.b, **opts)
                acc[f"t_{v}"] += res.seconds
                acc[v] += int(np.max(np.abs(res.x - inst.x), initial=0.0) <= EXACT_TOL)
                acc[f"ghosts_{v}"] += int(np.count_nonzero((res.x > 0) & ~truth))
                acc[f"missed_{v}"] += int(np.count_nonzero((res.x == 0) & truth))
            lp = solve(geom, inst.b, "lp")
            acc["t_lp"] += lp.seconds
            acc["lp"] += int(lp.ok and np.max(np.abs(lp.x - inst.x), initial=0.0) <= EXACT_TOL)
            t0 = time.perf_counter()
            acc["unique"] += int(bool(certify_unique(geom, inst.b, inst.x).unique))
            acc["t_cert"] += time.perf_counter() - t0
        rows.append(acc)
    ks = [r["k"] for r in rows]
    out = {"d": d, "tilde_k_delta": tk, "k_crit": kc, "trials": trials}
    for key in ("lp", "unique", *VARIANTS):
        fit = monotone_fit([r[key] / trials for r in rows], increasing=False)
        out[f"k50_{key}"] = half_crossing(ks, np.clip(fit, 0.0, 1.0))
    return rows, out


def _fmt(v) -> str:
    return "none in range" if v is None else f"{v:.0f}"


def markdown(results) -> str:
    lines = []
    for rows, out in results:
        T = out["trials"]
        lines += [f"### cube4 d = {out['d']} ({T} instances per k)", "",
                  f"tilde k_delta = {out['tilde_k_delta']:.1f}, k_crit = {out['k_crit']:.1f}", "",
                  "| k | k / tilde k_delta | IPR exact | IPR+relax exact | LP exact | "
                  "certified unique | IPR ghosts/particle | IPR+relax ghosts/particle | "
                  "IPR s | IPR+relax s | LP s | certificate s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            k = max(r["k"], 1)
            lines.append(
                f"| {r['k']} | {r['factor']:.2f} | {r['ipr'] / T:.2f} | {r['ipr_relax'] / T:.2f} | "
                f"{r['lp'] / T:.2f} | {r['unique'] / T:.2f} | "
                f"{r['ghosts_ipr'] / T / k:.4f} | {r['ghosts_ipr_relax'] / T / k:.4f} | "
                f"{r['t_ipr'] / T:.3f} | {r['t_ipr_relax'] / T:.3f} | {r['t_lp'] / T:.3f} | "
                f"{r['t_cert'] / T:.3f} |")
        tk = out["tilde_k_delta"]
        lines += ["", "| 50 % point of | k | k / tilde k_delta |", "|---|---|---|"]
        for key, label in (("ipr", "IPR exact"), ("ipr_relax", "IPR+relax exact"),
                           ("lp", "LP exact"), ("unique", "certified unique")):
            v = out[f"k50_{key}"]
            lines.append(f"| {label} | {_fmt(v)} | {'' if v is None else f'{v / tk:.2f}'} |")
        lines += [f"| (k_crit, perturbed guarantee) | {out['k_crit']:.0f} | "
                  f"{out['k_crit'] / tk:.2f} |", ""]
    return "\n".join(lines)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--d", default="20,30", help="resolutions, comma-separated")
    p.add_argument("--trials", type=int, default=6)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--factors", default=",".join(map(str, FACTORS)),
                   help="k ladder in units of tilde k_delta")
    p.add_argument("--md-out", default=None)
    args = p.parse_args(argv)
    factors = [float(f) for f in args.factors.split(",")]
    t0 = time.perf_counter()
    results = [run_d(int(d), args.trials, args.seed, factors) for d in args.d.split(",")]
    text = markdown(results) + f"\nTotal {time.perf_counter() - t0:.0f} s.\n"
    print(text)
    if args.md_out:
        with open(args.md_out, "w") as fh:
            fh.write(text)


if __name__ == "__main__":
    main()
