"""The reduced system straight from the images, against the stored full-matrix path.

Oracles: ``reduce_system(weight_matrix(rig, grid), b, tol)`` (the reduction by
back projection on the full numpy-built matrix) for the active rows and
columns, exactly; the same reduced matrix for the weights (to float32
rounding); OpenCV's camera model for the compiled projection; the numpy
footprints of :mod:`tomorecon.projection.weights`; and the stored reduced
matrix for the matrix-free projector (bit for bit).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tomorecon.camera import CameraRig, PinholeCamera, PolynomialCamera
from tomorecon.core import TomoreconError
from tomorecon.core.threads import using_threads
from tomorecon.geometry import VoxelGrid, cylinder_region
from tomorecon.io.cases import load_case
from tomorecon.metrics import detect_peaks, reconstruction_quality
from tomorecon.pipeline.case import detect_peaks_in_slabs, reconstruct_case, sparse_quality
from tomorecon.preprocess import preprocess
from tomorecon.projection import (
    FootprintProjector,
    StoredReducedProjector,
    find_active_set,
    reduce_system,
    reduced_projector,
    weight_matrix,
)
from tomorecon.projection import kernels as K
from tomorecon.projection.weights import _footprints
from tomorecon.synthesis import Particles, render_images, run_case


def _distorted_rig(size=(48, 40)):
    cams = []
    for k, (x, y) in enumerate([(150.0, 0.0), (-150.0, 0.0), (0.0, 150.0), (0.0, -150.0)]):
        cams.append(PinholeCamera.look_at((x, y, 480.0), (0.0, 0.0, 0.0), focal_length=50.0,
                                          pixel_pitch=0.02, image_size=size,
                                          distortion=(0.08 * (k + 1), -0.2, 0.001, -0.002,
                                                      0.05), name=f"cam{k}"))
    return CameraRig(tuple(cams))


def _tilted_rig(size=(48, 40)):
    taus = [(0.04, -0.03), (-0.05, 0.02), (0.0, 0.06), (0.03, 0.0)]
    return CameraRig(tuple(dataclasses.replace(c, tilt=t)
                           for c, t in zip(_distorted_rig(size), taus, strict=True)))


def _polynomial_rig(size=(48, 40)):
    """Soloff polynomials fitted to the distorted rig over the test volume (5 Z levels)."""
    g = np.stack(np.meshgrid(np.linspace(-1.6, 1.6, 9), np.linspace(-1.6, 1.6, 9),
                             np.linspace(-0.7, 0.7, 5), indexing="ij"), -1).reshape(-1, 3)
    return CameraRig(tuple(PolynomialCamera.fit(g, c.project(g), c.image_size, name=c.name)
                           for c in _distorted_rig(size)))


def _scene(rig, grid, n_particles, seed, footprint="box", threshold=3.0):
    rng = np.random.default_rng(seed)
    lo, hi = grid.bounds
    p = Particles(rng.uniform(lo + 0.2, hi - 0.2, (n_particles, 3)),
                  rng.uniform(500, 1500, n_particles))
    imgs = [r.image for r in render_images(rig, p, diameter_px=2.5, rng=seed)]
    return preprocess(imgs, 0.0), threshold


def _full_reduction(rig, grid, imgs, zt, footprint):
    W = weight_matrix(rig, grid, footprint=footprint)
    red = reduce_system(W, W.measurements(imgs), zt)
    return W, red


CASES = {
    "tiny": lambda: _case_scene("tiny"),
    "inline3": lambda: _case_scene("inline3"),
    "distorted-box": lambda: (_distorted_rig(), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1), "box"),
    "distorted-gaussian": lambda: (_distorted_rig(), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1), "gaussian"),
    "cylinder": lambda: (_distorted_rig((40, 40)), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1,
        region=cylinder_region(1.2, 1.2)), "box"),
    "tilted-box": lambda: (_tilted_rig(), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1), "box"),
    "polynomial-gaussian": lambda: (_polynomial_rig(), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1), "gaussian"),
    "polynomial-cylinder": lambda: (_polynomial_rig((40, 40)), VoxelGrid.from_bounds(
        (-1.5, -1.5, -0.6), (1.5, 1.5, 0.6), 0.1,
        region=cylinder_region(1.2, 1.2)), "box"),
}


def _case_scene(name):
    case = load_case(f"data_synth/{name}.toml")
    exp = run_case(case)
    imgs = preprocess([r.image for r in exp.images[0]], case.imaging.background)
    return exp.rig, exp.grid, case.reconstruction.footprint, imgs, case.zero_threshold


def _setup(name):
    built = CASES[name]()
    if len(built) == 5:
        return built
    rig, grid, footprint = built
    imgs, zt = _scene(rig, grid, 25, 3, footprint)
    return rig, grid, footprint, imgs, zt


_SETUPS: dict = {}


def setup(name):
    if name not in _SETUPS:
        _SETUPS[name] = _setup(name)
    return _SETUPS[name]


@pytest.mark.parametrize("name", sorted(CASES))
def test_active_sets_equal_the_stored_reduction_exactly(name):
    rig, grid, footprint, imgs, zt = setup(name)
    W, red = _full_reduction(rig, grid, imgs, zt, footprint)
    act = find_active_set(rig, grid, imgs, zt, footprint=footprint)
    assert act.n_red > 0 and act.m_red > 0
    np.testing.assert_array_equal(act.cols, W.voxel_index[red.cols])
    np.testing.assert_array_equal(act.ray_camera, W.ray_camera[red.rows])
    np.testing.assert_array_equal(act.ray_pixel, W.ray_pixel[red.rows])
    np.testing.assert_array_equal(act.b, red.b)
    assert act.n_rows_full == W.n_rays
    assert act.n_region == W.n_cells


@pytest.mark.parametrize("name", sorted(CASES))
def test_stored_reduced_weights_are_the_full_matrix_reduced(name):
    rig, grid, footprint, imgs, zt = setup(name)
    _, red = _full_reduction(rig, grid, imgs, zt, footprint)
    act = find_active_set(rig, grid, imgs, zt, footprint=footprint)
    S, choice = reduced_projector(act, "stored")
    assert isinstance(S, StoredReducedProjector) and choice.kind == "stored"
    B = S.as_matrix()
    A = red.A
    assert B.shape == A.shape and S.nnz == choice.nnz == B.nnz
    for blk in S.blocks:  # float32 weights, int32 indices
        assert blk[1].dtype == np.int32 and blk[2].dtype == np.float32
    # float32 centres (1e-7 relative) move a weight by ~1e-5 of a pixel's share at most;
    # slivers of ~1e-9 on the footprint's edge may appear or vanish
    D = (A - B).tocsr()
    assert abs(D).max() < 5e-4
    assert np.sqrt(D.multiply(D).sum() / A.multiply(A).sum()) < 1e-4


@pytest.mark.parametrize("make", [_distorted_rig, _tilted_rig, _polynomial_rig])
def test_compiled_projection_is_the_camera_model(make):
    """Pinhole (distorted, tilted) and polynomial: the kernel row evaluates each model.

    The numpy models are themselves held to ``cv2.projectPoints`` (tests/camera).
    """
    rig = make()
    pts = np.random.default_rng(0).uniform(-3, 3, (2000, 3))
    params, _ = K.camera_table(rig)
    for c, cam in enumerate(rig):
        np.testing.assert_allclose(K.project_points(params[c], pts), cam.project(pts),
                                   rtol=0, atol=1e-9)


def test_kernel_polynomial_terms_are_the_models():
    from tomorecon.camera.polynomial import TERMS

    assert tuple(K.POLYNOMIAL_TERMS) == tuple(TERMS)


def test_compiled_footprints_are_the_numpy_builders():
    rig, grid, footprint, imgs, zt = setup("distorted-box")
    act = find_active_set(rig, grid, imgs, zt, footprint=footprint)
    from tomorecon.projection.footprints import footprint_table

    uv, spread = footprint_table(act)
    X = grid.centers(act.cols)
    for c, cam in enumerate(rig):
        center, sd, ok = _footprints(cam, X, grid.voxel_size, footprint)
        assert ok.all()
        np.testing.assert_allclose(uv[:, c], center, rtol=2e-7, atol=1e-5)
        np.testing.assert_allclose(spread[:, c], sd, rtol=2e-7)


@pytest.mark.parametrize("name", ["tiny", "distorted-gaussian", "cylinder"])
def test_matrix_free_projector_is_the_stored_one_bit_for_bit(name):
    rig, grid, footprint, imgs, zt = setup(name)
    act = find_active_set(rig, grid, imgs, zt, footprint=footprint)
    S, _ = reduced_projector(act, "stored")
    F, _ = reduced_projector(act, "onthefly")
    assert isinstance(F, FootprintProjector) and not F.has_matrix
    rng = np.random.default_rng(1)
    x, y = rng.random(S.n_cells), rng.random(S.n_rays)
    np.testing.assert_array_equal(F.forward(x), S.forward(x))
    np.testing.assert_array_equal(F.back(y), S.back(y))
    for c in range(len(rig)):
        Sc, Fc = S.camera_block(c), F.camera_block(c)
        np.testing.assert_array_equal(Fc.forward(x), Sc.forward(x))
        np.testing.assert_array_equal(Sc.forward(x), S.forward(x)[S.ray_camera == c])
    B = F.materialize().as_matrix()
    np.testing.assert_allclose(S.forward(x), B @ x, rtol=1e-12)
    np.testing.assert_allclose(S.back(y), B.T @ y, rtol=1e-12)


@pytest.mark.parametrize("method", ["smart", "mart"])
def test_stored_and_matrix_free_give_the_same_reconstruction(method):
    case = load_case("data_synth/tiny.toml")
    exp = run_case(case)
    runs = {p: reconstruct_case(case, method, experiment=exp, projector=p, thresholds=False)
            for p in ("stored", "onthefly", "full")}
    np.testing.assert_allclose(runs["onthefly"].result.x, runs["stored"].result.x,
                               rtol=1e-9, atol=1e-9 * float(runs["stored"].result.x.max()))
    assert runs["stored"].projector.kind == "stored"
    assert runs["onthefly"].projector.kind == "onthefly"
    assert runs["full"].path == "full" and runs["stored"].path == "reduced"
    # float32 weights against float64 ones: the same reconstruction quality
    assert abs(runs["stored"].quality - runs["full"].quality) < 1e-3
    assert runs["stored"].n_red == runs["full"].n_red
    assert runs["stored"].m_red == runs["full"].m_red


def test_thread_count_does_not_change_the_result():
    case = load_case("data_synth/tiny.toml")
    exp = run_case(case)
    xs = []
    for threads in (1, 2):
        with using_threads(threads):
            r = reconstruct_case(case, "smart", experiment=exp, projector="onthefly",
                                 thresholds=False)
        xs.append(r.result.x)
    np.testing.assert_array_equal(xs[0], xs[1])


def test_auto_chooses_by_the_memory_budget():
    rig, grid, footprint, imgs, zt = setup("tiny")
    act = find_active_set(rig, grid, imgs, zt, footprint=footprint)
    _, roomy = reduced_projector(act, "auto")
    assert roomy.kind == "stored" and "fit in" in roomy.message()
    # a budget between the footprints and the stored matrix: matrix-free
    budget = int((roomy.stored_bytes / 0.8 + roomy.onthefly_bytes) / 2)
    assert roomy.onthefly_bytes < budget < roomy.stored_bytes / 0.8
    P, tight = reduced_projector(act, "auto", max_memory=budget)
    assert tight.kind == "onthefly" and isinstance(P, FootprintProjector)
    assert "do not fit" in tight.message()


def test_sparse_quality_is_the_full_quality():
    rng = np.random.default_rng(4)
    truth = rng.random((6, 7, 5))
    cols = np.sort(rng.choice(truth.size, 40, replace=False))
    x = rng.random(40)
    full = np.zeros(truth.size)
    full[cols] = x
    assert sparse_quality(x, cols, truth) == pytest.approx(
        reconstruction_quality(full.reshape(truth.shape), truth), rel=1e-12)
    assert sparse_quality(np.zeros(0), np.zeros(0, np.int64), np.zeros((2, 2, 2))) == 1.0


def test_peaks_in_slabs_are_the_peaks_of_the_whole_volume(monkeypatch):
    import tomorecon.pipeline.case as pc

    rng = np.random.default_rng(2)
    vol = np.zeros((30, 12, 10))
    vol[rng.integers(0, 30, 60), rng.integers(0, 12, 60), rng.integers(0, 10, 60)] = \
        rng.uniform(1, 2, 60)
    from scipy.ndimage import gaussian_filter

    vol = gaussian_filter(vol, 0.8)
    kw = {"origin": (1.0, 2.0, 3.0), "voxel_size": 0.5, "threshold": 0.01}
    whole = detect_peaks(vol, **kw)
    monkeypatch.setattr(pc, "_PEAK_SLAB_VOXELS", 12 * 10 * 4)
    slabs = detect_peaks_in_slabs(vol, **kw)
    order_w, order_s = np.lexsort(whole[0].T), np.lexsort(slabs[0].T)
    np.testing.assert_allclose(slabs[0][order_s], whole[0][order_w], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(slabs[1][order_s], whole[1][order_w])


def test_bad_inputs_name_the_parameter():
    rig, grid, _footprint, imgs, zt = setup("tiny")
    with pytest.raises(TomoreconError, match=r"images must hold one image per camera \(4\)"):
        find_active_set(rig, grid, imgs[:3], zt)
    with pytest.raises(TomoreconError, match=r"images\[1\] must have shape"):
        find_active_set(rig, grid, [imgs[0], imgs[1][:-1], *imgs[2:]], zt)
    with pytest.raises(TomoreconError, match="footprint must be 'box' or 'gaussian'"):
        find_active_set(rig, grid, imgs, zt, footprint="cone")
    with pytest.raises(TomoreconError, match="zero_threshold"):
        find_active_set(rig, grid, imgs, -1.0)
    bad = [im.copy() for im in imgs]
    bad[2][0, 0] = np.nan
    with pytest.raises(TomoreconError, match=r"images\[2\] must be finite"):
        find_active_set(rig, grid, bad, zt)
    act = find_active_set(rig, grid, imgs, zt)
    with pytest.raises(TomoreconError, match="projector must be one of"):
        reduced_projector(act, "dense")
    with pytest.raises(TomoreconError, match="needs about"):
        find_active_set(rig, grid, imgs, zt, max_memory=1000)
    case = dataclasses.replace(load_case("data_synth/tiny.toml"))
    with pytest.raises(TomoreconError, match="projector must be one of"):
        reconstruct_case(case, projector="gpu")
