"""Volume self-calibration's headline: SMART's Q on benchmark4 with the true, the
miscalibrated and the self-calibrated rig, for pinhole and polynomial cameras.

    python benchmarks/selfcal_quality.py [--frames 10] [--epsilon 2.0]
                                         [--model pinhole|polynomial|both]

The case ``data_synth/benchmark4_miscal.toml`` is benchmark4 (same seed, same
images) reconstructed with a rig 1 to 2 px off. Self-calibration
(:func:`tomorecon.camera.selfcal.self_calibrate`, Wieneke 2008) runs on fresh
particle images of the case rendered by its true rig; the frame of the
reconstruction is never among them. The miscalibrated rig is corrected as the
case's pinhole cameras and, with ``--model polynomial``, as Soloff polynomials
fitted to them on a 15 x 15 x 5 lattice of the volume (what a lab calibrating
with a polynomial model would start from). Prints, per model, the passes, the
time, the disparity per camera before and after (against the true rig, point
by point and up to the gauge, with the shift of the world) and Q of each
reconstruction (``tomorecon.pipeline.case.reconstruct_case``, method
``smart``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from tomorecon.camera import CameraRig, PolynomialCamera
from tomorecon.camera.selfcal import (
    _volume_points,
    consistency_disparity,
    projection_disparity,
    self_calibrate,
)
from tomorecon.io.cases import load_case
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.synthesis.case import render_calibration_frames, run_case

CASE = Path(__file__).resolve().parents[1] / "data_synth" / "benchmark4_miscal.toml"


def _px(values) -> str:
    return ", ".join(f"{v:.3f}" for v in values)


def as_polynomials(rig, grid, n=(15, 15, 5)) -> CameraRig:
    """Every camera of ``rig`` as a Soloff polynomial fitted on a lattice of the volume."""
    G = _volume_points(*grid.bounds, n)
    return CameraRig(tuple(PolynomialCamera.fit(G, cam.project(G), cam.image_size,
                                                name=cam.name) for cam in rig))


def _quality(case, exp, rig) -> float:
    return reconstruct_case(case, "smart", experiment=dataclasses.replace(exp, rig=rig),
                            thresholds=False).quality


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=10)
    p.add_argument("--epsilon", type=float, default=2.0)
    p.add_argument("--model", choices=("pinhole", "polynomial", "both"), default="both")
    args = p.parse_args()
    case = load_case(CASE)
    exp = run_case(case)
    images, _ = render_calibration_frames(case, args.frames)
    q_true = _quality(case, exp, exp.true_rig)
    models = ("pinhole", "polynomial") if args.model == "both" else (args.model,)
    for model in models:
        start = exp.rig if model == "pinhole" else as_polynomials(exp.rig, exp.grid)
        print(f"== {model} rig ==")
        t0 = time.perf_counter()
        res = self_calibrate(start, images, exp.grid, epsilon_px=args.epsilon, rng=0)
        seconds = time.perf_counter() - t0
        for it in res.iterations:
            print(f"pass {it.iteration}: epsilon {it.epsilon_px:.3g} px, {it.n_matches} "
                  f"matches, map RMS {_px(it.rms_px)} px")
        print(f"self-calibration: {args.frames} frames, {len(res.iterations)} passes (best "
              f"{res.best_iteration}), {seconds:.1f} s")
        for name, rig in (("miscalibrated", start), ("self-calibrated", res.rig)):
            rms, mx = projection_disparity(rig, exp.true_rig, exp.grid)
            g_rms, g_max, shift = consistency_disparity(rig, exp.true_rig, exp.grid)
            print(f"{name:16s} vs true rig: RMS {_px(rms)} px (max {_px(mx)}); up to the "
                  f"gauge RMS {_px(g_rms)} px (max {_px(g_max)}); world shift {shift:.4f} mm")
        print(f"Q smart, true rig: {q_true:.4f}")
        for name, rig in (("miscalibrated", start), ("self-calibrated", res.rig)):
            print(f"Q smart, {name} {model} rig: {_quality(case, exp, rig):.4f}")


if __name__ == "__main__":
    main()
