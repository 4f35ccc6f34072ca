"""``tomorecon synth-recording`` through the CLI's entry point, in a temporary folder."""

from __future__ import annotations

import argparse
import importlib
import shlex
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tifffile

from tomorecon.cli.recording_cmd import add_synth_recording_command

TINY = Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml"
# the module, not the function of the same name that tomorecon.cli exports
cli_main = importlib.import_module("tomorecon.cli.main")


@pytest.fixture
def main(monkeypatch):
    """``tomorecon.cli.main.main``, with ``synth-recording`` added if it is not wired yet."""
    build = cli_main.build_parser

    def build_parser(width=None):
        parser = build(width)
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        if "synth-recording" not in sub.choices:
            add_synth_recording_command(sub)
        return parser

    monkeypatch.setattr(cli_main, "build_parser", build_parser)
    return cli_main.main


def test_synth_recording_end_to_end(main, tmp_path, capsys, assert_complete):
    run, truth = tmp_path / "run", tmp_path / "truth"
    argv = ["synth-recording", str(TINY), "--frames", "3", "-o", str(run), "--truth", str(truth)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert_complete(run, "tomorecon.synth-recording")
    assert_complete(truth, "tomorecon.synth-recording-truth")
    assert "3 frames" in out and "4 cameras" in out and "40 x 40 px" in out
    lines = out.splitlines()
    nxt = [n for n, line in enumerate(lines) if line.startswith("next: ")]
    assert len(nxt) == 1
    cmds = [shlex.split(line.split(":", 1)[1] if n == 0 else line)
            for n, line in enumerate(lines[nxt[0]:nxt[0] + 3])]
    # the commands name the real files, and recording.toml's set-up values
    rec = tomllib.loads((run / "recording.toml").read_text())
    assert cmds[0] == ["tomorecon", "calibrate", "--target", str(run / "calibration/target.toml"),
                       "--images", str(run / "calibration/{camera}/view{view:02d}.tif"),
                       "-o", "rig.toml"]
    assert cmds[1] == ["tomorecon", "reconstruct", "--rig", "rig.toml",
                       "--images", str(run / "{camera}/B{frame:05d}.tif"),
                       "--volume", rec["volume"], "--voxel", rec["voxel"],
                       # tiny's cameras: dark level 10 counts, read noise 1 count (zero at 3)
                       "--offset", "10", "--threshold", "3", "--dt", rec["dt"],
                       "-o", "volumes.zarr"]
    assert rec["camera"] == {"dark_level": 10.0, "read_noise": 1.0}
    assert cmds[2] == ["tomorecon", "piv", "--volumes", "volumes.zarr", "-o", "vectors.zarr",
                       "--figures", "figures"]
    assert (run / "calibration/target.toml").is_file()
    assert (run / "cam1/B00002.tif").is_file() and not (run / "cam1/B00003.tif").exists()
    # an earlier output of the command is replaced whole, without --overwrite
    assert main([*argv[:3], "2", *argv[4:], "--no-truth-volumes"]) == 0
    assert not (run / "cam1/B00002.tif").exists() and not (truth / "volume_00000.npz").exists()


def test_an_8_bit_case_writes_8_bit_files(main, tmp_path, capsys):
    case = tmp_path / "tiny8.toml"
    case.write_text(TINY.read_text().replace("bit_depth = 16", "bit_depth = 8"))
    run = tmp_path / "run"
    assert main(["synth-recording", str(case), "--frames", "2", "-o", str(run),
                 "--truth", str(tmp_path / "truth"), "--seed", "5"]) == 0
    assert "8-bit TIFF images" in capsys.readouterr().out
    assert tomllib.loads((run / "recording.toml").read_text())["bit_depth"] == 8
    assert tifffile.imread(run / "cam3" / "B00001.tif").dtype == np.uint8
    assert tifffile.imread(run / "calibration" / "cam3" / "view00.tif").dtype == np.uint8


@pytest.mark.parametrize("frames", ["1", "0", "two"])
def test_fewer_than_two_frames_is_a_usage_error(main, tmp_path, capsys, frames):
    code = main(["synth-recording", str(TINY), "--frames", frames, "-o", str(tmp_path / "run"),
                 "--truth", str(tmp_path / "truth")])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "--frames" in err and ">= 2" in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("truth", ["run", "run/truth", "."])
def test_truth_must_be_apart_from_the_recording(main, tmp_path, capsys, truth, monkeypatch):
    monkeypatch.chdir(tmp_path / ".." if truth == "." else tmp_path)
    run = "run" if truth != "." else f"{tmp_path.name}/run"
    truth = tmp_path.name if truth == "." else truth
    code = main(["synth-recording", str(TINY), "--frames", "2", "-o", run, "--truth", truth])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "argument --truth" in err
    assert not (tmp_path / "run").exists()


def test_a_missing_case_file_is_bad_input(main, tmp_path, capsys):
    code = main(["synth-recording", str(tmp_path / "nope.toml"), "--frames", "2",
                 "-o", str(tmp_path / "run"), "--truth", str(tmp_path / "truth")])
    assert code == 2 and "nope.toml" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
