"""Target TOML files, target image series (TIFF, PNG) and synthetic target sets."""

from __future__ import annotations

import numpy as np
import pytest
import tifffile

from tomorecon.camera.targets import CalibrationTarget
from tomorecon.core.errors import TomoreconError
from tomorecon.io.target_files import (
    load_target,
    read_target_images,
    save_target,
    write_target_set,
)
from tomorecon.io.writers import save_png

TARGET = CalibrationTarget(pitch_mm=1.5, dot_diameter_mm=0.5, n_dots=(11, 9),
                           level_step_mm=0.5, z_positions_mm=(-1.0, 0.25))


def test_save_load_round_trip_is_exact_and_deterministic(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    save_target(TARGET, a)
    save_target(TARGET, b)
    assert a.read_bytes() == b.read_bytes()
    assert load_target(a) == TARGET
    assert "pitch_mm = 1.5" in a.read_text()
    assert not list(tmp_path.glob(".*"))  # no temporary file left beside


def test_bad_key_is_named_with_the_file(tmp_path):
    path = tmp_path / "plate.toml"
    path.write_text('pitch_mm = 1.0\ndot_diameter_mm = 0.4\nn_dots = [5, 5]\nlevels = 2\n')
    with pytest.raises(TomoreconError, match=r"plate.toml: unknown key\(s\) levels; allowed"):
        load_target(path)
    path.write_text('pitch_mm = 1.0\ndot_diameter_mm = 0.6\nn_dots = [5, 5]\n')
    with pytest.raises(TomoreconError, match=r"plate.toml: pitch_mm must be more than 2 dot"):
        load_target(path)
    path.write_text('pitch_mm = 1.0\ndot_diameter_mm = 0.4\nn_dots = [5, 5]\n'
                    'z_positions_mm = [0, "1 mm"]\n')
    with pytest.raises(TomoreconError, match=r"plate.toml: z_positions_mm\[1\]"):
        load_target(path)
    path.write_text("pitch_mm = \n")
    with pytest.raises(TomoreconError, match=r"plate\.toml is not valid TOML"):
        load_target(path)
    with pytest.raises(TomoreconError, match="no such file"):
        load_target(tmp_path / "absent.toml")


def write_series(root, cams, n_views, suffix=".tif", skip=()):
    images = {}
    for c, cam in enumerate(cams):
        (root / cam).mkdir(parents=True)
        images[cam] = []
        for k in range(n_views):
            img = (np.arange(12, dtype=np.uint16).reshape(3, 4) * (c + 1) + k * 100)
            images[cam].append(img)
            if (cam, k) in skip:
                continue
            path = root / cam / f"view{k:02d}{suffix}"
            if suffix == ".png":
                save_png(path, img)
            else:
                tifffile.imwrite(path, img)
    return images


@pytest.mark.parametrize("suffix", [".tif", ".png"])
def test_read_series_finds_cameras_sorted(tmp_path, suffix):
    want = write_series(tmp_path, ["camB", "camA", "cam10"], 2, suffix)
    got = read_target_images(str(tmp_path / "{camera}" / f"view{{view:02d}}{suffix}"), TARGET)
    assert list(got) == ["cam10", "camA", "camB"]
    for cam, views in got.items():
        assert len(views) == 2
        for a, b in zip(views, want[cam], strict=True):
            assert a.dtype == np.uint16
            np.testing.assert_array_equal(a, b)


def test_a_missing_view_is_named(tmp_path):
    write_series(tmp_path, ["c1", "c2"], 2, skip={("c2", 1)})
    with pytest.raises(TomoreconError, match=r"all 2 view\(s\).*camera 'c2': .*view01.tif"):
        read_target_images(str(tmp_path / "{camera}" / "view{view:02d}.tif"), TARGET)


def test_bad_patterns(tmp_path):
    with pytest.raises(TomoreconError, match=r"needs a \{camera\} and a \{view\}.*\{view\}"):
        read_target_images(str(tmp_path / "{camera}.tif"), TARGET)
    with pytest.raises(TomoreconError, match=r"only \{camera\} and \{view\}.*\{frame\}"):
        read_target_images(str(tmp_path / "{camera}_{view}_{frame}.tif"), TARGET)
    with pytest.raises(TomoreconError, match="no file matches"):
        read_target_images(str(tmp_path / "{camera}" / "view{view}.tif"), TARGET)


def test_colour_image_is_refused(tmp_path):
    (tmp_path / "c1").mkdir()
    tifffile.imwrite(tmp_path / "c1" / "view0.tif", np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(TomoreconError, match=r"one grey image.*\(4, 5, 3\)"):
        read_target_images(str(tmp_path / "{camera}" / "view{view}.tif"), 1)


def test_write_target_set(tmp_path, assert_complete):
    from tomorecon.camera import circular_rig
    from tomorecon.synthesis.targets import render_target_images

    rig = circular_rig(2, 30.0, distance=300.0, focal_length=50.0, pixel_pitch=0.01,
                       image_size=(48, 40))
    target = CalibrationTarget(pitch_mm=0.5, dot_diameter_mm=0.2, n_dots=(9, 9),
                               z_positions_mm=(0.0, 0.5))
    images = render_target_images(rig, target, bit_depth=12, read_noise=2.0, rng=1)
    out = tmp_path / "set"
    manifest = write_target_set(out, target, images, rig)
    info = assert_complete(out, "tomorecon.synth-target")
    assert manifest == out / "manifest.json"
    assert info["cameras"] == ["cam1", "cam2"] and info["n_views"] == 2
    assert load_target(out / "target.toml") == target
    series = read_target_images(str(out / info["image_pattern"]), target)
    truth = np.load(out / "truth" / "dots.npz")
    for v in range(2):
        np.testing.assert_array_equal(truth[f"view{v}/ids"], images[v][0].ids)
        np.testing.assert_array_equal(truth[f"view{v}/world_mm"], images[v][0].world)
        for c, cam in enumerate(["cam1", "cam2"]):
            assert series[cam][v].dtype == np.uint16
            np.testing.assert_array_equal(series[cam][v], images[v][c].image)
            np.testing.assert_array_equal(truth[f"{cam}/view{v}/points_px"],
                                          images[v][c].points_px)
    # an existing folder that is not a synth-target output is refused unless overwritten
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("data")
    with pytest.raises(TomoreconError, match="--overwrite"):
        write_target_set(other, target, images)
    eight = render_target_images(rig, target, bit_depth=8)
    write_target_set(other, target, eight, overwrite=True)
    assert not (other / "keep.txt").exists()
    assert tifffile.imread(other / "cam1" / "view00.tif").dtype == np.uint8
