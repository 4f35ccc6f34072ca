"""``synth`` of a case with a calibration error keeps the true rig apart and says how far off."""

from __future__ import annotations

import json

import numpy as np

from tomorecon.io.cases import load_case
from tomorecon.io.experiment_files import write_experiment
from tomorecon.io.rig_files import load_rig
from tomorecon.synthesis import run_case


def test_a_miscalibrated_case_writes_both_rigs(tmp_path):
    case = load_case("data_synth/benchmark4_miscal.toml")
    exp = run_case(case)
    write_experiment(exp, tmp_path / "out")
    used, true = load_rig(tmp_path / "out" / "rig.toml"), load_rig(tmp_path / "out" /
                                                                   "rig_true.toml")
    P = np.random.default_rng(0).uniform(*exp.grid.bounds, (500, 3))
    for a, b, c, d in zip(used, exp.rig, true, exp.true_rig, strict=True):
        np.testing.assert_array_equal(a.project(P), b.project(P))
        np.testing.assert_array_equal(c.project(P), d.project(P))
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["calibration_disparity_px"] == exp.calibration_disparity
    assert 1.0 <= min(manifest["calibration_disparity_px"]["rms_px"])
    assert max(manifest["calibration_disparity_px"]["rms_px"]) <= 2.0


def test_a_calibrated_case_writes_one_rig(tmp_path):
    exp = run_case(load_case("data_synth/tiny.toml"))
    write_experiment(exp, tmp_path / "out")
    assert not (tmp_path / "out" / "rig_true.toml").exists()
    assert "calibration_disparity_px" not in json.loads(
        (tmp_path / "out" / "manifest.json").read_text())
