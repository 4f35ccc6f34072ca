"""The two camera models behind one interface: tilted pinhole and Soloff polynomial.

Oracles: ``cv2.projectPoints`` with OpenCV's 14 distortion coefficients for the
tilted pinhole (and ``cv2.undistortPoints`` through its lines of sight); the
pinhole camera a polynomial was fitted to; central differences for the
polynomial's closed-form Jacobian.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tomorecon.camera import (
    CameraModel,
    CameraRig,
    PinholeCamera,
    PolynomialCamera,
    camera_from_dict,
    cross_rig,
)
from tomorecon.camera.model import CameraModelBase
from tomorecon.core import TomoreconError
from tomorecon.geometry import VoxelGrid
from tomorecon.projection import weight_matrix

RIG_KW = dict(distance=400.0, focal_length=50.0, pixel_pitch=0.01, image_size=(320, 240))
LO, HI = np.array([-5.0, -5.0, -3.0]), np.array([5.0, 5.0, 3.0])


def _tilted(tau=(0.04, -0.06), distortion=(0.08, -0.1, 0.001, -0.002, 0.02)):
    cam = PinholeCamera.look_at((120.0, -40.0, -380.0), (0, 0, 0), focal_length=50.0,
                                pixel_pitch=0.01, image_size=(320, 240),
                                distortion=distortion, name="tilted")
    return dataclasses.replace(cam, tilt=tau)


def _volume_points(n=2000, seed=0):
    return np.random.default_rng(seed).uniform(LO, HI, (n, 3))


def _target_grid(nz=5):
    axes = [np.linspace(LO[a], HI[a], 11 if a < 2 else nz) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_tilted_pinhole_is_opencvs_tilted_model():
    cv2 = pytest.importorskip("cv2")
    cam = _tilted()
    P = _volume_points()
    ref = cv2.projectPoints(P, cam.rvec, cam.tvec, cam.K, cam.opencv_distortion())[0]
    # both evaluate the same closed form in float64: agreement to rounding
    np.testing.assert_allclose(cam.project(P), ref.reshape(-1, 2), rtol=0, atol=1e-9)
    assert cam.opencv_distortion().shape == (14,)
    assert dataclasses.replace(cam, tilt=(0.0, 0.0)).opencv_distortion().shape == (5,)


def test_tilt_moves_the_image_and_lines_of_sight_follow_it():
    cam = _tilted()
    flat = dataclasses.replace(cam, tilt=(0.0, 0.0))
    P = _volume_points(500)
    moved = np.linalg.norm(cam.project(P) - flat.project(P), axis=1)
    # the tilt is a homography close to identity at the principal point: across this
    # 12-degree field, 3 degrees of tilt move points by up to ~0.1 px
    assert moved.max() > 0.05
    o, d = cam.back_project(cam.project(P))
    s = np.einsum("ij,ij->i", P - o, d)
    # the line through the undistorted pixel passes through the point (undistortPoints
    # iterated to 1e-12)
    np.testing.assert_allclose(o + s[:, None] * d, P, rtol=0, atol=1e-7)


def test_tilt_is_checked():
    with pytest.raises(TomoreconError, match="tilt"):
        dataclasses.replace(_tilted(), tilt=(1.0, 0.0))
    with pytest.raises(TomoreconError, match="tilt"):
        dataclasses.replace(_tilted(), tilt=(0.1,))


@pytest.mark.parametrize("source", ["plain", "tilted"])
def test_polynomial_fitted_to_a_pinhole_reproduces_it(source):
    cam = _tilted() if source == "tilted" else cross_rig(30.0, **RIG_KW)[1]
    G = _target_grid()
    poly = PolynomialCamera.fit(G, cam.project(G), cam.image_size, name=cam.name)
    P = _volume_points()
    err = np.linalg.norm(poly.project(P) - cam.project(P), axis=1)
    # the bound for a calibration; a noise-free fit of a cubic to a
    # pinhole's rational map over +-15 degrees of view is far better
    assert np.sqrt(np.mean(err**2)) < 0.05 and err.max() < 0.05


def test_polynomial_lines_of_sight_invert_its_projection():
    cam = _tilted()
    G = _target_grid()
    poly = PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    P = _volume_points(500)
    uv = poly.project(P)
    o, d = poly.back_project(uv)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-12)
    s = np.einsum("ij,ij->i", P - o, d)
    on_line = o + s[:, None] * d
    err = np.linalg.norm(poly.project(on_line) - uv, axis=1)
    assert err.max() < 1e-3  # the bound: the line is straight, the model nearly
    # lines point away from the camera, and the model's centre is the pinhole's
    assert np.all(np.einsum("ij,ij->i", P - o, d) > 0)
    assert np.linalg.norm(poly.center - cam.center) < 0.01 * np.linalg.norm(cam.center)
    assert poly.optical_axis @ cam.optical_axis > 0.9999


def test_polynomial_jacobian_is_its_derivative():
    G = _target_grid()
    cam = _tilted()
    poly = PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    P = _volume_points(50)
    uv, J = poly.project_jacobian(P)
    uv_n, J_n = CameraModelBase.project_jacobian(poly, P, step_mm=1e-3)
    np.testing.assert_allclose(uv, uv_n, rtol=0, atol=1e-12)
    # central differences of a cubic: error step^2 * third derivative, ~1e-8 px/mm
    np.testing.assert_allclose(J, J_n, rtol=0, atol=1e-7)


def test_polynomial_fit_refuses_what_it_cannot_determine():
    cam = _tilted()
    G = _target_grid(nz=2)
    with pytest.raises(TomoreconError, match="3 Z levels"):
        PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    G = _target_grid()[:10]
    with pytest.raises(TomoreconError, match="at least 19 points"):
        PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    G = _target_grid()
    G[:, 1] = G[:, 0]  # all points on one vertical plane: X and Y not independent
    with pytest.raises(TomoreconError, match="determine only"):
        PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    with pytest.raises(TomoreconError, match="same number"):
        PolynomialCamera.fit(_target_grid(), cam.project(_target_grid())[:-1], cam.image_size)


def test_both_models_follow_the_interface_and_round_trip():
    G = _target_grid()
    pin = _tilted()
    poly = PolynomialCamera.fit(G, pin.project(G), pin.image_size, name="poly")
    rig = CameraRig((pin, poly), provenance={"fitted_by": "test", "rms_px": [0.01, 0.02]})
    assert rig.models == ("pinhole", "polynomial")
    P = _volume_points(100)
    for cam in rig:
        assert isinstance(cam, CameraModel)
        back = camera_from_dict(cam.to_dict())
        assert type(back) is type(cam)
        np.testing.assert_array_equal(back.project(P), cam.project(P))
    again = CameraRig.from_dict(rig.to_dict())
    assert again.provenance == rig.provenance
    assert again.to_dict() == rig.to_dict()


def test_model_errors_name_the_key():
    d = PolynomialCamera.fit(_target_grid(), _tilted().project(_target_grid()),
                             (320, 240)).to_dict()
    with pytest.raises(TomoreconError, match=r"unknown key.*shift"):
        camera_from_dict({**d, "shift": 1})
    with pytest.raises(TomoreconError, match="u_px"):
        camera_from_dict({**d, "u_px": [1.0, 2.0]})
    with pytest.raises(TomoreconError, match="model must be"):
        camera_from_dict({**d, "model": "fisheye"})
    with pytest.raises(TomoreconError, match="tilt_rad"):
        camera_from_dict({**_tilted().to_dict(), "tilt_rad": [0.1]})


def test_weight_matrix_of_a_fitted_polynomial_is_the_pinholes():
    """The numpy weight builder takes either model; a faithful polynomial gives the same weights."""
    rig = cross_rig(30.0, distance=400.0, focal_length=50.0, pixel_pitch=0.02,
                    image_size=(64, 48))
    G = _target_grid()
    poly = CameraRig(tuple(PolynomialCamera.fit(G, c.project(G), c.image_size) for c in rig))
    grid = VoxelGrid.from_bounds((-2.0, -2.0, -1.0), (2.0, 2.0, 1.0), 0.25)
    M1, M2 = weight_matrix(rig, grid), weight_matrix(poly, grid)
    k1 = M1.ray_camera * 10**6 + M1.ray_pixel
    k2 = M2.ray_camera * 10**6 + M2.ray_pixel
    common, i1, i2 = np.intersect1d(k1, k2, return_indices=True)
    # pixels whose line of sight grazes the box's edge may fall either side of it
    assert len(common) >= 0.99 * max(len(k1), len(k2))
    D = abs(M1.A[i1] - M2.A[i2])
    assert D.max() < 0.01  # sub-1e-3 px differences move a pixel's share by < 1 %
    # (here 4 of 2900: pixels whose centre's line of sight runs along the box's edge
    # in this symmetric rig, which the pinhole counts out and the polynomial, 1e-4 px
    # away, counts in)


def test_rendering_through_a_fitted_polynomial_is_the_pinholes():
    """render_images takes either model: the same particles, nearly the same images."""
    from tomorecon.synthesis import Particles, render_images

    cam = _tilted()
    G = _target_grid()
    poly = PolynomialCamera.fit(G, cam.project(G), cam.image_size)
    rng = np.random.default_rng(3)
    p = Particles(rng.uniform(LO + 1, HI - 1, (300, 3)), rng.uniform(500, 1500, 300))
    kw = dict(diameter_px=2.5, shot_noise=False, read_noise=0.0, background=0.0, rng=0)
    a = render_images(cam, p, **kw)[0].image.astype(float)
    b = render_images(poly, p, **kw)[0].image.astype(float)
    assert a.sum() > 0
    # the polynomial is 1e-4 px from the pinhole here: a spot's pixel values move by
    # ~1e-4 of its peak, a count at most after rounding
    assert np.abs(a - b).max() <= 1.0
