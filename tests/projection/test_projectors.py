"""The projector protocol: every implementation against its stored matrix and its adjoint.

Oracles: the dense matrix of each projector (forward and back are its products),
the adjoint identity ``<A x, y> = <x, A^T y>`` on random vectors, and the stored
path of every algorithm against the same algorithm through a matrix-free
projector that only knows ``forward`` and ``back``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import aslinearoperator

from tomorecon.camera import cross_rig
from tomorecon.core import Projector, TomoreconError
from tomorecon.geometry import VoxelGrid, build_geometry, cube4
from tomorecon.projection import (
    MatrixProjector,
    OperatorProjector,
    as_projector,
    find_active_set,
    reduce_system,
    reduced_projector,
    weight_matrix,
)
from tomorecon.solvers import solve

# Adjointness holds to rounding: both sides sum the same products in another order.
ADJOINT_RTOL = 1e-12
# Stored and matrix-free iterates differ only by rounding (exp(log r) against r^w, the
# order of sums); after tens of multiplicative sweeps that stays below this.
SAME_ITERATES_RTOL = 1e-8


def _imaging_system():
    rig = cross_rig(30.0, distance=200.0, focal_length=50.0, pixel_pitch=0.02,
                    image_size=(40, 30), target=(0.0, 0.0, 0.0))
    grid = VoxelGrid.from_bounds((-1.0, -1.0, -0.5), (1.0, 1.0, 0.5), 0.25)
    return weight_matrix(rig, grid)


def _reduced(kind: str):
    """A reduced camera system straight from images of six lit voxels (stored or on the fly)."""
    W = _imaging_system()
    x = np.zeros(W.n_cells)
    x[np.random.default_rng(7).choice(W.n_cells, 6, replace=False)] = 1.0
    act = find_active_set(W.rig, W.grid, W.images(W.forward(x)), 1e-12)
    return reduced_projector(act, kind)[0]


def _matrix_free(P) -> OperatorProjector:
    """The same projector seen only through forward and back (no stored matrix)."""
    A = sp.csr_array(P.as_matrix())
    return OperatorProjector(A.shape, lambda x: A @ x, lambda y: A.T @ y,
                             ray_camera=P.ray_camera, image_shapes=P.image_shapes)


def _projectors():
    rng = np.random.default_rng(5)
    geoms = {
        "hexagon3": build_geometry("hexagon3", 9),
        "hexagon3-layers": build_geometry("hexagon3-layers", 7, n_layers=3),
        "square6": build_geometry("square", 10, n_cameras=6),
        "cube4": cube4(6),
        "cube4-perturbed": cube4(6).perturbed_copy(1),
        "imaging-system": _imaging_system(),
        "matrix": MatrixProjector(sp.random_array((40, 60), density=0.1, rng=rng)),
        "dense-matrix": MatrixProjector(rng.random((12, 9))),
    }
    out = dict(geoms)
    out["camera-block"] = geoms["cube4"].camera_block(2)
    out["restricted"] = geoms["square6"].restrict(np.arange(0, 60, 3), np.arange(5, 80))
    out["matrix-free"] = _matrix_free(geoms["cube4-perturbed"])
    out["matrix-free-restricted"] = _matrix_free(geoms["imaging-system"]).restrict(
        np.arange(0, 500, 2), np.arange(10, 200))
    out["reduced-stored"] = _reduced("stored")
    out["reduced-onthefly"] = _reduced("onthefly")
    out["reduced-onthefly-camera-block"] = out["reduced-onthefly"].camera_block(3)
    out["from-linear-operator"] = OperatorProjector.from_operator(
        aslinearoperator(geoms["square6"].A))
    return out


PROJECTORS = _projectors()


@pytest.fixture(params=sorted(PROJECTORS), ids=sorted(PROJECTORS))
def projector(request):
    return PROJECTORS[request.param]


def _dense(P) -> np.ndarray:
    """The matrix of any projector, column by column through forward (the oracle)."""
    n = P.shape[1]
    return np.column_stack([P.forward(np.eye(1, n, j).ravel()) for j in range(n)])


def test_every_projector_meets_the_protocol(projector):
    assert isinstance(projector, Projector)
    m, n = projector.shape
    assert (projector.n_rays, projector.n_cells) == (m, n)
    assert projector.ray_camera.shape == (m,)
    assert projector.n_cameras == len(projector.image_shapes)
    assert set(np.unique(projector.ray_camera)) <= set(range(projector.n_cameras))


def test_adjoint(projector):
    """<A x, y> = <x, A^T y> for random x, y (PyLops' dottest)."""
    rng = np.random.default_rng(0)
    m, n = projector.shape
    for _ in range(3):
        x, y = rng.standard_normal(n), rng.standard_normal(m)
        lhs = float(projector.forward(x) @ y)
        rhs = float(x @ projector.back(y))
        np.testing.assert_allclose(lhs, rhs, rtol=ADJOINT_RTOL,
                                   atol=ADJOINT_RTOL * np.linalg.norm(x) * np.linalg.norm(y))


def test_forward_and_back_are_the_stored_matrix(projector):
    """Where a matrix is stored, forward is A @ x and back is A.T @ y, exactly."""
    if not projector.has_matrix:
        with pytest.raises(TomoreconError, match="stores no matrix"):
            projector.as_matrix()
        return
    A = projector.as_matrix().toarray()
    assert A.shape == projector.shape
    np.testing.assert_array_equal(_dense(projector), A)
    y = np.random.default_rng(1).random(projector.shape[0])
    np.testing.assert_allclose(projector.back(y), A.T @ y, rtol=1e-13)


def test_restrict_and_camera_block_select_rows_and_columns():
    geom = cube4(6)
    A = geom.A.toarray()
    rows, cols = np.array([3, 7, 100, 200]), np.array([0, 5, 9, 150])
    for P in (geom, _matrix_free(geom)):
        sub = P.restrict(rows, cols)
        np.testing.assert_array_equal(_dense(sub), A[np.ix_(rows, cols)])
        np.testing.assert_array_equal(sub.ray_camera, geom.ray_camera[rows])
        # a restriction of a restriction indexes into the restricted projector
        subsub = sub.restrict(np.array([1, 3]), np.array([2]))
        np.testing.assert_array_equal(_dense(subsub), A[np.ix_(rows[[1, 3]], cols[[2]])])
        block = P.camera_block(1)
        np.testing.assert_array_equal(_dense(block), A[geom.ray_camera == 1])
        with pytest.raises(TomoreconError, match="camera must be from 0 to 3"):
            P.camera_block(4)


def test_forward_refuses_a_vector_of_the_wrong_length():
    geom = cube4(4)
    with pytest.raises(TomoreconError, match=f"x must be a vector of length {geom.n_cells}"):
        geom.forward(np.ones(geom.n_cells + 1))
    with pytest.raises(TomoreconError, match=f"y must be a vector of length {geom.n_rays}"):
        _matrix_free(geom).back(np.ones(3))


def test_as_projector_wraps_matrices_and_passes_projectors():
    geom = cube4(4)
    assert as_projector(geom) is geom
    free = _matrix_free(geom)
    assert as_projector(free) is free
    wrapped = as_projector(geom.A)
    assert isinstance(wrapped, MatrixProjector) and not wrapped.has_cameras
    with pytest.raises(TomoreconError, match="nonnegative"):
        as_projector(-geom.A)
    with pytest.raises(TypeError, match="A must be a projector or a matrix"):
        as_projector("cube4")


def _instance(geom, k, seed):
    rng = np.random.default_rng(seed)
    x = np.zeros(geom.n_cells)
    x[rng.choice(geom.n_cells, k, replace=False)] = rng.uniform(0.5, 1.5, k)
    return x, geom.forward(x)


@pytest.mark.parametrize("name", ["cube4", "cube4-perturbed", "imaging-system"])
def test_reduction_through_the_protocol_equals_the_stored_one(name):
    stored = PROJECTORS[name]
    free = _matrix_free(stored)
    x = np.zeros(stored.n_cells)
    x[np.random.default_rng(2).choice(stored.n_cells, 6, replace=False)] = 1.0
    b = stored.forward(x)
    red_s, red_f = reduce_system(stored, b), reduce_system(free, b)
    np.testing.assert_array_equal(red_s.rows, red_f.rows)
    np.testing.assert_array_equal(red_s.cols, red_f.cols)
    np.testing.assert_array_equal(_dense(red_f.projector), red_s.A.toarray())
    # and through a bare matrix, the path that checks and copies it
    red_m = reduce_system(stored.as_matrix().toarray(), b)
    np.testing.assert_array_equal(red_m.cols, red_s.cols)


@pytest.mark.parametrize("method,options", [
    ("mart", {"n_sweeps": 30}),
    ("mart", {"n_sweeps": 20, "relaxation": 0.7, "start": "mlos"}),
    ("smart", {"n_sweeps": 40}),
    ("smart", {"n_sweeps": 40, "start": "mlos", "dtype": "float32"}),
    ("l1", {"max_iter": 400}),
])
@pytest.mark.parametrize("name", ["cube4-perturbed", "imaging-system"])
def test_algorithms_give_the_same_result_through_a_matrix_free_projector(name, method,
                                                                          options):
    stored = PROJECTORS[name]
    free = _matrix_free(stored)
    _, b = _instance(stored, 8, 3)
    r_s = solve(stored, b, method, **options)
    r_f = solve(free, b, method, **options)
    assert r_s.status == r_f.status
    assert r_s.n_iter == r_f.n_iter
    rtol = 1e-4 if options.get("dtype") == "float32" else SAME_ITERATES_RTOL
    np.testing.assert_allclose(r_f.x, r_s.x, rtol=rtol, atol=rtol * float(np.abs(r_s.x).max()))
    # float32 iterates carry single-precision rounding into the residual
    res_atol = (1e-6 if options.get("dtype") == "float32" else 1e-9) * float(np.linalg.norm(b))
    np.testing.assert_allclose(r_f.residual_norm, r_s.residual_norm, rtol=1e-6, atol=res_atol)


def test_matrix_free_mart_without_cameras_asks_for_blocks():
    A = cube4(4).A
    free = OperatorProjector(A.shape, lambda x: A @ x, lambda y: A.T @ y)
    _, b = _instance(cube4(4), 3, 0)
    with pytest.raises(TomoreconError, match="blocks"):
        solve(free, b, "mart")
    # one ray at a time needs no colouring
    res = solve(free, b, "mart", blocks="rays", n_sweeps=5)
    ref = solve(A, b, "mart", blocks="rays", n_sweeps=5)
    np.testing.assert_allclose(res.x, ref.x, rtol=SAME_ITERATES_RTOL, atol=1e-12)


def test_lp_and_certificate_ask_for_a_stored_matrix():
    from tomorecon.solvers import certify_unique

    geom = cube4(4)
    free = _matrix_free(geom)
    x, b = _instance(geom, 3, 1)
    with pytest.raises(TomoreconError, match="'lp' needs a stored matrix"):
        solve(free, b, "lp")
    with pytest.raises(TomoreconError, match="stores no matrix"):
        certify_unique(free, b, x)
    assert solve(geom, b, "lp").ok
