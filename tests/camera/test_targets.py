"""Calibration targets, dot detection and correspondence, against the rendered truth.

The oracle is the truth the renderer keeps aside: ``camera.project`` of every
dot centre, with its id. Detection must find the centroids to within the
noise-limited precision, and every correspondence must carry the right id.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tomorecon.camera import PinholeCamera
from tomorecon.camera.rig import CameraRig
from tomorecon.camera.target_detection import (
    apply_homography,
    detect_dots,
    find_target_points,
    fit_homography,
    match_target,
    otsu_threshold,
)
from tomorecon.camera.targets import CalibrationTarget, TargetMatch
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.synthesis.targets import render_target_images

CASE = Path(__file__).resolve().parents[2] / "data_synth" / "benchmark4.toml"

# benchmark4's sensor: 12 bits, background 50, read noise 3, shot noise (gain 1),
# blur of its 3 px particle images (sigma = 0.75 px).
IMAGING = {"blur_px": 0.75, "background": 50.0, "read_noise": 3.0, "shot_noise": True,
           "gain": 1.0, "bit_depth": 12}

# The centroid tolerance. Noise sets it: summing the per-pixel variance
# (S + background) / gain + read_noise^2 over the centroid window, weighted by the
# squared lever arm, gives 0.0098 px per axis for these 0.4 mm dots (3.6 px) at
# half full scale (2047 counts), i.e. 0.014 px RMS distance; the renderer and the
# window add 0.0023-0.0029 px without noise (measured), the perspective bias of a disc
# 3e-4 px. 0.02 px RMS covers the noise with 40 % to spare and fails on any
# systematic error of a pixel convention (0.5 px) or a biased window (0.03 px).
RMS_TOL_PX = 0.02
# A correspondence with a wrong id is off by at least half a pitch (4.5 px here);
# a right one by the centroid error (< 0.1 px at 5 sigma).
ID_TOL_PX = 0.1


@pytest.fixture(scope="module")
def rig():
    case = load_case(CASE)
    return case.rig.build(case.volume.build().center)


def plate(**kw) -> CalibrationTarget:
    base = {"pitch_mm": 1.0, "dot_diameter_mm": 0.4, "n_dots": (21, 21)}
    base.update(kw)
    return CalibrationTarget(**base)


def errors(match: TargetMatch, truth) -> np.ndarray:
    """Detected minus true image position of every correspondence, by id."""
    where = {tuple(i): p for i, p in zip(truth.ids.tolist(), truth.points_px, strict=True)}
    return np.array([match.image[n] - where[tuple(i)] for n, i in enumerate(match.ids.tolist())])


def interior(truth, margin_px: float) -> np.ndarray:
    """Ids of the dots whose centre lies at least ``margin_px`` inside the frame."""
    h, w = truth.image.shape
    p = truth.points_px
    ok = ((p[:, 0] >= margin_px) & (p[:, 0] <= w - 1 - margin_px) & (p[:, 1] >= margin_px)
          & (p[:, 1] <= h - 1 - margin_px))
    return {tuple(i) for i in truth.ids[ok].tolist()}


def check(match: TargetMatch, truth, target: CalibrationTarget, *, margin_px: float = 6.0,
          rms_tol: float = RMS_TOL_PX) -> float:
    """Every id right, every dot well inside the frame found, the RMS error within tolerance."""
    e = np.linalg.norm(errors(match, truth), axis=1)
    assert np.all(e < ID_TOL_PX), f"{np.count_nonzero(e >= ID_TOL_PX)} wrong ids"
    found = {tuple(i) for i in match.ids.tolist()}
    missed = interior(truth, margin_px) - found
    assert not missed, f"missed {sorted(missed)[:5]}"
    # the world points are the target's, id for id
    world, ids = target.world_points(match.view)
    lookup = {tuple(i): w for i, w in zip(ids.tolist(), world, strict=True)}
    np.testing.assert_array_equal(match.world, [lookup[tuple(i)] for i in match.ids.tolist()])
    rms = float(np.sqrt(np.mean(e**2)))
    assert rms <= rms_tol
    return rms


# --- the target ------------------------------------------------------------------------------


def test_world_points_one_level_and_fiducial_at_origin():
    t = plate(n_dots=(5, 4), z_positions_mm=(0.0, 2.5))
    assert t.fiducial_index == (2, 1)
    pts, ids = t.world_points(1)
    assert pts.shape == (20, 3) and ids.shape == (20, 3)
    k = np.flatnonzero((ids[:, 0] == 2) & (ids[:, 1] == 1))[0]
    np.testing.assert_array_equal(pts[k], [0.0, 0.0, 2.5])
    # brute force: X = (ix - fx) pitch, Y = (iy - fy) pitch
    for (ix, iy, lev), p in zip(ids.tolist(), pts, strict=True):
        assert lev == 0 and p.tolist() == [(ix - 2) * 1.0, (iy - 1) * 1.0, 2.5]


def test_world_points_two_levels_and_missing_fiducial():
    t = plate(n_dots=(4, 5), fiducial="missing", fiducial_index=(1, 2), level_step_mm=0.5,
              z_positions_mm=(-1.0,))
    pts, ids = t.world_points(0)
    assert len(pts) == 4 * 5 - 1 + 3 * 4  # the fiducial is a hole
    assert not np.any((ids[:, 0] == 1) & (ids[:, 1] == 2) & (ids[:, 2] == 0))
    two = ids[:, 2] == 1
    np.testing.assert_allclose(pts[two, 2], -0.5, rtol=0, atol=0)
    np.testing.assert_allclose(pts[two, 0], (ids[two, 0] - 1 + 0.5) * 1.0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(pts[two, 1], (ids[two, 1] - 2 + 0.5) * 1.0, rtol=0, atol=1e-15)


def test_round_trip_dict():
    t = plate(level_step_mm=-0.75, z_positions_mm=(0.0, 1.0, 2.0), fiducial_scale=1.5)
    assert CalibrationTarget.from_dict(t.to_dict()) == t


@pytest.mark.parametrize(("kw", "name"), [
    ({"pitch_mm": 0.8}, "pitch_mm"),
    ({"n_dots": (2, 5)}, "n_dots"),
    ({"fiducial": "cross"}, "fiducial"),
    ({"fiducial_index": (0, 3)}, "fiducial_index"),
    ({"fiducial_scale": 1.1}, "fiducial_scale"),
    ({"level_step_mm": 0.0}, "level_step_mm"),
    ({"z_positions_mm": (0.0, 0.0)}, "z_positions_mm"),
    ({"dot_diameter_mm": -1.0}, "dot_diameter_mm"),
])
def test_bad_targets_name_the_attribute(kw, name):
    with pytest.raises(TomoreconError, match=name):
        plate(**kw)


def test_from_dict_rejects_unknown_keys_by_name():
    with pytest.raises(TomoreconError, match=r"unknown key\(s\) pitch\b.*allowed: pitch_mm"):
        CalibrationTarget.from_dict({"pitch": 1.0, "dot_diameter_mm": 0.4, "n_dots": [5, 5]})
    with pytest.raises(TomoreconError, match=r"missing key.*n_dots"):
        CalibrationTarget.from_dict({"pitch_mm": 1.0, "dot_diameter_mm": 0.4})


# --- pieces of the detector ------------------------------------------------------------------


def test_otsu_splits_two_populations():
    rng = np.random.default_rng(0)
    v = np.concatenate([rng.normal(10, 2, 5000), rng.normal(100, 5, 1000)])
    assert 20 < otsu_threshold(v) < 85


def test_homography_recovers_a_known_one():
    H = np.array([[2.0, 0.3, 5.0], [-0.2, 1.5, 7.0], [1e-3, -2e-3, 1.0]])
    src = np.random.default_rng(1).random((12, 2)) * 50
    dst = apply_homography(H, src)
    # the normalised DLT is exact on exact data: to rounding of O(1e2) coordinates
    np.testing.assert_allclose(fit_homography(src, dst), H, rtol=0, atol=1e-10)


# --- detection against the truth --------------------------------------------------------------


@pytest.fixture(scope="module")
def bench_images(rig):
    return render_target_images(rig, plate(z_positions_mm=(-1.75, 1.75)), rng=11, **IMAGING)


def test_detection_matches_truth_on_benchmark4(bench_images):
    target = plate(z_positions_mm=(-1.75, 1.75))
    rms = []
    for view, row in enumerate(bench_images):
        for truth in row:
            m = find_target_points(truth.image, target, view, camera_name=truth.camera_name)
            assert m.camera_name == truth.camera_name and m.view == view
            np.testing.assert_array_equal(m.plane, view)
            rms.append(check(m, truth, target))
    assert len(rms) == 8


def test_noise_free_centroids_are_the_projected_centres(rig):
    """Without noise only the renderer, the window and the perspective remain: 0.005 px."""
    target = plate()
    truth = render_target_images(rig[:1], target, blur_px=0.75)[0][0]
    m = match_target(detect_dots(truth.signal, background=0.0), target, 0)
    # measured 0.0023-0.0029 px RMS: window and sub-pixel sampling; 0.005 px leaves 1.7x
    check(m, truth, target, rms_tol=0.005)


def test_dots_cut_by_the_frame_are_left_out(bench_images):
    truth = bench_images[0][0]
    h, w = truth.image.shape
    dots = detect_dots(truth.image)
    assert dots.n_rejected_edge > 0  # the plate is larger than the field of view
    r_px = 0.2 / 0.11  # a dot's radius in pixels (0.11 mm a pixel)
    c = dots.centroids
    assert np.all((c[:, 0] > r_px) & (c[:, 0] < w - 1 - r_px) & (c[:, 1] > r_px)
                  & (c[:, 1] < h - 1 - r_px))


def distorted_rig() -> CameraRig:
    """Two short-focus cameras with strong barrel distortion (about 2 px at the corners)
    and a Scheimpflug tilt, 30 degrees off the plate's normal."""
    cams = []
    for k, (pos, up) in enumerate((((60.0, 0.0, -104.0), (0, 1, 0)),
                                    ((0.0, -60.0, -104.0), (0, 1, 0)))):
        cam = PinholeCamera.look_at(pos, (0.0, 0.0, 0.0), focal_length=8.0, pixel_pitch=0.01,
                                    image_size=(192, 160), up=up,
                                    distortion=(-0.9, 0.4, 1e-3, -5e-4, 0.0),
                                    name=f"dist{k + 1}")
        cams.append(replace(cam, tilt=(0.02, -0.015)))
    return CameraRig(tuple(cams))


def test_detection_on_a_distorted_tilted_rig():
    rig = distorted_rig()
    # the distortion is real: up to a few pixels against the undistorted model
    cam = rig[0]
    corners = cam.back_project([[0.0, 0.0], [191.0, 159.0]])
    straight = replace(cam, distortion=np.zeros(5))
    pts = corners[0] + 120.0 * corners[1]
    assert np.max(np.abs(straight.project(pts) - cam.project(pts))) > 1.0
    target = CalibrationTarget(pitch_mm=1.5, dot_diameter_mm=0.5, n_dots=(25, 25),
                               z_positions_mm=(0.0,))
    for truth in render_target_images(rig, target, rng=3, **IMAGING)[0]:
        m = find_target_points(truth.image, target, 0, camera_name=truth.camera_name)
        check(m, truth, target, margin_px=8.0)


def test_rotated_target_with_missing_dots(rig):
    target = plate(n_dots=(25, 25))
    row = render_target_images(rig[:2], target, rotation_deg=30.0, missing_fraction=0.01,
                               rng=5, **IMAGING)[0]
    _, all_ids = target.world_points(0)
    gone = {tuple(i) for i in all_ids.tolist()} - {tuple(i) for i in row[0].ids.tolist()}
    assert len(gone) == round(0.01 * (25 * 25 - 1))
    for truth in row:
        m = find_target_points(truth.image, target, 0, camera_name=truth.camera_name)
        assert not gone & {tuple(i) for i in m.ids.tolist()}
        check(m, truth, target)
        # the plate's +X axis turns by 30 degrees in the world: the fitted grid follows
        assert m.n_points > 250


def test_two_level_plate(rig):
    # parallax of the 0.5 mm step at 30 degrees: 0.29 mm on the plate, 0.2 pitch
    target = plate(pitch_mm=1.4, n_dots=(15, 15), level_step_mm=0.5, z_positions_mm=(-1.0,))
    for truth in render_target_images(rig, target, rng=7, **IMAGING)[0]:
        m = find_target_points(truth.image, target, 0, camera_name=truth.camera_name)
        check(m, truth, target)
        assert np.count_nonzero(m.level == 1) > 100 and np.count_nonzero(m.level == 0) > 100
        np.testing.assert_array_equal(m.world[m.level == 1, 2], -0.5)
        np.testing.assert_array_equal(m.plane, m.level)


def test_two_level_plate_rotated_with_missing_fiducial(rig):
    target = plate(pitch_mm=1.4, n_dots=(15, 15), level_step_mm=0.5, fiducial="missing")
    for truth in render_target_images(rig[2:], target, rotation_deg=-20.0, rng=8,
                                      **IMAGING)[0]:
        m = find_target_points(truth.image, target, 0, camera_name=truth.camera_name)
        check(m, truth, target)


def test_missing_fiducial_one_level(rig):
    target = plate(fiducial="missing")
    truth = render_target_images(rig[:1], target, rng=9, **IMAGING)[0][0]
    check(find_target_points(truth.image, target, 0), truth, target)


def test_no_fiducial_in_view_names_the_camera(rig):
    target = plate(n_dots=(41, 41))
    truth = render_target_images(rig[1:2], target, offset_mm=(14.0, 0.0, 0.0), rng=1,
                                 **IMAGING)[0][0]
    with pytest.raises(TomoreconError, match=r"camera 'cam2': no dot is 1.3x larger than the "
                                             r"median.*is the fiducial in view\?"):
        find_target_points(truth.image, target, 0, camera_name="cam2")


def test_an_empty_image_names_the_camera():
    with pytest.raises(TomoreconError, match=r"camera 'c7': only 0 dot"):
        find_target_points(np.full((50, 60), 100, np.uint16), plate(), 0, camera_name="c7")


def test_mirrored_camera_flips_x(rig):
    """A camera behind the plate sees it mirrored; told so, it gets the same ids."""
    target = plate()
    truth = render_target_images(rig[:1], target, rng=2, **IMAGING)[0][0]
    flipped = truth.image[:, ::-1]
    m = find_target_points(flipped, target, 0, mirrored=True)
    w = truth.image.shape[1]
    where = {tuple(i): p for i, p in zip(truth.ids.tolist(), truth.points_px, strict=True)}
    for uv, i in zip(m.image, m.ids.tolist(), strict=True):
        assert math.dist((w - 1 - uv[0], uv[1]), where[tuple(i)]) < ID_TOL_PX


def test_missing_fiducial_among_missing_dots(rig):
    """Several holes: the plate wholly in view places the fiducial; a larger one cannot."""
    small = plate(n_dots=(11, 11), fiducial="missing", fiducial_index=(4, 6))
    truth = render_target_images(rig[:1], small, missing_fraction=0.02, rng=4, **IMAGING)[0][0]
    assert len(truth.ids) == 11 * 11 - 1 - 2
    check(find_target_points(truth.image, small, 0), truth, small)
    large = plate(n_dots=(25, 25), fiducial="missing")
    truth = render_target_images(rig[:1], large, missing_fraction=0.02, rng=4, **IMAGING)[0][0]
    with pytest.raises(TomoreconError, match=r"camera 'cam1': \d+ holes in the grid .* could "
                                             r"each be the missing fiducial"):
        find_target_points(truth.image, large, 0, camera_name="cam1")
