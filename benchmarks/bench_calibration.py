"""Camera calibration: tomorecon's fits side by side with FluidImage's and plain OpenCV's.

Run by hand: ``python benchmarks/bench_calibration.py`` (writes
``benchmarks/results/calibration.md`` too). The peers run in their own
interpreter, ``--peer-python`` (default ``/tmp/fi-venv/bin/python`` when it
exists, else this one), which needs OpenCV and, for FluidImage, fluidimage.
FluidImage brings a large stack of its own (dask, trio, textual, ipython,
pyfftw, h5py...) and does not itself require OpenCV, which its ``CalibCV``
needs, so it lives in a separate venv as a benchmark-only requirement::

    python -m venv /tmp/fi-venv
    /tmp/fi-venv/bin/pip install fluidimage opencv-python-headless

(kept out of requirements.txt, which installs into tomorecon's own
environment). The issue also names OpenPIV's ``openpiv.calibration``: it is
in OpenPIV's development sources on GitHub (``openpiv/calibration/``: pinhole,
polynomial and DLT models), but in none of its releases on PyPI (the wheels of
0.23.9, 0.24.2, 0.25.3, 0.25.4, 0.25.5, 0.26.0 and 0.26.1, the newest, checked
with ``pip download``: no calibration module), so it cannot be run here.

The same synthesised target points feed every method. benchmark4's rig
(``data_synth/benchmark4.toml``: 4 cameras at 30 degrees, 160 x 160 px, f = 50
mm, 10 um pixels, M = 0.1) in four variants:

* ``plain``: the rig as it is;
* ``tilted``: a Scheimpflug tilt on every camera, tan(tau) = M tan(30 deg),
  about the camera axis perpendicular to its viewing plane (0.058 rad);
* ``distorted``: radial distortion of about +3 px at the image corners (k1)
  less 1 px (k2), scaled to the narrow field of view;
* ``tilted+distorted``: both.

(The same truths as ``tests/camera/test_calibration.py``.) The target: a 15 x
15 dot grid at 1 mm pitch covering the volume's 14 x 14 mm cross-section, on 5
Z planes from one face of the volume to the other (-1.75 to +1.75 mm); image
points are the true projection plus Gaussian noise of 0.05 px per axis (seeded),
dots outside the frame and 1 % of the rest at random are dropped. Every
method fits each camera from those points alone, and is scored on

* ``fit RMS``: RMS reprojection error over the fit points, px (the measured
  points against the fitted model, all points; sqrt(2) * 0.05 = 0.071 px is
  the noise floor of a 2-D residual),
* ``volume RMS``: RMS distance between the fitted and the TRUE projection of
  5000 random points filling the measurement volume, px (the number that
  matters: the fit's error where the particles are),
* ``fit time``: median of ``--repeat`` fits after a warm-up, the fit call
  alone.

Methods:

* tomorecon ``pinhole``: ``calibrate_camera(..., model="pinhole")`` (DLT start,
  ``cv2.calibrateCamera`` refinement, k1 k2 free, robust refit);
* tomorecon ``pinhole+tilt``: the same with ``tilt=True``;
* tomorecon ``polynomial``: ``calibrate_camera(..., model="polynomial")``
  (Soloff's 19-term polynomial, linear least squares);
* FluidImage 0.5.5's ``fluidimage.calibration.calib_cv.CalibCV.calibrate`` (the
  peer; see ``_calibration_peer.py``): OpenCV's ``calibrateCamera`` with one
  view per Z plane, each with its own pose, and a point between planes
  projected with the pose interpolated linearly in Z, as
  ``CalibCV.get_rotation`` / ``get_translate`` do. Three rows:
  ``as documented`` (each view's points carry their Z, as
  ``construct_object_points`` makes them; CalibCV's default flags and its
  initial camera matrix, the identity with the principal point at the image
  centre: OpenCV never moves the focal length away from 1 px from there),
  ``Z=0 views`` (each view's points at Z = 0 and ``flags=0``, so that OpenCV
  initialises the intrinsics itself: the only other initial camera matrix
  ``CalibCV.calibrate`` lets through) and ``Z=0 views, rvecs unwrapped`` (the
  same fit, its rotation vectors made continuous from plane to plane before
  FluidImage's interpolation; not something FluidImage does: benchmark4's
  cameras are rotated by about pi, where a rotation has two Rodrigues vectors
  and noise picks either per plane). FluidImage's other calibrations cannot
  be scored here: ``Calibration`` (calib_tsai) only applies a Tsai
  calibration that UVmat fitted, and ``CalibDirect`` reads UVmat's XML point
  files and interpolates, per plane, pixels to world points (lines of sight),
  with no projection of a 3-D point;
* ``OpenCV, one view`` (a user without tomorecon): ``cv2.calibrateCamera`` on all
  points as one view, the initial K from the nominal lens data (OpenCV's
  ``initCameraMatrix2D`` is planar-only and ``calibrateCamera`` refuses a
  non-planar view without an intrinsic guess, so a non-planar target needs one).

Ratios are against FluidImage at its best here (``Z=0 views, rvecs
unwrapped``): time tomorecon / FluidImage, and the volume errors side by side.
Timing is interleaved: every round fits every camera once with every method
(the peers in one child process per round, each fit warmed up first), and a
fit's time is the median over the rounds, its best printed beside it. BLAS and
OpenCV run on one thread in both processes by default (``--threads``): on a
shared 2-core machine a busy core made threaded fits of a few milliseconds
swing by 10-100x. The load average is printed before and after.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CASE = ROOT / "data_synth" / "benchmark4.toml"
DEFAULT_OUT = HERE / "results" / "calibration.md"
PEER = HERE / "_calibration_peer.py"
FI_PYTHON = Path("/tmp/fi-venv/bin/python")

NOISE_PX = 0.05  # Gaussian detection noise per image axis
DROP = 0.01  # fraction of the dots dropped at random
GRID_N = 15  # dots per side
PITCH_MM = 1.0  # 15 dots at 1 mm cover the volume's 14 mm
N_PLANES = 5
N_TEST = 5000
SEED = 14
REPEAT = 7

VARIANTS = ("plain", "tilted", "distorted", "tilted+distorted")
OURS = ("pinhole", "pinhole+tilt", "polynomial")
PEERS = {"fluidimage": "FluidImage CalibCV, as documented",
         "fluidimage_planar": "FluidImage CalibCV, Z=0 views",
         "fluidimage_planar_unwrapped": "FluidImage CalibCV, Z=0 views, rvecs unwrapped",
         "opencv": "OpenCV, one view"}
#: The peer the ratios are taken against: FluidImage at its best here.
REF_PEER = "fluidimage_planar_unwrapped"
REF_SHORT = "FluidImage"
#: Threads: BLAS's variables (read when numpy loads), and this benchmark's own,
#: which the peer driver reads for cv2.setNumThreads.
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
THREADS_ENV = "BENCH_CALIBRATION_THREADS"


# --------------------------------------------------------------------------- truths


def distorted(cam):
    """About 3 px of radial distortion at the image corners (k1) less 1 px (k2)."""
    r = math.hypot(cam.width / 2, cam.height / 2) / cam.focal_px[0]
    k1 = 3.0 / (cam.focal_px[0] * r**3)
    k2 = -1.0 / (cam.focal_px[0] * r**5)
    return dataclasses.replace(cam, distortion=np.array([k1, k2, 0.0, 0.0, 0.0]))


def scheimpflug(cam, magnification: float = 0.1, view_deg: float = 30.0):
    """tan(tau) = M tan(view angle), about the camera axis perpendicular to its viewing plane."""
    tau = math.atan(magnification * math.tan(math.radians(view_deg)))
    axis = cam.optical_axis
    if abs(axis[0]) > abs(axis[1]):  # leans in x: the x-z viewing plane, tilted about y
        tilt = (0.0, math.copysign(tau, axis[0]))
    else:
        tilt = (math.copysign(tau, axis[1]), 0.0)
    return dataclasses.replace(cam, tilt=tilt)


TRUTHS = {
    "plain": lambda c: c,
    "tilted": scheimpflug,
    "distorted": distorted,
    "tilted+distorted": lambda c: scheimpflug(distorted(c)),
}


# --------------------------------------------------------------------------- data


def target_grid(lo, hi):
    """15 x 15 dots at 1 mm pitch centred on the volume, on 5 Z planes through its depth."""
    c = 0.5 * (lo + hi)
    offs = PITCH_MM * (np.arange(GRID_N) - (GRID_N - 1) / 2)
    gx, gy = np.meshgrid(c[0] + offs, c[1] + offs)
    zs = np.linspace(lo[2], hi[2], N_PLANES)
    world = np.vstack([np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
                       for z in zs])
    return world, np.repeat(np.arange(N_PLANES), gx.size), zs


def synthesise(seed: int = SEED):
    """Every variant's cameras, fit points and test points; one seeded generator."""
    from tomorecon.io.cases import load_case

    case = load_case(str(CASE))
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    c, s = np.asarray(case.volume.center, float), np.asarray(case.volume.size, float)
    lo, hi = c - s / 2, c + s / 2
    world, plane, zs = target_grid(lo, hi)
    rng = np.random.default_rng(seed)
    test = rng.uniform(lo, hi, (N_TEST, 3))
    nominal = {"focal_length_mm": float(case.rig.focal_length),
               "pixel_pitch_mm": float(case.rig.pixel_pitch)}
    datasets = {}
    for variant in VARIANTS:
        for cam in rig:
            truth = TRUTHS[variant](cam)
            uv = truth.project(world) + rng.normal(0.0, NOISE_PX, (len(world), 2))
            w, h = truth.image_size
            inside = ((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5)
                      & (uv[:, 1] <= h - 0.5))
            keep = inside & (rng.random(len(world)) >= DROP)
            datasets[f"{variant}__{cam.name}"] = {
                "variant": variant, "camera": cam.name, "truth": truth,
                "world": world[keep], "image": uv[keep], "plane": plane[keep],
                "true_fit": truth.project(world[keep]), "test": test,
                "true_test": truth.project(test), "n_outside": int(np.count_nonzero(~inside)),
                "image_size": (w, h), "nominal": nominal}
    info = {"lo": lo.tolist(), "hi": hi.tolist(), "zs": zs.tolist(), "n_grid": len(world),
            "rig": f"{len(rig)} cameras, {rig[0].width} x {rig[0].height} px, "
                   f"f = {nominal['focal_length_mm']:g} mm, "
                   f"pixel {nominal['pixel_pitch_mm'] * 1e3:g} um"}
    return datasets, info


# --------------------------------------------------------------------------- fits


def rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def run_ours(d: dict, method: str, repeat: int) -> dict:
    """One tomorecon method on one camera: warm-up (the fit scored), ``repeat`` timed fits."""
    from tomorecon.camera.calibration import calibrate_camera

    truth = d["truth"]
    kw = {"model": "polynomial"} if method == "polynomial" else {
        "model": "pinhole", "tilt": method == "pinhole+tilt"}

    def fit():
        return calibrate_camera(d["world"], d["image"], d["image_size"], plane=d["plane"],
                                pixel_pitch=truth.pixel_pitch, name=truth.name, **kw)

    try:
        cal = fit()  # warm-up, and the result scored
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fit()
            times.append(time.perf_counter() - t0)
    except Exception as exc:
        return {"error": f"{type(exc).__name__}: {exc}"}
    cam = cal.camera
    fx = cam.focal_px[0] if hasattr(cam, "focal_px") else None
    return {"seconds": statistics.median(times), "times": times, "fx": fx,
            "fit_rms": rms(d["image"] - cam.project(d["world"])),
            "volume_rms": rms(cam.project(d["test"]) - d["true_test"]),
            "own_rms": cal.rms_px, "n_outliers": cal.n_outliers}


def run_rounds(datasets: dict, python: str, rounds: int) -> tuple[dict, dict, dict]:
    """``rounds`` rounds, each one timed fit of every tomorecon method and every peer.

    Interleaved, as in bench_mart_astra.py: a burst of other work on a shared
    machine then hits every method alike instead of one. Each fit's time is the
    median over the rounds; the peers' process re-warms every fit each round.
    """
    ours: dict = {}
    peers: dict = {}
    report: dict = {}
    for r in range(rounds):
        for k, d in datasets.items():
            for m in OURS:
                res = run_ours(d, m, 1)
                tag = f"{k}__{m}"
                if r == 0 or "error" in res:
                    ours[tag] = res if r == 0 else ours[tag]
                elif "error" not in ours[tag]:
                    ours[tag]["times"] += res["times"]
        got, report = run_peers(datasets, python, 1)
        for tag, res in got.items():
            if r == 0 or "error" in res:
                peers[tag] = res if r == 0 else peers[tag]
            elif "error" not in peers[tag]:
                peers[tag]["times"] += res["times"]
    for res in (*ours.values(), *peers.values()):
        if "error" not in res:
            res["seconds"] = statistics.median(res["times"])
    return ours, peers, report


def run_peers(datasets: dict, python: str, repeat: int) -> tuple[dict, dict]:
    """The peers in ``python``'s interpreter, on the same points (via an .npz)."""
    meta = {"datasets": {k: {"image_size": list(d["image_size"]), "nominal": d["nominal"]}
                         for k, d in datasets.items()}}
    arrays = {}
    for k, d in datasets.items():
        for name in ("world", "image", "plane", "test"):
            arrays[f"{k}__{name}"] = d[name]
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "points.npz", Path(tmp) / "peers.npz"
        np.savez(src, meta=json.dumps(meta), **arrays)
        env = dict(os.environ, MPLBACKEND="Agg")
        proc = subprocess.run([python, str(PEER), str(src), str(dst), str(repeat)],
                              capture_output=True, text=True, check=False, env=env)
        if proc.returncode != 0:
            raise SystemExit(f"the peer driver failed ({python}):\n{proc.stderr}")
        out = np.load(dst)
        report = json.loads(str(out["report"]))
        results = {}
        for k, d in datasets.items():
            for peer in report["peers"]:
                tag = f"{k}__{peer}"
                fit = report["fits"][tag]
                if "error" in fit:
                    results[tag] = fit
                    continue
                results[tag] = {**fit,
                                "fit_rms": rms(d["image"] - out[f"{tag}__fit"]),
                                "volume_rms": rms(out[f"{tag}__test"] - d["true_test"]),
                                "n_nan": int(np.count_nonzero(
                                    ~np.isfinite(out[f"{tag}__test"]).all(axis=1)))}
    return results, report


# --------------------------------------------------------------------------- report


def fmt_px(x) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.4f}" if x < 10 else f"{x:.3g}"


def fmt_ms(s) -> str:
    return "n/a" if s is None else f"{s * 1e3:.2f}"


def tables(datasets: dict, ours: dict, peers: dict, peer_names: list[str]) -> list[str]:
    methods = [(m, f"tomorecon {m}", ours) for m in OURS] + [
        (p, PEERS[p], peers) for p in peer_names]
    lines = []
    for variant in VARIANTS:
        keys = [k for k in datasets if datasets[k]["variant"] == variant]
        lines += ["", f"### {variant}", "",
                  "| camera | method | fx px | fit RMS px | volume RMS px | "
                  "fit time ms, median (best) | "
                  f"volume RMS vs {REF_SHORT} | time / {REF_SHORT} |",
                  "|---|---|---:|---:|---:|---:|---:|---:|"]
        for k in keys:
            ref = peers.get(f"{k}__{REF_PEER}", {})
            for m, label, src in methods:
                r = src.get(f"{k}__{m}", {"error": "not run"})
                cam = datasets[k]["camera"]
                if "error" in r:
                    lines.append(f"| {cam} | {label} | failed: {r['error'][:80]} | | | | | |")
                    continue
                if m.startswith("fluidimage") or "error" in ref:
                    side, ratio = "", ""
                else:
                    side = f"{fmt_px(r['volume_rms'])} vs {fmt_px(ref['volume_rms'])}"
                    ratio = f"{r['seconds'] / ref['seconds']:.2f}"
                note = ""
                if r.get("n_nan"):
                    note = f" ({r['n_nan']} test points unprojectable)"
                fx = "n/a" if r.get("fx") is None else f"{r['fx']:.0f}"
                lines.append(f"| {cam} | {label} | {fx} | {fmt_px(r['fit_rms'])} | "
                             f"{fmt_px(r['volume_rms'])}{note} | {fmt_ms(r['seconds'])} "
                             f"({fmt_ms(min(r['times']))}) | "
                             f"{side} | {ratio} |")
    # summary: worst camera per variant, median time over the cameras
    lines += ["", "### Summary: worst camera's volume RMS (px) / median fit time (ms)", "",
              "| method | " + " | ".join(VARIANTS) + " |",
              "|---|" + "---:|" * len(VARIANTS)]
    for m, label, src in methods:
        cells = []
        for variant in VARIANTS:
            rs = [src.get(f"{k}__{m}", {"error": ""}) for k in datasets
                  if datasets[k]["variant"] == variant]
            if any("error" in r for r in rs):
                cells.append("failed")
                continue
            worst = max(r["volume_rms"] for r in rs)
            t = statistics.median(r["seconds"] for r in rs)
            cells.append(f"{fmt_px(worst)} / {fmt_ms(t)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    # ratios against the reference peer, camera by camera, then the median
    ref_label = PEERS[REF_PEER]
    lines += ["", f"### Ratios against {ref_label}: median over the 4 cameras of "
                  "(volume RMS ratio, time ratio)", "",
              "| method | " + " | ".join(VARIANTS) + " |",
              "|---|" + "---:|" * len(VARIANTS)]
    for m, label, src in methods:
        if m.startswith("fluidimage"):
            continue
        cells = []
        for variant in VARIANTS:
            er, tr = [], []
            for k in (k for k in datasets if datasets[k]["variant"] == variant):
                r, ref = src.get(f"{k}__{m}", {"error": ""}), peers.get(f"{k}__{REF_PEER}",
                                                                          {"error": ""})
                if "error" in r or "error" in ref:
                    break
                er.append(r["volume_rms"] / ref["volume_rms"])
                tr.append(r["seconds"] / ref["seconds"])
            else:
                cells.append(f"{statistics.median(er):.2f} / {statistics.median(tr):.2f}")
                continue
            cells.append("n/a")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peer-python", default=str(FI_PYTHON) if FI_PYTHON.exists()
                    else sys.executable, help="interpreter with the peers (default "
                    "/tmp/fi-venv/bin/python when it exists)")
    ap.add_argument("--repeat", type=int, default=REPEAT,
                    help="rounds: timed fits per method and camera")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="markdown file written")
    ap.add_argument("--json", default=None, help="also write every number here (JSON)")
    ap.add_argument("--threads", type=int, default=1,
                    help="BLAS and OpenCV threads in both processes (default 1; 0: the "
                         "libraries' defaults)")
    args = ap.parse_args()
    if args.threads > 0 and os.environ.get(THREADS_ENV) != str(args.threads):
        # BLAS reads its thread count when numpy loads: start again with it set
        env = dict(os.environ, **{k: str(args.threads) for k in BLAS_ENV},
                   **{THREADS_ENV: str(args.threads)})
        os.execve(sys.executable, [sys.executable, str(Path(__file__).resolve()),
                                   *sys.argv[1:]], env)
    import cv2

    from tomorecon.core.threads import get_threads, set_threads

    if args.threads > 0:
        cv2.setNumThreads(args.threads)
        set_threads(args.threads)

    load0 = os.getloadavg()
    t_start = time.perf_counter()
    datasets, info = synthesise()
    ours, peers, report = run_rounds(datasets, args.peer_python, args.repeat)
    load1 = os.getloadavg()
    ver = report["versions"]
    n_fit = sorted({len(d["world"]) for d in datasets.values()})
    n_out = sum(d["n_outside"] for d in datasets.values())
    head = [
        "# Calibration: tomorecon against FluidImage and plain OpenCV",
        "",
        f"`python benchmarks/bench_calibration.py --repeat {args.repeat} "
        f"--threads {args.threads}` on "
        f"{datetime.datetime.now(datetime.UTC).strftime('%Y-%m-%d %H:%M UTC')}, "
        f"{platform.machine()}, {os.cpu_count()} cores, load average "
        f"{load0[0]:.2f} before / {load1[0]:.2f} after; threads (BLAS, OpenCV, "
        f"tomorecon) {args.threads or 'library defaults'} (tomorecon {get_threads()}); "
        f"OpenCV {cv2.__version__} (tomorecon), peers in "
        f"`{args.peer_python}`: Python {ver['python']}, OpenCV {ver['opencv']}, "
        f"FluidImage {ver['fluidimage']}; whole run {time.perf_counter() - t_start:.0f} s.",
        "",
        f"benchmark4's rig ({info['rig']}); target {GRID_N} x {GRID_N} dots at "
        f"{PITCH_MM:g} mm on {N_PLANES} Z planes "
        f"({', '.join(f'{z:g}' for z in info['zs'])} mm), noise {NOISE_PX} px per axis, "
        f"{DROP:.0%} dropped, {n_out} dots outside the frame over all cameras: "
        f"{'-'.join(map(str, (n_fit[0], n_fit[-1])))} fit points per camera; volume RMS "
        f"over {N_TEST} random points in the volume "
        f"{tuple(round(x, 2) for x in info['lo'])} .. "
        f"{tuple(round(x, 2) for x in info['hi'])} mm against the true camera. Fit time: "
        f"median over {args.repeat} interleaved rounds of one fit of every method (each "
        f"after a warm-up fit). The fit RMS of a 2-D residual at "
        f"this noise is sqrt(2) x {NOISE_PX} = {math.sqrt(2) * NOISE_PX:.3f} px.",
        "",
        "OpenPIV's `openpiv.calibration`: only in OpenPIV's development sources, in no "
        "release on PyPI (wheels of 0.23.9, 0.24.2, 0.25.3-0.25.5, 0.26.0, 0.26.1 "
        "checked), so not run.",
        "",
        "Rows: tomorecon `calibrate_camera` (pinhole: DLT start, `cv2.calibrateCamera` "
        "refinement, k1 k2; +tilt: with `tilt=True`; polynomial: Soloff's 19 terms). "
        "FluidImage `CalibCV.calibrate`: one OpenCV view per Z plane, poses interpolated "
        "in Z; *as documented*: points with their Z, CalibCV's default flags and initial "
        "camera matrix (f = 1 px, which OpenCV never leaves); *Z=0 views*: points at "
        "Z = 0 per view and `flags=0` (OpenCV's own initial intrinsics); *rvecs "
        "unwrapped*: that fit with its rotation vectors made continuous across the planes "
        "before FluidImage interpolates them (the cameras are rotated by about pi, where "
        "noise picks either of two Rodrigues vectors per plane) - not something FluidImage "
        "does, and the reference for the ratios. *OpenCV, one view*: `cv2.calibrateCamera` "
        "on all points as one view from the nominal K (f / pixel pitch, image centre), "
        "OpenCV's defaults. fx: fitted focal length (true 5000 px). fit RMS: all fit "
        "points, measured minus model; volume RMS: fitted against true projection.",
    ]
    lines = head + tables(datasets, ours, peers, report["peers"])
    failed = {k: v["error"] for k, v in {**ours, **peers}.items() if "error" in v}
    if failed:
        lines += ["", "Failures:", ""] + [f"* {k}: {v}" for k, v in failed.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"written: {out}")
    if args.json:
        Path(args.json).write_text(json.dumps({"ours": ours, "peers": peers, "versions": ver,
                                               "load": [load0, load1]}, indent=1) + "\n")


if __name__ == "__main__":
    main()
