"""Reconstructing a case's images with another rig (``rig=``, ``--rig``).

Oracles: the case's own rig (the same rig given explicitly must give the same
reconstruction bit for bit); the true rig, against which a perturbed rig's
disparity is measured independently here by projecting volume points.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tomorecon.camera import CameraRig
from tomorecon.core import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.synthesis import run_case

CASE = "data_synth/tiny.toml"


@pytest.fixture(scope="module")
def experiment():
    case = load_case(CASE)
    return case, run_case(case)


def _shifted(rig: CameraRig, du: float) -> CameraRig:
    """Every principal point moved by ``du`` px: a calibration error of exactly du px."""
    return CameraRig(tuple(dataclasses.replace(
        c, principal_point=(c.principal_point[0] + du, c.principal_point[1])) for c in rig))


def test_the_case_rig_given_explicitly_changes_nothing(experiment):
    case, exp = experiment
    a = reconstruct_case(case, "smart", experiment=exp, thresholds=False)
    b = reconstruct_case(case, "smart", experiment=exp, thresholds=False, rig=exp.rig)
    assert a.quality == b.quality
    np.testing.assert_array_equal(a.result.x, b.result.x)
    d = b.to_dict()["calibration_disparity_px"]
    np.testing.assert_allclose(d["rms_px"], 0.0, atol=1e-9)


def test_a_wrong_rig_costs_quality_and_says_how_wrong(experiment):
    case, exp = experiment
    good = reconstruct_case(case, "smart", experiment=exp, thresholds=False)
    bad = reconstruct_case(case, "smart", experiment=exp, thresholds=False,
                           rig=_shifted(exp.rig, 1.5))
    assert bad.quality < good.quality - 0.1
    d = bad.to_dict()["calibration_disparity_px"]
    # a principal point moved by 1.5 px moves every projection by exactly 1.5 px
    np.testing.assert_allclose(d["rms_px"], 1.5, rtol=1e-9)
    np.testing.assert_allclose(d["max_px"], 1.5, rtol=1e-9)


def test_a_rig_that_does_not_fit_the_case_is_refused(experiment):
    case, exp = experiment
    with pytest.raises(TomoreconError, match="cameras"):
        reconstruct_case(case, "smart", experiment=exp, rig=CameraRig(exp.rig.cameras[:2]))
    small = CameraRig(tuple(dataclasses.replace(c, image_size=(c.width - 1, c.height))
                            for c in exp.rig))
    with pytest.raises(TomoreconError, match="px"):
        reconstruct_case(case, "smart", experiment=exp, rig=small)


def test_reconstruct_cli_takes_a_rig_file(tmp_path, capsys, experiment):
    import json

    from tomorecon.cli import main
    from tomorecon.io.rig_files import save_rig

    _, exp = experiment
    path = save_rig(_shifted(exp.rig, 0.5), tmp_path / "rig.toml")
    assert main(["reconstruct", "--case", CASE, "--method", "smart", "--rig", str(path),
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(info["calibration_disparity_px"]["rms_px"], 0.5, rtol=1e-9)
    assert main(["reconstruct", "--case", CASE, "--method", "smart", "--rig", str(path)]) == 0
    assert "off the true rig by RMS 0.500" in capsys.readouterr().out
