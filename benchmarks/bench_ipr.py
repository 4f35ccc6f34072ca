"""IPR benchmarks: IPR against SMART on a seeding ladder and at lab scale, and triangulation
against OpenPTV.

Iterative Particle Reconstruction (Wieneke 2013, Meas. Sci. Technol. 24
024008, doi:10.1088/0957-0233/24/2/024008; ``tomorecon.camera.ipr``) against
the voxel reconstruction SMART, each configuration in its own subprocess (its
wall time and peak RSS alone, ``benchmarks/_rss.py``):

    ladder          benchmark4 at 0.02 to 0.15 ppp, 2 seedings each, IPR and SMART
                    (``reconstruct_case(case, method, thresholds=False)``): found
                    fraction, ghosts and split peaks per particle, RMS position
                    error (voxels), Q, reconstruction time, peak RSS; IPR / SMART
    lab             data_synth/lab1024.toml frame 0 (its own seeding), IPR and SMART
    triangulation   benchmark4's detected 2D particles (``detect_particles`` on each
                    preprocessed image) triangulated by
                    ``tomorecon.camera.selfcal.triangulate_particles`` and by OpenPTV
                    (``optv``: correspondences + point_positions, through
                    ``benchmarks/_optv_peer.py``), after checking that both camera
                    models project a known point alike (< 0.01 px)

Usage::

    python benchmarks/bench_ipr.py ladder triangulation lab \\
        --md-out benchmarks/results/ipr.md --json-out benchmarks/results/ipr.json
    python benchmarks/bench_ipr.py ladder triangulation --quick    # seconds

Timings are measured, never asserted.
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
from _rss import machine_facts, run_measured  # noqa: E402

B4 = ROOT / "data_synth/benchmark4.toml"
TINY = ROOT / "data_synth/tiny.toml"
LAB = ROOT / "data_synth/lab1024.toml"
PARTS = ("ladder", "lab", "triangulation")
LADDER_PPP = (0.02, 0.035, 0.05, 0.075, 0.1, 0.15)
TRI_PPP = (0.02, 0.05, 0.1)
TRI_EPS = (0.5, 1.0, 2.0)


# -- children: one configuration each -------------------------------------------------

def _case(path: str, ppp: float | None, seed_offset: int):
    from dataclasses import replace

    from tomorecon.io.cases import load_case

    case = load_case(path)
    if ppp is not None:
        case = replace(case, seeding=replace(case.seeding, ppp=ppp, count=None))
    if seed_offset:
        case = replace(case, seed=case.seed + seed_offset)
    return case


def child_reconstruct(cfg: dict) -> dict:
    """One reconstruct_case call: its match, Q, timings and the reconstruction's own peak RSS.

    The step wrappers (``_rss.StepPeaks``) give the peak of the reconstruction
    alone: ``tomorecon.camera.ipr.ipr`` for IPR, the reduced path's
    ``reconstruct_images`` for SMART (active set + weights + solve + its volume).
    """
    from _rss import StepPeaks

    import tomorecon.camera.ipr  # noqa: F401  (loads the module for sys.modules)
    import tomorecon.pipeline.case as case_module
    from tomorecon.synthesis.case import run_case

    # the module, not the function tomorecon.camera re-exports under the same name
    ipr_module = sys.modules["tomorecon.camera.ipr"]

    steps = StepPeaks()
    steps.wrap(ipr_module, "ipr", "ipr")
    steps.wrap(case_module, "reconstruct_images", "reconstruct_images")

    case = _case(cfg["case"], cfg.get("ppp"), cfg.get("seed_offset", 0))
    t0 = time.perf_counter()
    exp = run_case(case)
    synth = time.perf_counter() - t0
    t0 = time.perf_counter()
    r = case_module.reconstruct_case(case, cfg["method"], experiment=exp, thresholds=False)
    total = time.perf_counter() - t0
    m = r.match
    tm = dict(r.timings or {})
    recon = sum(tm.get(k, 0.0) for k in ("active_set", "weights", "solve"))
    vox = exp.grid.voxel_size
    return {"n_true": m.n_true, "n_detected": m.n_detected, "n_matched": m.n_matched,
            "n_ghosts": m.n_ghosts, "n_split": m.n_split, "n_missed": m.n_missed,
            "rms_voxels": None if m.rms_error is None else float(m.rms_error) / vox,
            "quality": float(r.quality), "timings": tm, "reconstruction_seconds": recon,
            "synthesis_seconds": synth, "call_seconds": total,
            "ppp_actual": float(sum(exp.ppp) / len(exp.ppp)) if hasattr(exp, "ppp") else None,
            "message": r.result.message, "steps": steps.steps,
            "step_peak_bytes": max((x["peak_bytes"] or 0 for x in steps.steps), default=None)
            or None, "process_peak_bytes": steps.peak_bytes()}


def child_triangulate(cfg: dict) -> dict:
    """Detections of one benchmark4 frame, triangulated by tomorecon or by optv."""
    import numpy as np

    from tomorecon.camera.selfcal import detect_particles, triangulate_particles
    from tomorecon.metrics.peaks import match_particles
    from tomorecon.preprocess.background import preprocess
    from tomorecon.synthesis.case import run_case

    case = _case(cfg["case"], cfg.get("ppp"), 0)
    exp = run_case(case)
    imgs = preprocess([r.image for r in exp.images[0]], case.imaging.background)
    cams = list(exp.rig)
    if cfg.get("source") == "exact":  # the oracle: every particle's exact projection
        dets = [c.project(exp.particles[0].positions) for c in cams]
    else:
        dets = [detect_particles(im)[0] for im in imgs]
    g = exp.grid
    lo = np.asarray(g.origin, float) - 0.5 * g.voxel_size
    hi = lo + np.asarray(g.shape, float) * g.voxel_size
    truth = exp.particles[0].positions
    out = {"n_true": len(truth), "detections": [len(d) for d in dets],
           "epsilon_px": cfg["epsilon_px"]}
    if cfg["method"] == "optv":
        import _optv_peer as peer

        cpar = peer.control_params(cams)
        worst = 0.0
        for c in cams:  # the same camera through both models, first
            a = c.project(truth)
            b = peer.project(peer.calibration(c), cpar, truth)
            worst = max(worst, float(np.nanmax(np.abs(a - b))))
        out["projection_max_px"] = worst
        if worst >= 0.01:
            out["error"] = f"camera conversion disagrees by {worst:.3g} px"
            return out
        t0 = time.perf_counter()
        pts, _sizes, rcm, _ = peer.triangulate(cams, dets, lo, hi,
                                               cfg["epsilon_px"] * cams[0].pixel_pitch)
        out["seconds"] = time.perf_counter() - t0
        score = -np.asarray(rcm, float)  # the best-converging rays choose first
    else:
        t0 = time.perf_counter()
        tri = triangulate_particles(exp.rig, dets, g, epsilon_px=cfg["epsilon_px"])
        out["seconds"] = time.perf_counter() - t0
        pts = tri.points
        # the best-fitting points choose first: the smallest worst reprojection error
        score = -np.max(np.linalg.norm(tri.disparity, axis=2), axis=1) if len(pts) else \
            np.zeros(0)
    pts = np.asarray(pts, float).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=1) & np.isfinite(score)
    pts, score = pts[ok], score[ok]
    m = match_particles(pts, truth, 2.0 * g.voxel_size, score)
    out.update(n_points=len(pts), n_matched=m.n_matched, n_ghosts=m.n_ghosts,
               n_split=m.n_split, n_missed=m.n_missed,
               rms_voxels=None if m.rms_error is None else float(m.rms_error) / g.voxel_size)
    return out


def _child(cfg_json: str) -> int:
    cfg = json.loads(cfg_json)
    fn = child_triangulate if cfg["kind"] == "triangulate" else child_reconstruct
    print(json.dumps(fn(cfg)))
    return 0


def _run(cfg: dict, timeout: float) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(cfg)]
    run = run_measured(cmd, timeout=timeout, cwd=str(ROOT))
    row = {**cfg, "wall_seconds": run["wall_seconds"], "peak_rss_bytes": run["peak_rss_bytes"],
           "returncode": run["returncode"], "timed_out": run["timed_out"]}
    # liboptv reports a full candidate buffer on stdout ("Overflow in correspondences.")
    row["optv_overflows"] = run["stdout"].count("Overflow")
    lines = [x for x in run["stdout"].splitlines() if x.startswith("{")]
    if run["returncode"] == 0 and lines:
        row.update(json.loads(lines[-1]))
        if row.get("process_peak_bytes"):  # a child that reset its mark reports its own peak
            row["peak_rss_bytes"] = row["process_peak_bytes"]
    else:
        row["error"] = (run["stderr"] or "")[-1500:] or f"exit {run['returncode']}"
    return row


# -- parts ------------------------------------------------------------------------------

def ladder(quick: bool, timeout: float) -> dict:
    path = TINY if quick else B4
    ppps = (0.02, 0.05) if quick else LADDER_PPP
    seeds = (0,) if quick else (0, 1)
    rows = []
    for p in ppps:
        for s in seeds:
            for method in ("ipr", "smart"):
                print(f"ladder: {path.name} ppp {p} seed+{s} {method}", file=sys.stderr)
                row = _run({"kind": "reconstruct", "case": str(path), "ppp": p,
                            "seed_offset": s, "method": method}, timeout)
                print(f"  {row.get('n_matched')}/{row.get('n_true')} found, "
                      f"{row.get('n_ghosts')} ghosts, Q {row.get('quality')}, "
                      f"{row['wall_seconds']:.1f} s, {_b(row['peak_rss_bytes'])}",
                      file=sys.stderr)
                rows.append(row)
    return {"case": path.name, "rows": rows}


def lab(quick: bool, timeout: float) -> dict:
    path = TINY if quick else LAB
    rows = []
    for method in ("ipr", "smart"):
        print(f"lab: {path.name} {method}", file=sys.stderr)
        row = _run({"kind": "reconstruct", "case": str(path), "method": method}, timeout)
        print(f"  {row.get('n_matched')}/{row.get('n_true')} found, {row['wall_seconds']:.1f} s, "
              f"{_b(row['peak_rss_bytes'])} {row.get('error', '')[-300:]}", file=sys.stderr)
        rows.append(row)
    return {"case": path.name, "rows": rows}


def triangulation(quick: bool, timeout: float) -> dict:
    path = TINY if quick else B4
    ppps = (0.05,) if quick else TRI_PPP
    eps = (1.0,) if quick else TRI_EPS
    rows = []
    for p in ppps:
        for e in eps:
            for method in ("tomorecon", "optv"):
                print(f"triangulation: {path.name} ppp {p} eps {e} px {method}", file=sys.stderr)
                row = _run({"kind": "triangulate", "case": str(path), "ppp": p,
                            "epsilon_px": e, "method": method}, timeout)
                print(f"  {row.get('n_points')} points, {row.get('n_matched')} matched, "
                      f"{row.get('seconds')} s {row.get('error', '')[-300:]}", file=sys.stderr)
                rows.append(row)
    for method in ("tomorecon", "optv"):  # exact projections: both must find every particle
        print(f"triangulation: {path.name} exact projections, {method}", file=sys.stderr)
        rows.append(_run({"kind": "triangulate", "case": str(path), "ppp": 0.05,
                          "epsilon_px": 1.0, "method": method, "source": "exact"}, timeout))
    return {"case": path.name, "rows": rows}


# -- Markdown ---------------------------------------------------------------------------

def _mean(xs):
    xs = [x for x in xs if x is not None]
    return sum(xs) / len(xs) if xs else None


def _f(x, fmt=".3f"):
    return "-" if x is None else format(x, fmt)


def _ratio(a, b):
    return "-" if a is None or b is None or b == 0 else f"{a / b:.3g}"


def _ladder_stats(rows):
    ok = [r for r in rows if "error" not in r]
    if not ok:
        return None
    return {"found": _mean([r["n_matched"] / r["n_true"] for r in ok]),
            "ghosts": _mean([r["n_ghosts"] / r["n_true"] for r in ok]),
            "split": _mean([r["n_split"] / r["n_true"] for r in ok]),
            "rms": _mean([r["rms_voxels"] for r in ok]),
            "q": _mean([r["quality"] for r in ok]),
            "time": _mean([r["reconstruction_seconds"] for r in ok]),
            "rss": _mean([r["peak_rss_bytes"] for r in ok]),
            "step_rss": _mean([r.get("step_peak_bytes") for r in ok]),
            "n_true": _mean([r["n_true"] for r in ok]), "n": len(ok)}


def markdown_ladder(L: dict) -> list[str]:
    rows = L["rows"]
    ppps = sorted({r["ppp"] for r in rows})
    out = [f"## ladder — {L['case']}, IPR against SMART", "", f"Run {L.get('date', '?')}.", "",
           "Means over the seedings (n = seedings that ran). Found = matched / true particles "
           "(match radius 2 voxels), ghosts and split peaks per true particle, RMS position "
           "error of the matched particles in voxels (0.1 mm), Q against the true volume, "
           "reconstruction time = IPR's solve, SMART's active set + weights + solve (synthesis "
           "and scoring excluded); peak RSS of the reconstruction step alone (``ipr``, the "
           "reduced path's ``reconstruct_images``) and of the whole child process (synthesis "
           "and scoring included).", "",
           "| ppp | particles | method | n | found | ghosts / particle | split / particle "
           "| RMS error (vox) | Q | reconstruction | peak RSS: reconstruction / process |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    stats = {}
    for p in ppps:
        for m in ("ipr", "smart"):
            st = _ladder_stats([r for r in rows if r["ppp"] == p and r["method"] == m])
            stats[(p, m)] = st
            if st is None:
                out.append(f"| {p} | | {m.upper()} | 0 | failed | | | | | | |")
                continue
            out.append(f"| {p} | {st['n_true']:.0f} | {m.upper()} | {st['n']} | {st['found']:.3f} "
                       f"| {st['ghosts']:.3f} | {st['split']:.3f} | {_f(st['rms'])} "
                       f"| {st['q']:.3f} | {_s(st['time'])} "
                       f"| {_b(st['step_rss'])} / {_b(st['rss'])} |")
    out += ["", "IPR / SMART:", "",
            "| ppp | found | ghosts | split | RMS error | Q | reconstruction time "
            "| reconstruction peak RSS | process peak RSS |",
            "|---|---|---|---|---|---|---|---|---|"]
    beats = []
    for p in ppps:
        a, b = stats.get((p, "ipr")), stats.get((p, "smart"))
        if a is None or b is None:
            out.append(f"| {p} | - | - | - | - | - | - | - | - |")
            continue
        if a["ghosts"] < b["ghosts"]:
            beats.append(p)
        out.append(f"| {p} | {_ratio(a['found'], b['found'])} | {_ratio(a['ghosts'], b['ghosts'])} "
                   f"| {_ratio(a['split'], b['split'])} | {_ratio(a['rms'], b['rms'])} "
                   f"| {_ratio(a['q'], b['q'])} | {_ratio(a['time'], b['time'])} "
                   f"| {_ratio(a['step_rss'], b['step_rss'])} | {_ratio(a['rss'], b['rss'])} |")
    out += ["", "IPR has fewer ghosts per particle than SMART at: "
            + (", ".join(f"{p} ppp" for p in beats) if beats else "no seeding of the ladder")
            + (f"; not at: {', '.join(f'{p} ppp' for p in ppps if p not in beats)}."
               if len(beats) < len(ppps) else " (every seeding of the ladder)."), ""]
    return out


def markdown_lab(L: dict) -> list[str]:
    out = [f"## lab — {L['case']} frame 0 (the case's own seeding)", "",
           f"Run {L.get('date', '?')}.", "",
           "| method | found | ghosts / particle | split / particle | RMS error (vox) | Q "
           "| reconstruction | child wall (synthesis + scoring incl.) "
           "| peak RSS: reconstruction / process | note |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    for r in L["rows"]:
        if "error" in r:
            err = r["error"].strip().splitlines()[-1][:200] if r["error"].strip() else "failed"
            out.append(f"| {r['method'].upper()} | - | - | - | - | - | - | {_s(r['wall_seconds'])} "
                       f"| {_b(r['peak_rss_bytes'])} | {'timed out; ' if r['timed_out'] else ''}"
                       f"{err.replace('|', '/')} |")
            continue
        n = r["n_true"]
        out.append(f"| {r['method'].upper()} | {r['n_matched'] / n:.3f} | {r['n_ghosts'] / n:.3f} "
                   f"| {r['n_split'] / n:.3f} | {_f(r['rms_voxels'])} | {r['quality']:.3f} "
                   f"| {_s(r['reconstruction_seconds'])} | {_s(r['wall_seconds'])} "
                   f"| {_b(r.get('step_peak_bytes'))} / {_b(r['peak_rss_bytes'])} "
                   f"| {n:,} true particles; {r['message']} |")
    out.append("")
    return out


def markdown_tri(T: dict) -> list[str]:
    rows = T["rows"]
    proj = [r.get("projection_max_px") for r in rows if r.get("projection_max_px") is not None]
    out = [f"## triangulation — {T['case']}, tomorecon against OpenPTV (optv)", "",
           f"Run {T.get('date', '?')}.", "",
           "The same detections (``detect_particles`` on each preprocessed image) into "
           "``triangulate_particles`` (epsilon = reprojection tolerance, px) and into optv's "
           "``correspondences`` + ``point_positions`` (eps0 = epipolar band, the same number "
           "of pixels in mm on the sensor; quadruplets only, as tomorecon matches every "
           "camera). Matched = points within 2 voxels of a true particle (each true particle "
           "at most once) / true particles; ghosts = points with no true particle within 2 "
           "voxels; duplicates = further points at an already matched particle.", "",
           ("Camera conversion check: a known 3D point (the true particles) projected through "
            f"both camera models agrees to {max(proj):.1e} px at worst (required < 0.01 px)."
            if proj else "Camera conversion check: not run."), "",
           "| ppp | epsilon (px) | method | detections / camera | points | matched "
           "| ghosts | duplicates | RMS error (vox) | time | peak RSS | liboptv overflows |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r and "n_points" not in r:
            out.append(f"| {r['ppp']} | {r['epsilon_px']} | {r['method']} | | failed: "
                       f"{r['error'].strip().splitlines()[-1][:150].replace('|', '/')} "
                       f"| | | | | | | |")
            continue
        n = r["n_true"]
        exact = " (exact projections)" if r.get("source") == "exact" else ""
        out.append(f"| {r['ppp']} | {r['epsilon_px']} | {r['method']}{exact} "
                   f"| {min(r['detections'])}-{max(r['detections'])} ({n} true) "
                   f"| {r['n_points']} | {r['n_matched'] / n:.3f} | {r['n_ghosts']} "
                   f"| {r['n_split']} | {_f(r['rms_voxels'])} | {_s(r['seconds'])} "
                   f"| {_b(r['peak_rss_bytes'])} "
                   f"| {r.get('optv_overflows', 0) if r['method'] == 'optv' else ''} |")
    out.append("")
    return out


def markdown(res: dict) -> str:
    m = res["machine"]
    cmd = res.get("commands") or [f"python benchmarks/bench_ipr.py {' '.join(res['parts'])}"
                                   f"{' --quick' if res.get('quick') else ''}"]
    lines = ["# IPR benchmarks", "",
             f"Measured {m.get('date')} on {m.get('cpus')} cores, {_b(m.get('memory_bytes'))}, "
             f"Python {m.get('python')}, commit {m.get('git')}, by "
             + "; ".join(f"`{c}`" for c in cmd) + ". Every configuration ran in its own "
             "subprocess. Its peak RSS is its own high-water mark: the step wrappers of "
             "``benchmarks/_rss.py`` reset the kernel's mark around the reconstruction (its own "
             "peak), and the process peak is the largest mark over the resets. The 2-core "
             "machine was shared with other work (load average 1.5 to 4): times are rough.", ""]
    if "ladder" in res:
        lines += markdown_ladder(res["ladder"])
    if "lab" in res:
        lines += markdown_lab(res["lab"])
    if "triangulation" in res:
        lines += markdown_tri(res["triangulation"])
    if res.get("notes"):  # hand-written reading of the numbers, kept in the JSON
        lines += ["## Notes", "", *res["notes"], ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("parts", nargs="*", metavar="PART", help="ladder, lab, triangulation")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="rewrite the Markdown of a stored result instead of measuring")
    p.add_argument("--quick", action="store_true", help="tiny case, few configurations")
    p.add_argument("--timeout", type=float, default=900.0, metavar="S",
                   help="kill a configuration that runs longer (default 900 s)")
    p.add_argument("--json-out", default=None, metavar="FILE")
    p.add_argument("--md-out", default=None, metavar="FILE")
    args = p.parse_args(argv)
    if args.child:
        return _child(args.child)
    if args.from_json:
        res = json.loads(Path(args.from_json).read_text())
    else:
        if not args.parts or any(x not in PARTS for x in args.parts):
            p.error(f"name parts among {', '.join(PARTS)}, got {args.parts}")
        res = {"parts": args.parts, "quick": args.quick, "machine": machine_facts(ROOT)}
        for part in args.parts:
            started = time.strftime("%Y-%m-%d %H:%M")
            res[part] = {"ladder": ladder, "lab": lab,
                         "triangulation": triangulation}[part](args.quick, args.timeout)
            res[part]["date"] = started
        if args.json_out:
            Path(args.json_out).write_text(json.dumps(res, indent=2, default=str) + "\n")
    md = markdown(res)
    print(md)
    if args.md_out:
        Path(args.md_out).write_text(md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
