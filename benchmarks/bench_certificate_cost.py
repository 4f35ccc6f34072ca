"""The certificate's cost per instance against d: how far the paper's experiments can go.

For each geometry and d, a few instances at the seeding where a phase sweep
spends most of its time, near the measured transition (the cube: plain at
1.4 k_crit, perturbed at 1.7 k_crit; the square with 6 cameras at k_2/l; the
hexagon at k_1/delta), binary particles on distinct cells. Per instance:

* tomorecon: :func:`tomorecon.solvers.certify_unique` (reduced system,
  components in parallel, HiGHS IPM without crossover), orthant;
* a sweep's whole instance (:func:`tomorecon.pipeline.phase.run_instance`:
  reduction, full-rank test, orthant and box certificates);
* the full route (``scipy.optimize.linprog(method="highs")`` on the full
  system plus a dense QR rank test, as ``bench_certificate.py``), up to the d
  where it stays under a minute.

Each (geometry, d, matrix) runs in its own process, so its peak resident
memory is its own. Results: ``benchmarks/results/certificate_cost.md`` and
``.json``.

Run: python benchmarks/bench_certificate_cost.py   (about 10 minutes on 2 cores)
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from _rss import format_bytes, machine_facts, run_measured, wait_for_load  # noqa: E402

N_INSTANCES = 3
#: (geometry, cameras, d values, d values also run by the full route)
CONFIGS = (
    ("cube4", None, (10, 15, 20, 25, 30, 35, 40), (10, 15, 20)),
    ("square", 6, (20, 40, 80, 120, 160), (20, 40, 80)),
    ("hexagon3", None, (51, 151, 251), (51, 151)),
)


def seeding(name: str, d: int, n_cameras, perturbed: bool) -> int:
    from tomorecon.pipeline.lattice import lattice_thresholds

    c = lattice_thresholds(name, d, n_cameras)
    if name == "cube4":
        return round((1.7 if perturbed else 1.4) * c["k_crit"].k)
    key = "k_two_over_l" if name == "square" else "k_inv_delta"
    k = c[key].k if c[key].k is not None else 1.5 * c["k_crit"].k
    return round(k)


def one(name: str, n_cameras, d: int, perturbed: bool, full: bool) -> dict:
    """Time the instances of one configuration, in this process."""
    import numpy as np
    from bench_certificate import full_route

    from tomorecon.pipeline.lattice import make_lattice_instance
    from tomorecon.pipeline.phase import InstanceTask, PhaseSpec, _geometry, run_instance
    from tomorecon.solvers import certify_unique

    k = seeding(name, d, n_cameras, perturbed)
    geom = _geometry(name, d, n_cameras, perturbed, 7)
    dim = 3 if name == "cube4" else 2
    spec = PhaseSpec(name, (d,), (k / d ** (dim - 1),), N_INSTANCES, n_cameras=n_cameras,
                     perturbed=perturbed, seed=7)
    cert, sweep, fulls, sizes, unique = [], [], [], [], []
    for t in range(N_INSTANCES):
        inst = make_lattice_instance(geom, k, np.random.default_rng(
            np.random.SeedSequence(7, spawn_key=(d, 0, t))))
        t0 = time.perf_counter()
        v = certify_unique(geom, inst.b, inst.x)
        cert.append(time.perf_counter() - t0)
        unique.append(bool(v.unique))
        sizes.append((v.details["m_red"], v.details["n_red"]))
        t0 = time.perf_counter()
        run_instance(InstanceTask(spec, d, 0, t))
        sweep.append(time.perf_counter() - t0)
        if full:
            fulls.append(full_route(geom.A, inst.b, inst.x)["seconds"])
    return {"geometry": name, "n_cameras": n_cameras or (4 if name == "cube4" else 3), "d": d,
            "matrix": "perturbed" if perturbed else "plain", "k": k,
            "cells": geom.n_cells, "rays": geom.n_rays,
            "reduced": [round(statistics.mean(s[i] for s in sizes)) for i in (0, 1)],
            "unique": sum(unique), "instances": N_INSTANCES,
            "certificate_s": statistics.median(cert), "instance_s": statistics.median(sweep),
            "full_route_s": statistics.median(fulls) if fulls else None}


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--one":
        name, cams, d, pert, full = sys.argv[2:7]
        print(json.dumps(one(name, None if cams == "-" else int(cams), int(d), pert == "1",
                             full == "1")))
        return
    load = wait_for_load()
    rows = []
    for name, cams, ds, full_ds in CONFIGS:
        for d in ds:
            for pert in (False, True):
                cmd = [sys.executable, __file__, "--one", name, "-" if cams is None else str(cams),
                       str(d), "1" if pert else "0", "1" if d in full_ds else "0"]
                r = run_measured(cmd, timeout=1800)
                if r["returncode"] != 0:
                    print(r["stderr"][-2000:], file=sys.stderr)
                    raise SystemExit(f"{name} d={d} failed")
                row = json.loads(r["stdout"].strip().splitlines()[-1])
                row["peak_rss_bytes"] = r["peak_rss_bytes"]
                rows.append(row)
                ratio = (f"{row['full_route_s'] / row['certificate_s']:.1f}x"
                         if row["full_route_s"] else "-")
                print(f"{name:8} l={row['n_cameras']} d={d:3} {row['matrix']:9} k={row['k']:5} "
                      f"reduced {row['reduced'][0]}x{row['reduced'][1]:<6} certificate "
                      f"{row['certificate_s']:6.2f} s  instance {row['instance_s']:6.2f} s  "
                      f"full route {row['full_route_s'] or float('nan'):6.2f} s ({ratio})  "
                      f"peak {format_bytes(row['peak_rss_bytes'])}", flush=True)
    out = HERE / "results"
    facts = machine_facts(HERE.parent)
    (out / "certificate_cost.json").write_text(json.dumps(
        {"machine": facts, "load": load, "rows": rows}, indent=2) + "\n")
    lines = ["# The certificate's cost per instance against d", "",
             "`python benchmarks/bench_certificate_cost.py`; median of "
             f"{N_INSTANCES} instances per row, each configuration in its own process. "
             "certificate: `certify_unique` in the orthant; instance: a phase sweep's whole "
             "instance (reduction, full-rank test, orthant and box certificates); full route: "
             "`scipy.optimize.linprog(method='highs')` on the full system and a dense QR.", "",
             "| geometry | cameras | d | matrix | k | cells | reduced m x n | unique | "
             "certificate | instance | full route | full / certificate | peak memory |",
             "|" + "---|" * 13]
    for r in rows:
        full = f"{r['full_route_s']:.2f} s" if r["full_route_s"] else "-"
        ratio = f"{r['full_route_s'] / r['certificate_s']:.1f}x" if r["full_route_s"] else "-"
        lines.append(f"| {r['geometry']} | {r['n_cameras']} | {r['d']} | {r['matrix']} | "
                     f"{r['k']} | {r['cells']:,} | {r['reduced'][0]:,} x {r['reduced'][1]:,} | "
                     f"{r['unique']}/{r['instances']} | {r['certificate_s']:.2f} s | "
                     f"{r['instance_s']:.2f} s | {full} | {ratio} | "
                     f"{format_bytes(r['peak_rss_bytes'])} |")
    (out / "certificate_cost.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'certificate_cost.md'}")


if __name__ == "__main__":
    main()
