"""Volume self-calibration (Wieneke 2008) against the true rig of synthetic cases."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tomorecon.camera.selfcal import (
    _GridIndex,
    _moved_polynomial,
    _volume_points,
    consistency_disparity,
    detect_particles,
    disparity_map,
    hold_gauge,
    projection_disparity,
    self_calibrate,
    triangulate_particles,
)
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case, parse_case
from tomorecon.synthesis.case import render_calibration_frames, run_case, used_rig

DATA = Path(__file__).resolve().parents[2] / "data_synth"


def _clean_case():
    """benchmark4's rig and volume, 150 particles, no noise: isolated, exact particle images."""
    data = tomllib.loads((DATA / "benchmark4.toml").read_text())
    data["seeding"] = {"count": 150, "intensity_mean": 1500}
    data["imaging"] = {"particle_diameter": "3 px", "background": 0, "read_noise": 0,
                       "shot_noise": False, "bit_depth": 16}
    return parse_case(data)


def test_grid_index_finds_what_brute_force_finds():
    rng = np.random.default_rng(1)
    pts = rng.random((400, 2)) * 100
    q = rng.random((200, 2)) * 110 - 5
    idx = _GridIndex(pts, 3.0)
    qi, pi = idx.neighbours(q)
    d = np.linalg.norm(pts[None, :, :] - q[:, None, :], axis=2)
    found = {(int(a), int(b)) for a, b in zip(qi, pi, strict=True)}
    brute = {(int(a), int(b)) for a, b in zip(*np.nonzero(d <= 3.0), strict=True)}
    assert brute <= found  # every point within one cell is among the neighbours
    best, dist = idx.nearest_within(q, 3.0)
    d_min = d.min(axis=1)
    has = d_min <= 3.0
    np.testing.assert_array_equal(best >= 0, has)
    np.testing.assert_allclose(dist[has], d_min[has], rtol=0, atol=1e-12)


def test_detection_and_triangulation_recover_true_particles_on_a_clean_case():
    case = _clean_case()
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    images, particles = render_calibration_frames(case, 1, rng=3)
    P = particles[0].positions
    dets = [detect_particles(im)[0] for im in images[0]]
    for cam, det in zip(rig, dets, strict=True):
        d, _ = cKDTree(cam.project(P)).query(det)
        # 3-point Gaussian fit of isolated noise-free 3 px images: a few hundredths of a px
        # (pixel integration biases it); overlapping pairs are the rare outliers
        assert np.median(d) < 0.05, f"{cam.name}: median detection error {np.median(d):.3f} px"
    # the oracle's set: particles detected within 0.1 px of their projection in every camera
    clean = np.ones(len(P), bool)
    for cam, det in zip(rig, dets, strict=True):
        clean &= cKDTree(det).query(cam.project(P))[0] < 0.1
    assert clean.sum() > 0.4 * len(P)
    tri = triangulate_particles(rig, dets, grid, epsilon_px=1.0)
    # 0.1 px of detection error is about 0.01 mm at 0.1 mm per pixel
    d_found = cKDTree(tri.points).query(P[clean])[0]
    assert np.all(d_found < 0.01), f"{np.sum(d_found >= 0.01)} of {clean.sum()} missed"
    # matches consistent to 0.1 px in every camera are true particles, not ghosts
    consistent = np.linalg.norm(tri.disparity, axis=2).max(axis=1) < 0.1
    d_true = cKDTree(P).query(tri.points[consistent])[0]
    assert np.mean(d_true < 0.01) > 0.95, f"{np.mean(d_true < 0.01):.2f} near a particle"
    assert np.all(np.linalg.norm(tri.disparity, axis=2) <= 1.0)


def test_disparity_map_finds_the_shift_among_ghosts():
    rng = np.random.default_rng(2)
    case = _clean_case()
    grid = case.volume.build()
    lo, hi = grid.bounds
    n_true, n_ghost = 2000, 2000
    X = lo + rng.random((n_true + n_ghost, 3)) * (hi - lo)
    true_d = np.array([[0.3, -0.2], [0.0, 0.5]])  # per camera
    d = np.empty((X.shape[0], 2, 2))
    d[:n_true] = true_d + rng.normal(0, 0.05, (n_true, 2, 2))
    d[n_true:] = rng.uniform(-2, 2, (n_ghost, 2, 2))  # ghosts spread over epsilon
    from tomorecon.camera.selfcal import Triangulation

    tri = Triangulation(X, np.zeros((X.shape[0], 2), np.int64), d, np.zeros_like(d), 2.0)
    m = disparity_map(tri, grid, bins=(2, 2, 1))
    for c in range(2):
        # 500 true matches a bin of std 0.05 px: the peak's mean to ~0.01 px
        np.testing.assert_allclose(m.disparity[c].reshape(-1, 2),
                                   np.broadcast_to(true_d[c], (4, 2)), atol=0.02)
    assert m.counts.sum() == X.shape[0]


@pytest.fixture(scope="module")
def miscal():
    case = load_case(DATA / "benchmark4_miscal.toml")
    exp = run_case(case)
    images, _ = render_calibration_frames(case, 10)
    # the default epsilon of 2 px, about the largest disparity (1.97 px after triangulation)
    result = self_calibrate(exp.rig, images, exp.grid, rng=0)
    return case, exp, result


def _table(rows):
    return "; ".join(f"{name} " + ", ".join(f"{v:.3f}" for v in vals) for name, vals in rows)


def test_self_calibration_brings_the_disparity_below_a_tenth_of_a_pixel(miscal):
    _, exp, res = miscal
    before = consistency_disparity(exp.rig, exp.true_rig, exp.grid)
    after = consistency_disparity(res.rig, exp.true_rig, exp.grid)
    raw_after = projection_disparity(res.rig, exp.true_rig, exp.grid)
    msg = _table([("map RMS before", res.before.rms_px), ("map RMS after", res.after.rms_px),
                  ("vs true rig before (RMS)", before[0]), ("after (RMS)", after[0]),
                  ("after (max)", after[1]), ("no gauge, after (RMS)", raw_after[0])])
    assert np.all(res.before.rms_px > 0.4), msg
    # Wieneke (2008): below 0.1 px after self-calibration
    assert np.all(res.after.rms_px < 0.1), msg
    # up to the gauge (a common motion of all cameras, invisible in the images): points
    # seen by the true rig triangulate with the corrected one within 0.1 px in every camera
    assert np.all(after[1] < 0.1), msg
    assert np.all(before[0] > 0.9), msg
    # point by point too: the case's error has almost no common part (0.01 mm, 0.1 px) and
    # the gauge is held at the starting rig's, so the corrected rig nears the true one
    # itself, but for that part and the little the alignment to the (wrong) starting rig
    # lets it drift (0.01 to 0.02 mm measured): 0.15 px
    assert np.all(raw_after[0] < 0.15), msg


def test_smart_quality_comes_back_with_the_corrected_rig(miscal):
    from tomorecon.pipeline.case import reconstruct_case

    case, exp, res = miscal
    q = {}
    for name, rig in (("true", exp.true_rig), ("miscalibrated", exp.rig),
                      ("self-calibrated", res.rig)):
        rec = reconstruct_case(case, "smart", experiment=dataclasses.replace(exp, rig=rig),
                               thresholds=False)
        q[name] = rec.quality
    msg = ", ".join(f"Q {k} {v:.3f}" for k, v in q.items())
    assert q["miscalibrated"] < q["true"] - 0.3, msg
    assert abs(q["self-calibrated"] - q["true"]) < 0.02, msg


def test_same_rng_same_result():
    case = load_case(DATA / "benchmark4_miscal.toml")
    grid = case.volume.build()
    rig = used_rig(case)
    images, _ = render_calibration_frames(case, 1, rng=4)
    a = self_calibrate(rig, images, grid, epsilon_px=2.5, max_iterations=1, rng=9)
    b = self_calibrate(rig, images, grid, epsilon_px=2.5, max_iterations=1, rng=9)
    assert [it.to_dict() for it in a.iterations] == [it.to_dict() for it in b.iterations]
    for ca, cb in zip(a.rig, b.rig, strict=True):
        np.testing.assert_array_equal(ca.rvec, cb.rvec)
        np.testing.assert_array_equal(ca.tvec, cb.tvec)
        assert ca.focal_px == cb.focal_px


def test_bad_inputs_name_the_argument():
    case = load_case(DATA / "benchmark4_miscal.toml")
    grid = case.volume.build()
    rig = used_rig(case)
    img = np.zeros(rig[0].shape)
    with pytest.raises(TomoreconError, match=r"images_per_frame\[0\] must hold one image"):
        self_calibrate(rig, [[img]], grid)
    with pytest.raises(TomoreconError, match=r"images_per_frame\[0\]\[1\] has shape"):
        self_calibrate(rig, [[img, np.zeros((3, 3)), img, img]], grid)
    with pytest.raises(TomoreconError, match="epsilon_px"):
        self_calibrate(rig, [[img] * 4], grid, epsilon_px=0)
    with pytest.raises(TomoreconError, match="bins"):
        self_calibrate(rig, [[img] * 4], grid, bins=(5, 5))
    with pytest.raises(TomoreconError, match="grid_or_bounds"):
        self_calibrate(rig, [[img] * 4], ((0, 0, 0), (1, 1, -1)))


def test_polynomial_cameras_are_refit_too():
    from tomorecon.camera import CameraRig, PolynomialCamera
    from tomorecon.camera.selfcal import _volume_points

    case = load_case(DATA / "benchmark4_miscal.toml")
    grid = case.volume.build()
    true = case.rig.build(grid.center)
    lo, hi = grid.bounds
    X = _volume_points(lo - 0.5, hi + 0.5, (9, 9, 5))
    # the miscalibrated pinholes as Soloff polynomials (exact to ~1e-3 px over the volume)
    poly = CameraRig(tuple(PolynomialCamera.fit(X, c.project(X), c.image_size, name=c.name,
                                                pixel_pitch=c.pixel_pitch)
                           for c in used_rig(case, true)))
    images, _ = render_calibration_frames(case, 3, rng=5)
    res = self_calibrate(poly, images, grid, epsilon_px=2.5, max_iterations=3, rng=0)
    assert all(c.model == "polynomial" for c in res.rig)
    before = consistency_disparity(poly, true, grid)[0]
    after = consistency_disparity(res.rig, true, grid)[0]
    # three corrections from three frames: most of the 1-2 px error goes (0.37 to 0.26 of
    # it measured; two corrections leave 0.48 to 0.21, too near the bound)
    assert np.all(after < 0.5 * before), f"before {before}, after {after}"


def test_a_correct_rig_stays_correct():
    case = load_case(DATA / "benchmark4.toml")
    grid = case.volume.build()
    true = case.rig.build(grid.center)
    images, _ = render_calibration_frames(case, 4, rng=6)
    res = self_calibrate(true, images, grid, max_iterations=2, rng=0)
    rms, _ = projection_disparity(res.rig, true, grid)
    # the maps' noise (about 0.1 px a sub-volume from 4 frames) averages out over the
    # volume in the refit: 0.02 to 0.03 px measured with 6 frames
    assert np.all(rms < 0.05), f"a correct rig moved by {rms} px"


# --- polynomial rigs: the gauge -----------------------------------------------------------


def _as_polynomials(rig, grid, n=(15, 15, 5)):
    """Each camera as a Soloff polynomial fitted on a lattice of the volume."""
    from tomorecon.camera import CameraRig, PolynomialCamera

    G = _volume_points(*grid.bounds, n)
    return CameraRig(tuple(PolynomialCamera.fit(G, c.project(G), c.image_size, name=c.name)
                           for c in rig))


def test_hold_gauge_undoes_a_common_motion_of_every_model():
    from scipy.spatial.transform import Rotation

    case = load_case(DATA / "benchmark4_miscal.toml")
    grid = case.volume.build()
    true = case.rig.build(grid.center)
    poly = _as_polynomials(true, grid)
    Q = Rotation.from_rotvec([2e-3, -1e-3, 3e-3]).as_matrix()
    s, sigma = np.array([0.05, -0.08, 0.1]), 1.002

    def similarity(P):
        return sigma * P @ Q.T + s

    def bend(P):  # a smooth deformation no similarity holds: 0.05 mm of bending in z
        return similarity(P) + np.array([0.0, 0.0, 0.05]) * ((P[:, :1] / 7.0) ** 2 - 0.5)

    from tomorecon.camera.selfcal import _moved_pinhole

    moved = type(true)(tuple(_moved_pinhole(c, Q, s, sigma) for c in true))
    back = hold_gauge(moved, true, grid)
    assert np.all(projection_disparity(moved, true, grid)[0] > 0.5)
    assert np.all(projection_disparity(back, true, grid)[0] < 1e-5)
    for motion, warp in (("similarity", similarity), ("deformation", similarity),
                         ("deformation", bend)):
        moved = type(poly)(tuple(_moved_polynomial(c, warp) for c in poly))
        assert np.all(projection_disparity(moved, poly, grid)[0] > 0.5)
        back = hold_gauge(moved, poly, grid, motion=motion)
        assert all(c.model == "polynomial" for c in back)
        # the refits on the calibrated volume's lattice: 1e-8 to 5e-7 px measured
        rms = projection_disparity(back, poly, grid)[0]
        assert np.all(rms < 1e-4), f"{motion}: {rms} px"
        # the same calibration origin and scale, the cameras' own
        for a, b in zip(back, poly, strict=True):
            np.testing.assert_array_equal(a.origin, b.origin)
            np.testing.assert_array_equal(a.scale, b.scale)
    # a similarity cannot hold a bending, which a polynomial rig can follow
    moved = type(poly)(tuple(_moved_polynomial(c, bend) for c in poly))
    assert np.all(projection_disparity(hold_gauge(moved, poly, grid, motion="similarity"),
                                       poly, grid)[0] > 0.05)
    with pytest.raises(TomoreconError, match="motion"):
        hold_gauge(true, true, grid, motion="deformation")
    with pytest.raises(TomoreconError, match="motion"):
        hold_gauge(poly, poly, grid, motion="affine")


@pytest.fixture(scope="module")
def poly_miscal(miscal):
    """The miscalibrated rig as Soloff polynomials, self-calibrated on the same 10 frames."""
    case, exp, _ = miscal
    poly = _as_polynomials(exp.rig, exp.grid)
    images, _ = render_calibration_frames(case, 10)
    return case, exp, poly, self_calibrate(poly, images, exp.grid, rng=0)


def test_polynomial_self_calibration_holds_the_world_and_nears_the_true_rig(poly_miscal):
    _, exp, poly, res = poly_miscal
    assert all(c.model == "polynomial" for c in res.rig)
    before = projection_disparity(poly, exp.true_rig, exp.grid)[0]
    rms, mx = projection_disparity(res.rig, exp.true_rig, exp.grid)
    g_rms, g_max, shift = consistency_disparity(res.rig, exp.true_rig, exp.grid)
    msg = _table([("map RMS after", res.after.rms_px), ("vs true rig before (RMS)", before),
                  ("after (RMS)", rms), ("after (max)", mx), ("up to the gauge (RMS)", g_rms),
                  ("(max)", g_max)]) + f"; world shift {shift:.4f} mm"
    assert np.all(res.after.rms_px < 0.1), msg
    assert np.all(g_rms < 0.1), msg
    # the gauge held: the world moves by a tenth of a voxel as the starting rig's does
    # (0.010 mm measured; 0.2 mm without a gauge, 0.14 mm holding a similarity only)
    assert shift < 0.03, msg
    # point by point (0.07 to 0.10 px measured)
    assert np.all(rms < 0.15), msg


def test_polynomial_self_calibration_restores_smart_quality(poly_miscal):
    from tomorecon.pipeline.case import reconstruct_case

    case, exp, _, res = poly_miscal
    q = {name: reconstruct_case(case, "smart", experiment=dataclasses.replace(exp, rig=rig),
                                thresholds=False).quality
         for name, rig in (("true", exp.true_rig), ("self-calibrated", res.rig))}
    msg = ", ".join(f"Q {k} {v:.3f}" for k, v in q.items())
    assert abs(q["self-calibrated"] - q["true"]) < 0.02, msg


def test_triangulation_in_blocks_is_triangulation_in_one(monkeypatch):
    """Blocks bound the epipolar search's memory; they must not change a single match."""
    import tomorecon.camera.selfcal as S

    case = load_case("data_synth/benchmark4_miscal.toml")
    frames, _ = render_calibration_frames(case, 1, rng=3)
    rig = used_rig(case)
    dets = [S.detect_particles(np.asarray(im, float))[0] for im in frames[0]]
    monkeypatch.setattr(S, "_SAMPLES_PER_BLOCK", 1 << 40)
    monkeypatch.setattr(S, "_DETECTIONS_PER_BLOCK", 1 << 40)
    one = S.triangulate_particles(rig, dets, case.volume.build(), epsilon_px=2.0)
    monkeypatch.setattr(S, "_SAMPLES_PER_BLOCK", 5000)  # ~60 blocks here
    many = S.triangulate_particles(rig, dets, case.volume.build(), epsilon_px=2.0)
    assert one.n_matches > 1000
    for key in ("points", "indices", "detected", "reprojected"):
        np.testing.assert_array_equal(getattr(many, key), getattr(one, key))
