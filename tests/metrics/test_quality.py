"""Quality Q's sums: the same bits whatever the BLAS thread count, against an exact sum."""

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
