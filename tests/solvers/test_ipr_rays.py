"""IPR on lattice rays (tomorecon.solvers.ipr_rays) against brute force and the LP certificate."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import scipy.sparse as sp

from tomorecon.core.errors import TomoreconError
from tomorecon.geometry import cube4
from tomorecon.pipeline import make_lattice_instance
from tomorecon.solvers import SolveStatus, certify_unique
from tomorecon.solvers.ipr_rays import ipr_rays


def _instance(d, k, seed):
    g = cube4(d)
    return g, make_lattice_instance(g, k, np.random.default_rng([d, k, seed]))


def _cb_loops(A, b):
    """C_b by plain loops: the cells every one of whose rays measures light."""
    A = np.asarray(A.todense())
    return [j for j in range(A.shape[1])
            if A[:, j].any() and all(b[i] > 0 for i in range(A.shape[0]) if A[i, j] > 0)]


@pytest.mark.parametrize("d,k", [(4, 3), (5, 10), (6, 25)])
def test_first_candidates_are_cb(d, k):
    g, inst = _instance(d, k, 0)
    res = ipr_rays(g, inst.b)
    assert res.history[0].candidates == len(_cb_loops(g.A, inst.b))


def test_brute_force_tiny_cube():
    # cube4 d = 3, 27 cells: every binary solution of A x = b by exhaustion over C_b;
    # where the truth is the only one, IPR (which fits b exactly there) returns it.
    g = cube4(3)
    A = np.asarray(g.A.todense())
    checked = 0
    for k, seed in itertools.product((1, 2, 3), range(6)):
        inst = make_lattice_instance(g, k, np.random.default_rng([k, seed]))
        cb = _cb_loops(g.A, inst.b)
        sols = [s for r in range(len(cb) + 1) for s in itertools.combinations(cb, r)
                if np.array_equal(A[:, list(s)].sum(axis=1), inst.b)]
        res = ipr_rays(g, inst.b, max_dark=1)
        if len(sols) == 1 and certify_unique(g, inst.b, inst.x).unique:
            checked += 1
            np.testing.assert_allclose(res.x, inst.x, atol=1e-9)
    assert checked >= 10


@pytest.mark.parametrize("max_dark", [0, 1])
def test_exact_recovery_well_below_tilde_k_delta(max_dark):
    # cube4 d = 6: tilde k_delta = 33.3; at k = 10 nearly every instance is exact
    exact = 0
    for seed in range(20):
        g, inst = _instance(6, 10, seed)
        res = ipr_rays(g, inst.b, max_dark=max_dark)
        assert res.status is SolveStatus.CONVERGED
        exact += np.abs(res.x - inst.x).max() <= 1e-6
    assert exact >= 18


def test_relaxed_candidates_never_worse_near_threshold():
    strict = relaxed = 0
    for seed in range(12):
        g, inst = _instance(8, 40, seed)
        strict += np.abs(ipr_rays(g, inst.b).x - inst.x).max() <= 1e-6
        relaxed += np.abs(ipr_rays(g, inst.b, max_dark=1).x - inst.x).max() <= 1e-6
    assert relaxed >= strict


@pytest.mark.parametrize("k", [5, 40, 120])
@pytest.mark.parametrize("max_dark", [0, 1])
def test_nonnegative_and_no_overshoot(k, max_dark):
    for seed in range(4):
        g, inst = _instance(6, k, seed)
        res = ipr_rays(g, inst.b, max_dark=max_dark)
        assert res.x.min() >= 0
        assert (inst.b - g.A @ res.x).min() >= -1e-9 * inst.b.max()
        np.testing.assert_array_equal(res.particles, np.flatnonzero(res.x > 0))
        assert np.all(res.x[res.particles] >= 0.1)
        assert np.isclose(res.residual_norm, np.linalg.norm(inst.b - g.A @ res.x))
        assert len(res.history) == res.n_outer == res.residual_history.size


def test_uniform_intensities_and_weighted_matrix():
    g, inst = _instance(6, 8, 3)
    x = inst.x * np.random.default_rng(1).uniform(0.5, 1.5, inst.x.size)
    res = ipr_rays(g.A, g.A @ x)
    np.testing.assert_allclose(res.x, x, atol=1e-9)
    # a camera-like weighted matrix: same structure, weights in (0.2, 1]
    W = sp.csr_array(g.A, copy=True).astype(float)
    W.data = np.random.default_rng(2).uniform(0.2, 1.0, W.data.size)
    res = ipr_rays(W, W @ x)
    np.testing.assert_allclose(res.x, x, atol=1e-9)


def test_empty_data():
    g = cube4(4)
    res = ipr_rays(g, np.zeros(g.n_rays))
    assert res.status is SolveStatus.CONVERGED and res.n_outer == 1
    assert not res.x.any() and res.particles.size == 0


def test_deterministic():
    g, inst = _instance(8, 60, 1)
    a, b = ipr_rays(g, inst.b, max_dark=1), ipr_rays(g, inst.b, max_dark=1)
    np.testing.assert_array_equal(a.x, b.x)
    c, e = ipr_rays(g, inst.b, rng=5), ipr_rays(g, inst.b, rng=5)
    np.testing.assert_array_equal(c.x, e.x)


@pytest.mark.parametrize("kw,name", [({"n_outer": 0}, "n_outer"), ({"n_refine": 0}, "n_refine"),
                                     ({"min_intensity": 0.0}, "min_intensity"),
                                     ({"zero_tol": -1.0}, "zero_tol"),
                                     ({"max_dark": -1}, "max_dark"), ({"rng": -3}, "rng")])
def test_errors_name_parameters(kw, name):
    g = cube4(3)
    with pytest.raises(TomoreconError, match=name):
        ipr_rays(g, np.zeros(g.n_rays), **kw)


def test_bad_input_named():
    g = cube4(3)
    with pytest.raises(TomoreconError, match="b must"):
        ipr_rays(g, np.zeros(g.n_rays + 1))
    with pytest.raises(TomoreconError, match="b must"):
        ipr_rays(g, -np.ones(g.n_rays))
    with pytest.raises(TomoreconError, match="A must"):
        ipr_rays(-g.A.toarray(), np.zeros(g.n_rays))
