"""Calibration from rendered target images, end to end, against the true cameras.

The issue's bound: calibrating from synthesised targets recovers each camera's
projection to an RMS of 0.05 px or better over the volume, for both models,
for a rig with Scheimpflug tilt and lens distortion, with 1 % of the dots
missing. Oracle: the true cameras that rendered the images, compared at random
points filling benchmark4's measurement volume. Nothing here sees the truth
but the final comparison: the dots are detected and matched in the images.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tomorecon.camera import CameraRig, calibrate_rig, find_target_points
from tomorecon.io.cases import load_case
from tomorecon.synthesis import render_target_images
from tomorecon.synthesis.targets import default_target

VOLUME_RMS_PX = 0.05  # the bound


def _scheimpflug_distorted(cam):
    """benchmark4's camera with the Scheimpflug tilt that focuses it on the volume and a
    radial distortion of about 3 px at the frame's corner.

    tan(tau) = M tan(30 deg) with M = f / (distance - f); the tilt is about the camera
    axis perpendicular to its viewing plane.
    """
    tau = math.atan(0.1 * math.tan(math.radians(30.0)))
    axis = cam.optical_axis
    leans_x = abs(axis[0]) > abs(axis[1])
    tilt = (0.0, math.copysign(tau, axis[0])) if leans_x else (math.copysign(tau, axis[1]), 0.0)
    r = math.hypot(cam.width / 2, cam.height / 2) / cam.focal_px[0]
    k1 = 3.0 / (cam.focal_px[0] * r ** 3)
    return dataclasses.replace(cam, tilt=tilt, distortion=np.array([k1, 0.0, 0.0, 0.0, 0.0]))


def make_scene(seed: int = 21):
    """benchmark4's tilted, distorted rig, its default target imaged with 1 % of the dots
    missing, and every camera's matched dots ``{name: (world, image, plane)}``."""
    case = load_case("data_synth/benchmark4.toml")
    grid = case.volume.build()
    rig = CameraRig(tuple(_scheimpflug_distorted(c) for c in case.rig.build(grid.center)))
    lo, hi = grid.bounds
    target = default_target(rig, lo, hi)
    im = case.imaging
    images = render_target_images(rig, target, blur_px=im.diameter_px / 4.0,
                                  background=im.background, read_noise=im.read_noise,
                                  shot_noise=im.shot_noise, gain=im.gain,
                                  bit_depth=im.bit_depth, missing_fraction=0.01, rng=seed)
    matches = {}
    for c, cam in enumerate(rig):
        found = [find_target_points(images[v][c].image, target, v, camera_name=cam.name)
                 for v in range(target.n_views)]
        matches[cam.name] = tuple(np.concatenate([getattr(m, k) for m in found])
                                  for k in ("world", "image", "plane"))
    return rig, grid, target, images, matches


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def _volume_rms(fitted, truth, grid, rng):
    lo, hi = grid.bounds
    P = rng.uniform(lo, hi, (5000, 3))
    return float(np.sqrt(np.mean(np.sum((fitted.project(P) - truth.project(P)) ** 2, axis=1))))


def test_the_scene_is_what_the_bound_is_about(scene):
    rig, _, target, images, matches = scene
    assert target.n_views >= 3  # the polynomial needs three Z levels
    for cam in rig:
        assert cam.tilted and cam.distortion[0] != 0
    # 1 % of the dots are off the plate, and none of them was matched
    _, all_ids = target.world_points(0)
    drawn = {tuple(i) for i in images[0][0].ids.tolist()}
    assert len(all_ids) - len(drawn) == round(0.01 * (len(all_ids) - 1))
    for name, (world, _, plane) in matches.items():
        assert len(world) > 500, name
        assert set(np.unique(plane).tolist()) == set(range(target.n_views)), name


@pytest.mark.parametrize("model,options", [("pinhole", {"tilt": True}),
                                           ("polynomial", {})])
def test_calibration_from_images_recovers_every_camera(scene, model, options):
    rig, grid, _, _, matches = scene
    result = calibrate_rig(matches, [c.image_size for c in rig], model=model,
                           pixel_pitch=rig[0].pixel_pitch, **options)
    rng = np.random.default_rng(5)
    errors = {cam.name: _volume_rms(fit, cam, grid, rng)
              for cam, fit in zip(rig, result.rig, strict=True)}
    assert all(e <= VOLUME_RMS_PX for e in errors.values()), errors
    assert all(fit.model == model for fit in result.rig)
