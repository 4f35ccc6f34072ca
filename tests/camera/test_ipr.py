"""Iterative Particle Reconstruction (Wieneke 2013) on synthetic camera cases."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.special import ndtr

from tomorecon.camera.ipr import ipr, shake_particles
from tomorecon.camera.psf import render_spots
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case
from tomorecon.metrics.peaks import match_particles
from tomorecon.preprocess.background import preprocess
from tomorecon.synthesis.case import run_case

DATA = Path(__file__).resolve().parents[2] / "data_synth"


@pytest.fixture(scope="module")
def tiny():
    case = load_case(DATA / "tiny.toml")
    return case, run_case(case)


def _found(res, exp, radius):
    p = exp.particles[0]
    return match_particles(res.positions, p.positions, radius, heights=res.intensities)


def test_benchmark4_bounds_of_issue_17():
    case = load_case(DATA / "benchmark4.toml")
    exp = run_case(case)
    imgs = preprocess([r.image for r in exp.images[0]], case.imaging.background)
    res = ipr(imgs, exp.rig, exp.grid, sigma_px=case.imaging.diameter_px / 4.0)
    voxel = 0.1
    m = _found(res, exp, 2 * voxel)
    found = m.n_matched / m.n_true
    ghosts = (m.n_ghosts + m.n_split) / m.n_true  # every unmatched particle counts
    err = m.rms_error / voxel
    msg = f"found {found:.3f}, ghosts {ghosts:.4f} per particle, RMS error {err:.3f} voxel"
    assert found >= 0.95, msg
    assert ghosts <= 0.05, msg
    assert err < 0.2, msg
    # it stopped once an iteration at the largest error changed (almost) nothing
    assert len(res.history) < 16 and res.history[-1].n_particles == res.n_particles
    assert res.history[-1].epsilon_px == 1.5
    d = res.to_dict()
    assert d["n_particles"] == res.n_particles
    assert not any(isinstance(v, np.ndarray) for v in d.values())


def test_noise_free_tiny_case_finds_every_particle(tiny):
    case, exp = tiny
    imgs = [r.signal for r in exp.images[0]]  # the noise-free signal
    res = ipr(imgs, exp.rig, exp.grid, sigma_px=case.imaging.diameter_px / 4.0)
    voxel = exp.grid.voxel_size
    m = _found(res, exp, 2 * voxel)
    msg = repr(m)
    assert m.n_matched == m.n_true, msg
    assert m.n_ghosts + m.n_split == 0, msg
    assert m.rms_error / voxel < 0.05, msg
    # residual images close to zero: the images are explained
    peak = np.max([im.max() for im in imgs])
    assert max(np.abs(r).max() for r in res.residual_images) < 0.05 * peak


def test_a_short_schedule_goes_on_and_a_quiet_iteration_stops_the_run(tiny):
    case, exp = tiny
    imgs = [r.signal for r in exp.images[0]]
    sigma = case.imaging.diameter_px / 4.0
    every = ipr(imgs, exp.rig, exp.grid, sigma_px=sigma, n_outer=6, epsilon_px=(0.5, 0.8),
                converged=0.0)
    assert [h.epsilon_px for h in every.history] == [0.5, 0.8, 0.8, 0.8, 0.8, 0.8]
    early = ipr(imgs, exp.rig, exp.grid, sigma_px=sigma, n_outer=6, epsilon_px=(0.5, 0.8))
    # noise-free: every particle is in after the first iterations, and the run stops at
    # the first iteration at 0.8 px that adds and removes nothing
    assert len(early.history) < 6
    quiet = early.history[-1]
    assert quiet.epsilon_px == 0.8 and quiet.added == 0 and quiet.removed == 0
    # the iterations it ran are the same as those of the full run
    assert [h.to_dict() for h in early.history] == [h.to_dict() for h in
                                                    every.history[:len(early.history)]]


def _brute_cost(cams, imgs, X, inten, sigma):
    """Image cost sum_c ||I_c - S_c(X)||^2 of one particle at many positions, plain numpy.

    The spot integrated over the whole frame (no window), by the closed form
    ||I||^2 - 2 I0 wy^T I wx + I0^2 |wy|^2 |wx|^2 of a separable spot.
    """
    cost = np.zeros(X.shape[0])
    for cam, img in zip(cams, imgs, strict=True):
        uv = cam.project(X)
        h, w = img.shape
        ex = (np.arange(w + 1) - 0.5)[None, :] - uv[:, :1]
        ey = (np.arange(h + 1) - 0.5)[None, :] - uv[:, 1:]
        wx = np.diff(ndtr(ex / sigma), axis=1)
        wy = np.diff(ndtr(ey / sigma), axis=1)
        cross = np.einsum("ni,ij,nj->n", wy, img, wx)
        cost += (np.sum(img**2) - 2 * inten * cross
                 + inten**2 * np.sum(wy**2, 1) * np.sum(wx**2, 1))
    return cost


def test_shake_moves_a_displaced_particle_to_the_brute_force_minimum(tiny):
    _, exp = tiny
    cams = list(exp.rig)
    sigma = 0.75
    x0 = np.array([[0.11, -0.07, 0.05]])
    inten = np.array([1000.0])
    imgs = [render_spots(cam.project(x0), inten, (cam.height, cam.width), sigma)
            for cam in cams]
    mm_px = 0.09  # tiny: 10 um pixels at magnification 0.1 (about 0.09 mm at the centre)
    start = x0 + 0.3 * mm_px * np.array([[0.6, -0.48, 0.64]])  # 0.3 px away
    X, _ = shake_particles(imgs, exp.rig, start, inten, sigma_px=sigma, n_shake=12,
                           shake_step=0.1 * mm_px, shake_shrink=0.85)
    # brute force on a fine 3D grid, coarse to fine
    centre, span = x0[0], 0.5 * mm_px
    for _ in range(3):
        ax = np.linspace(-span, span, 21)
        G = centre + np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
        centre = G[np.argmin(_brute_cost(cams, imgs, G, inten[0], sigma))]
        span = 2.5 * (ax[1] - ax[0])
    for cam in cams:
        d = np.linalg.norm(cam.project(X) - cam.project(centre[None]), axis=1)[0]
        assert d < 0.02, (d, X, centre)
    assert np.linalg.norm(cam.project(start) - cam.project(x0)) > 0.2


def test_memory_follows_particles_not_voxels(tiny):
    _, exp = tiny
    imgs = [r.signal for r in exp.images[0]]
    # a box of 10^12 voxels of 0.01 mm around the particles: no grid may be built
    lo, hi = np.array([-5000.0, -5000.0, -0.5]), np.array([5000.0, 5000.0, 0.5])
    res = ipr(imgs, exp.rig, (lo, hi), sigma_px=0.75, n_outer=3, epsilon_px=0.8)
    n_vox = float(np.prod((hi - lo) / 0.01))
    sizes = [res.positions.size, res.intensities.size, res.residual_per_particle.size]
    sizes += [r.size for r in res.residual_images]
    assert max(sizes) < 1e-6 * n_vox
    assert res.n_particles >= 0.9 * exp.particles[0].n


def test_errors_name_their_parameter(tiny):
    _, exp = tiny
    imgs = [r.signal for r in exp.images[0]]
    with pytest.raises(TomoreconError, match="images"):
        ipr(imgs[:3], exp.rig, exp.grid, sigma_px=0.75)
    with pytest.raises(TomoreconError, match="sigma_px"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=-1.0)
    with pytest.raises(TomoreconError, match="sigma_px"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=[0.75, 0.75])
    with pytest.raises(TomoreconError, match="epsilon_px"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=0.75, n_outer=1, epsilon_px=(0.5, 1.0))
    with pytest.raises(TomoreconError, match="epsilon_px"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=0.75, n_outer=2, epsilon_px=(1.0, 0.5))
    with pytest.raises(TomoreconError, match="epsilon_px"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=0.75, epsilon_px=0.0)
    with pytest.raises(TomoreconError, match="bounds"):
        ipr(imgs, exp.rig, (np.zeros(3), np.zeros(3)), sigma_px=0.75)
    with pytest.raises(TomoreconError, match="max_particles"):
        ipr(imgs, exp.rig, exp.grid, sigma_px=0.75, max_particles=0)
