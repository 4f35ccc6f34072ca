"""The recorded-experiment example: the lab road gives what the synthetic path gives.

``examples/recorded_experiment.py`` writes benchmark4 as a lab recording (TIFF,
target images, no truth), runs calibrate, reconstruct --images and piv
--volumes on it, and compares Q and the PIV error with ``run_piv_case`` on the
same case in memory. The two roads differ only in the rig (calibrated from
target images, about 0.015 px RMS off the true one) and in float32 against
float64 preprocessing, so they must agree closely.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_recorded_road_matches_the_synthetic_path(tmp_path):
    env = {**os.environ, "TOMORECON_EXAMPLE_SMOKE": "1"}
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "recorded_experiment.py"),
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=300,
                          check=False, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    result = json.loads((tmp_path / "out" / "comparison.json").read_text())
    # the bound: Q and the PIV error within 0.01 (voxels for the error)
    assert result["max_q_difference"] <= 0.01
    assert result["piv_rms_difference_voxels"] <= 0.01
    # and both roads are good reconstructions, not equally bad ones
    assert min(result["q_recorded"]) > 0.8 and min(result["q_synthetic"]) > 0.8
    assert result["piv_rms_voxels_recorded"][0] < 0.3
