"""Fixed-order sums of Q and the monotone fits of rates, against exact oracles."""

from __future__ import annotations

import numpy as np


def test_fixed_order_dot_matches_an_exact_sum_and_is_chunk_independent(monkeypatch):
    import math

    from tomorecon.metrics import quality

    rng = np.random.default_rng(3)
    a = rng.normal(size=10_001).astype(np.float32)
    b = rng.normal(size=10_001)
    exact = math.fsum(float(x) * float(y) for x, y in zip(a, b, strict=True))
    got = quality.fixed_order_dot(a, b)
    assert abs(got - exact) <= 1e-12 * math.fsum(abs(float(x) * float(y)) for x, y in
                                                 zip(a, b, strict=True))
    # the same bits on a repeat, and chunking only regroups the same pairwise sums
    assert quality.fixed_order_dot(a, b) == got
    monkeypatch.setattr(quality, "_DOT_CHUNK", 1000)
    assert abs(quality.fixed_order_dot(a, b) - exact) < 1e-9


def test_monotone_fit_matches_the_min_max_formula():
    """Isotonic regression against its closed form: fit_i = max_{j<=i} min_{k>=i} mean(j..k)."""
    from tomorecon.metrics.phase import monotone_fit

    rng = np.random.default_rng(11)
    for _ in range(200):
        n = int(rng.integers(1, 9))
        y = rng.normal(size=n)
        w = rng.uniform(0.5, 3, size=n)
        want = np.array([max(min(np.average(y[j:k + 1], weights=w[j:k + 1])
                                 for k in range(i, n)) for j in range(i + 1))
                         for i in range(n)])
        np.testing.assert_allclose(monotone_fit(y, w), want, rtol=0, atol=1e-12)
        np.testing.assert_allclose(monotone_fit(-y, w, increasing=False), -want, rtol=0,
                                   atol=1e-12)
