"""``tomorecon selfcal``: the command writes a corrected rig with provenance, and figures."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli._common import UsageError
from tomorecon.cli.selfcal_cmd import add_selfcal_command
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.io.rig_files import load_rig, save_rig
from tomorecon.synthesis.case import used_rig

CASE = Path(__file__).resolve().parents[2] / "data_synth" / "benchmark4_miscal.toml"


def _run(argv):
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    add_selfcal_command(sub)
    args = p.parse_args(["selfcal", *argv])
    return args.func(args)


def test_selfcal_writes_a_rig_with_provenance_and_figures(tmp_path, capsys):
    rig_in = tmp_path / "rig.toml"
    calibrated = used_rig(load_case(CASE))
    save_rig(type(calibrated)(calibrated.cameras, {"calibration_model": "pinhole"}), rig_in)
    out = tmp_path / "corrected.toml"
    figs = tmp_path / "figs"
    assert _run(["--rig", str(rig_in), "--case", str(CASE), "-o", str(out), "--frames", "2",
                 "--iterations", "1", "--epsilon", "2.5", "--figures", str(figs)]) == 0
    text = capsys.readouterr().out
    assert "pass 0:" in text and "pass 1:" in text and "disparity RMS before" in text
    rig = load_rig(out)
    prov = rig.provenance
    assert prov["selfcal_method"].startswith("volume self-calibration")
    assert prov["calibration_model"] == "pinhole"  # the calibration it corrected, kept
    assert prov["selfcal_source_rig"] == str(rig_in)
    assert len(prov["selfcal_disparity_rms_before_px"]) == 4
    # one correction of a 1-2 px error: the map's RMS falls in every camera
    assert np.all(np.array(prov["selfcal_disparity_rms_after_px"])
                  < np.array(prov["selfcal_disparity_rms_before_px"]))
    for name in ("disparity_before.png", "disparity_after.png", "disparity_history.png"):
        assert (figs / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the file exists now: refused without --overwrite, before any work
    with pytest.raises(TomoreconError, match=r"--out.*--overwrite"):
        _run(["--case", str(CASE), "-o", str(out)])


def test_selfcal_bad_arguments(tmp_path):
    with pytest.raises(TomoreconError, match=r"argument -o/--out: .* must end in"):
        _run(["--case", str(CASE), "-o", str(tmp_path / "rig.txt")])
    with pytest.raises(TomoreconError, match="argument --case: no such file"):
        _run(["--case", str(tmp_path / "none.toml"), "-o", str(tmp_path / "r.toml")])
    with pytest.raises(UsageError, match="argument --rig: no such rig file"):
        _run(["--case", str(CASE), "--rig", str(tmp_path / "none.toml"),
              "-o", str(tmp_path / "r.toml")])
    with pytest.raises(SystemExit):
        _run(["--case", str(CASE), "-o", str(tmp_path / "r.toml"), "--frames", "0"])
