"""Camera calibration from target correspondences, against the cameras that made them.

The oracle: a dot grid on several Z planes spanning benchmark4's measurement
volume, projected through known cameras (benchmark4's rig as it is, with strong
lens distortion, and with Scheimpflug tilt), noised, thinned; the fitted camera
is then compared with the true one at random points filling the volume, which
the fit never saw.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from tomorecon.camera import PinholeCamera, PolynomialCamera
from tomorecon.camera.calibration import (
    CameraCalibration,
    RigCalibration,
    calibrate_camera,
    calibrate_rig,
    decompose_projection_matrix,
    direct_linear_transform,
    parse_distortion,
)
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.io.rig_files import load_rig, save_rig

# The brief's bound on the fitted camera's reprojection error over the volume,
# against the true camera, with 0.1 px detection noise (labs accept 0.1-0.3 px
# of calibration error before self-calibration; 0.05 px is well below that).
VOLUME_RMS_PX = 0.05
# Gaussian detection noise per image axis, px: the upper end of the brief's 0.05-0.1.
NOISE_PX = 0.1
# Fraction of the target points dropped at random (dots a detector misses).
DROP = 0.01
# The DLT is exact for a distortion-free camera; in double precision with Hartley
# normalisation, K, R and t come back to ~1e-9 relative on this narrow-angle
# (f = 5000 px) camera, so 1e-6 (the brief's bound) has a wide margin.
DLT_REL = 1e-6
# The fitted camera against OpenCV's projectPoints of the same parameters: both
# are double precision evaluations of one formula, ~1e-12 px apart.
CV2_PX = 1e-9
# Noise-free fits against the true parameters (see the test for the measured errors).
PARAM_PX, PARAM_MM, PARAM_RAD, PARAM_REL = 1e-6, 1e-7, 1e-10, 1e-6


@pytest.fixture(scope="module")
def rig():
    case = load_case("data_synth/benchmark4.toml")
    return case.rig.build(case.volume.build().center)


@pytest.fixture(scope="module")
def volume_box():
    """Benchmark4's measurement volume, mm: 14 x 14 x 3.5 around the origin."""
    case = load_case("data_synth/benchmark4.toml")
    c, s = np.asarray(case.volume.center), np.asarray(case.volume.size)
    return c - s / 2, c + s / 2


def target_grid(lo, hi, *, pitch=1.0, n_planes=5):
    """A dot grid at ``pitch`` mm covering the volume's cross-section on ``n_planes`` Z planes."""
    xs = np.arange(lo[0], hi[0] + 1e-9, pitch)
    ys = np.arange(lo[1], hi[1] + 1e-9, pitch)
    zs = np.linspace(lo[2], hi[2], n_planes)
    gx, gy = np.meshgrid(xs, ys)
    world = np.vstack([np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
                       for z in zs])
    plane = np.repeat(np.arange(n_planes), gx.size)
    return world, plane


def observe(camera, world, plane, rng, *, noise=NOISE_PX, drop=DROP):
    """Noisy image points of the grid, with a fraction of the dots missing."""
    uv = camera.project(world) + rng.normal(0.0, noise, (len(world), 2))
    keep = rng.random(len(world)) >= drop
    return world[keep], uv[keep], plane[keep]


def volume_rms(fitted, truth, box, rng, n=4000) -> float:
    """RMS of the two cameras' disagreement at random points filling the volume, px."""
    P = rng.uniform(box[0], box[1], (n, 3))
    d = fitted.project(P) - truth.project(P)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def distorted(cam: PinholeCamera) -> PinholeCamera:
    """Strong radial distortion: about 3 px at the image corners (k1) less 1 px (k2).

    benchmark4's cameras see only +-0.016 rad, so a lens's usual k1 ~ -0.2 would
    move nothing by a measurable amount; these coefficients are scaled to the
    field of view so that the distortion really has to be fitted.
    """
    r = math.hypot(cam.width / 2, cam.height / 2) / cam.focal_px[0]
    k1 = 3.0 / (cam.focal_px[0] * r ** 3)
    k2 = -1.0 / (cam.focal_px[0] * r ** 5)
    return dataclasses.replace(cam, distortion=np.array([k1, k2, 0.0, 0.0, 0.0]))


def scheimpflug(cam: PinholeCamera) -> PinholeCamera:
    """The Scheimpflug tilt that focuses a 30 degree oblique camera on the volume, with distortion.

    tan(tau) = M tan(30 deg), M = f / (distance - f) = 50 / 500: tau = 0.058 rad,
    about the camera axis perpendicular to its viewing plane.
    """
    tau = math.atan(0.1 * math.tan(math.radians(30.0)))
    axis = cam.optical_axis
    # the camera is tilted about world y (x-z viewing plane) when its axis leans in x
    leans_x = abs(axis[0]) > abs(axis[1])
    tilt = (0.0, math.copysign(tau, axis[0])) if leans_x else (math.copysign(tau, axis[1]), 0.0)
    return dataclasses.replace(distorted(cam), tilt=tilt)


TRUTHS = {"plain": lambda c: c, "distorted": distorted, "tilted": scheimpflug}


# --- the oracle: fitted against true cameras over the volume ------------------------------


@pytest.mark.parametrize("truth_name", list(TRUTHS))
@pytest.mark.parametrize("model", ["pinhole", "polynomial"])
def test_fit_reproduces_the_true_camera_over_the_volume(rig, volume_box, truth_name, model):
    rng = np.random.default_rng(14)
    world, plane = target_grid(*volume_box)
    tilt = truth_name == "tilted" and model == "pinhole"
    for cam in rig:
        truth = TRUTHS[truth_name](cam)
        w, uv, pl = observe(truth, world, plane, rng)
        cal = calibrate_camera(w, uv, cam.image_size, model=model, plane=pl, tilt=tilt,
                               pixel_pitch=cam.pixel_pitch, name=cam.name)
        assert isinstance(cal, CameraCalibration)
        assert cal.camera.model == model and cal.camera.name == cam.name
        assert cal.n_points == len(w) < len(world)
        # the fit's own RMS is the noise's: sqrt(2) * 0.1 px for 2-D residuals
        assert 0.8 * math.sqrt(2) * NOISE_PX < cal.rms_px < 1.2 * math.sqrt(2) * NOISE_PX
        assert volume_rms(cal.camera, truth, volume_box, rng) <= VOLUME_RMS_PX, cam.name


@pytest.mark.parametrize("truth_name", list(TRUTHS))
def test_noise_free_points_give_back_the_true_parameters(rig, volume_box, truth_name):
    """Intrinsics, distortion, tilt and pose, through the DLT start and OpenCV's refinement."""
    world, plane = target_grid(*volume_box)
    for cam in rig:
        truth = TRUTHS[truth_name](cam)
        fit = calibrate_camera(world, truth.project(world), truth.image_size, plane=plane,
                               tilt=truth_name == "tilted").camera
        # measured: ~1e-10 px, ~1e-11 mm, ~1e-14 rad and ~1e-10 relative (float64
        # throughout, LM to machine precision); the bounds leave 3-4 orders of margin
        np.testing.assert_allclose(fit.focal_px, truth.focal_px, rtol=0, atol=PARAM_PX)
        np.testing.assert_allclose(fit.principal_point, truth.principal_point, rtol=0,
                                   atol=PARAM_PX)
        np.testing.assert_allclose(fit.R, truth.R, rtol=0, atol=PARAM_RAD)  # rvec is not unique
        np.testing.assert_allclose(fit.tvec, truth.tvec, rtol=0, atol=PARAM_MM)
        np.testing.assert_allclose(fit.tilt, truth.tilt, rtol=0, atol=PARAM_RAD)
        np.testing.assert_allclose(fit.distortion, truth.distortion, rtol=PARAM_REL,
                                   atol=PARAM_REL)


def test_polynomial_reproduces_a_pinhole_rig(rig, volume_box):
    """Noise-free points: the polynomial's own model error over the volume."""
    rng = np.random.default_rng(5)
    world, plane = target_grid(*volume_box)
    for cam in rig:
        for truth in (cam, distorted(cam)):
            cal = calibrate_camera(world, truth.project(world), cam.image_size,
                                   model="polynomial", plane=plane)
            assert isinstance(cal.camera, PolynomialCamera)
            # the model's own error (up to ~0.09 px at the distorted corners) is not
            # taken for outliers
            assert cal.n_outliers == 0
            assert volume_rms(cal.camera, truth, volume_box, rng) <= VOLUME_RMS_PX


def test_fitted_camera_projects_as_opencv_does(rig, volume_box):
    """The conversion of OpenCV's result into a PinholeCamera is exact."""
    rng = np.random.default_rng(8)
    world, plane = target_grid(*volume_box)
    truth = scheimpflug(rig[1])
    w, uv, pl = observe(truth, world, plane, rng)
    cal = calibrate_camera(w, uv, truth.image_size, tilt=True, distortion="k1k2p1p2k3",
                           plane=pl)
    cam = cal.camera
    ref = cv2.projectPoints(w.reshape(-1, 1, 3), cam.rvec, cam.tvec, cam.K,
                            cam.opencv_distortion())[0].reshape(-1, 2)
    np.testing.assert_allclose(cal.residuals, uv - ref, rtol=0, atol=CV2_PX)
    np.testing.assert_allclose(cal.rms_px, np.sqrt(np.mean(np.sum((uv - ref) ** 2, axis=1))),
                               rtol=1e-9)


def test_rms_per_plane_from_the_residuals(rig, volume_box):
    rng = np.random.default_rng(9)
    world, plane = target_grid(*volume_box)
    labels = np.array(["z-low", "b", "c", "d", "z-high"])[plane]
    w, uv, pl = observe(rig[2], world, labels, rng)
    cal = calibrate_camera(w, uv, rig[2].image_size, plane=pl)
    assert list(cal.rms_per_plane) == ["z-low", "b", "c", "d", "z-high"]
    for label, rms in cal.rms_per_plane.items():
        r = cal.residuals[pl == label]
        np.testing.assert_allclose(rms, np.sqrt(np.mean(np.sum(r ** 2, axis=1))), rtol=1e-12)
    np.testing.assert_allclose(cal.residuals, uv - cal.camera.project(w), rtol=0, atol=1e-12)


def test_equal_focal_ties_fx_and_fy(rig, volume_box):
    rng = np.random.default_rng(10)
    world, plane = target_grid(*volume_box)
    w, uv, _ = observe(rig[0], world, plane, rng)
    cal = calibrate_camera(w, uv, rig[0].image_size, equal_focal=True, distortion="none")
    fx, fy = cal.camera.focal_px
    assert fx == fy
    assert np.all(cal.camera.distortion == 0)
    assert cal.options == {"distortion": "none", "tilt": False, "equal_focal": True,
                           "outlier_sigma": 5.0}


@pytest.mark.parametrize("model", ["pinhole", "polynomial"])
def test_robust_refit_drops_gross_outliers(rig, volume_box, model):
    rng = np.random.default_rng(11)
    world, plane = target_grid(*volume_box)
    truth = distorted(rig[3])
    w, uv, pl = observe(truth, world, plane, rng)
    bad = rng.choice(len(w), size=len(w) // 50, replace=False)  # 2 % mismatched dots
    uv = uv.copy()
    uv[bad] += rng.choice([-1.0, 1.0], (len(bad), 2)) * rng.uniform(2.0, 5.0, (len(bad), 2))
    cal = calibrate_camera(w, uv, truth.image_size, model=model, plane=pl)
    assert set(np.flatnonzero(~cal.inliers)) == set(bad.tolist())
    assert cal.n_outliers == len(bad)
    assert volume_rms(cal.camera, truth, volume_box, rng) <= VOLUME_RMS_PX
    plain = calibrate_camera(w, uv, truth.image_size, model=model, outlier_sigma=None)
    assert plain.n_outliers == 0
    assert plain.rms_px > 3 * cal.rms_px


# --- the DLT -----------------------------------------------------------------------------


def rodrigues(rvec) -> np.ndarray:
    """Rotation matrix from a rotation vector, by Rodrigues' formula (no OpenCV)."""
    rvec = np.asarray(rvec, dtype=float)
    theta = np.linalg.norm(rvec)
    k = rvec / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(theta) * Kx + (1 - math.cos(theta)) * Kx @ Kx


@pytest.mark.parametrize("which", ["benchmark4", "general"])
def test_dlt_recovers_K_R_t(rig, volume_box, which):
    if which == "benchmark4":
        cam = rig[1]
    else:  # non-square pixels, off-centre principal point, wide angle
        cam = PinholeCamera((640, 480), (800.0, 812.5), (331.2, 228.9), [0.12, -0.25, 0.07],
                            [15.0, -8.0, 60.0])
    world, _ = target_grid(*volume_box)
    P = direct_linear_transform(world, cam.project(world))
    K, R, t = decompose_projection_matrix(P)
    K_true = np.array([[cam.focal_px[0], 0, cam.principal_point[0]],
                       [0, cam.focal_px[1], cam.principal_point[1]], [0, 0, 1]])
    R_true = rodrigues(cam.rvec)
    np.testing.assert_allclose(K, K_true, rtol=0, atol=DLT_REL * cam.focal_px[0])
    np.testing.assert_allclose(R, R_true, rtol=0, atol=DLT_REL)
    np.testing.assert_allclose(t, cam.tvec, rtol=0, atol=DLT_REL * np.linalg.norm(cam.tvec))
    # the sign and scale of P are free: -2.5 P decomposes the same
    K2, R2, t2 = decompose_projection_matrix(-2.5 * P)
    np.testing.assert_allclose(K2, K, rtol=1e-12, atol=1e-12 * cam.focal_px[0])
    np.testing.assert_allclose(R2, R, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t2, t, rtol=0, atol=1e-12 * np.linalg.norm(t))


# --- rigs --------------------------------------------------------------------------------


def test_calibrate_rig_provenance_round_trips_through_toml(rig, volume_box, tmp_path):
    rng = np.random.default_rng(12)
    world, plane = target_grid(*volume_box)
    matches = {}
    for cam in rig:
        w, uv, pl = observe(cam, world, plane, rng)
        matches[cam.name] = (w, uv, pl)
    result = calibrate_rig(matches, rig[0].image_size, model="pinhole",
                           pixel_pitch=rig[0].pixel_pitch, target="plate.toml",
                           date="2026-12-15T14:00:00+00:00")
    assert isinstance(result, RigCalibration) and len(result) == len(rig)
    prov = result.rig.provenance
    assert prov["calibration_model"] == "pinhole"
    assert prov["calibration_target"] == "plate.toml"
    assert prov["calibration_date"] == "2026-12-15T14:00:00+00:00"
    assert prov["calibration_cameras"] == [c.name for c in rig]
    assert prov["calibration_n_points"] == [len(m[0]) for m in matches.values()]
    assert prov["calibration_n_planes"] == [5] * len(rig)
    assert prov["calibration_rms_px"] == [c.rms_px for c in result]
    assert prov["calibration_planes_cam1"] == ["0", "1", "2", "3", "4"]
    assert prov["calibration_rms_per_plane_px_cam1"] == list(result[0].rms_per_plane.values())
    path = save_rig(result.rig, tmp_path / "rig.toml")
    loaded = load_rig(path)
    assert loaded.provenance == tomllib.loads(path.read_text())["provenance"] == prov
    P = rng.uniform(volume_box[0], volume_box[1], (500, 3))
    for fitted, back, truth in zip(result.rig, loaded, rig, strict=True):
        np.testing.assert_array_equal(back.project(P), fitted.project(P))
        assert volume_rms(back, truth, volume_box, rng) <= VOLUME_RMS_PX


def test_calibrate_rig_polynomial_from_a_sequence(rig, volume_box):
    rng = np.random.default_rng(13)
    world, plane = target_grid(*volume_box)
    matches = [dict(zip(("world", "image", "plane"), observe(c, world, plane, rng),
                        strict=True)) for c in rig]
    result = calibrate_rig(matches, [c.image_size for c in rig], model="polynomial")
    assert result.rig.models == ("polynomial",) * len(rig)
    assert [c.name for c in result.rig] == [f"cam{k + 1}" for k in range(len(rig))]
    assert "calibration_tilt" not in result.rig.provenance
    for fitted, truth in zip(result.rig, rig, strict=True):
        assert volume_rms(fitted, truth, volume_box, rng) <= VOLUME_RMS_PX


# --- errors ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def grid_obs(rig, volume_box):
    world, _ = target_grid(*volume_box)
    return world, rig[0].project(world), rig[0].image_size


@pytest.mark.parametrize("case, match", [
    ("few_pinhole", "give at least 7 points, got 6"),
    ("few_polynomial", "at least 19 points"),
    ("coplanar_pinhole", "one plane"),
    ("two_levels_polynomial", "at least 3 distinct Z levels"),
    ("nan_world", "world must be finite"),
    ("nan_image", "image must be finite"),
    ("world_shape", r"world must have shape \(N, 3\)"),
    ("image_count", "image: 10 points for 11 world points"),
    ("plane_count", "plane must hold one label per point"),
    ("model", "model must be one of pinhole, polynomial"),
    ("distortion", "distortion must name distinct terms"),
    ("tangential_half", "p1 and p2 together"),
    ("tilt_polynomial", "tilt: applies to the pinhole model only"),
    ("image_size", "image_size"),
    ("outlier_sigma", "outlier_sigma"),
])
def test_bad_input_names_the_argument(grid_obs, case, match):
    world, uv, size = grid_obs
    args, kw = [world, uv, size], {}
    if case == "few_pinhole":
        pick = np.linspace(0, len(world) - 1, 6).astype(int)  # on several planes
        args[:2] = world[pick], uv[pick]
    elif case == "few_polynomial":
        kw["model"] = "polynomial"
        args[:2] = world[:18], uv[:18]
    elif case == "coplanar_pinhole":
        z0 = world[:, 2] == world[0, 2]
        args[:2] = world[z0], uv[z0]
    elif case == "two_levels_polynomial":
        kw["model"] = "polynomial"
        two = world[:, 2] <= np.unique(world[:, 2])[1]
        args[:2] = world[two], uv[two]
    elif case == "nan_world":
        args[0] = world.copy()
        args[0][3, 1] = np.nan
    elif case == "nan_image":
        args[1] = uv.copy()
        args[1][5, 0] = np.inf
    elif case == "world_shape":
        args[0] = world[:, :2]
    elif case == "image_count":
        args[:2] = world[:11], uv[:10]
    elif case == "plane_count":
        kw["plane"] = np.zeros(3)
    elif case == "model":
        kw["model"] = "soloff"
    elif case == "distortion":
        kw["distortion"] = "k1k4"
    elif case == "tangential_half":
        kw["distortion"] = "k1p1"
    elif case == "tilt_polynomial":
        kw.update(model="polynomial", tilt=True)
    elif case == "image_size":
        args[2] = (160,)
    elif case == "outlier_sigma":
        kw["outlier_sigma"] = 0.5
    with pytest.raises(TomoreconError, match=match):
        calibrate_camera(*args, **kw)


def test_dlt_errors(grid_obs):
    world, uv, _ = grid_obs
    with pytest.raises(TomoreconError, match="at least 6 points"):
        direct_linear_transform(world[:5], uv[:5])
    flat = world[:, 2] == world[0, 2]
    with pytest.raises(TomoreconError, match="not all in one plane"):
        direct_linear_transform(world[flat], uv[flat])
    with pytest.raises(TomoreconError, match="P must be a finite 3 x 4 matrix"):
        decompose_projection_matrix(np.eye(3))
    with pytest.raises(TomoreconError, match="singular"):
        decompose_projection_matrix(np.zeros((3, 4)))


def test_calibrate_rig_errors(grid_obs):
    world, uv, size = grid_obs
    with pytest.raises(TomoreconError, match="camera 'a': world: a pinhole"):
        calibrate_rig({"a": (world[:4], uv[:4])}, size)
    with pytest.raises(TomoreconError, match="unknown option"):
        calibrate_rig({"a": (world, uv)}, size, tilted=True)
    with pytest.raises(TomoreconError, match=r"matches\['a'\]: unknown key"):
        calibrate_rig({"a": {"world": world, "image": uv, "planes": None}}, size)
    with pytest.raises(TomoreconError, match="image_sizes: no entry for camera"):
        calibrate_rig({"a": (world, uv)}, {"b": size})


def test_parse_distortion():
    assert parse_distortion("k1k2") == ("k1", "k2")
    assert parse_distortion("k3, p2, p1, k1") == ("k1", "p1", "p2", "k3")
    assert parse_distortion("none") == ()


def test_one_plane_fits_with_an_initial_camera(rig, volume_box):
    """A single plane fixes the plane's mapping; off the plane only a restricted model holds."""
    rng = np.random.default_rng(15)
    world, _ = target_grid(*volume_box, n_planes=1)
    cam = rig[1]
    uv = cam.project(world) + rng.normal(0.0, NOISE_PX, (len(world), 2))
    initial = dataclasses.replace(cam, focal_px=(1.02 * cam.focal_px[0], 1.02 * cam.focal_px[1]))
    cal = calibrate_camera(world, uv, cam.image_size, initial=initial, equal_focal=True,
                           distortion="none")
    P = rng.uniform(volume_box[0], volume_box[1], (2000, 3))
    P[:, 2] = world[0, 2]
    d = cal.camera.project(P) - cam.project(P)
    assert np.sqrt(np.mean(np.sum(d * d, axis=1))) <= VOLUME_RMS_PX


def test_residual_figure_is_written(rig, volume_box, tmp_path):
    from tomorecon.viz.calibration_figures import residual_figure

    rng = np.random.default_rng(16)
    world, plane = target_grid(*volume_box)
    w, uv, pl = observe(rig[0], world, plane, rng)
    uv[::40] += 3.0  # outliers, drawn as crosses
    cal = calibrate_camera(w, uv, rig[0].image_size, plane=pl, name="cam1")
    assert cal.n_outliers > 0
    path = tmp_path / "res.png"
    fig = residual_figure(cal, path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.png"]  # no temporary left
    assert "RMS" in fig._suptitle.get_text() and "cam1" in fig._suptitle.get_text()
    with pytest.raises(TomoreconError, match=r"path must name a \.png file"):
        residual_figure(cal, tmp_path / "res.jpg")


def test_pinhole_fit_keeps_the_better_of_two_starts():
    """A distorted benchmark4 camera (0.05 px noise) whose DLT start led OpenCV's
    refinement into a worse minimum: fit RMS 0.13 px instead of the noise's 0.07, and
    0.096 px off the true camera over the volume. Points saved from
    benchmarks/bench_calibration.py; the true projections of 500 volume points beside."""
    data = np.load(Path(__file__).parent / "data" / "pinhole_two_minima.npz")
    cal = calibrate_camera(data["world"], data["image"], tuple(data["image_size"]),
                           plane=data["plane"])
    assert cal.rms_px < 1.2 * math.sqrt(2) * 0.05  # the noise's, as everywhere else
    err = np.linalg.norm(cal.camera.project(data["test"]) - data["true_test"], axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.02
