"""Lab-scale benchmark: the reduced reconstruction path against the full one, and its scaling.

Every configuration runs in its own subprocess, so its peak memory is its own:
the child synthesises the case, reconstructs frame 0 and reports its peak
resident set (RSS) and the time of every step; the parent also reads the
child's ``ru_maxrss`` from ``os.wait4`` and samples its RSS
(``benchmarks/_rss.py``). Inside the child every step of
``tomorecon.pipeline.case`` (synthesis, preprocessing, the active set, the
weights, the solve, quality and peak matching; the correlation and the writing
of the output in the CLI runs) is wrapped: the kernel's high-water mark is reset
before the step and read after it, which gives each step's own peak RSS at the
cost of two reads of ``/proc/self/status``. The process peak is the largest of
all readings.

Parts (one run does the parts it is given, in this order)::

    compare   benchmark4 (160 px, 0.69 M voxels) and benchmark4-320 (320 px,
              28 x 28 x 7 mm, 5.5 M voxels): projector stored and onthefly against
              full, thresholds off, the case's method (smart)
    scaling   the lab1024 rig with images of 160, 320, 640 and 1024 px, volume
              x and y scaled by size/1024 (100 mm at 1024 px), depth 16 mm fixed
              (--depth scaled: 16 mm x size/1024): stored and onthefly, and full
              where its estimated memory is at most --full-limit (8 GB)
    lab       `tomorecon reconstruct --case data_synth/lab1024.toml -o OUT
              --projector stored|onthefly` end to end
    piv-lab   `tomorecon piv --case data_synth/lab1024.toml -o OUT --window 32
              --overlap 0.75` end to end
    all       compare, scaling, lab, piv-lab
    report    re-print the tables and re-draw the plot from --json-out, running nothing

Usage::

    python benchmarks/bench_scale.py compare
    python benchmarks/bench_scale.py scaling --sizes 160,320
    python benchmarks/bench_scale.py all --json-out scale.json --plot scale.png
    python benchmarks/bench_scale.py lab piv-lab --json-out scale.json   # adds to the file
    python benchmarks/bench_scale.py report --json-out scale.json --plot scale.png
    python benchmarks/bench_scale.py all --quick      # tiny versions, a smoke test (~1 min)

``--json-out`` merges: the parts run replace their own entries in an existing
file and leave the others, so the parts can be run at different times into one
file. ``--threads N`` is handed to ``reconstruct_case`` (and ``tomorecon
reconstruct``); by default the kernels use every core. The CLI parts run
``tomorecon.cli.main.main`` (what the ``tomorecon`` console script runs) in a
child with the step wrappers; ``--plain-cli`` runs the installed ``tomorecon``
executable untouched instead (process peak and times only). ``--no-step-peaks``
turns the wrappers off everywhere (a cross-check: the process peak is then the
kernel's own ``ru_maxrss``, never reset).

Memory is in decimal units (1 GB = 10^9 bytes); the targets are checked in those.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _rss import (  # noqa: E402
    GB,
    StepPeaks,
    machine_facts,
    rss_bytes,
    run_measured,
)
from _rss import format_bytes as _b  # noqa: E402
from _rss import format_seconds as _s  # noqa: E402

B4 = "data_synth/benchmark4.toml"
LAB = "data_synth/lab1024.toml"
TINY = "data_synth/tiny.toml"
MARKER = "BENCH_SCALE_RESULT "
PARTS = ("compare", "scaling", "lab", "piv-lab")

# targets of the brief
Q_TOLERANCE = 0.01
COMPARE_MEMORY_RATIO = 8.0
COMPARE_TIME_RATIO = 5.0
LAB_SECONDS, LAB_BYTES, LAB_Q = 600.0, 12 * GB, 0.75
PIV_SECONDS, PIV_BYTES = 1800.0, 12 * GB


# --------------------------------------------------------------------------- cases

def b4_spec(size: int) -> dict:
    """benchmark4 with ``size`` px images, its volume scaled to match (14 x 14 x 3.5 mm at 160)."""
    if size == 160:
        return {"name": "benchmark4", "base": B4}
    f = size / 160
    return {"name": f"benchmark4-{size}", "base": B4, "image_size": size,
            "volume_size": [14.0 * f, 14.0 * f, 3.5 * f]}


def lab_spec(size: int, depth: str = "fixed") -> dict:
    """The lab1024 rig with ``size`` px images; volume x, y = 100 mm x size/1024."""
    f = size / 1024
    z = 16.0 if depth == "fixed" else 16.0 * f
    if size == 1024:
        return {"name": "lab1024", "base": LAB}
    name = f"lab{size}" + ("" if depth == "fixed" else "-scaled")
    return {"name": name, "base": LAB, "image_size": size,
            "volume_size": [100.0 * f, 100.0 * f, z]}


def build_case(spec: dict):
    """The CaseConfig of a spec: its base case file with the rig and volume replaced."""
    from dataclasses import replace

    from tomorecon.io.cases import load_case

    case = load_case(ROOT / spec["base"])
    changes = {"name": spec["name"]}
    if spec.get("image_size"):
        s = int(spec["image_size"])
        changes["rig"] = replace(case.rig, image_size=(s, s))
    if spec.get("volume_size"):
        changes["volume"] = replace(case.volume,
                                    size=tuple(float(v) for v in spec["volume_size"]))
    return replace(case, **changes)


def case_geometry(spec: dict) -> dict:
    """Grid, voxels and the full weight matrix's estimated memory, building nothing large."""
    from tomorecon.projection.weights import weight_matrix_memory

    case = build_case(spec)
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    nnz, nbytes = weight_matrix_memory(rig, grid, footprint=case.reconstruction.footprint)
    return {"grid_shape": list(grid.shape), "n_voxels": int(grid.n_voxels),
            "full_nnz_estimate": float(nnz), "full_bytes_estimate": float(nbytes)}


# --------------------------------------------------------------------------- children

def install_hooks(peaks: StepPeaks) -> None:
    """Wrap the steps of the pipeline (and of the CLI commands) to time them and take peaks."""
    import tomorecon.pipeline.case as pc
    import tomorecon.synthesis.case as sc

    peaks.wrap(sc, "run_case", "synthesis")
    for name, label in (("run_case", "synthesis"), ("preprocess", "preprocess"),
                        ("find_active_set", "active_set"), ("reduced_projector", "weights"),
                        ("weight_matrix", "full_weights"), ("solve", "solve"),
                        ("sparse_quality", "quality"), ("reconstruction_quality", "quality"),
                        ("detect_peaks_in_slabs", "peaks"), ("match_particles", "matching")):
        peaks.wrap(pc, name, label)
    try:  # the seeding thresholds, the PIV and CLI steps; absent modules are skipped
        import tomorecon.theory.critical as tc

        peaks.wrap(tc, "critical_sparsities", "thresholds")
    except ImportError:
        pass
    try:
        import tomorecon.pipeline.piv_case as pv
        import tomorecon.piv as piv

        peaks.wrap(pv, "run_case", "synthesis")
        peaks.wrap(piv, "piv3d", "correlation")
    except ImportError:
        pass
    try:
        import tomorecon.cli.reconstruct_cmd as rc
        import tomorecon.report.piv as rp

        peaks.wrap(rc, "_write_case", "write")
        peaks.wrap(rp, "write_piv", "write")
    except ImportError:
        pass


def child_reconstruct(spec: dict) -> dict:
    """One configuration, in this process: synthesise, reconstruct frame 0, measure."""
    t_start = time.perf_counter()
    peaks = StepPeaks(enabled=spec.get("step_peaks", True))
    import numpy as np

    import tomorecon.synthesis.case as sc
    from tomorecon.pipeline.case import reconstruct_case

    install_hooks(peaks)
    case = build_case(spec["case"])
    startup = time.perf_counter() - t_start
    peaks.start_section()
    t0 = time.perf_counter()
    exp = sc.run_case(case)
    synth = time.perf_counter() - t0
    synth_peak = peaks.section_peak_bytes()
    after_synth = rss_bytes()
    peaks.start_section()
    kw = {"thresholds": False, "projector": spec["projector"]}
    if spec.get("threads"):
        kw["threads"] = int(spec["threads"])
    rec = reconstruct_case(case, spec.get("method"), experiment=exp, **kw)
    rec_peak = peaks.section_peak_bytes()
    d = rec.to_dict()
    choice = d.get("projector") or {}
    row = {
        "case": case.name, "image_size": list(case.rig.image_size),
        "volume_size_mm": list(case.volume.size), "grid_shape": d["grid_shape"],
        "n_voxels": int(exp.grid.n_voxels), "particles": d["particles"],
        "ppp": float(np.mean(d["ppp"])), "method": d["method"],
        "projector_requested": spec["projector"],
        "projector": choice.get("projector", "full") if spec["projector"] != "full" else "full",
        "threads": spec.get("threads"), "path": d["path"],
        "quality": d["quality"], "status": d["status"], "n_iter": d["n_iter"],
        "n_ghosts": d["n_ghosts"], "n_missed": d["n_missed"],
        "n_cells": d["n_cells"], "n_rays": d["n_rays"], "n_red": d["n_red"], "m_red": d["m_red"],
        "nnz_reduced": d["nnz_reduced"], "nnz_full": d["nnz"],
        "stored_bytes": choice.get("stored_bytes"), "onthefly_bytes": choice.get("onthefly_bytes"),
        "timings": d["timings"], "startup_seconds": startup, "synthesis_seconds": synth,
        "reconstruct_seconds": d["seconds"], "pipeline_seconds": synth + d["seconds"],
        "synthesis_peak_bytes": synth_peak, "after_synthesis_rss_bytes": after_synth,
        "reconstruct_peak_bytes": rec_peak,
        "steps": peaks.steps, "between_steps_peak_bytes": peaks.between_peak_bytes,
        "step_peaks": peaks.can_reset,
    }
    row["child_peak_bytes"] = peaks.peak_bytes()
    return row


def child_cli(argv: list[str], step_peaks: bool = True) -> int:
    """The tomorecon CLI in this process, with the step wrappers; reports them on stdout."""
    peaks = StepPeaks(enabled=step_peaks)
    install_hooks(peaks)
    from tomorecon.cli.main import main

    rc = 1
    try:
        rc = main(argv)
    finally:
        info = {"steps": peaks.steps, "between_steps_peak_bytes": peaks.between_peak_bytes,
                "step_peaks": peaks.can_reset, "child_peak_bytes": peaks.peak_bytes(),
                "returncode": rc}
        print(MARKER + json.dumps(info), flush=True)
    return rc


# --------------------------------------------------------------------------- parent side

def _last_marker(stdout: str) -> dict | None:
    lines = [ln for ln in stdout.splitlines() if ln.startswith(MARKER)]
    return json.loads(lines[-1][len(MARKER):]) if lines else None


def _error_tail(run: dict) -> str:
    lines = [ln for ln in run["stderr"].strip().splitlines() if ln.strip()]
    if run.get("timed_out"):
        return "timed out"
    return lines[-1][:300] if lines else f"exit status {run['returncode']}"


def _peak(run: dict, child: dict | None) -> int:
    """The configuration's peak RSS: the largest of the child's own, wait4's and the samples."""
    vals = [run["peak_rss_bytes"]]
    if child and child.get("child_peak_bytes"):
        vals.append(child["child_peak_bytes"])
    vals += [mb * 1e6 for _, mb in run["rss_timeline"]]
    return int(max(vals))


def run_config(spec: dict, projector: str, args) -> dict:
    """One (case, projector) in a child process; the merged row (or the failure)."""
    payload = {"case": spec, "projector": projector, "threads": args.threads,
               "step_peaks": not args.no_step_peaks}
    cmd = [sys.executable, str(Path(__file__).resolve()), "_child", json.dumps(payload)]
    print(f"  {spec['name']}, {projector} ...", end="", file=sys.stderr, flush=True)
    run = run_measured(cmd, timeout=args.timeout)
    child = _last_marker(run["stdout"])
    row = {"case": spec["name"], "spec": spec, "projector_requested": projector,
           "returncode": run["returncode"], "wall_seconds": run["wall_seconds"],
           "wait4_peak_bytes": run["peak_rss_bytes"], "rss_timeline": run["rss_timeline"]}
    if run["returncode"] == 0 and child:
        row.update(child)
        row["peak_rss_bytes"] = _peak(run, child)
        print(f" Q {row['quality']:.3f}, {row['reconstruct_seconds']:.1f} s, "
              f"{_b(row['peak_rss_bytes'])}", file=sys.stderr)
    else:
        row["error"] = _error_tail(run)
        row["peak_rss_bytes"] = _peak(run, None)
        print(f" failed: {row['error']}", file=sys.stderr)
    return row


def part_compare(args) -> list[dict]:
    specs = [b4_spec(64), b4_spec(96)] if args.quick else [b4_spec(160), b4_spec(320)]
    if args.cases:
        specs = [b4_spec(int(s)) for s in args.cases.split(",")]
    rows = []
    for spec in specs:
        geo = case_geometry(spec)
        for p in args.projectors:
            if p == "full" and geo["full_bytes_estimate"] > args.full_limit * GB:
                rows.append({"case": spec["name"], "spec": spec, "projector_requested": "full",
                             **geo, "skipped": f"estimated {_b(geo['full_bytes_estimate'])} "
                                               f"> {args.full_limit:g} GB"})
                continue
            rows.append({**geo, **run_config(spec, p, args)})
    return rows


def part_scaling(args) -> list[dict]:
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    for s in sizes:
        spec = lab_spec(s, args.depth)
        geo = case_geometry(spec)
        for p in args.projectors:
            if p == "full" and geo["full_bytes_estimate"] > args.full_limit * GB:
                print(f"  {spec['name']}, full: skipped (estimated "
                      f"{_b(geo['full_bytes_estimate'])})", file=sys.stderr)
                rows.append({"case": spec["name"], "spec": spec, "projector_requested": "full",
                             "image_size": [s, s], **geo,
                             "skipped": f"estimated {_b(geo['full_bytes_estimate'])} "
                                        f"> {args.full_limit:g} GB"})
                continue
            rows.append({**geo, **run_config(spec, p, args)})
    return rows


def _cli_command(args, cli_args: list[str]) -> list[str]:
    if args.plain_cli:
        exe = Path(sys.executable).with_name("tomorecon")
        return [str(exe) if exe.exists() else shutil.which("tomorecon") or "tomorecon",
                *cli_args]
    return [sys.executable, str(Path(__file__).resolve()),
            "_cli-nohooks" if args.no_step_peaks else "_cli", *cli_args]


def _run_cli(args, cli_args: list[str], out: Path, label: str) -> dict:
    cmd = _cli_command(args, cli_args)
    print(f"  {label} ...", end="", file=sys.stderr, flush=True)
    run = run_measured(cmd, timeout=args.timeout, cwd=str(ROOT))
    child = _last_marker(run["stdout"])
    row = {"label": label, "command": " ".join(["tomorecon", *cli_args]),
           "runner": ("plain" if args.plain_cli else
                      "in-process, no step peaks" if args.no_step_peaks else "in-process"),
           "returncode": run["returncode"], "wall_seconds": run["wall_seconds"],
           "user_seconds": run["user_seconds"], "system_seconds": run["system_seconds"],
           "wait4_peak_bytes": run["peak_rss_bytes"], "rss_timeline": run["rss_timeline"],
           "peak_rss_bytes": _peak(run, child)}
    if child:
        row.update({k: child[k] for k in ("steps", "between_steps_peak_bytes", "step_peaks")})
    report = out / "report.json"
    if run["returncode"] == 0 and report.exists():
        row["report"] = json.loads(report.read_text())
        row["output_bytes"] = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
        print(f" {row['wall_seconds']:.1f} s, {_b(row['peak_rss_bytes'])}", file=sys.stderr)
    else:
        row["error"] = _error_tail(run)
        print(f" failed: {row['error']}", file=sys.stderr)
    return row


def _lab_case(args) -> str:
    """The CLI parts' case: relative to the repository (the children's cwd) when it is there."""
    case = TINY if args.quick else args.lab_case
    return case if (ROOT / case).exists() else str(Path(case).resolve())


def part_lab(args, work: Path) -> list[dict]:
    case = _lab_case(args)
    rows = []
    for p in [p for p in args.projectors if p != "full"]:
        out = work / f"lab-{p}"
        cli = ["reconstruct", "--case", case, "-o", str(out), "--projector", p, "--overwrite"]
        if args.threads:
            cli += ["--threads", str(args.threads)]
        row = _run_cli(args, cli, out, f"lab {Path(case).stem}, {p}")
        row["projector_requested"] = p
        rows.append(row)
    return rows


def part_piv(args, work: Path) -> list[dict]:
    case = _lab_case(args)
    window, overlap = (8, 0.5) if args.quick else (args.window, args.overlap)
    out = work / "piv"
    cli = ["piv", "--case", case, "-o", str(out), "--window", str(window),
           "--overlap", f"{overlap:g}", "--passes", str(args.passes), "--overwrite"]
    row = _run_cli(args, cli, out, f"piv {Path(case).stem}")
    row.update({"window": window, "overlap": overlap, "passes": args.passes})
    return [row]


# --------------------------------------------------------------------------- formatting

def _x(r) -> str:
    return "-" if r is None else f"{r:.1f}x"


def _count(n) -> str:
    if n is None:
        return "-"
    n = float(n)
    for unit, f in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if n >= f:
            return f"{n / f:.3g} {unit}"
    return f"{n:.0f}"


def _max(values) -> float | None:
    vals = [v for v in values if v is not None]
    return max(vals) if vals else None


def _frac(row) -> str:
    if row.get("n_red") is None or not row.get("n_cells"):
        return "-"
    return f"{row['n_red'] / row['n_cells']:.4f}"


def _t(row, key) -> float | None:
    return (row.get("timings") or {}).get(key)


def _full_of(rows: list[dict], case: str) -> dict | None:
    for r in rows:
        if r["case"] == case and r.get("projector_requested") == "full" and "quality" in r:
            return r
    return None


def _ratios(rows: list[dict]) -> None:
    """Add the full/new ratios and the Q difference to the reduced rows (in place)."""
    for r in rows:
        full = _full_of(rows, r["case"])
        if full is None or r is full or "quality" not in r:
            continue
        r["dq"] = r["quality"] - full["quality"]
        r["time_ratio"] = full["reconstruct_seconds"] / r["reconstruct_seconds"]
        r["memory_ratio"] = full["peak_rss_bytes"] / r["peak_rss_bytes"]
        if full.get("reconstruct_peak_bytes") and r.get("reconstruct_peak_bytes"):
            r["reconstruct_memory_ratio"] = (full["reconstruct_peak_bytes"]
                                             / r["reconstruct_peak_bytes"])


def table_compare(rows: list[dict]) -> str:
    _ratios(rows)
    out = ["| case | voxels | projector | Q | ΔQ vs full | n_red/n | nnz reduced | "
           "active set / weights / solve / scoring | reconstruction | peak RSS | "
           "peak RSS (reconstruction) | time full/new | memory full/new |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {r['case']} | {_count(r.get('n_voxels'))} | {r['projector_requested']} |"
        if "skipped" in r:
            out.append(f"{head} skipped: {r['skipped']} |" + " |" * 10)
            continue
        if "error" in r:
            out.append(f"{head} failed: {r['error'][:80]} |" + " |" * 8 +
                       f" {_b(r['peak_rss_bytes'])} | | | |")
            continue
        steps = " / ".join(_s(_t(r, k)) for k in ("active_set", "weights", "solve", "scoring"))
        dq = "" if "dq" not in r else f"{r['dq']:+.4f}"
        mem = ("" if "memory_ratio" not in r else
               f"{_x(r['memory_ratio'])} ({_x(r.get('reconstruct_memory_ratio'))})")
        out.append(f"{head} {r['quality']:.4f} | {dq} | {_frac(r)} | "
                   f"{_count(r['nnz_reduced'])} | {steps} | {_s(r['reconstruct_seconds'])} | "
                   f"{_b(r['peak_rss_bytes'])} | {_b(r.get('reconstruct_peak_bytes'))} | "
                   f"{_x(r.get('time_ratio'))} | {mem} |")
    synth = {}
    for r in rows:
        if "synthesis_seconds" in r:
            synth.setdefault(r["case"], []).append(r)
    if synth:
        out.append("")
        out.append("| case | synthesis (per child) | synthesis peak RSS | RSS after synthesis | "
                   "pipeline = synthesis + reconstruction |")
        out.append("|---|---|---|---|---|")
        for case, rs in synth.items():
            ts = [r["synthesis_seconds"] for r in rs]
            pipes = ", ".join(f"{r['projector_requested']} {_s(r['pipeline_seconds'])}"
                              for r in rs)
            out.append(f"| {case} | {_s(min(ts))} to {_s(max(ts))} | "
                       f"{_b(_max(r['synthesis_peak_bytes'] for r in rs))} | "
                       f"{_b(_max(r['after_synthesis_rss_bytes'] for r in rs))} | {pipes} |")
    return "\n".join(out)


def verdict_compare(rows: list[dict]) -> list[str]:
    _ratios(rows)
    lines = []
    new = [r for r in rows if r.get("projector_requested") != "full" and "dq" in r]
    if new:
        worst = max(abs(r["dq"]) for r in new)
        lines.append(f"Q within {Q_TOLERANCE} of full: "
                     f"{'met' if worst <= Q_TOLERANCE else 'NOT met'} (largest |ΔQ| {worst:.4f})")
    cases = [r["case"] for r in rows if "quality" in r]
    if cases:
        big = max(cases, key=lambda c: max(r.get("n_voxels", 0) for r in rows if r["case"] == c))
        for r in new:
            if r["case"] != big:
                continue
            ok_m = r["memory_ratio"] >= COMPARE_MEMORY_RATIO
            ok_t = r["time_ratio"] >= COMPARE_TIME_RATIO
            lines.append(f"{big}, {r['projector_requested']}: memory {_x(r['memory_ratio'])} "
                         f"lower ({'met' if ok_m else 'NOT met'}, target "
                         f"{COMPARE_MEMORY_RATIO:g}x), time {_x(r['time_ratio'])} shorter "
                         f"({'met' if ok_t else 'NOT met'}, target {COMPARE_TIME_RATIO:g}x)")
    return lines


def table_steps(rows: list[dict]) -> str:
    """Each child's steps: time and own peak RSS."""
    labels: list[str] = []
    for r in rows:
        for st in r.get("steps") or []:
            if "seconds" in st and st["step"] not in labels:
                labels.append(st["step"])
    if not labels:
        return ""
    out = ["| run | " + " | ".join(labels) + " | between steps |",
           "|---|" + "---|" * (len(labels) + 1)]
    for r in rows:
        if not r.get("steps"):
            continue
        by = {st["step"]: st for st in r["steps"] if "seconds" in st}
        cells = []
        for lab in labels:
            st = by.get(lab)
            cells.append("" if st is None else f"{_s(st['seconds'])}, {_b(st['peak_bytes'])}")
        name = r.get("label") or f"{r['case']}, {r['projector_requested']}"
        out.append(f"| {name} | " + " | ".join(cells) +
                   f" | {_b(r.get('between_steps_peak_bytes'))} |")
    return "\n".join(out)


def table_steps_run(row: dict) -> str:
    """One run's steps, one a line: time and own peak RSS."""
    name = row.get("label") or f"{row['case']}, {row['projector_requested']}"
    out = [f"| {name}: step | time | peak RSS |", "|---|---|---|"]
    for st in row.get("steps") or []:
        if "seconds" in st:
            out.append(f"| {st['step']} | {_s(st['seconds'])} | {_b(st['peak_bytes'])} |")
    out.append(f"| (between steps) | | {_b(row.get('between_steps_peak_bytes'))} |")
    return "\n".join(out)


def table_scaling(rows: list[dict]) -> str:
    out = ["| image | grid (voxels) | particles | projector | Q | n_red/n | nnz reduced | "
           "synthesis | active set | weights | solve | reconstruction | peak RSS | "
           "full W estimate |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        size = (r.get("image_size") or r["spec"].get("image_size") or ["?"])[0]
        grid = "x".join(map(str, r.get("grid_shape", []))) + f" ({_count(r.get('n_voxels'))})"
        head = f"| {size} px | {grid} |"
        if "skipped" in r:
            out.append(f"{head} | {r['projector_requested']} | skipped: {r['skipped']} |" +
                       " |" * 8 + f" {_b(r.get('full_bytes_estimate'))} |")
            continue
        if "error" in r:
            out.append(f"{head} | {r['projector_requested']} | failed: {r['error'][:80]} |" +
                       " |" * 7 + f" {_b(r['peak_rss_bytes'])} | "
                       f"{_b(r.get('full_bytes_estimate'))} |")
            continue
        out.append(f"{head} {r['particles']:,} | {r['projector_requested']} | "
                   f"{r['quality']:.4f} | {_frac(r)} | {_count(r['nnz_reduced'])} | "
                   f"{_s(r['synthesis_seconds'])} | {_s(_t(r, 'active_set'))} | "
                   f"{_s(_t(r, 'weights'))} | {_s(_t(r, 'solve'))} | "
                   f"{_s(r['reconstruct_seconds'])} | {_b(r['peak_rss_bytes'])} | "
                   f"{_b(r.get('full_bytes_estimate'))} |")
    return "\n".join(out)


def _ok(flag: bool) -> str:
    return "met" if flag else "NOT met"


def table_lab(rows: list[dict]) -> str:
    out = ["| projector | total wall | peak RSS | Q | n_red/n | nnz reduced | synthesis | "
           "active set | weights | solve | scoring | rest (start, write) | targets |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {r['projector_requested']} |"
        if "error" in r:
            out.append(f"{head} failed: {r['error'][:80]} | {_b(r['peak_rss_bytes'])} |" +
                       " |" * 10)
            continue
        rep = r["report"]
        tm = rep.get("timings") or {}
        rest = r["wall_seconds"] - rep["seconds"]
        ok = (f"time {_ok(r['wall_seconds'] < LAB_SECONDS)}, memory "
              f"{_ok(r['peak_rss_bytes'] < LAB_BYTES)}, Q {_ok(rep['quality'] >= LAB_Q)}")
        out.append(f"{head} {_s(r['wall_seconds'])} | {_b(r['peak_rss_bytes'])} | "
                   f"{rep['quality']:.4f} | {_frac(rep)} | {_count(rep.get('nnz_reduced'))} | "
                   f"{_s(tm.get('synthesis'))} | {_s(tm.get('active_set'))} | "
                   f"{_s(tm.get('weights'))} | {_s(tm.get('solve'))} | "
                   f"{_s(tm.get('scoring'))} | {_s(rest)} | {ok} |")
    return "\n".join(out)


def table_piv(rows: list[dict]) -> str:
    out = ["| command | total wall | peak RSS | Q frame 0 / 1 | vectors | correlation | "
           "correlation share | RMS error | targets |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| `{r['command'].split(' -o ')[0]} --window {r['window']} --overlap " \
               f"{r['overlap']:g}` |"
        if "error" in r:
            out.append(f"{head} failed: {r['error'][:80]} | {_b(r['peak_rss_bytes'])} |" +
                       " |" * 6)
            continue
        rep = r["report"]
        q = " / ".join(f"{v:.3f}" for v in rep["quality"])
        share = rep["piv_seconds"] / r["wall_seconds"]
        ok = (f"time {_ok(r['wall_seconds'] < PIV_SECONDS)}, memory "
              f"{_ok(r['peak_rss_bytes'] < PIV_BYTES)}")
        out.append(f"{head} {_s(r['wall_seconds'])} | {_b(r['peak_rss_bytes'])} | {q} | "
                   f"{rep['n_vectors']:,} | {_s(rep['piv_seconds'])} | {share:.0%} | "
                   f"{rep['errors']['rms_voxels']:.3f} voxels | {ok} |")
    return "\n".join(out)


def print_tables(results: dict) -> None:
    for part, render in (("compare", table_compare), ("scaling", table_scaling),
                         ("lab", table_lab), ("piv-lab", table_piv)):
        entry = results.get(part)
        if not entry:
            continue
        rows = entry["rows"]
        meta = entry.get("meta", {})
        print(f"\n## {part}  ({meta.get('date', '?')}, load {meta.get('loadavg', '?')}, "
              f"threads {meta.get('threads') or 'all'})\n")
        print(render(rows))
        if part == "compare":
            for line in verdict_compare(rows):
                print(f"\n- {line}", end="")
            print()
        if part in ("lab", "piv-lab"):
            for r in rows:
                if r.get("steps"):
                    print("\n" + table_steps_run(r))
            continue
        steps = table_steps(rows)
        if steps:
            print("\nSteps (time, own peak RSS):\n")
            print(steps)


def plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11, 4.5))
    colors = {"stored": "C0", "onthefly": "C1", "full": "C3"}
    for part, style in (("scaling", "-o"), ("compare", "s")):
        rows = [r for r in (results.get(part) or {}).get("rows", []) if "quality" in r]
        for p in ("stored", "onthefly", "full"):
            rs = sorted((r for r in rows if r["projector_requested"] == p),
                        key=lambda r: r["n_voxels"])
            if not rs:
                continue
            x = [r["n_voxels"] for r in rs]
            kw = {"color": colors[p], "label": f"{part}: {p}"}
            if part == "compare":
                kw.update(markerfacecolor="none", linestyle="none")
            ax_t.plot(x, [r["reconstruct_seconds"] for r in rs], style, **kw)
            ax_m.plot(x, [r["peak_rss_bytes"] / GB for r in rs], style, **kw)
    for part, marker in (("lab", "*"),):
        for r in (results.get(part) or {}).get("rows", []):
            if "report" not in r:
                continue
            n = r["report"]["n_cells"]
            p = r["projector_requested"]
            ax_t.plot([n], [r["wall_seconds"]], marker, color=colors.get(p, "k"), markersize=12,
                      label=f"lab CLI: {p}")
            ax_m.plot([n], [r["peak_rss_bytes"] / GB], marker, color=colors.get(p, "k"),
                      markersize=12, label=f"lab CLI: {p}")
    ax_t.axhline(LAB_SECONDS, color="gray", linestyle=":", linewidth=1)
    ax_m.axhline(LAB_BYTES / GB, color="gray", linestyle=":", linewidth=1)
    for ax, label in ((ax_t, "reconstruction time (s)"), (ax_m, "peak RSS (GB)")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("voxels")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    ax_t.set_title("time (lab CLI: whole run; dotted: 10 min)")
    ax_m.set_title("peak memory (dotted: 12 GB)")
    handles, labels = ax_m.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    ax_m.legend(uniq.values(), uniq.keys(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"\nwrote {path}", file=sys.stderr)


def meta(args) -> dict:
    return {**machine_facts(ROOT),
            "loadavg": " ".join(f"{v:.1f}" for v in os.getloadavg()),
            "threads": args.threads, "quick": args.quick, "argv": sys.argv[1:]}


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["_child"]:
        row = child_reconstruct(json.loads(argv[1]))
        print(MARKER + json.dumps(row), flush=True)
        return 0
    if argv[:1] == ["_cli"]:
        return child_cli(argv[1:])
    if argv[:1] == ["_cli-nohooks"]:
        return child_cli(argv[1:], step_peaks=False)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="parts: compare, scaling, lab, piv-lab, all, report")
    ap.add_argument("parts", nargs="*", default=["compare", "scaling"], metavar="PART",
                    help="parts to run (default: compare scaling)")
    ap.add_argument("--quick", action="store_true", help="tiny versions, a smoke test")
    ap.add_argument("--sizes", default=None, help="scaling: image sizes, px "
                                                  "(default 160,320,640,1024; quick 64,96,128)")
    ap.add_argument("--depth", choices=("fixed", "scaled"), default=None,
                    help="scaling: volume depth 16 mm at every size (fixed, the default) or "
                         "16 mm x size/1024 (scaled; the default with --quick)")
    ap.add_argument("--cases", default=None,
                    help="compare: benchmark4 image sizes (default 160,320; quick 64,96)")
    ap.add_argument("--projectors", default="stored,onthefly,full",
                    help="projectors to run (default stored,onthefly,full; lab: not full)")
    ap.add_argument("--full-limit", type=float, default=8.0, metavar="GB",
                    help="run the full path only where weight_matrix_memory estimates at "
                         "most this (default 8)")
    ap.add_argument("--threads", type=int, default=None, help="kernel threads (default all)")
    ap.add_argument("--lab-case", default=LAB, help=f"lab, piv-lab: the case (default {LAB})")
    ap.add_argument("--window", type=int, default=32, help="piv-lab: window (default 32)")
    ap.add_argument("--overlap", type=float, default=0.75, help="piv-lab: overlap (default 0.75)")
    ap.add_argument("--passes", type=int, default=3, help="piv-lab: passes (default 3)")
    ap.add_argument("--plain-cli", action="store_true",
                    help="lab, piv-lab: run the installed tomorecon executable (no step peaks)")
    ap.add_argument("--no-step-peaks", action="store_true",
                    help="no step wrappers and no resets of the high-water mark: the process "
                         "peak only (a cross-check of the wrappers)")
    ap.add_argument("--out-dir", default=None,
                    help="lab, piv-lab: where OUT goes (default a temporary folder, removed)")
    ap.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="kill a configuration running longer than S seconds")
    ap.add_argument("--json-out", default=None, metavar="FILE",
                    help="write (merge) the results as JSON; with report: read them")
    ap.add_argument("--plot", default=None, metavar="PNG", help="draw time and memory vs voxels")
    args = ap.parse_args(argv)
    parts = list(dict.fromkeys(p for a in args.parts
                               for p in (PARTS if a == "all" else (a,))))
    unknown = [p for p in parts if p not in (*PARTS, "report")]
    if unknown:
        ap.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}, all, "
                 f"report")
    args.projectors = [p.strip() for p in args.projectors.split(",") if p.strip()]
    if args.depth is None:
        args.depth = "scaled" if args.quick else "fixed"
    if args.sizes is None:
        args.sizes = "64,96,128" if args.quick else "160,320,640,1024"

    results: dict = {}
    if args.json_out and Path(args.json_out).exists():
        results = json.loads(Path(args.json_out).read_text())
    if parts == ["report"]:
        if not results:
            ap.error("report: needs an existing --json-out FILE")
        print_tables(results)
        if args.plot:
            plot(results, args.plot)
        return 0

    work = (Path(args.out_dir).resolve() if args.out_dir
            else Path(tempfile.mkdtemp(prefix="bench_scale_")))
    work.mkdir(parents=True, exist_ok=True)
    run_now: dict = {}
    try:
        for part in parts:
            print(f"{part}:", file=sys.stderr)
            m = meta(args)
            t0 = time.perf_counter()
            if part == "compare":
                rows = part_compare(args)
            elif part == "scaling":
                rows = part_scaling(args)
            elif part == "lab":
                rows = part_lab(args, work)
            else:
                rows = part_piv(args, work)
            m["seconds"] = time.perf_counter() - t0
            if part == "scaling":
                m["depth"] = args.depth
            run_now[part] = results[part] = {"meta": m, "rows": rows}
            if args.json_out:  # after every part: a later failure keeps the earlier ones
                Path(args.json_out).write_text(json.dumps(results, indent=1) + "\n")
    finally:
        if not args.out_dir:
            shutil.rmtree(work, ignore_errors=True)  # our own temporary folder
    print_tables(run_now)
    if args.plot:
        plot(results, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
