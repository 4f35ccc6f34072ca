"""The Gaussian particle image model (PSF) of a camera: rendering and its estimate."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from scipy.special import ndtr

from tomorecon.camera.pinhole import PinholeCamera
from tomorecon.camera.psf import GaussianPSF, estimate_psf, render_spots
from tomorecon.core.errors import TomoreconError
from tomorecon.synthesis.particles import Particles
from tomorecon.synthesis.render import render_images

FOCAL_PX, DISTANCE = 5000.0, 500.0
# A spot's window weights are renormalised to sum to 1 on each axis, so a spot
# inside the frame carries its intensity up to the rounding of the sums (~1e-15).
RTOL_FLUX = 1e-12
# The per-particle oracle sums the same spots in another order: rounding only.
RTOL_ORDER = 1e-12
# The spec's bound on the estimated width: 5 %.
RTOL_SIGMA = 0.05


# --- the oracle: a copy of synthesis/render.py's private renderer before the PSF module ---

def _old_axis_weights(centre, first, n_win, sigma):
    edges = (first[:, None] + (np.arange(n_win + 1) - 0.5)[None, :] - centre[:, None]) / sigma
    cdf = ndtr(edges)
    w = np.diff(cdf, axis=1)
    return w / (cdf[:, -1:] - cdf[:, :1])


def _old_render_signal(uv, intensities, shape, sigma, chunk_entries=1 << 22):
    height, width = shape
    half = math.ceil(3.0 * sigma) + 1
    n_win = 2 * half + 1
    with np.errstate(invalid="ignore"):
        near = np.floor(uv + 0.5)
        keep = (np.isfinite(uv).all(axis=1) & (intensities > 0)
                & (near[:, 0] >= -half) & (near[:, 0] <= width - 1 + half)
                & (near[:, 1] >= -half) & (near[:, 1] <= height - 1 + half))
    uv, near, inten = uv[keep], near[keep].astype(np.int64), intensities[keep]
    pad = 2 * half
    pw, ph = width + 2 * pad, height + 2 * pad
    flat = np.zeros(ph * pw)
    offs = (np.arange(n_win) * pw)[:, None] + np.arange(n_win)[None, :]
    base = (near[:, 1] + half) * pw + near[:, 0] + half
    order = np.argsort(base, kind="stable")
    uv, near, inten, base = uv[order], near[order], inten[order], base[order]
    chunk = max(1, chunk_entries // (n_win * n_win))
    for s in range(0, uv.shape[0], chunk):
        sl = slice(s, s + chunk)
        first = near[sl] - half
        wx = _old_axis_weights(uv[sl, 0], first[:, 0], n_win, sigma) * inten[sl, None]
        wy = _old_axis_weights(uv[sl, 1], first[:, 1], n_win, sigma)
        vals = np.einsum("ni,nj->nij", wy, wx)
        idx = base[sl, None] + offs.ravel()[None, :]
        flat += np.bincount(idx.ravel(), weights=vals.ravel(), minlength=ph * pw)
    return flat.reshape(ph, pw)[pad:pad + height, pad:pad + width].copy()


def _points(rng, n, shape, margin=8.0):
    """n particles over and around a frame, with a NaN row and non-positive intensities."""
    height, width = shape
    uv = rng.uniform([-margin, -margin], [width + margin, height + margin], (n, 2))
    uv[3] = np.nan
    inten = rng.uniform(-50.0, 1000.0, n)
    inten[7] = 0.0
    return uv, inten


def _camera(width, height):
    """Camera at (0, 0, -500) mm looking along +z, axes aligned with the world."""
    return PinholeCamera((width, height), (FOCAL_PX, FOCAL_PX),
                         ((width - 1) / 2.0, (height - 1) / 2.0), np.zeros(3),
                         np.array([0.0, 0.0, DISTANCE]), name="cam")


def _at_pixels(cam, uv):
    (cx, cy), scale = cam.principal_point, DISTANCE / FOCAL_PX
    return np.column_stack([(uv[:, 0] - cx) * scale, (uv[:, 1] - cy) * scale,
                            np.zeros(len(uv))])


# --- rendering -----------------------------------------------------------------------------

@pytest.mark.parametrize("sigma", [0.3, 0.625, 0.75, 1.0, 1.7, 4.2])
def test_render_spots_and_uniform_psf_equal_the_old_renderer_bit_for_bit(sigma):
    rng = np.random.default_rng(int(sigma * 100))
    shape = (37, 52)
    uv, inten = _points(rng, 2000, shape)
    old = _old_render_signal(uv, inten, shape, sigma)
    np.testing.assert_array_equal(render_spots(uv, inten, shape, sigma), old)
    np.testing.assert_array_equal(GaussianPSF(sigma).render(uv, inten, shape), old)
    # the same chunking gives the same sums
    np.testing.assert_array_equal(render_spots(uv, inten, shape, sigma, chunk_entries=500),
                                  _old_render_signal(uv, inten, shape, sigma, 500))


@pytest.mark.parametrize("diameter", [2.5, 3.0, 5.0])
def test_synthetic_images_are_unchanged(diameter):
    cam = _camera(64, 48)
    rng = np.random.default_rng(3)
    p = Particles(_at_pixels(cam, rng.uniform(-4, 68, (700, 2))), rng.uniform(1, 900, 700))
    signal = render_images(cam, p, diameter_px=diameter)[0].signal
    old = _old_render_signal(cam.project(p.positions), p.intensities, cam.shape, diameter / 4)
    np.testing.assert_array_equal(signal, old)


def test_empty_and_all_outside_give_zero_images():
    assert not render_spots(np.zeros((0, 2)), np.zeros(0), (5, 6), 1.0).any()
    far = np.array([[-100.0, 3.0], [3.0, 500.0]])
    assert render_spots(far, np.ones(2), (5, 6), 1.0).shape == (5, 6)
    psf = GaussianPSF([[0.5, 1.0]], image_size_px=(6, 5))
    assert not psf.render(far, np.ones(2), (5, 6)).any()
    assert not psf.render(np.zeros((0, 2)), np.zeros(0), (5, 6)).any()


def _grid_psf():
    return GaussianPSF([[0.6, 0.9, 1.4], [0.7, 2.1, 1.0]], image_size_px=(60, 40))


def test_sigma_at_is_bilinear_between_region_centres():
    psf = _grid_psf()
    width, height = psf.image_size_px
    # region centres in pixel coordinates, and the clamped bilinear interpolant on them
    uc = -0.5 + (np.arange(3) + 0.5) * width / 3
    vc = -0.5 + (np.arange(2) + 0.5) * height / 2
    interp = RegularGridInterpolator((vc, uc), psf.sigma_px)
    rng = np.random.default_rng(1)
    uv = rng.uniform([-10, -10], [width + 10, height + 10], (500, 2))
    clamped = np.column_stack([np.clip(uv[:, 1], vc[0], vc[-1]), np.clip(uv[:, 0], uc[0], uc[-1])])
    np.testing.assert_allclose(psf.sigma_at(uv), interp(clamped), rtol=1e-13)
    centres = np.array([[u, v] for v in vc for u in uc])
    np.testing.assert_allclose(psf.sigma_at(centres), psf.sigma_px.ravel(), rtol=1e-13)
    assert np.isnan(psf.sigma_at(np.array([[np.nan, 3.0]]))).all()
    np.testing.assert_array_equal(GaussianPSF(0.8).sigma_at(uv), np.full(500, 0.8))


def test_varying_psf_renders_each_particle_with_its_own_sigma():
    psf = _grid_psf()
    rng = np.random.default_rng(2)
    shape = (40, 60)
    uv, inten = _points(rng, 300, shape)
    image = psf.render(uv, inten, shape)
    oracle = np.zeros(shape)
    sig = psf.sigma_at(uv)
    for k in range(len(uv)):  # one particle at a time through the uniform renderer
        if np.isfinite(sig[k]):
            oracle += render_spots(uv[k:k + 1], inten[k:k + 1], shape, sig[k])
    np.testing.assert_allclose(image, oracle, rtol=RTOL_ORDER, atol=RTOL_ORDER * oracle.max())


@pytest.mark.parametrize("psf", [GaussianPSF(0.75), GaussianPSF(2.6), _grid_psf()],
                         ids=["uniform", "wide", "varying"])
def test_a_spot_inside_the_frame_carries_its_intensity(psf):
    shape = (40, 60)
    uv = np.array([[30.3, 20.7], [12.01, 11.5], [47.9, 29.2]])
    inten = np.array([1234.5, 1.0, 77.0])
    for k in range(3):
        total = psf.render(uv[k:k + 1], inten[k:k + 1], shape).sum()
        np.testing.assert_allclose(total, inten[k], rtol=RTOL_FLUX)


# --- the estimate --------------------------------------------------------------------------

def _noisy_frames(diameter, ppp, n_frames, size=320, seed=0):
    cam = _camera(size, size)
    rng = np.random.default_rng(seed)
    n = int(ppp * size * size)
    frames = []
    for _ in range(n_frames):
        uv = rng.uniform(-0.5, size - 0.5, (n, 2))
        p = Particles(_at_pixels(cam, uv), rng.uniform(1000.0, 2000.0, n))
        img = render_images(cam, p, diameter_px=diameter, background=100.0, read_noise=3.0,
                            shot_noise=True, bit_depth=12, rng=rng)[0]
        frames.append(img.image)
    return frames


@pytest.mark.parametrize(("diameter", "ppp", "n_frames"),
                         [(2.5, 0.02, 1), (3.0, 0.015, 2), (4.0, 0.01, 3)])
def test_estimate_recovers_a_known_width(diameter, ppp, n_frames):
    frames = _noisy_frames(diameter, ppp, n_frames)
    psf = estimate_psf(frames if n_frames > 1 else frames[0])
    assert psf.regions == (1, 1) and psf.image_size_px == (320, 320)
    assert int(psf.n_particles.sum()) >= 10
    assert psf.notes == ()
    np.testing.assert_allclose(psf.sigma_px[0, 0], diameter / 4.0, rtol=RTOL_SIGMA)


def test_estimate_recovers_a_spatially_varying_width():
    rng = np.random.default_rng(7)
    height, width = 240, 480
    n = int(0.012 * height * width)
    uv = rng.uniform([-0.5, -0.5], [width - 0.5, height - 0.5], (n, 2))
    inten = rng.uniform(1000.0, 2000.0, n)
    left = uv[:, 0] < width / 2
    signal = (GaussianPSF(0.7).render(uv[left], inten[left], (height, width))
              + GaussianPSF(1.0).render(uv[~left], inten[~left], (height, width)))
    image = np.rint(rng.poisson(signal + 100.0) + rng.normal(0.0, 3.0, signal.shape))
    image = np.clip(image, 0, 4095).astype(np.uint16)
    psf = estimate_psf(image, regions=(1, 2))
    assert psf.regions == (1, 2) and psf.notes == ()
    assert np.all(psf.n_particles >= 10)
    np.testing.assert_allclose(psf.sigma_px[0], [0.7, 1.0], rtol=RTOL_SIGMA)


def test_sparse_regions_get_the_global_median_with_a_note():
    frames = _noisy_frames(3.0, 0.015, 1, size=320, seed=4)
    img = frames[0].copy()
    img[:, 163:] = np.median(img)  # almost nothing in the right half
    psf = estimate_psf(img, regions=(1, 2))
    assert psf.n_particles[0, 1] < 10 <= psf.n_particles[0, 0]
    # the global median: the estimate of one region over the whole image
    assert psf.sigma_px[0, 1] == estimate_psf(img).sigma_px[0, 0]
    assert len(psf.notes) == 1 and "region (0, 1)" in psf.notes[0]
    np.testing.assert_allclose(psf.sigma_px, 0.75, rtol=RTOL_SIGMA)


def test_estimate_refuses_too_few_isolated_particles():
    frames = _noisy_frames(3.0, 0.015, 1, size=64, seed=5)
    with pytest.raises(TomoreconError, match="min_particles"):
        estimate_psf(frames[0], min_particles=500)
    with pytest.raises(TomoreconError, match="no particle images"):
        estimate_psf(np.zeros((20, 20)))


# --- plain values and errors -----------------------------------------------------------------

def test_to_dict_round_trips():
    for psf in (GaussianPSF(0.75), _grid_psf(),
                GaussianPSF([[0.5, 0.6]], image_size_px=(10, 4), n_particles=[[3, 0]],
                            notes=("region (0, 1): few",))):
        back = GaussianPSF.from_dict(psf.to_dict())
        np.testing.assert_array_equal(back.sigma_px, psf.sigma_px)
        assert back.regions == psf.regions and back.image_size_px == psf.image_size_px
        assert back.notes == psf.notes and back.to_dict() == psf.to_dict()
        if psf.n_particles is not None:
            np.testing.assert_array_equal(back.n_particles, psf.n_particles)
    assert GaussianPSF(0.75).to_dict() == {"model": "gaussian", "sigma_px": 0.75,
                                           "regions": [1, 1]}
    assert GaussianPSF.from_diameter(3.0).sigma_px[0, 0] == 0.75
    assert GaussianPSF(0.5, regions=(2, 3), image_size_px=(9, 9)).sigma_px.shape == (2, 3)
    assert "sigma_px" in repr(_grid_psf())


@pytest.mark.parametrize(("make", "message"), [
    (lambda: GaussianPSF(0.0), "sigma_px"),
    (lambda: GaussianPSF([[0.5, -1.0]], image_size_px=(4, 4)), "sigma_px"),
    (lambda: GaussianPSF(float("nan")), "sigma_px"),
    (lambda: GaussianPSF([0.5, 0.6]), "sigma_px"),
    (lambda: GaussianPSF(0.5, regions=(2,)), "regions"),
    (lambda: GaussianPSF(0.5, regions=(0, 1)), "regions"),
    (lambda: GaussianPSF([[0.5, 0.6]], regions=(2, 1), image_size_px=(4, 4)), "regions"),
    (lambda: GaussianPSF([[0.5, 0.6]]), "image_size_px"),
    (lambda: GaussianPSF(0.5, image_size_px=(4,)), "image_size_px"),
    (lambda: GaussianPSF(0.5, n_particles=[[1, 2]]), "n_particles"),
    (lambda: GaussianPSF.from_dict({"sigma_px": 0.5, "width": 3}), "width"),
    (lambda: GaussianPSF.from_dict({"model": "airy", "sigma_px": 0.5}), "model"),
    (lambda: GaussianPSF.from_dict({"regions": [1, 1]}), "sigma_px"),
    (lambda: GaussianPSF.from_diameter(-3.0), "diameter_px"),
    (lambda: render_spots(np.zeros((1, 2)), np.ones(1), (4, 4), 0.0), "sigma"),
    (lambda: render_spots(np.zeros((1, 3)), np.ones(1), (4, 4), 1.0), "uv"),
    (lambda: render_spots(np.zeros((2, 2)), np.ones(1), (4, 4), 1.0), "intensities"),
    (lambda: render_spots(np.zeros((1, 2)), np.ones(1), (4,), 1.0), "shape"),
    (lambda: _grid_psf().render(np.zeros((1, 2)), np.ones(1), (60, 40)), "shape"),
    (lambda: estimate_psf(np.zeros((4, 5, 6))), "image"),
    (lambda: estimate_psf(np.zeros(10)), "image"),
    (lambda: estimate_psf([np.zeros((9, 9)), np.zeros((9, 8))]), "image"),
    (lambda: estimate_psf("frame.tif"), "image"),
    (lambda: estimate_psf(np.zeros((9, 9)), regions=(1, 2, 3)), "regions"),
    (lambda: estimate_psf(np.zeros((9, 9)), regions=(10, 1)), "regions"),
    (lambda: estimate_psf(np.zeros((9, 9)), min_particles=0), "min_particles"),
    (lambda: estimate_psf(np.zeros((9, 9)), isolation=0.0), "isolation"),
])
def test_errors_name_the_parameter(make, message):
    with pytest.raises(TomoreconError, match=message):
        make()
