"""The calibration walk-through of docs/calibration.md, command by command.

Runs, in a scratch folder, exactly the commands the page shows: synth-target
and calibrate (both models) on benchmark4's rig, a reconstruction with the
calibrated rig, then selfcal on benchmark4_miscal (benchmark4 with a
calibration 1 to 2 px off) and the reconstructions before and after. Copies
the pictures the page shows into OUT_DIR (default docs/gallery/calibration).

Set TOMORECON_EXAMPLE_SMOKE=1 for a quicker run (fewer self-calibration frames
and passes, no reconstructions).

Run: python examples/calibration_walkthrough.py [OUT_DIR]
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

from tomorecon.cli import main as tomorecon

ROOT = Path(__file__).resolve().parents[1]
CASE = str(ROOT / "data_synth" / "benchmark4.toml")
MISCAL = str(ROOT / "data_synth" / "benchmark4_miscal.toml")


def run(*argv: str) -> None:
    print("$ tomorecon " + " ".join(argv), flush=True)
    code = tomorecon(list(argv))
    if code != 0:
        raise SystemExit(f"tomorecon {argv[0]} exited with {code}")
    print(flush=True)


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    smoke = os.environ.get("TOMORECON_EXAMPLE_SMOKE") == "1"
    quick = ["--frames", "3", "--iterations", "2"] if smoke else []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        target = work / "target"
        images = str(target / "{camera}" / "view{view:02d}.tif")
        run("synth-target", CASE, "-o", str(target))
        run("calibrate", "--target", str(target / "target.toml"), "--images", images,
            "--model", "pinhole", "-o", str(work / "rig_pinhole.toml"),
            "--figures", str(work / "figs"))
        run("calibrate", "--target", str(target / "target.toml"), "--images", images,
            "--model", "polynomial", "-o", str(work / "rig_polynomial.toml"))
        if not smoke:
            run("reconstruct", "--case", CASE, "--method", "smart",
                "--rig", str(work / "rig_polynomial.toml"))
        run("selfcal", "--case", MISCAL, "-o", str(work / "rig_selfcal.toml"),
            "--figures", str(work / "selfcal"), *quick)
        if not smoke:
            run("reconstruct", "--case", MISCAL, "--method", "smart")
            run("reconstruct", "--case", MISCAL, "--method", "smart",
                "--rig", str(work / "rig_selfcal.toml"))
        for src, name in ((work / "figs" / "target_cam1.png", "target_cam1.png"),
                          (work / "figs" / "residuals_cam1.png", "residuals_cam1.png"),
                          (work / "selfcal" / "disparity_before.png", "disparity_before.png"),
                          (work / "selfcal" / "disparity_after.png", "disparity_after.png"),
                          (work / "selfcal" / "disparity_history.png",
                           "disparity_history.png")):
            shutil.copyfile(src, out / name)
    print(f"pictures in {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "gallery" / "calibration")
