"""One contract suite, run over every reconstruction method.

Oracles: the ground truth of synthetic instances whose uniqueness is proved by
the certificate (so every method must find it), the invariants of the problem
(nonnegativity, feasibility), and the full system against the reduced one
(Proposition 2.2).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from tomorecon.geometry import cube4, square
from tomorecon.pipeline import make_lattice_instance
from tomorecon.solvers import (
    METHODS,
    SolveResult,
    SolveStatus,
    certify_unique,
    method_options,
    solve,
)

# Per-method options and the accuracy each reaches on the instances below.
# LP: HiGHS's feasibility tolerance 1e-7 bounds the error of a vertex solution.
# l1: the stopping rule (projected gradient 1e-8 relative) plus debiasing; 1e-6.
# MART/SMART converge slowly (the error falls roughly like 1/sweeps on the
# perturbed instance: 4.7e-2 after 500 MART sweeps, 4.8e-3 after 5000; SMART
# 1.2e-2 after 5000); 2e-2 after these sweeps leaves room and still separates a
# particle from an empty cell by far.
CONTRACT = {
    "lp": ({}, 1e-7),
    "l1": ({}, 1e-6),
    "mart": ({"n_sweeps": 5000}, 2e-2),
    "smart": ({"n_sweeps": 10000}, 2e-2),
    # IPR on the rays: the particles' cells found, their intensities by least squares
    "ipr": ({}, 1e-7),
}


def _unique_instance(geom, k, seed):
    inst = make_lattice_instance(geom, k, seed)
    verdict = certify_unique(geom, inst.b, inst.x)
    assert verdict.unique, "the contract instances must be unique (choose another seed)"
    return inst


@pytest.fixture(scope="module")
def instances():
    # well below the critical sparsities: tilde k_delta = 95.6 for cube4(12),
    # 9.1 for square(20, 4); k_crit = 377 for the perturbed cube4(12)
    return {
        "cube4(12), k=80": _unique_instance(cube4(12), 80, 1),
        "square(20,4), k=8": _unique_instance(square(20, 4), 8, 2),
        "perturbed cube4(12), k=200": _unique_instance(cube4(12).perturbed_copy(5), 200, 3),
    }


@pytest.mark.parametrize("method", METHODS)
def test_contract_covers_every_method(method):
    assert method in CONTRACT


@pytest.mark.parametrize("name", ["cube4(12), k=80", "square(20,4), k=8",
                                  "perturbed cube4(12), k=200"])
@pytest.mark.parametrize("method", METHODS)
def test_exact_recovery_below_threshold(instances, method, name, request):
    if method == "ipr" and name.startswith("perturbed"):
        # 200 particles in cube4(12) is 2.1 tilde k_delta: unique (certified), but beyond
        # IPR's own transition (its exact rate halves near 2 tilde k_delta on cube4 d=20,
        # docs/ipr.md); strict, so that a better IPR shows here
        request.applymarker(pytest.mark.xfail(strict=True, reason="beyond IPR's transition"))
    inst = instances[name]
    options, tol = CONTRACT[method]
    res = solve(inst.geometry, inst.b, method, **options)
    assert isinstance(res, SolveResult) and res.method == method
    assert res.status.ok, res.message
    assert res.x.shape == inst.x.shape
    np.testing.assert_allclose(res.x, inst.x, atol=tol, rtol=0)
    assert res.residual_norm <= tol * 10 * np.sqrt(inst.b.size)
    assert res.seconds > 0 and res.n_iter >= 0
    assert res.reduced is not None and res.reduced.n_red <= inst.geometry.n_cells


@pytest.mark.parametrize("method", METHODS)
def test_nonnegative_and_deterministic(instances, method):
    inst = instances["cube4(12), k=80"]
    # above the plain threshold too, where methods disagree with the truth
    dense = make_lattice_instance(cube4(10), 400, 9)
    for case in (inst, dense):
        options = CONTRACT[method][0]
        r1 = solve(case.geometry, case.b, method, **options)
        r2 = solve(case.geometry, case.b, method, **options)
        assert np.all(r1.x >= 0)
        np.testing.assert_array_equal(r1.x, r2.x)


@pytest.mark.parametrize("method", METHODS)
def test_inputs_unchanged(instances, method):
    inst = instances["perturbed cube4(12), k=200"]
    A = inst.geometry.A
    before = (A.data.copy(), A.indices.copy(), A.indptr.copy(), inst.b.copy())
    solve(A, inst.b, method, **CONTRACT[method][0])
    solve(A, inst.b, method, reduce=False, **CONTRACT[method][0])
    for a, b in zip(before, (A.data, A.indices, A.indptr, inst.b), strict=True):
        np.testing.assert_array_equal(a, b)


def _inconsistent(geom, seed):
    """b = A x, then light on a ray whose cells other zero rays all prove empty."""
    inst = make_lattice_instance(geom, 5, seed)
    b = inst.b.copy()
    zero = b == 0
    P = sp.csr_array(geom.A)
    Pc = sp.csc_array(geom.A)
    for r in np.flatnonzero(zero):
        cells = P.indices[P.indptr[r]:P.indptr[r + 1]]
        # every cell of r lies on another zero ray
        if all(np.count_nonzero(zero[Pc.indices[Pc.indptr[c]:Pc.indptr[c + 1]]]) >= 2
               for c in cells):
            b[r] = 1.0
            return b
    raise AssertionError("no such ray")


@pytest.mark.parametrize("method", METHODS)
def test_infeasible_status_on_inconsistent_data(method):
    g = cube4(8)
    b = _inconsistent(g, 4)
    res = solve(g, b, method, **CONTRACT[method][0])
    assert res.status is SolveStatus.INFEASIBLE
    assert "inconsistent" in res.message
    assert np.all(res.x >= 0)


def test_lp_infeasible_on_subtly_inconsistent_data():
    # every ray still sees a possible particle, but the cameras disagree on the
    # total intensity: no x satisfies all rays (HiGHS detects it, no exception)
    g = cube4(6)
    inst = make_lattice_instance(g, 30, 0)
    b = inst.b.copy()
    b[np.flatnonzero(b > 0)[0]] += 0.5
    res = solve(g, b, "lp")
    assert res.status is SolveStatus.INFEASIBLE
    assert "infeasible" in res.message
    box = solve(g, b, "lp", box=True)
    assert box.status is SolveStatus.INFEASIBLE


@pytest.mark.parametrize("method", ["mart", "smart"])
def test_multiplicative_residuals_decrease(method):
    inst = make_lattice_instance(square(30, 5), 40, 6)
    res = solve(inst.geometry, inst.b, method, n_sweeps=300, record_history=True)
    h = res.history
    assert h.shape == (300,)
    checkpoints = h[[0, 9, 49, 149, 299]]
    assert np.all(np.diff(checkpoints) < 0), checkpoints
    # sweep to sweep the residual may wobble, but not by much
    assert np.mean(np.diff(h) <= 1e-12) > 0.9


@pytest.mark.parametrize("method", METHODS)
def test_full_and_reduced_agree(instances, method):
    inst = instances["perturbed cube4(12), k=200"]
    options, tol = CONTRACT[method]
    if method in ("mart", "smart"):
        # from the MLOS start both runs follow the same trajectory: cells off C_b
        # start at zero and zero rays leave the rest untouched
        options = {**options, "start": "mlos"}
    if method == "l1":
        # the full system is larger and worse conditioned (||A||^2 8.4 against 3.8):
        # FISTA needs about 6400 iterations there instead of 1800
        options = {**options, "max_iter": 20000}
    red = solve(inst.geometry, inst.b, method, **options)
    full = solve(inst.geometry, inst.b, method, reduce=False, **options)
    assert full.reduced is None and full.status.ok, full.message
    np.testing.assert_allclose(red.x, full.x, atol=tol, rtol=0)
    if method in ("mart", "smart"):
        np.testing.assert_allclose(red.x, full.x, atol=1e-10)  # same arithmetic


def test_mart_blocks_equal_ray_by_ray():
    """Camera blocks of a lattice are disjoint rays: block MART is sequential MART."""
    inst = make_lattice_instance(cube4(6), 40, 2)
    A = inst.geometry.A
    order = np.argsort(inst.geometry.ray_camera, kind="stable")  # rays camera by camera
    by_camera = solve(inst.geometry, inst.b, "mart", n_sweeps=20)
    by_ray = solve(A[order], inst.b[order], "mart", n_sweeps=20, blocks="rays")
    greedy = solve(A, inst.b, "mart", n_sweeps=20)  # colouring found from A
    np.testing.assert_allclose(by_ray.x, by_camera.x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(greedy.x, by_camera.x, rtol=1e-10, atol=1e-12)


def test_l1_accepts_linear_operator_and_noisy_data():
    from scipy.sparse.linalg import aslinearoperator

    inst = make_lattice_instance(cube4(10), 60, 3)
    rng = np.random.default_rng(0)
    b = np.maximum(inst.b + rng.normal(0, 0.01, inst.b.size), 0)
    res = solve(aslinearoperator(inst.geometry.A), b, "l1", reduce=False, noise_std=0.01)
    assert res.status.ok
    assert np.abs(res.x - inst.x).max() < 0.2  # noise 0.01 per ray, 4 rays per cell
    lp = solve(inst.geometry, b, "lp")
    assert lp.status is SolveStatus.INFEASIBLE  # noisy data is inconsistent for LP


def test_lp_options_objective_box_algorithm():
    inst = make_lattice_instance(cube4(10), 60, 8)
    n = inst.geometry.n_cells
    for algorithm in ("ipm", "simplex"):
        r = solve(inst.geometry, inst.b, "lp", algorithm=algorithm, box=True, time_limit=30)
        assert r.status is SolveStatus.OPTIMAL and r.info["algorithm"] == algorithm
        assert r.x.max() <= 1.0
    c = np.random.default_rng(1).uniform(1, 2, n)
    r = solve(inst.geometry, inst.b, "lp", objective=c)
    np.testing.assert_allclose(r.objective, c @ r.x, rtol=1e-7)


@pytest.mark.parametrize("method, options, word", [
    ("lp", {"sweeps": 3}, "unknown option sweeps"),
    ("lp", {"algorithm": "barrier"}, "algorithm must be one of"),
    ("lp", {"objective": np.ones(3)}, "objective must have one cost per cell"),
    ("mart", {"relaxation": 0.0}, "relaxation"),
    ("mart", {"start": "zero"}, "start must be"),
    ("mart", {"blocks": np.zeros(3)}, "blocks must hold one label per ray"),
    ("smart", {"n_sweeps": 0}, "n_sweeps"),
    ("l1", {"lam": -1.0}, "lam"),
])
def test_bad_options_are_named(method, options, word):
    inst = make_lattice_instance(cube4(4), 3, 0)
    with pytest.raises(ValueError, match=word):
        solve(inst.geometry, inst.b, method, **options)


def test_bad_method_and_b():
    g = cube4(4)
    with pytest.raises(ValueError, match="method must be one of"):
        solve(g, np.zeros(g.n_rays), "art")
    with pytest.raises(ValueError, match="b must be a vector of length"):
        solve(g, np.zeros(3), "lp")
    with pytest.raises(ValueError, match="b must be nonnegative"):
        solve(g, -np.ones(g.n_rays), "lp")
    assert set(method_options("mart")) >= {"n_sweeps", "relaxation", "start", "blocks"}


def test_empty_measurements_give_empty_volume():
    g = cube4(5)
    for method in METHODS:
        r = solve(g, np.zeros(g.n_rays), method)
        assert r.status.ok and not r.x.any()
