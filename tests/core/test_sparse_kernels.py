"""The compiled kernels of MART and SMART against plain numpy oracles.

Oracles: the formulas written in numpy (kept here, not in the package), on
random sparse matrices with empty rows and columns, explicit zero weights and
zero measurements, in float32 and float64 with int32 and int64 indices; and the
kernels against themselves on one and on two threads, which must agree to the bit.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from tomorecon.core import sparse_kernels as K
from tomorecon.core.threads import available_cores, using_threads

DTYPES = (np.float32, np.float64)
INDEX = (np.int32, np.int64)
RTOL = {np.float32: 2e-5, np.float64: 1e-12}


# --- numpy oracles ---------------------------------------------------------------------


def gather_matvec_numpy(indptr, indices, data, x):
    """``out[i] = sum_k data[k] x[indices[k]]`` over row i, in float64."""
    rows = np.repeat(np.arange(indptr.size - 1), np.diff(indptr))
    return np.bincount(rows, weights=data.astype(np.float64) * x[indices],
                       minlength=indptr.size - 1)


def scatter_matvec_numpy(indptr, indices, data, x, m):
    """``A x`` from the CSC of A, in float64."""
    cols = np.repeat(np.arange(indptr.size - 1), np.diff(indptr))
    return np.bincount(indices, weights=data.astype(np.float64) * x[cols], minlength=m)


def log_ratio_numpy(b, p):
    out = np.zeros(p.shape, dtype=p.dtype)
    lit = p > 0
    with np.errstate(divide="ignore"):
        out[lit] = np.log(np.where(b[lit] > 0, b[lit], 0.0) / p[lit])
    return out


def multiplicative_update_numpy(indptr, indices, data, logr, scale, x):
    """``x_j exp(scale_j sum_k w_k logr_k)`` with zero weights skipped and -inf giving 0."""
    rows = np.repeat(np.arange(indptr.size - 1), np.diff(indptr))
    keep = data != 0
    rows, cols, w = rows[keep], indices[keep], data[keep].astype(np.float64)
    dark = np.bincount(rows, weights=np.isneginf(logr[cols]).astype(float),
                       minlength=x.size) > 0
    lr = np.where(np.isneginf(logr[cols]), 0.0, logr[cols])
    s = np.bincount(rows, weights=w * lr, minlength=x.size)
    out = x.astype(np.float64) * np.exp(scale * s)
    out[dark] = 0.0
    return out


def mart_disjoint_numpy(A: sp.csr_array, b, mu, x):
    """Today's gather form of a block MART step: ``x_j *= r_i^(mu w_ij)``, r = 1 where A x <= 0."""
    m, n = A.shape
    proj = A.astype(np.float64) @ x
    r = np.ones(m + 1)
    r[:m] = np.where(proj > 0, b / np.where(proj > 0, proj, 1.0), 1.0)
    col_ray = np.full(n, m)
    col_ray[A.indices] = np.repeat(np.arange(m), np.diff(A.indptr))
    w = np.zeros(n)
    w[A.indices] = A.data
    return x * r[col_ray] ** (mu * w)


# --- test matrices -----------------------------------------------------------------------


def random_matrix(m, n, dtype, index, seed, density=0.08):
    """A nonnegative CSR with empty rows and columns and explicit zeros."""
    rng = np.random.default_rng(seed)
    A = sp.random_array((m, n), density=density, rng=rng, format="csr",
                        data_sampler=lambda size: rng.uniform(0.1, 2.0, size)).astype(dtype)
    A = sp.csr_array(A)
    dense = A.toarray()
    dense[rng.choice(m, m // 6, replace=False)] = 0  # empty rows
    dense[:, rng.choice(n, n // 6, replace=False)] = 0  # empty columns
    A = sp.csr_array(dense)
    A.data[rng.random(A.nnz) < 0.1] = 0  # explicit zeros, kept in the structure
    A.indptr = A.indptr.astype(index)
    A.indices = A.indices.astype(index)
    assert A.data.size and np.any(A.data == 0)
    return A


def csr_of(M: sp.csr_array, index) -> tuple:
    return (M.indptr.astype(index), M.indices.astype(index), M.data)


@pytest.fixture(params=[(d, i) for d in DTYPES for i in INDEX],
                ids=lambda p: f"{p[0].__name__}-{p[1].__name__}")
def case(request):
    dtype, index = request.param
    A = random_matrix(90, 120, dtype, index, seed=2 * DTYPES.index(dtype) + INDEX.index(index))
    AT = sp.csr_array(A.T)
    AT.sum_duplicates()
    rng = np.random.default_rng(5)
    x = rng.uniform(0.2, 2.0, A.shape[1]).astype(dtype)
    return dtype, index, A, AT, x


# --- the kernels ------------------------------------------------------------------------


def test_gather_matvec_matches_numpy(case):
    dtype, index, A, AT, x = case
    out = np.full(A.shape[0], np.nan, dtype=dtype)
    K.gather_matvec(*csr_of(A, index), x, out)
    ref = gather_matvec_numpy(A.indptr, A.indices, A.data, x)
    np.testing.assert_allclose(out, ref, rtol=RTOL[dtype], atol=0)
    assert np.all(out[np.diff(A.indptr) == 0] == 0)  # empty rows give 0, not garbage
    # the transpose too (the back projection the update gathers)
    y = np.linspace(0.5, 1.5, A.shape[0]).astype(dtype)
    back = np.full(A.shape[1], np.nan, dtype=dtype)
    K.gather_matvec(*csr_of(AT, index), y, back)
    np.testing.assert_allclose(back, A.T.astype(np.float64) @ y, rtol=RTOL[dtype], atol=0)


def test_scatter_matvec_matches_numpy(case):
    dtype, index, A, _, x = case
    C = sp.csc_array(A)  # CSC of A is CSR of A^T: indptr over columns, row indices
    buffers = np.full((K.N_PARTS, A.shape[0]), np.nan, dtype=dtype)
    out = np.full(A.shape[0], np.nan, dtype=dtype)
    K.scatter_matvec(C.indptr.astype(index), C.indices.astype(index), C.data, x, out, buffers)
    ref = scatter_matvec_numpy(C.indptr, C.indices, C.data, x, A.shape[0])
    np.testing.assert_allclose(out, ref, rtol=RTOL[dtype], atol=0)
    gathered = np.empty_like(out)
    K.gather_matvec(*csr_of(A, index), x, gathered)
    np.testing.assert_allclose(out, gathered, rtol=RTOL[dtype], atol=0)


def test_scatter_parts_are_contiguous_and_balanced():
    A = random_matrix(50, 400, np.float64, np.int64, seed=3, density=0.2)
    C = sp.csc_array(A)
    bounds = K.scatter_parts(C.indptr, K.N_PARTS)
    assert bounds[0] == 0 and bounds[-1] == A.shape[1] and bounds.size == K.N_PARTS + 1
    assert np.all(np.diff(bounds) >= 0)
    per_part = np.diff(C.indptr[bounds])
    assert per_part.sum() == C.nnz
    assert per_part.max() <= C.nnz / K.N_PARTS + np.diff(C.indptr).max()
    # more parts than columns: some parts are empty, none overlaps
    few = K.scatter_parts(np.array([0, 2, 5], dtype=np.int64), K.N_PARTS)
    assert few[0] == 0 and few[-1] == 2 and np.all(np.diff(few) >= 0)


@pytest.mark.parametrize("dtype", DTYPES)
def test_log_ratio_cases(dtype):
    b = np.array([2.0, 0.0, 0.0, 3.0, 1.0, 5.0, 0.0], dtype=dtype)
    p = np.array([1.0, 1.0, 0.0, 0.0, -1.0, 5.0, -2.0], dtype=dtype)
    out = np.full(b.shape, np.nan, dtype=dtype)
    K.log_ratio(b, p, out)
    expected = np.array([np.log(2.0), -np.inf, 0, 0, 0, 0, 0], dtype=dtype)
    np.testing.assert_array_equal(out, expected)
    rng = np.random.default_rng(1)
    b = rng.uniform(0, 2, 500).astype(dtype)
    b[::7] = 0
    p = rng.uniform(-0.5, 2, 500).astype(dtype)
    K.log_ratio(b, p, out := np.empty_like(b))
    np.testing.assert_allclose(out, log_ratio_numpy(b, p), rtol=RTOL[dtype], atol=0)
    inplace = p.copy()
    K.log_ratio(b, inplace, inplace)  # out may be p
    np.testing.assert_array_equal(inplace, out)


def test_forward_log_ratio_is_gather_then_log_ratio(case):
    dtype, index, A, _, x = case
    b = (gather_matvec_numpy(A.indptr, A.indices, A.data, x) * 1.1).astype(dtype)
    b[::5] = 0  # zero measurements, some on lit rays
    p = np.empty(A.shape[0], dtype=dtype)
    K.gather_matvec(*csr_of(A, index), x, p)
    two = np.empty_like(p)
    K.log_ratio(b, p, two)
    one = np.empty_like(p)
    K.forward_log_ratio(*csr_of(A, index), x, b, one)
    np.testing.assert_array_equal(one, two)
    assert np.isneginf(one).any() and (one == 0).any()


def test_multiplicative_update_matches_numpy(case):
    dtype, index, A, AT, x = case
    rng = np.random.default_rng(2)
    logr = rng.normal(0, 0.3, A.shape[0]).astype(dtype)
    logr[::11] = -np.inf  # zero measurements on lit rays
    scale = rng.uniform(0.1, 1.0, A.shape[1]).astype(dtype)
    x = x.copy()
    x[::7] = 0  # cells already at zero stay there
    out = x.copy()
    K.multiplicative_update(*csr_of(AT, index), logr, scale, out)
    ref = multiplicative_update_numpy(AT.indptr, AT.indices, AT.data, logr, scale, x)
    assert np.all(np.isfinite(out))  # no 0 * -inf from the explicit zeros
    np.testing.assert_allclose(out, ref, rtol=10 * RTOL[dtype], atol=0)
    dark = (ref == 0) & (x > 0)
    assert dark.any() and np.all(out[dark] == 0)
    untouched = np.diff(AT.indptr) == 0  # cells no ray crosses keep their value
    assert untouched.any() and np.array_equal(out[untouched], x[untouched])
    assert np.all(out[x == 0] == 0)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("index", INDEX)
@pytest.mark.parametrize("mu", [1.0, 0.7])
def test_mart_disjoint_step_matches_gather_form(dtype, index, mu):
    rng = np.random.default_rng(4)
    m, n = 40, 300
    cols = rng.permutation(n)[:250]  # 50 cells on no ray
    ray = rng.integers(0, m - 5, cols.size)  # rays m-5.. are empty
    w = rng.uniform(0.2, 1.8, cols.size)
    w[::4] = 1.0
    w[::9] = 0.0  # explicit zeros
    A = sp.csr_array(sp.coo_array((w, (ray, cols)), shape=(m, n))).astype(dtype)
    A.data[::9] = 0
    x = rng.uniform(0.2, 2.0, n).astype(dtype)
    b = (A.astype(np.float64) @ x * rng.uniform(0.5, 1.5, m)).astype(dtype)
    b[::6] = 0
    out = x.copy()
    K.mart_disjoint_step(*csr_of(A, index), b, dtype(mu), out)
    ref = mart_disjoint_numpy(A, b.astype(np.float64), mu, x.astype(np.float64))
    np.testing.assert_allclose(out, ref, rtol=10 * RTOL[dtype], atol=0)
    assert np.any((out == 0) & (x > 0))


@pytest.mark.parametrize("dtype", DTYPES)
def test_empty_data_means_unit_weights(dtype):
    """``data`` of length 0: every weight 1, the same bits as ones written out."""
    A = random_matrix(70, 90, dtype, np.int32, seed=11)
    A.data[:] = 1
    AT = sp.csr_array(A.T)
    C = sp.csc_array(A)
    none = np.empty(0, dtype)
    rng = np.random.default_rng(12)
    x0 = rng.uniform(0.2, 2.0, A.shape[1]).astype(dtype)
    x0[::9] = 0
    b = rng.uniform(0.0, 2.0, A.shape[0]).astype(dtype)
    b[::5] = 0
    logr = rng.normal(0, 0.3, A.shape[0]).astype(dtype)
    logr[::8] = -np.inf
    scale = np.full(A.shape[1], 0.3, dtype)
    # a block of rays sharing no cell, for the MART step
    D = sp.csr_array(A, copy=True)
    seen = np.zeros(A.shape[1], bool)
    for i in range(D.shape[0]):
        sl = slice(D.indptr[i], D.indptr[i + 1])
        D.data[sl] = np.where(seen[D.indices[sl]], 0.0, 1.0)
        seen[D.indices[sl]] = True
    D.eliminate_zeros()
    assert np.all(D.data == 1)

    def run(unit: bool):
        w = (lambda M: none) if unit else (lambda M: M.data)
        m = A.shape[0]
        outs = [np.empty(m, dtype) for _ in range(3)]
        K.gather_matvec(A.indptr, A.indices, w(A), x0, outs[0])
        K.scatter_matvec(C.indptr, C.indices, w(C), x0, outs[1], np.empty((K.N_PARTS, m), dtype))
        K.forward_log_ratio(A.indptr, A.indices, w(A), x0, b, outs[2])
        x = x0.copy()
        K.multiplicative_update(AT.indptr, AT.indices, w(AT), logr, scale, x)
        outs.append(x)
        for mu in (1.0, 0.6):
            x = x0.copy()
            K.mart_disjoint_step_serial(D.indptr, D.indices, w(D), b, dtype(mu), x)
            outs.append(x)
        return outs

    for a, c in zip(run(True), run(False), strict=True):
        assert a.tobytes() == c.tobytes()


def test_kernels_take_empty_structures():
    for dtype in DTYPES:
        e = np.zeros(0, dtype)
        K.gather_matvec(np.zeros(1, np.int32), np.zeros(0, np.int32), e, e, e)
        out = np.ones(3, dtype)
        K.gather_matvec(np.zeros(4, np.int32), np.zeros(0, np.int32), e, np.ones(2, dtype), out)
        assert np.all(out == 0)
        buffers = np.empty((K.N_PARTS, 3), dtype)
        out[:] = 1
        K.scatter_matvec(np.zeros(3, np.int64), np.zeros(0, np.int64), e, np.ones(2, dtype),
                         out, buffers)
        assert np.all(out == 0)
        x = np.ones(2, dtype)
        K.multiplicative_update(np.zeros(3, np.int32), np.zeros(0, np.int32), e,
                                np.ones(3, dtype), np.ones(2, dtype), x)
        assert np.all(x == 1)


# --- thread count independence -------------------------------------------------------------


@pytest.mark.skipif(available_cores() < 2, reason="needs two cores")
@pytest.mark.parametrize("dtype", DTYPES)
def test_results_are_bitwise_the_same_on_one_and_two_threads(dtype):
    A = random_matrix(3000, 2500, dtype, np.int32, seed=8, density=0.01)
    AT = sp.csr_array(A.T)
    C = sp.csc_array(A)
    rng = np.random.default_rng(9)
    x0 = rng.uniform(0.2, 2.0, A.shape[1]).astype(dtype)
    b = rng.uniform(0.0, 2.0, A.shape[0]).astype(dtype)
    b[::13] = 0
    scale = np.full(A.shape[1], 0.5, dtype)

    def run(K):
        m = A.shape[0]
        g, s, lr, fl = (np.empty(m, dtype) for _ in range(4))
        K.gather_matvec(A.indptr, A.indices, A.data, x0, g)
        K.scatter_matvec(C.indptr, C.indices, C.data, x0, s, np.empty((K.N_PARTS, m), dtype))
        K.log_ratio(b, g, lr)
        K.forward_log_ratio(A.indptr, A.indices, A.data, x0, b, fl)
        x = x0.copy()
        K.multiplicative_update(AT.indptr, AT.indices, AT.data, lr, scale, x)
        return g, s, lr, fl, x

    with using_threads(1):
        one = run(K)
    with using_threads(2):
        two = run(K)
        serial = run(_SerialTwins())
    for a, c, d in zip(one, two, serial, strict=True):
        assert a.tobytes() == c.tobytes() == d.tobytes()
    with using_threads(2):  # the disjoint MART step, on a block of rays sharing no cell
        D = sp.csr_array(A[:, :], copy=True)
        D.data[:] = 1.0
        seen = np.zeros(A.shape[1], bool)
        for i in range(D.shape[0]):  # keep each cell on its first ray only
            sl = slice(D.indptr[i], D.indptr[i + 1])
            D.data[sl] = np.where(seen[D.indices[sl]], 0.0, 0.8)
            seen[D.indices[sl]] = True
        D.eliminate_zeros()
        steps = []
        for fn in (K.mart_disjoint_step, K.mart_disjoint_step_serial):
            x = x0.copy()
            fn(D.indptr, D.indices, D.data, b, dtype(0.9), x)
            steps.append(x)
    with using_threads(1):
        x = x0.copy()
        K.mart_disjoint_step(D.indptr, D.indices, D.data, b, dtype(0.9), x)
        steps.append(x)
    assert steps[0].tobytes() == steps[1].tobytes() == steps[2].tobytes()


class _SerialTwins:
    """The ``*_serial`` kernels under the parallel kernels' names."""

    def __getattr__(self, name):
        return getattr(K, name + "_serial") if hasattr(K, name + "_serial") else getattr(K, name)
