"""Recorded series: frames per minute on Dask, TIFF against in-memory frames, read throughput.

What ``tomorecon reconstruct --images`` costs on recorded frames, as written by
``tomorecon synth-recording`` (16-bit TIFF, one file per camera and frame).
Every configuration runs in its own subprocess; the rig is the TRUE rig
(``TRUTH/rig_true.toml``), so calibration is not what is measured, and the
preprocessing is ``--offset <case background> --threshold <case zero
threshold>``, which reproduces the synthetic path's images exactly.

Parts (one run does the parts it is given, in this order)::

    workers   benchmark4 (4 x 160 px, 140 x 140 x 35 voxels), 8 frames:
              ``--workers 0`` (no Dask), ``--workers 1`` and ``--workers 2`` (a Dask
              local cluster), each into a fresh store; wall time, frames per
              minute, peak RSS of the process tree, 2 workers / 1 worker, and
              whether the three stores hold identical volumes
    tiff-lab  lab1024 (4 x 1024 px, 1.6e8 voxels), frame 0: the CLI reading TIFF
              against a child that renders the frame in memory
              (``CaseFrames(case, 1).read(0)``, timed apart), preprocesses it the
              same way and calls ``reconstruct_images``; Q of both against the
              true volume; several GB and minutes: run it alone
    io        MB/s of TIFF pixel data (2 bytes a px): a plain ``tifffile.imread``
              loop against ``ImageSeries.read``, ``FittedPreprocess.apply`` (offset
              + threshold; sliding minimum of 5 + smooth 0.7 + threshold) and the
              series-minimum fit; benchmark4's frames (and lab1024's, if
              tiff-lab wrote them); medians of 3 repeats

Usage::

    python benchmarks/bench_series.py workers tiff-lab io --work-dir /tmp/bench15 \\
        --json-out /tmp/bench15/series.json --md-out benchmarks/results/series.md
    python benchmarks/bench_series.py workers io --quick    # tiny.toml, 3 frames, < 1 min

Memory: ``wait4`` gives the child's ``ru_maxrss``, which on Linux is the
largest peak of any single process in the tree that was waited for (not a
sum); a sampler also sums ``VmRSS`` over the child and all its descendants
(the Dask scheduler's nanny and worker processes) every 0.2 s, whose maximum is
the "tree" peak (a sampled sum: a short spike can fall between two samples).
Decimal units (1 GB = 10^9 bytes, 1 MB = 10^6 bytes).

Before each configuration the load average is recorded, and while its
one-minute value is above 1.5 the run waits (up to 2 minutes) for it to drop;
the load after the configuration is recorded too. No timing is ever asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import time
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _rss import format_bytes as _b  # noqa: E402
from _rss import format_seconds as _s  # noqa: E402
from _rss import (  # noqa: E402
    machine_facts,
    run_tree,
    wait_for_load,
)

B4 = ROOT / "data_synth/benchmark4.toml"
LAB = ROOT / "data_synth/lab1024.toml"
TINY = ROOT / "data_synth/tiny.toml"
PARTS = ("workers", "tiff-lab", "io")
MARKER = "BENCH_SERIES_RESULT "
PATTERN = "{camera}/B{frame:05d}.tif"
REPEATS = 3


# --------------------------------------------------------------------------- measuring

def measured(cmd: list[str], label: str, args) -> dict:
    """One configuration: wait for the load, run it, record the load after."""
    load = wait_for_load()
    print(f"  {label} (load {load['load_before']:.2f}) ...", end="", file=sys.stderr, flush=True)
    run = run_tree(cmd, timeout=args.timeout, cwd=str(ROOT))
    run.update(load, load_after=os.getloadavg()[0], label=label)
    if run["returncode"] != 0:
        run["error"] = (run["stderr"].strip().splitlines() or ["?"])[-1][:300]
        print(f" FAILED: {run['error']}", file=sys.stderr)
    else:
        print(f" {run['wall_seconds']:.1f} s, tree {_b(run['tree_peak_bytes'])}", file=sys.stderr)
    return run


def _json_out(stdout: str) -> dict | None:
    for line in reversed(stdout.splitlines()):
        line = line.strip()
        if line.startswith(MARKER):
            return json.loads(line[len(MARKER):])
        if line.startswith("{"):
            try:
                return json.loads(line)
            except json.JSONDecodeError:
                continue
    return None


def tomorecon_cmd(*cli: str) -> list[str]:
    exe = Path(sys.executable).with_name("tomorecon")
    return [str(exe) if exe.exists() else "tomorecon", *cli]


# --------------------------------------------------------------------------- recordings

def case_settings(case_path: Path) -> dict:
    from tomorecon.io.cases import load_case

    case = load_case(case_path)
    grid = case.volume.build()
    return {"name": case.name, "offset": float(case.imaging.background),
            "threshold": float(case.zero_threshold), "grid_shape": list(grid.shape),
            "n_voxels": int(grid.n_voxels)}


def record(case_path: Path, n_frames: int, work: Path, args) -> dict:
    """RUN and TRUTH of ``case_path`` (``synth-recording --no-truth-volumes``), reused if there."""
    name = case_path.stem
    run, truth = work / f"{name}-{n_frames}f-run", work / f"{name}-{n_frames}f-truth"
    rec_file = run / "recording.toml"
    info = None
    if rec_file.exists():
        info = tomllib.loads(rec_file.read_text())
        if int(info.get("n_frames", 0)) != n_frames:
            info = None
    row = {"case": name, "frames": n_frames, "run": str(run), "truth": str(truth),
           "reused": info is not None}
    if info is None:
        r = measured(tomorecon_cmd("synth-recording", str(case_path), "--frames", str(n_frames),
                                   "-o", str(run), "--truth", str(truth), "--no-truth-volumes",
                                   "--overwrite"), f"synth-recording {name} x {n_frames}", args)
        if r["returncode"] != 0:
            raise SystemExit(f"synth-recording failed: {r.get('error')}")
        row.update(seconds=r["wall_seconds"], peak_bytes=r["wait4_peak_bytes"])
        info = tomllib.loads(rec_file.read_text())
    row.update(volume=info["volume"], voxel=info["voxel"], cameras=info["cameras"],
               **case_settings(case_path))
    return row


def reconstruct_cli(rec: dict, out: Path, *extra: str) -> list[str]:
    return tomorecon_cmd("reconstruct", "--rig", str(Path(rec["truth"]) / "rig_true.toml"),
                         "--images", str(Path(rec["run"]) / PATTERN), "--volume", rec["volume"],
                         "--voxel", rec["voxel"].replace(" ", ""), "-o", str(out),
                         "--offset", f"{rec['offset']:g}", "--threshold",
                         f"{rec['threshold']:g}", "--overwrite", "--json", *extra)


def store_records(path: Path) -> dict:
    from tomorecon.io.volume_store import VolumeStore

    store = VolumeStore.open(path)
    return {int(f): store.frame_info(int(f)) for f in store.frames}


# --------------------------------------------------------------------------- parts

def part_workers(args, work: Path) -> dict:
    import numpy as np

    from tomorecon.io.volume_store import VolumeStore

    case = TINY if args.quick else B4
    rec = record(case, args.frames, work, args)
    rows = []
    for w in (0, 1, 2):
        out = work / f"{rec['case']}-workers{w}.zarr"
        shutil.rmtree(out, ignore_errors=True)  # our own scratch store: a fresh one each time
        run = measured(reconstruct_cli(rec, out, "--workers", str(w)), f"--workers {w}", args)
        row = {k: v for k, v in run.items() if k not in ("stdout", "stderr")}
        row.update(workers=w, store=str(out), cli=_json_out(run["stdout"]))
        if run["returncode"] == 0:
            recs = store_records(out)
            row["frame_seconds"] = [recs[f]["seconds"] for f in sorted(recs)]
        rows.append(row)
    # identical volumes in the three stores, frame by frame
    same = None
    if all(r["returncode"] == 0 for r in rows):
        stores = [VolumeStore.open(r["store"]) for r in rows]
        same = {int(f): all(np.array_equal(stores[0].read_frame(f), s.read_frame(f))
                            for s in stores[1:]) for f in stores[0].frames}
    return {"recording": rec, "rows": rows, "identical": same}


def child_memory(spec: dict) -> dict:
    """tiff-lab's in-memory side, in this process: render, preprocess, reconstruct, score."""
    t_start = time.perf_counter()
    sys.path.insert(0, str(HERE))
    import numpy as np
    from _rss import hwm_bytes, reset_hwm

    from tomorecon.geometry.volume import VoxelGrid
    from tomorecon.io.cases import load_case
    from tomorecon.io.rig_files import load_rig
    from tomorecon.io.series_files import parse_box, parse_length
    from tomorecon.metrics.quality import reconstruction_quality
    from tomorecon.pipeline.frame import reconstruct_images
    from tomorecon.preprocess import PreprocessConfig
    from tomorecon.synthesis.frames import CaseFrames

    case = load_case(spec["case"])
    rig = load_rig(spec["rig"])
    box = parse_box("volume", spec["volume"])
    grid = VoxelGrid.from_bounds(box[0::2], box[1::2], parse_length("voxel", spec["voxel"]))
    source = CaseFrames(case, 1)
    startup = time.perf_counter() - t_start
    t = time.perf_counter()
    raw = source.read(0)
    render = time.perf_counter() - t
    render_peak = hwm_bytes()
    can_reset = reset_hwm()  # from here the mark is the reconstruction side's own peak
    t = time.perf_counter()
    fitted = PreprocessConfig(offset=spec["offset"], threshold=spec["threshold"]).fit(source)
    images = fitted.apply_images(raw)
    pre = time.perf_counter() - t
    t = time.perf_counter()
    rec = reconstruct_images(images, rig, grid, method="smart", zero_threshold=spec["threshold"])
    recon = time.perf_counter() - t
    rec_peak = hwm_bytes()
    vol = np.asarray(rec.volume, dtype=np.float32)
    row = {"startup_seconds": startup, "render_seconds": render, "preprocess_seconds": pre,
           "reconstruct_seconds": recon, "render_peak_bytes": render_peak,
           "after_render_peak_bytes": rec_peak if can_reset else None,
           "process_peak_bytes": max(render_peak or 0, rec_peak or 0),
           "timings": rec.timings, "grid_shape": list(grid.shape)}
    if spec.get("store"):
        from tomorecon.io.volume_store import VolumeStore

        stored = VolumeStore.open(spec["store"]).read_frame(0)
        row["identical_to_tiff"] = bool(np.array_equal(stored, vol))
        row["max_abs_difference"] = float(np.max(np.abs(stored - vol))) if vol.size else 0.0
        if spec.get("quality"):
            t = time.perf_counter()
            truth = source.true_volume(0)
            if truth.shape == vol.shape:
                row["q_memory"] = reconstruction_quality(vol, truth)
                row["q_tiff"] = reconstruction_quality(stored, truth)
            else:
                row["q_error"] = f"true volume {truth.shape} != grid {vol.shape}"
            row["quality_seconds"] = time.perf_counter() - t
    return row


def part_tiff_lab(args, work: Path) -> dict:
    case = TINY if args.quick else LAB
    rec = record(case, 2, work, args)
    out = work / f"{rec['case']}-frame0.zarr"
    spec = {"case": str(case), "rig": str(Path(rec["truth"]) / "rig_true.toml"),
            "volume": rec["volume"], "voxel": rec["voxel"], "offset": rec["offset"],
            "threshold": rec["threshold"], "store": None, "quality": not args.no_quality}

    def run_tiff() -> dict:
        shutil.rmtree(out, ignore_errors=True)  # our own scratch store: a fresh one
        run = measured(reconstruct_cli(rec, out, "--frames", "0:1", "--workers", "0"),
                       f"TIFF (CLI) {rec['case']}", args)
        tiff = {k: v for k, v in run.items() if k not in ("stdout", "stderr")}
        tiff["cli"] = _json_out(run["stdout"])
        if run["returncode"] == 0:
            tiff["record"] = store_records(out).get(0)
        return tiff

    def run_memory() -> dict:
        # the store of this run's TIFF side, or (memory first) of an earlier run's, when
        # there is one: frame 0 is the same frame either way
        spec["store"] = str(out) if out.is_dir() else None
        run = measured([sys.executable, str(Path(__file__).resolve()), "_memory",
                        json.dumps(spec)], f"memory {rec['case']}", args)
        mem = {k: v for k, v in run.items() if k not in ("stdout", "stderr")}
        mem["child"] = _json_out(run["stdout"])
        return mem

    if args.memory_first:  # the other order, to see how much the order (and load) matters
        mem = run_memory()
        tiff = run_tiff()
    else:
        tiff = run_tiff()
        mem = run_memory()
    return {"recording": rec, "tiff": tiff, "memory": mem, "memory_first": args.memory_first}


def child_io(spec: dict) -> dict:
    """io's measurements, in this process: every reader over every frame, REPEATS times."""
    import numpy as np
    import tifffile

    from tomorecon.io.frame_files import ImageSeries
    from tomorecon.io.rig_files import load_rig
    from tomorecon.preprocess import PreprocessConfig

    source = ImageSeries(spec["pattern"]).match_rig(load_rig(spec["rig"]))
    frames = list(source.frames)
    paths = [p for f in frames for p in source.paths(f)]
    mb = sum(h * w for h, w in source.image_shapes) * 2 * len(frames) / 1e6
    off, thr = spec["offset"], spec["threshold"]
    plain = PreprocessConfig(offset=off, threshold=thr).fit(source)
    sliding = PreprocessConfig(offset=off, subtract_minimum="sliding", minimum_window=5,
                               smooth=0.7, threshold=thr).fit(source)
    series = PreprocessConfig(offset=off, subtract_minimum="series", threshold=thr)

    def imread() -> None:
        for p in paths:
            tifffile.imread(p)

    def read() -> None:
        for f in frames:
            source.read(f)

    def apply(fitted) -> None:
        for f in frames:
            fitted.apply(source, f)

    steps = {"a": ("tifffile.imread loop", imread),
             "b": ("ImageSeries.read", read),
             "c": ("apply: offset + threshold", lambda: apply(plain)),
             "d": ("apply: sliding minimum 5 + smooth 0.7 + threshold", lambda: apply(sliding)),
             "e": ("fit: series minimum (one pass)", lambda: series.fit(source))}
    imread()  # warm the page cache: every step then reads from memory
    times: dict[str, list[float]] = {k: [] for k in steps}
    for _ in range(REPEATS):  # interleaved, so a burst of load hits every step alike
        for key, (_, fn) in steps.items():
            t = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t)
    rows = []
    for key, (label, _) in steps.items():
        med = statistics.median(times[key])
        rows.append({"key": key, "label": label, "seconds": times[key], "median": med,
                     "mb_per_s": mb / med if med > 0 else None})
    base = rows[0]["median"]
    for r in rows:
        r["time_vs_a"] = r["median"] / base if base > 0 else None
    return {"frames": len(frames), "files": len(paths), "mb": mb,
            "image_shape": list(source.image_shapes[0]), "rows": rows,
            "checksum": float(np.sum(source.read(frames[0])[0], dtype=np.float64))}


def part_io(args, work: Path) -> dict:
    cases = [TINY] if args.quick else [B4]
    lab_run = work / f"{LAB.stem}-2f-run" / "recording.toml"  # what tiff-lab records
    if not args.quick and lab_run.exists():
        cases.append(LAB)
    out = []
    for case in cases:
        n = tomllib.loads(lab_run.read_text())["n_frames"] if case == LAB else args.frames
        rec = record(case, int(n), work, args)
        spec = {"pattern": str(Path(rec["run"]) / PATTERN),
                "rig": str(Path(rec["truth"]) / "rig_true.toml"),
                "offset": rec["offset"], "threshold": rec["threshold"]}
        run = measured([sys.executable, str(Path(__file__).resolve()), "_io", json.dumps(spec)],
                       f"io {rec['case']}", args)
        row = {k: v for k, v in run.items() if k not in ("stdout", "stderr")}
        row.update(case=rec["case"], child=_json_out(run["stdout"]))
        out.append(row)
    return {"rows": out}


# --------------------------------------------------------------------------- formatting

def _load(r) -> str:
    wait = f", waited {r['waited_seconds']:.0f} s" if r.get("waited_seconds", 0) >= 1 else ""
    return f"{r['load_before']:.2f} / {r['load_after']:.2f}{wait}"


def table_workers(res: dict) -> str:
    rec = res["recording"]
    out = [f"{rec['case']}: {rec['frames']} frames of {len(rec['cameras'])} cameras, grid "
           f"{' x '.join(map(str, rec['grid_shape']))} ({rec['n_voxels'] / 1e6:.2f} M voxels).",
           "",
           "| workers | wall (process) | series time | frames/min (wall) | frames/min (series) | "
           "per-frame work, median | peak RSS, tree (sampled sum) | peak RSS, largest process "
           "(wait4) | processes | load before / after |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    by = {}
    for r in res["rows"]:
        w = r["workers"]
        name = "0 (no Dask)" if w == 0 else f"{w} (Dask)"
        if r["returncode"] != 0:
            out.append(f"| {name} | failed: {r.get('error', '')[:80]} |" + " |" * 8)
            continue
        n = len(r.get("frame_seconds") or []) or rec["frames"]
        series = (r.get("cli") or {}).get("seconds")
        by[w] = r
        out.append(f"| {name} | {_s(r['wall_seconds'])} | {_s(series)} | "
                   f"{60 * n / r['wall_seconds']:.1f} | "
                   f"{'-' if not series else f'{60 * n / series:.1f}'} | "
                   f"{_s(statistics.median(r['frame_seconds']))} | "
                   f"{_b(r['tree_peak_bytes'])} | {_b(r['wait4_peak_bytes'])} | "
                   f"{r['max_processes']} | {_load(r)} |")
    lines = ["\n".join(out)]
    if 1 in by and 2 in by:
        s1, s2 = by[1]["cli"]["seconds"], by[2]["cli"]["seconds"]
        wall = by[2]["wall_seconds"] / by[1]["wall_seconds"]
        tree = by[2]["tree_peak_bytes"] / by[1]["tree_peak_bytes"]
        lines.append(f"Ratio 2 workers / 1 worker: wall time {wall:.2f}, series time "
                     f"{s2 / s1:.2f} (frames per minute {s1 / s2:.2f}x); peak tree RSS "
                     f"{tree:.2f}.")
    if 0 in by and 1 in by:
        lines.append(f"Ratio 1 worker (Dask) / no Dask: wall time "
                     f"{by[1]['wall_seconds'] / by[0]['wall_seconds']:.2f}, series time "
                     f"{by[1]['cli']['seconds'] / by[0]['cli']['seconds']:.2f}.")
    same = res.get("identical")
    if same is not None:
        bad = [f for f, v in same.items() if not v]
        verdict = f"yes, all {len(same)} frames" if not bad else f"NO: frames {bad}"
        lines.append(f"Identical volumes in the three stores (np.array_equal, frame by frame): "
                     f"{verdict}.")
    return "\n\n".join(lines)


def table_tiff_lab(res: dict) -> str:
    rec, tiff, mem = res["recording"], res["tiff"], res["memory"]
    child = mem.get("child") or {}
    record_ = tiff.get("record") or {}
    tim = record_.get("timings") or {}
    mem_work = (child.get("preprocess_seconds") or 0) + (child.get("reconstruct_seconds") or 0)
    order = "memory side first" if res.get("memory_first") else "TIFF side first"
    out = [f"{rec['case']}: frame 0, grid {' x '.join(map(str, rec['grid_shape']))} "
           f"({rec['n_voxels'] / 1e6:.1f} M voxels); {order}.", "",
           "| source | process wall | rendering (excluded) | frame: read + preprocess | "
           "frame: reconstruction | frame: write | frame total | peak RSS | Q | "
           "load before / after |",
           "|---|---|---|---|---|---|---|---|---|---|"]
    if tiff["returncode"] == 0:
        recon = sum(v for k, v in tim.items() if k not in ("read_preprocess", "write"))
        out.append(f"| TIFF (`tomorecon reconstruct --images`, --workers 0) | "
                   f"{_s(tiff['wall_seconds'])} | - | {_s(tim.get('read_preprocess'))} | "
                   f"{_s(recon)} | {_s(tim.get('write'))} | {_s(record_.get('seconds'))} | "
                   f"{_b(tiff['wait4_peak_bytes'])} | "
                   f"{child.get('q_tiff', float('nan')):.4f} | {_load(tiff)} |")
    else:
        out.append(f"| TIFF | failed: {tiff.get('error', '')[:100]} |" + " |" * 8)
    if mem["returncode"] == 0 and child:
        out.append(f"| memory (`CaseFrames.read(0)` + `reconstruct_images`) | "
                   f"{_s(mem['wall_seconds'])} | {_s(child['render_seconds'])} | "
                   f"{_s(child['preprocess_seconds'])} (preprocess only) | "
                   f"{_s(child['reconstruct_seconds'])} | - | {_s(mem_work)} | "
                   f"{_b(child['after_render_peak_bytes'])} from preprocessing on "
                   f"({_b(child['process_peak_bytes'])} with rendering; "
                   f"{_b(mem['wait4_peak_bytes'])} with the scoring) | "
                   f"{child.get('q_memory', float('nan')):.4f} | {_load(mem)} |")
    else:
        out.append(f"| memory | failed: {mem.get('error', '')[:100]} |" + " |" * 8)
    lines = ["\n".join(out)]
    if tiff["returncode"] == 0 and mem["returncode"] == 0 and child:
        mem_wall = (mem["wall_seconds"] - child["render_seconds"]
                    - child.get("quality_seconds", 0))
        lines.append(
            f"Ratio TIFF / memory: frame time {record_['seconds'] / mem_work:.2f} "
            f"(TIFF: read + preprocess + reconstruct + write; memory: preprocess + reconstruct), "
            f"reconstruction alone {recon / child['reconstruct_seconds']:.2f}; process wall "
            f"{tiff['wall_seconds'] / mem_wall:.2f} "
            f"(memory's wall without rendering and scoring); peak RSS "
            f"{tiff['wait4_peak_bytes'] / child['after_render_peak_bytes']:.2f} "
            f"(against the memory child's peak from preprocessing on; "
            f"{tiff['wait4_peak_bytes'] / child['process_peak_bytes']:.2f} with its rendering).")
        if "identical_to_tiff" in child:
            verdict = ("yes" if child["identical_to_tiff"] else
                       f"NO, max |diff| {child['max_abs_difference']:.3g}")
            scoring = (f" Scoring (true volume + two Q) took "
                       f"{_s(child.get('quality_seconds'))}, outside the times above."
                       if "q_memory" in child else "")
            lines.append(f"The two volumes are identical (np.array_equal): {verdict}.{scoring}")
    return "\n\n".join(lines)


def table_io(res: dict) -> str:
    blocks = []
    for row in res["rows"]:
        c = row.get("child")
        if row["returncode"] != 0 or not c:
            blocks.append(f"{row['case']}: failed: {row.get('error')}")
            continue
        h, w = c["image_shape"]
        out = [f"{row['case']}: {c['frames']} frames x {c['files'] // c['frames']} cameras of "
               f"{w} x {h} px = {c['files']} files, {c['mb']:.3g} MB of pixel data; medians of "
               f"{REPEATS}, page cache warm; load before / after {_load(row)}.", "",
               "| step | median | MB/s | time / (a) | all repeats |", "|---|---|---|---|---|"]
        for r in c["rows"]:
            reps = ", ".join(f"{t * 1e3:.0f}" if t < 10 else f"{t:.1f} s" for t in r["seconds"])
            out.append(f"| ({r['key']}) {r['label']} | {r['median'] * 1e3:.1f} ms | "
                       f"{r['mb_per_s']:.0f} | {r['time_vs_a']:.2f} | {reps} ms |")
        blocks.append("\n".join(out))
    return "\n\n".join(blocks)


def print_tables(results: dict) -> str:
    parts = []
    for key, title, fn in (("workers", "workers", table_workers),
                           ("tiff-lab", "tiff-lab", table_tiff_lab), ("io", "io", table_io)):
        if key in results:
            m = results[key]["meta"]
            parts.append(f"### {title}\n\nRun {m['date']}, {m['seconds']:.0f} s, load average "
                         f"{m['load_start']} at the start, {m['load_end']} at the end.\n\n"
                         + fn(results[key]["result"]))
    text = "\n\n".join(parts)
    print(text)
    return text


def meta(args) -> dict:
    return {**machine_facts(ROOT),
            "load_start": " ".join(f"{v:.2f}" for v in os.getloadavg()),
            "quick": args.quick, "argv": sys.argv[1:]}


def write_md(path: Path, results: dict, tables: str) -> None:
    sys.path.insert(0, str(ROOT))
    from tomorecon.io.writers import atomic_path

    metas = {part: r["meta"] for part, r in results.items()}
    m = next(iter(metas.values()))
    commands = sorted({" ".join(x["argv"]) for x in metas.values()})
    head = ("# Recorded series — `python benchmarks/bench_series.py`\n\n"
            "Commands:\n\n" + "".join(f"    python benchmarks/bench_series.py {c}\n"
                                       for c in commands) +
            f"\nMachine: {m['cpus']} CPUs (os.cpu_count), {_b(m['memory_bytes'])} RAM, "
            f"{m['platform']}, Python {m['python']}, git {m['git']}; dates "
            + ", ".join(f"{p} {x['date']}" for p, x in metas.items()) + ".\n\n"
            "Load averages (1, 5, 15 min) are given per part at its start and end, and per "
            "configuration (1 min) before and after it.\n\n")
    with atomic_path(path) as tmp:
        tmp.write_text(head + tables + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] in (["_memory"], ["_io"]):
        sys.path.insert(0, str(ROOT))
        row = (child_memory if argv[0] == "_memory" else child_io)(json.loads(argv[1]))
        print(MARKER + json.dumps(row), flush=True)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("parts", nargs="*", default=["workers", "io"], metavar="PART",
                    help=f"parts to run, of {', '.join(PARTS)} (default workers io); "
                         f"report: re-print the tables of --json-out, running nothing")
    ap.add_argument("--quick", action="store_true", help="tiny.toml, 3 frames: a smoke test")
    ap.add_argument("--frames", type=int, default=None,
                    help="workers, io: frames recorded (default 8; quick 3)")
    ap.add_argument("--work-dir", default="/tmp/bench15",
                    help="where recordings and stores go (kept; default /tmp/bench15)")
    ap.add_argument("--no-quality", action="store_true", help="tiff-lab: skip the Q scoring")
    ap.add_argument("--memory-first", action="store_true",
                    help="tiff-lab: run the in-memory side before the TIFF side (it then "
                         "compares against an earlier run's store, if there is one)")
    ap.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="kill a configuration running longer than S seconds")
    ap.add_argument("--json-out", default=None, metavar="FILE",
                    help="write the results as JSON, merged: the parts run replace their own "
                         "entries of an existing file and keep the others; with report: read")
    ap.add_argument("--md-out", default=None, metavar="FILE",
                    help="write the tables as Markdown (with the command and the machine)")
    args = ap.parse_args(argv)
    results: dict = {}
    if args.json_out and Path(args.json_out).exists():
        results = json.loads(Path(args.json_out).read_text())
    if args.parts == ["report"]:
        if not results:
            ap.error("report: needs an existing --json-out FILE")
        tables = print_tables(results)
        if args.md_out:
            write_md(Path(args.md_out), results, tables)
        return 0
    unknown = [p for p in args.parts if p not in PARTS]
    if unknown:
        ap.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")
    if args.frames is None:
        args.frames = 3 if args.quick else 8
    if args.frames < 2:
        ap.error("--frames: at least 2 (synth-recording's minimum)")
    sys.path.insert(0, str(ROOT))
    work = Path(args.work_dir).resolve() / ("quick" if args.quick else "full")
    work.mkdir(parents=True, exist_ok=True)
    run_now: dict = {}
    for part in [p for p in PARTS if p in args.parts]:
        print(f"{part}:", file=sys.stderr)
        m = meta(args)
        t0 = time.perf_counter()
        res = {"workers": part_workers, "tiff-lab": part_tiff_lab, "io": part_io}[part](args,
                                                                                       work)
        m["seconds"] = time.perf_counter() - t0
        m["load_end"] = " ".join(f"{v:.2f}" for v in os.getloadavg())
        run_now[part] = results[part] = {"meta": m, "result": res}
        if args.json_out:  # after every part: a later failure keeps the earlier ones
            Path(args.json_out).write_text(json.dumps(results, indent=1) + "\n")
    tables = print_tables(run_now)
    if args.md_out:  # every part the JSON file holds, run now or earlier
        write_md(Path(args.md_out), results, print_tables(results) if results != run_now
                 else tables)
    return 0


if __name__ == "__main__":
    sys.exit(main())
