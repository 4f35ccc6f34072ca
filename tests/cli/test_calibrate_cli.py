"""``tomorecon calibrate`` end to end: synthetic target images in, a rig that matches the truth out.

``tomorecon synth-target`` renders a small case's target (dots on 3 Z planes through
the volume, with the case's blur and sensor noise); ``calibrate`` detects the dots,
fits, and writes the rig. The oracle is the rig that rendered the images
(``truth/rig.toml``), compared at random points filling the volume.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli._common import Parser, UsageError
from tomorecon.cli.calibrate_cmd import add_calibrate_command
from tomorecon.cli.target_cmd import add_synth_target_command
from tomorecon.core.errors import TomoreconError
from tomorecon.io.rig_files import load_rig

# The brief's bound on the written rig against the true one over the volume, px.
VOLUME_RMS_PX = 0.05

CASE = """\
name = "small"
description = "4 cameras in a cross at 30 degrees, 96 px images"
seed = 3

[rig]
arrangement = "cross"
tilt = "30 deg"
distance = "550 mm"
focal_length = "50 mm"
pixel_pitch = "10 um"
image_size = [96, 96]

[volume]
center = "0 0 0 mm"
size = "8 8 3 mm"
voxel_size = "0.1 mm"
region = "box"

[seeding]
ppp = 0.05
intensity = "constant"
intensity_mean = 1000

[imaging]
particle_diameter = "3 px"
background = 50
read_noise = 3
shot_noise = true
bit_depth = 12

[flow]
kind = "uniform"
dt = "1 ms"
velocity = "90 0 0 mm/s"

[reconstruction]
method = "smart"
n_sweeps = 50
"""
LO, HI = np.array([-4.0, -4.0, -1.5]), np.array([4.0, 4.0, 1.5])  # the case's volume, mm


def cli(argv: list[str]) -> int:
    """The two commands behind one parser, with the error handling of ``tomorecon.cli.main``."""
    parser = Parser(prog="tomorecon")
    sub = parser.add_subparsers(dest="command", required=True)
    add_synth_target_command(sub)
    add_calibrate_command(sub)
    try:
        args = parser.parse_args(argv)
        return int(args.func(args))
    except (UsageError, TomoreconError, OSError) as exc:
        print(f"tomorecon: error: {str(exc).splitlines()[0]}", file=sys.stderr)
        return 2


@pytest.fixture(scope="module")
def target_set(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("calibrate")
    (root / "small.toml").write_text(CASE)
    assert cli(["synth-target", str(root / "small.toml"), "-o", str(root / "set")]) == 0
    return root / "set"


def images(target_set: Path) -> str:
    return str(target_set / "{camera}" / "view{view:02d}.tif")


def volume_rms(rig, truth) -> list[float]:
    P = np.random.default_rng(0).uniform(LO, HI, (3000, 3))
    out = []
    for a, b in zip(rig, truth, strict=True):
        d = a.project(P) - b.project(P)
        out.append(float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))
    return out


@pytest.mark.parametrize("model, flags", [("pinhole", []), ("polynomial", []),
                                          ("pinhole", ["--tilt", "--distortion", "k1"])])
def test_calibrate_writes_a_rig_that_reprojects_as_the_truth(target_set, tmp_path, capsys,
                                                            model, flags):
    out = tmp_path / "rig.toml"
    capsys.readouterr()
    code = cli(["calibrate", "--target", str(target_set / "target.toml"), "--images",
                images(target_set), "--model", model, *flags, "-o", str(out), "--figures",
                str(tmp_path / "figs")])
    text = capsys.readouterr().out
    assert code == 0
    truth = load_rig(target_set / "truth" / "rig.toml")
    rig = load_rig(out)
    assert rig.models == (model,) * len(truth)
    assert [c.name for c in rig] == [c.name for c in truth]
    assert max(volume_rms(rig, truth)) <= VOLUME_RMS_PX
    prov = tomllib.loads(out.read_text())["provenance"]
    assert prov["calibration_model"] == model
    assert prov["calibration_target"] == str(target_set / "target.toml")
    assert prov["calibration_n_planes"] == [3] * len(truth)
    if model == "pinhole":
        assert prov["calibration_tilt"] == ("--tilt" in flags)
        assert prov["calibration_distortion"] == ("k1" if flags else "k1k2")
    # the table: a header and one row per camera with its dots and RMS
    lines = text.splitlines()
    header = next(i for i, line in enumerate(lines) if line.split()[:2] == ["camera", "dots"])
    for k, cam in enumerate(truth):
        row = lines[header + 1 + k].split()
        assert row[0] == cam.name
        assert int(row[1]) == prov["calibration_n_points"][k]
        assert float(row[3]) == pytest.approx(prov["calibration_rms_px"][k], abs=5e-5)
    figs = sorted(p.name for p in (tmp_path / "figs").iterdir())
    assert figs == sorted([f"residuals_{c.name}.png" for c in truth]
                          + [f"target_{c.name}.png" for c in truth])


@pytest.mark.parametrize("extra, message", [
    (["--model", "polynomial", "--tilt"], "argument --tilt: applies to --model pinhole only"),
    (["-o", "{tmp}/rig.txt"], "argument -o/--out: must name a .toml or .json file"),
    (["--target", "{tmp}/absent.toml"], "argument --target: no such file"),
    (["--images", "{tmp}/nothing/{{camera}}_{{view}}.tif"], "images: no file matches"),
    (["--images", "{tmp}/{{camera}}.tif"], "needs a {camera} and a {view} field"),
    (["--distortion", "k1k4"], "argument --distortion: distortion must name distinct terms"),
    (["--pixel-pitch", "10"], "argument --pixel-pitch: expected \"<number> <unit>\""),
    (["--outlier-sigma", "0.5"], "argument --outlier-sigma: must be 0 (off) or a number >= 1"),
])
def test_bad_input_exits_2_with_one_line(target_set, tmp_path, capsys, extra, message):
    argv = {"--target": str(target_set / "target.toml"), "--images": images(target_set),
            "-o": str(tmp_path / "rig.toml")}
    flags = []
    it = iter(extra)
    for opt in it:
        if opt in argv:
            argv[opt] = next(it).format(tmp=tmp_path)
        else:
            flags.append(opt)
    cmd = ["calibrate", *[x for kv in argv.items() for x in kv], *flags]
    capsys.readouterr()
    assert cli(cmd) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert message in err
    assert not (tmp_path / "rig.toml").exists()


def test_an_existing_rig_needs_overwrite(target_set, tmp_path, capsys):
    out = tmp_path / "rig.toml"
    out.write_text("# mine\n")
    base = ["calibrate", "--target", str(target_set / "target.toml"), "--images",
            images(target_set), "--model", "polynomial", "-o", str(out)]
    assert cli(base) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert out.read_text() == "# mine\n"
    assert cli([*base, "--overwrite"]) == 0
    assert load_rig(out).models[0] == "polynomial"
