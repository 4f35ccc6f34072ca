"""MART and SMART on the compiled kernels against their formulas written in numpy.

Oracles: the sweeps of the scipy implementation that the kernels replaced,
written out here in float64 numpy (``smart_numpy``, ``mart_numpy``): equal to
1e-10 relative in float64 and 1e-4 in float32, on lattice geometries with
zero measurements, with binary and with general weights, for camera blocks
(the one-pass disjoint step), blocks whose rays share cells (the generic
update), a matrix-free projector and a projector bringing its own products.
And the thread count, which must not change a bit of the result.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from tomorecon.core.errors import TomoreconError
from tomorecon.core.threads import available_cores
from tomorecon.geometry import cube4, square
from tomorecon.pipeline import make_lattice_instance
from tomorecon.projection import MatrixProjector, OperatorProjector
from tomorecon.solvers import solve

SWEEPS = 15


# --- the numpy formulas ------------------------------------------------------------------


def start_numpy(A: sp.csr_array, b: np.ndarray, start: str) -> np.ndarray:
    colsum = A.T @ np.ones(A.shape[0])
    if start == "uniform":
        return np.full(A.shape[1], b.sum() / colsum.sum())
    dark = b <= 0
    logb = np.log(np.where(dark, 1.0, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        x0 = np.exp((A.T @ logb) / colsum)
    x0[((A.T @ dark.astype(float)) > 0) | (colsum == 0)] = 0.0
    return x0


def _log_ratio(p: np.ndarray, b: np.ndarray) -> np.ndarray:
    r = np.ones_like(p)
    np.divide(b, p, out=r, where=p > 0)
    with np.errstate(divide="ignore"):
        return np.log(r)


def smart_numpy(A, b, *, n_sweeps, mu=1.0, start="uniform"):
    """``x *= exp(mu / colsum * A^T log(b / A x))``; ratio 1 on rays that see nothing."""
    colsum = A.T @ np.ones(A.shape[0])
    scale = np.where(colsum > 0, mu / np.where(colsum > 0, colsum, 1.0), 0.0)
    AT = sp.csr_array(sp.diags_array(scale) @ A.T)
    x = start_numpy(A, b, start)
    for _ in range(n_sweeps):
        x *= np.exp(AT @ _log_ratio(A @ x, b))
    return x


def mart_numpy(A, b, blocks, *, n_sweeps, mu=1.0, start="uniform"):
    """For each block B in label order: ``x *= exp(mu A_B^T log(b_B / A_B x))``."""
    parts = [np.flatnonzero(blocks == lab) for lab in np.unique(blocks)]
    sub = [(A[rows], sp.csr_array(A[rows].T), b[rows]) for rows in parts]
    x = start_numpy(A, b, start)
    for _ in range(n_sweeps):
        for AB, ABT, bB in sub:
            x *= np.exp(mu * (ABT @ _log_ratio(AB @ x, bB)))
    return x


def assert_close(x, ref, dtype):
    if dtype == "float64":
        np.testing.assert_allclose(x, ref, rtol=1e-10, atol=1e-10 * ref.max())
    else:
        np.testing.assert_allclose(x, ref, rtol=1e-4, atol=1e-4 * ref.max())


# --- instances -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lattice():
    inst = make_lattice_instance(cube4(8), 40, 7)
    assert np.any(inst.b == 0) and np.any(inst.b > 0)
    return inst.geometry, inst.geometry.A, inst.b


@pytest.fixture(scope="module")
def weighted():
    """cube4(7) with weights in (0.3, 1.7): powers in MART, a general scale in SMART."""
    g = cube4(7)
    A = sp.csr_array(g.A, copy=True)
    A.data = np.random.default_rng(3).uniform(0.3, 1.7, A.nnz)
    x = np.zeros(A.shape[1])
    x[np.random.default_rng(4).choice(A.shape[1], 30, replace=False)] = 1.0
    return MatrixProjector(A, ray_camera=g.ray_camera), A, A @ x, g.ray_camera


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("start", ["uniform", "mlos"])
def test_smart_equals_numpy_formula(lattice, dtype, start):
    g, A, b = lattice
    res = solve(g, b, "smart", reduce=False, n_sweeps=SWEEPS, start=start, dtype=dtype)
    assert res.status.ok and res.info["dtype"] == dtype
    assert_close(res.x, smart_numpy(A, b, n_sweeps=SWEEPS, start=start), dtype)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_smart_with_weights_and_relaxation(weighted, dtype):
    P, A, b, _ = weighted
    res = solve(P, b, "smart", reduce=False, n_sweeps=SWEEPS, relaxation=1.6, dtype=dtype)
    assert_close(res.x, smart_numpy(A, b, n_sweeps=SWEEPS, mu=1.6), dtype)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("start", ["uniform", "mlos"])
def test_mart_camera_blocks_equal_numpy_formula(lattice, dtype, start):
    """A lattice camera is a block of disjoint rays: the one-pass compiled step."""
    g, A, b = lattice
    res = solve(g, b, "mart", reduce=False, n_sweeps=SWEEPS, start=start, dtype=dtype)
    assert res.info["n_blocks"] == g.n_cameras
    assert_close(res.x, mart_numpy(A, b, g.ray_camera, n_sweeps=SWEEPS, start=start), dtype)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("mu", [1.0, 0.6])
def test_mart_with_weights_equals_numpy_formula(weighted, dtype, mu):
    P, A, b, cams = weighted
    res = solve(P, b, "mart", reduce=False, n_sweeps=SWEEPS, relaxation=mu, dtype=dtype)
    assert_close(res.x, mart_numpy(A, b, cams, n_sweeps=SWEEPS, mu=mu), dtype)


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_mart_blocks_sharing_cells_equal_numpy_formula(weighted, dtype):
    """Blocks mixing the cameras: cells on several rays of a block, the general update."""
    P, A, b, _ = weighted
    blocks = np.arange(A.shape[0]) % 3
    res = solve(P, b, "mart", reduce=False, n_sweeps=SWEEPS, blocks=blocks, relaxation=0.5,
                dtype=dtype)
    assert res.info["n_blocks"] == 3
    assert_close(res.x, mart_numpy(A, b, blocks, n_sweeps=SWEEPS, mu=0.5), dtype)


def test_mart_greedy_colouring_and_rays(lattice):
    _, A, b = lattice
    M = MatrixProjector(A)  # no cameras: the greedy colouring
    greedy = solve(M, b, "mart", reduce=False, n_sweeps=5)
    from tomorecon.solvers._iterative import greedy_ray_blocks

    assert_close(greedy.x, mart_numpy(A, b, greedy_ray_blocks(A), n_sweeps=5), "float64")
    small = make_lattice_instance(square(12, 3), 6, 1)
    As, bs = small.geometry.A, small.b
    rays = solve(As, bs, "mart", reduce=False, n_sweeps=5, blocks="rays")
    assert_close(rays.x, mart_numpy(As, bs, np.arange(As.shape[0]), n_sweeps=5), "float64")


@pytest.mark.parametrize("method", ["mart", "smart"])
def test_matrix_free_projector_gives_the_same_iterates(weighted, method):
    P, A, b, cams = weighted
    op = OperatorProjector(A.shape, lambda v: A @ v, lambda y: A.T @ y, ray_camera=cams)
    kw = {"blocks": np.arange(A.shape[0]) % 2} if method == "mart" else {}
    free = solve(op, b, method, reduce=False, n_sweeps=SWEEPS, relaxation=0.4, **kw)
    stored = solve(P, b, method, reduce=False, n_sweeps=SWEEPS, relaxation=0.4, **kw)
    assert free.status.ok and np.all(np.isfinite(free.x))
    assert_close(free.x, stored.x, "float64")
    ref = (mart_numpy(A, b, kw["blocks"], n_sweeps=SWEEPS, mu=0.4) if method == "mart"
           else smart_numpy(A, b, n_sweeps=SWEEPS, mu=0.4))
    assert_close(free.x, ref, "float64")


class _CountingOps:
    """A projector's own sweep products, in numpy, counting its calls."""

    def __init__(self, A, dtype):
        self.A, self.dtype = A, np.dtype(dtype)
        self.n_rays, self.n_cells = A.shape
        self.calls = {"forward": 0, "update": 0, "colsum": 0}

    def forward(self, x, out):
        self.calls["forward"] += 1
        out[...] = self.A @ x

    def update(self, x, logr, scale):
        self.calls["update"] += 1
        with np.errstate(invalid="ignore"):
            x *= np.exp(scale * (self.A.T @ logr)).astype(self.dtype)

    def colsum(self):
        self.calls["colsum"] += 1
        return self.A.T @ np.ones(self.n_rays)


class _OwnOpsProjector(MatrixProjector):
    def __init__(self, A, ray_camera, give):
        super().__init__(A, ray_camera=ray_camera)
        self.give, self.made = give, []

    def sweep_ops(self, dtype, rows=None):
        if not self.give:
            return None  # "not for this selection": the solver falls back
        A = self.A if rows is None else self.A[rows]
        self.made.append(_CountingOps(A, dtype))
        return self.made[-1]


@pytest.mark.parametrize("method", ["mart", "smart"])
@pytest.mark.parametrize("give", [True, False])
def test_a_projector_own_sweep_ops_are_used(weighted, method, give):
    _, A, b, cams = weighted
    P = _OwnOpsProjector(A, cams, give)
    res = solve(P, b, method, reduce=False, n_sweeps=4)
    ref = mart_numpy(A, b, cams, n_sweeps=4) if method == "mart" else smart_numpy(A, b, n_sweeps=4)
    assert_close(res.x, ref, "float64")
    if give:
        assert len(P.made) == (len(np.unique(cams)) if method == "mart" else 1)
        assert all(ops.calls["update"] == 4 and ops.calls["forward"] == 4 for ops in P.made)
    else:
        assert P.made == []


# --- threads --------------------------------------------------------------------------------


@pytest.mark.skipif(available_cores() < 2, reason="needs two cores")
@pytest.mark.parametrize("method", ["mart", "smart"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_one_and_two_threads_agree_to_the_bit(weighted, method, dtype, monkeypatch):
    from tomorecon.solvers import _sweep_ops

    P, _, b, _ = weighted
    # MART also with blocks that share cells (the general update)
    variants = [{}, {"blocks": np.arange(P.n_rays) % 3}] if method == "mart" else [{}]
    for kw in variants:
        monkeypatch.setattr(_sweep_ops, "PARALLEL_MIN_WORK", 0)  # parallel kernels here
        monkeypatch.setattr(_sweep_ops, "MAX_SHARED_LINES", 1.0)  # the MART step too
        runs = [solve(P, b, method, reduce=False, n_sweeps=SWEEPS, dtype=dtype, threads=t, **kw)
                for t in (1, 2)]
        assert runs[0].x.tobytes() == runs[1].x.tobytes()
        assert [r.info["threads"] for r in runs] == [1, 2]
        # the serial twins, which small systems use, to the bit as well
        monkeypatch.setattr(_sweep_ops, "PARALLEL_MIN_WORK", 1 << 62)
        serial = solve(P, b, method, reduce=False, n_sweeps=SWEEPS, dtype=dtype, **kw)
        assert serial.x.tobytes() == runs[0].x.tobytes()


def test_shared_cache_lines_of_a_parallel_mart_step():
    from tomorecon.solvers._sweep_ops import shared_line_fraction

    # rays along memory (rows of a 64 x 64 image): two threads share no line
    rows = np.repeat(np.arange(64), 64)
    along = sp.csr_array((np.ones(64 * 64), (rows, np.arange(64 * 64))), shape=(64, 64 * 64))
    assert shared_line_fraction(along, 2, 8) == 0.0
    assert shared_line_fraction(along, 1, 8) == 0.0
    # neighbouring cells on rays of the two halves: every line holds cells of both threads
    j = np.arange(64 * 64)
    across = sp.csr_array((np.ones(64 * 64), ((j % 2) * 32 + (j // 2) % 32, j)),
                          shape=(64, 64 * 64))
    assert shared_line_fraction(across, 2, 8) == 1.0
    # a cube4 camera: the diagonal rays cut every row of cells
    g = cube4(20)
    cam = sp.csr_array(g.A[np.flatnonzero(g.ray_camera == 0)])
    assert shared_line_fraction(cam, 2, 4) > 0.2


@pytest.mark.parametrize("method", ["mart", "smart"])
@pytest.mark.parametrize("bad", [0, -1, available_cores() + 1, 1.5, "2", True])
def test_bad_thread_count_is_named(lattice, method, bad):
    g, _, b = lattice
    with pytest.raises(TomoreconError, match="threads"):
        solve(g, b, method, n_sweeps=2, threads=bad)


def test_threads_default_and_option_listed(lattice):
    from tomorecon.solvers import method_options

    assert method_options("mart")["threads"] is None
    assert method_options("smart")["threads"] is None
    g, _, b = lattice
    res = solve(g, b, "smart", n_sweeps=2, threads=1)
    assert res.info["threads"] == 1
