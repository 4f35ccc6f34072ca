"""The bisection for the 50 % point of certified uniqueness, against a fixed-grid sweep."""

from __future__ import annotations

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.geometry.lattice import build_geometry
from tomorecon.metrics.phase import half_crossing
from tomorecon.pipeline.lattice import make_lattice_instance
from tomorecon.pipeline.uniqueness_point import (
    estimate_half_point,
    measure_uniqueness_point,
    wilson_interval,
)
from tomorecon.solvers.certificate import certify_unique

#: Printed decimals of the published values below
WILSON_TOL = 5e-5


def test_wilson_interval_published_values():
    # Newcombe, Stat. Med. 17, 857-872 (1998), Table I, method 3 (Wilson score):
    # 81/263 -> 0.2553 to 0.3662, 15/148 -> 0.0624 to 0.1605, 0/10 -> 0 to 0.2775
    for (s, n), want in {(81, 263): (0.2553, 0.3662), (15, 148): (0.0624, 0.1605),
                         (0, 10): (0.0, 0.2775)}.items():
        np.testing.assert_allclose(wilson_interval(s, n), want, atol=WILSON_TOL)


def test_estimate_is_isotonic_crossing():
    # rates 1, 0.4, 0.6, 0: the violators pool to 0.5 at k = 20..30, so the first
    # point at or above 1/2 before the fall is k = 30 and the crossing lies there
    k50, (lo, hi) = estimate_half_point([(10, 20, 20), (20, 20, 8), (30, 20, 12),
                                         (40, 20, 0)])
    assert k50 == pytest.approx(30.0)
    assert (lo, hi) == (10, 40)


def _sweep_half_point(geom, ks, trials, seed):
    """The same per-trial rule on a fixed grid, with a different seed."""
    ps = []
    for k in ks:
        hits = 0
        for t in range(trials):
            inst = make_lattice_instance(
                geom, k, np.random.default_rng(np.random.SeedSequence([seed, k, t])))
            hits += bool(certify_unique(geom, inst.b, inst.x).unique)
        ps.append(hits / trials)
    return half_crossing(ks, ps), ps


def test_bisection_interval_contains_grid_sweep_half_point():
    point = measure_uniqueness_point("cube4", 6, trials=8, seed=3)
    lo, hi = point.k_interval
    assert lo is not None and hi is not None and lo < point.k50 < hi
    # an independent sweep (another seed) on a fixed grid, 40 instances per k
    ks = np.arange(80, 135, 9)
    k_sweep, ps = _sweep_half_point(build_geometry("cube4", 6), ks, 40, seed=1_000)
    assert ps[0] > 0.5 > ps[-1], ps
    assert lo <= k_sweep <= hi, (k_sweep, point)
    # the rows are what was evaluated, increasing, with the bisection's trial count
    ks_eval = [k for k, _, _ in point.rows]
    assert ks_eval == sorted(set(ks_eval))
    assert all(n >= point.trials and 0 <= s <= n for _, n, s in point.rows)
    assert point.n_instances == sum(n for _, n, _ in point.rows)


def test_same_seed_same_answer():
    kw = dict(trials=3, n_refine=1, k_low=60, k_high=140, seed=5)
    a = measure_uniqueness_point("cube4", 6, **kw)
    b = measure_uniqueness_point("cube4", 6, **kw)
    assert a.rows == b.rows and a.k50 == b.k50 and a.k_interval == b.k_interval
    assert not a.perturbed and a.bracket == (60, 140)
    # two worker processes certify the same instances: the same answer
    c = measure_uniqueness_point("cube4", 6, n_workers=2, **kw)
    assert c.rows == a.rows and c.k50 == a.k50


@pytest.mark.parametrize("kwargs, needle", [
    ({"trials": 1}, "trials"),
    ({"seed": -1}, "seed"),
    ({"resolution": 0.0}, "resolution"),
    ({"confidence": 1.0}, "confidence"),
    ({"n_refine": -1}, "n_refine"),
    ({"k_low": 0}, "k_low"),
    ({"k_high": 10_000}, "k_high"),
    ({"k_low": 100, "k_high": 50}, "k_low must be below k_high"),
    ({"perturbed": "yes"}, "perturbed"),
    ({"n_workers": 0}, "n_workers"),
])
def test_bad_inputs(kwargs, needle):
    with pytest.raises(TomoreconError, match=needle):
        measure_uniqueness_point("cube4", 8, **kwargs)


def test_bad_geometry():
    with pytest.raises(TomoreconError, match="d"):
        measure_uniqueness_point("cube4", 1)
    with pytest.raises(TomoreconError):
        wilson_interval(5, 3)
