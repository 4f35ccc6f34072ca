"""``tomorecon synth-target`` end to end on a small case, in a temporary folder."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from tomorecon.camera.target_detection import find_target_points
from tomorecon.camera.targets import CalibrationTarget
from tomorecon.cli.target_cmd import add_synth_target_command
from tomorecon.core.errors import TomoreconError
from tomorecon.io.target_files import load_target, read_target_images, save_target

CASE = """\
name = "small"
seed = 3

[rig]
arrangement = "cross"
tilt = "30 deg"
distance = "500 mm"
focal_length = "50 mm"
pixel_pitch = "10 um"
image_size = [96, 80]

[volume]
center = "0 0 0 mm"
size = "8 8 2 mm"
voxel_size = "0.1 mm"

[imaging]
particle_diameter = "3 px"
background = 30
read_noise = 2
shot_noise = true
bit_depth = 12
"""


def run(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers()
    add_synth_target_command(sub)
    args = p.parse_args(argv)
    return args.func(args)


@pytest.fixture
def case_file(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(CASE)
    return path


def test_synth_target_end_to_end(tmp_path, case_file, capsys, assert_complete):
    out = tmp_path / "target_set"
    assert run(["synth-target", str(case_file), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    info = assert_complete(out, "tomorecon.synth-target")
    assert info["cameras"] == ["cam1", "cam2", "cam3", "cam4"] and info["n_views"] == 3
    assert info["case"] == "small" and info["seed"] == 3
    pattern = str(out / "{camera}" / "view{view:02d}.tif")
    assert f"--images '{pattern}'" in text and "12 16-bit TIFF images" in text
    target = load_target(out / "target.toml")
    assert target.z_positions_mm == (-1.0, 0.0, 1.0)  # front, centre and back of the volume
    images = read_target_images(pattern, target)
    truth = np.load(out / "truth" / "dots.npz")
    for cam, views in images.items():
        for view, image in enumerate(views):
            m = find_target_points(image, target, view, camera_name=cam)
            where = {tuple(i): p for i, p in zip(truth[f"view{view}/ids"].tolist(),
                                                  truth[f"{cam}/view{view}/points_px"],
                                                  strict=True)}
            err = np.linalg.norm([m.image[n] - where[tuple(i)]
                                  for n, i in enumerate(m.ids.tolist())], axis=1)
            assert m.n_points >= 30
            # every id right (a wrong one is half a pitch off, > 3 px); centroids to the
            # noise-limited precision (0.02 px RMS, see tests/camera/test_targets.py)
            assert err.max() < 0.1 and np.sqrt(np.mean(err**2)) < 0.02
    # the same seed gives the same files
    again = tmp_path / "again"
    run(["synth-target", str(case_file), "-o", str(again)])
    same = "cam2/view01.tif"
    assert (again / same).read_bytes() == (out / same).read_bytes()
    # an earlier output is replaced; another folder needs --overwrite
    assert run(["synth-target", str(case_file), "-o", str(out), "--seed", "4"]) == 0
    other = tmp_path / "data"
    other.mkdir()
    (other / "x.txt").write_text("mine")
    with pytest.raises(TomoreconError, match="--overwrite"):
        run(["synth-target", str(case_file), "-o", str(other)])


def test_synth_target_with_a_target_file(tmp_path, case_file, capsys):
    plate = CalibrationTarget(pitch_mm=0.8, dot_diameter_mm=0.3, n_dots=(17, 17),
                              level_step_mm=0.5, z_positions_mm=(-1.0, 0.5))
    save_target(plate, tmp_path / "plate.toml")
    out = tmp_path / "two"
    run(["synth-target", str(case_file), "-o", str(out), "--target", str(tmp_path / "plate.toml")])
    assert "two levels 0.5 mm apart" in capsys.readouterr().out
    assert load_target(out / "target.toml") == plate
    deep = CalibrationTarget(pitch_mm=0.8, dot_diameter_mm=0.3, n_dots=(9, 9),
                             z_positions_mm=(0.0, 1.5))
    save_target(deep, tmp_path / "deep.toml")
    with pytest.raises(TomoreconError, match=r"Z = 1.5 mm lie outside the volume's depth"):
        run(["synth-target", str(case_file), "-o", str(tmp_path / "deep"), "--target",
             str(tmp_path / "deep.toml")])
    assert not (tmp_path / "deep").exists()
