"""Synthetic target images against the exact perspective image of each disc.

The oracle: a dot's outline, 4000 points of its rim projected by
``camera.project``, is a polygon whose area and area centroid are those of the
true image of the disc (the shoelace formulas). The rendered signal must hold
``dot_intensity`` times that area, centred on that centroid.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tomorecon.camera import PolynomialCamera
from tomorecon.camera.target_detection import detect_dots
from tomorecon.camera.targets import CalibrationTarget
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.synthesis.targets import (
    check_target_depth,
    default_target,
    plate_pose,
    render_case_target,
    render_target_images,
)

CASE = Path(__file__).resolve().parents[2] / "data_synth" / "benchmark4.toml"


@pytest.fixture(scope="module")
def rig():
    case = load_case(CASE)
    return case.rig.build(case.volume.build().center)


def outline(cam, centre, radius, n=4000):
    th = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rim = np.column_stack([centre[0] + radius * np.cos(th), centre[1] + radius * np.sin(th),
                           np.full(n, centre[2])])
    return cam.project(rim)


def polygon_area_centroid(p):
    x, y = p[:, 0], p[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    a = cross.sum() / 2.0
    return abs(a), np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6.0 * a)


# a sparse plate: isolated dots, whose signal can be summed dot by dot
SPARSE = CalibrationTarget(pitch_mm=2.0, dot_diameter_mm=0.5, n_dots=(7, 7))


def window_sums(signal, centre_px, half=6):
    u0, v0 = np.rint(centre_px).astype(int)
    win = signal[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    vv, uu = np.mgrid[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    total = win.sum()
    return total, np.array([(win * uu).sum(), (win * vv).sum()]) / total


def test_perspective_bias_of_a_disc_is_below_a_thousandth_of_a_pixel(rig):
    """The image of a disc is centred off its centre's projection by ~ r^2 tan(theta) / D."""
    cam = rig[0]
    r = 0.25  # 0.5 mm dots
    bias = []
    for X in ((0.0, 0.0, 0.0), (5.0, -4.0, 1.75), (-6.0, 6.0, -1.75)):
        _, c = polygon_area_centroid(outline(cam, X, r))
        bias.append(np.linalg.norm(c - cam.project(np.array([X]))[0]))
    # the estimate r^2 tan(30 deg) / 550 mm on the plate, at 0.11 mm a pixel: 6e-4 px
    estimate = r**2 * math.tan(math.radians(30.0)) / 550.0 / 0.11
    assert max(bias) < 1e-3
    assert 0.3 * estimate < np.mean(bias) < 3.0 * estimate


@pytest.mark.parametrize("supersample", [4, 8])
def test_signal_is_the_exact_perspective_image(rig, supersample):
    cam = rig[1]
    row = render_target_images([cam], SPARSE, dot_intensity=1000.0, blur_px=0.75,
                               supersample=supersample)[0]
    im = row[0]
    world, _ = SPARSE.world_points(0)
    for X in world[:: 5]:
        uv = cam.project(X[None])[0]
        if not (8 < uv[0] < 151 and 8 < uv[1] < 151):
            continue
        area, cen = polygon_area_centroid(outline(cam, X, 0.25))
        total, got = window_sums(im.signal, uv)
        # the sub-pixel coverage ramp is exact for edges along a pixel axis and second
        # order otherwise: 0.3 % of the area at 4 x 4 sub-pixels, measured 0.1 %
        np.testing.assert_allclose(total, 1000.0 * area, rtol=3e-3)
        # the blur moves no centroid; pixel locking after a 0.75 px blur is ~1e-5 px
        # and the sampled coverage adds ~1e-3 px
        np.testing.assert_allclose(got, cen, rtol=0, atol=3e-3)


def test_truth_is_the_projection_of_the_placed_plate(rig):
    R, t = plate_pose(25.0, (0.3, -0.2, 0.5))
    row = render_target_images(rig[:2], SPARSE, rotation_deg=25.0, offset_mm=(0.3, -0.2, 0.5))[0]
    world, ids = SPARSE.world_points(0)
    for cam, im in zip(rig[:2], row, strict=True):
        np.testing.assert_array_equal(im.ids, ids)
        np.testing.assert_array_equal(im.world, world)
        # by hand: the rotation about Z by 25 degrees, then the offset
        a = math.radians(25.0)
        Xw = np.column_stack([math.cos(a) * world[:, 0] - math.sin(a) * world[:, 1] + 0.3,
                              math.sin(a) * world[:, 0] + math.cos(a) * world[:, 1] - 0.2,
                              world[:, 2] + 0.5])
        np.testing.assert_allclose(im.points_px, cam.project(Xw), rtol=0, atol=1e-9)
        np.testing.assert_allclose(R @ world[3] + t, Xw[3], rtol=0, atol=1e-12)
        h, w = im.image.shape
        p = im.points_px
        inside = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
        np.testing.assert_array_equal(im.in_frame, inside)


def test_randomness_only_from_rng(rig):
    kw = {"read_noise": 3.0, "shot_noise": True, "background": 20.0}
    a = render_target_images(rig[:1], SPARSE, rng=4, **kw)[0][0].image
    b = render_target_images(rig[:1], SPARSE, rng=np.random.default_rng(4), **kw)[0][0].image
    c = render_target_images(rig[:1], SPARSE, rng=5, **kw)[0][0].image
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    quiet = [render_target_images(rig[:1], SPARSE, rng=s)[0][0].image for s in (1, 2)]
    np.testing.assert_array_equal(*quiet)


def test_bit_depth_and_saturation(rig):
    im8 = render_target_images(rig[:1], SPARSE, bit_depth=8, dot_intensity=400.0)[0][0]
    assert im8.image.dtype == np.uint8 and im8.full_scale == 255
    assert im8.image.max() == 255 and im8.saturated_fraction > 0
    im12 = render_target_images(rig[:1], SPARSE, bit_depth=12, full_scale=3000)[0][0]
    assert im12.image.dtype == np.uint16 and im12.image.max() <= 3000
    # default dot intensity: half the full scale
    assert im12.image.max() == pytest.approx(1500, abs=2)


def test_missing_dots_are_the_same_in_every_view(rig):
    target = CalibrationTarget(pitch_mm=1.0, dot_diameter_mm=0.4, n_dots=(11, 11),
                               z_positions_mm=(0.0, 1.0))
    views = render_target_images(rig[:1], target, missing_fraction=0.1, rng=3)
    n_all = 11 * 11
    for row in views:
        assert len(row[0].ids) == n_all - round(0.1 * (n_all - 1))
    np.testing.assert_array_equal(views[0][0].ids, views[1][0].ids)
    assert (*target.fiducial_index, 0) in {tuple(i) for i in views[0][0].ids.tolist()}


def test_polynomial_camera_renders_the_same_dots(rig):
    """Written against the interface: a Soloff polynomial fitted to the pinhole renders alike."""
    pin = rig[0]
    g = np.mgrid[-9:9.1:1.5, -9:9.1:1.5, -2:2.1:1.0].reshape(3, -1).T
    poly = PolynomialCamera.fit(g, pin.project(g), pin.image_size, name="poly",
                                pixel_pitch=pin.pixel_pitch)
    target = CalibrationTarget(pitch_mm=1.0, dot_diameter_mm=0.4, n_dots=(15, 15))
    a = render_target_images([pin], target, blur_px=0.75)[0][0]
    b = render_target_images([poly], target, blur_px=0.75)[0][0]
    assert b.camera_name == "poly"
    # the polynomial reproduces the pinhole to ~1e-3 px over the volume
    np.testing.assert_allclose(b.points_px, a.points_px, rtol=0, atol=0.01)
    da, db = detect_dots(a.signal, background=0.0), detect_dots(b.signal, background=0.0)
    assert da.n_dots == db.n_dots
    np.testing.assert_allclose(np.sort(db.centroids, axis=0), np.sort(da.centroids, axis=0),
                               rtol=0, atol=0.01)


def test_bad_arguments_are_named(rig):
    with pytest.raises(TomoreconError, match="bit_depth"):
        render_target_images(rig, SPARSE, bit_depth=10)
    with pytest.raises(TomoreconError, match="missing_fraction"):
        render_target_images(rig, SPARSE, missing_fraction=0.7)
    with pytest.raises(TomoreconError, match="supersample"):
        render_target_images(rig, SPARSE, supersample=0)
    with pytest.raises(TypeError, match="target"):
        render_target_images(rig, {"pitch_mm": 1})
    with pytest.raises(TypeError, match="rig"):
        render_target_images(42, SPARSE)


def test_default_target_fits_the_case():
    case = load_case(CASE)
    target, rig, images = render_case_target(case)
    assert target.pitch_mm == 1.0 and target.dot_diameter_mm == 0.4
    assert target.z_positions_mm == (-1.75, 0.0, 1.75)
    assert len(images) == 3 and [im.camera_name for im in images[0]] == [c.name for c in rig]
    # the plate fills every view: dots project onto every border region of the frame
    for row in images:
        for im in row:
            p = im.points_px
            assert p[:, 0].min() < 0 and p[:, 0].max() > 159
            assert p[:, 1].min() < 0 and p[:, 1].max() > 159
            assert im.image.dtype == np.uint16 and im.image.max() <= 4095  # 12 bits


def test_target_planes_must_lie_in_the_volume(rig):
    t = CalibrationTarget(pitch_mm=1.0, dot_diameter_mm=0.3, n_dots=(5, 5),
                          z_positions_mm=(-1.0, 1.0), level_step_mm=1.5)
    with pytest.raises(TomoreconError, match=r"Z = 2.5 mm lie outside the volume's depth"):
        check_target_depth(t, -1.75, 1.75)
    check_target_depth(t, -1.0, 2.5)  # on the faces: accepted
    assert default_target(rig, (-7, -7, -1.75), (7, 7, 1.75)).n_dots[0] % 2 == 1


def test_bilinear_plate_map_inside_a_pixel_is_exact_enough():
    """The renderer maps sub-pixels to the plate bilinearly between exact pixel corners."""
    from tomorecon.camera import PinholeCamera

    cam = PinholeCamera.look_at((60.0, 0.0, -104.0), (0.0, 0.0, 0.0), focal_length=8.0,
                                pixel_pitch=0.01, image_size=(192, 160),
                                distortion=(-0.9, 0.4, 1e-3, -5e-4, 0.0))

    def plate(uv):
        o, d = cam.back_project(uv)
        s = -o[:, 2] / d[:, 2]
        return (o + s[:, None] * d)[:, :2]

    rng = np.random.default_rng(0)
    corner = np.floor(rng.random((200, 2)) * [190, 158]) + 0.5  # a pixel's top-left corner
    f = rng.random((200, 2))
    right, down = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    c00, c10 = plate(corner), plate(corner + right)
    c01, c11 = plate(corner + down), plate(corner + right + down)
    fu, fv = f[:, :1], f[:, 1:]
    bilinear = (c00 * (1 - fu) + c10 * fu) * (1 - fv) + (c01 * (1 - fu) + c11 * fu) * fv
    exact = plate(corner + f)
    mm_per_px = np.linalg.norm(c10 - c00, axis=1)
    err_px = np.linalg.norm(bilinear - exact, axis=1) / mm_per_px
    # the homography's curvature over half a pixel, about tan(theta) / (4 f_px) =
    # 0.58 / 3200 = 1.8e-4 px here (an 8 mm lens, 800 px focal length, 30 degrees;
    # measured 3.6e-4 px at most, 1.1e-4 median); 1e-3 px is 5 % of the centroid budget
    assert err_px.max() < 1e-3
