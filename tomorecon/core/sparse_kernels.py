"""Compiled sparse kernels of the multiplicative solvers (MART, SMART).

Every kernel works on a compressed sparse structure ``(indptr, indices, data)``
(CSR of a matrix, or CSR of its transpose, i.e. its CSC), in float32 or float64
values with int32 or int64 indices, and writes into arrays the caller owns: no
kernel allocates per call (but :func:`scatter_matvec`'s caller supplies its
buffers). They are compiled by numba on first use for each combination of
types and kept in numba's on-disk cache (``cache=True``), so a later process
loads them instead of compiling again.

Determinism: each parallel loop gives every output element to one thread,
which sums its terms serially in storage order; :func:`scatter_matvec` splits
its columns into :data:`N_PARTS` fixed parts and adds the parts in a fixed
order. Results are therefore bitwise the same for any thread count
(:func:`tomorecon.core.threads.using_threads`).

The kernels trust their structure (as scipy's do): indices in range and
``indptr`` nondecreasing from 0. They index through unsigned integers, which
spares numba's negative-index wrap-around test on every access (it halves the
time of a sparse product).

Every kernel ``name`` has a serial twin ``name_serial``, the same loop body
in a plain ``range`` loop (written out twice: numba's inlining of a shared
body costs up to four times the time): the same results to the bit, without the
cost of a parallel launch, which for small systems (or on a loaded machine,
where waking a second thread can take a scheduler time slice) outweighs the
work. The solvers pick the twin by the number of nonzeros.

Unit weights: ``data`` may be an empty array, meaning that every stored
weight is 1 (a binary lattice matrix); the kernels then skip reading and
multiplying the weights, which saves a quarter of the time of a product, with
the same results to the bit (``1 * v == v``).

Sums are accumulated in the dtype of the values (float32 sums stay float32, as
scipy's and ASTRA's single-precision products do); ``fastmath`` is off, so the
order of the additions is the storage order.

This module imports numba at import time; every other module imports it inside
the function that uses it (``tests/test_architecture.py``).
"""

from __future__ import annotations

import math

from tomorecon.core.threads import prefer_passive_waiting

prefer_passive_waiting()  # before numba starts its thread pool

import numba  # noqa: E402
import numpy as np  # noqa: E402

__all__ = [
    "N_PARTS",
    "forward_log_ratio",
    "forward_log_ratio_serial",
    "gather_matvec",
    "gather_matvec_serial",
    "log_ratio",
    "log_ratio_serial",
    "mart_disjoint_step",
    "mart_disjoint_step_serial",
    "multiplicative_update",
    "multiplicative_update_serial",
    "scatter_matvec",
    "scatter_matvec_serial",
    "scatter_parts",
]

#: Number of column parts of :func:`scatter_matvec`, fixed whatever the thread count.
N_PARTS = 8

_JIT = {"cache": True, "fastmath": False, "nogil": True}
_PAR = {**_JIT, "parallel": True}


@numba.njit(**_PAR)
def gather_matvec(indptr, indices, data, x, out):
    """``out[i] = sum_k data[k] * x[indices[k]]`` for ``k`` in row ``i``.

    ``(indptr, indices, data)`` is a CSR structure with ``len(indptr) - 1 ==
    len(out)`` rows (``data`` empty: unit weights); ``x`` and ``out`` have the
    dtype of the weights. Parallel over rows, each a serial sum in storage order.
    """
    zero = np.zeros(1, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for i in numba.prange(out.shape[0]):
        s = zero
        if unit:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += data[k] * x[np.uintp(indices[k])]
        out[i] = s


@numba.njit(**_JIT)
def gather_matvec_serial(indptr, indices, data, x, out):
    """:func:`gather_matvec` on the calling thread: the same body, the same result."""
    zero = np.zeros(1, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for i in range(out.shape[0]):
        s = zero
        if unit:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += data[k] * x[np.uintp(indices[k])]
        out[i] = s


@numba.njit(**_JIT)
def scatter_parts(indptr, n_parts):
    """Column boundaries of :func:`scatter_matvec`'s parts, shape (n_parts + 1,).

    Contiguous column ranges of about equal numbers of nonzeros; they depend on
    the structure only, never on the thread count.
    """
    n = indptr.shape[0] - 1
    bounds = np.empty(n_parts + 1, dtype=np.int64)
    total = indptr[n]
    bounds[0] = 0
    j = 0
    for p in range(1, n_parts):
        target = (total * p) // n_parts
        while j < n and indptr[j] < target:
            j += 1
        bounds[p] = j
    bounds[n_parts] = n
    return bounds


@numba.njit(**_PAR)
def scatter_matvec(indptr, indices, data, x, out, buffers):
    """``out = A x`` from the column-major structure of A (its CSC).

    ``(indptr, indices, data)`` has one compressed column per cell
    (``len(indptr) - 1 == len(x)``) and row indices into ``out``. The columns
    are split into ``buffers.shape[0]`` (use :data:`N_PARTS`) contiguous parts
    of about equal nonzeros; part ``p`` scatters into ``buffers[p]`` (shape
    ``(n_parts, len(out))``, dtype of ``out``, overwritten), and then ``out[i]
    = sum_p buffers[p, i]`` in the order of the parts. The parts do not depend
    on the thread count, so neither does the result, to the bit.
    """
    n_parts = buffers.shape[0]
    bounds = scatter_parts(indptr, n_parts)
    zero = np.zeros(1, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for p in numba.prange(n_parts):
        buf = buffers[p]
        for i in range(buf.shape[0]):
            buf[i] = zero
        for j in range(bounds[p], bounds[p + 1]):
            xj = x[j]
            if unit:
                for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                    buf[np.uintp(indices[k])] += xj
            else:
                for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                    buf[np.uintp(indices[k])] += data[k] * xj
    for i in numba.prange(out.shape[0]):
        s = buffers[0, i]
        for p in range(1, n_parts):
            s += buffers[p, i]
        out[i] = s


@numba.njit(**_JIT)
def scatter_matvec_serial(indptr, indices, data, x, out, buffers):
    """:func:`scatter_matvec` on the calling thread: the same body, the same result."""
    n_parts = buffers.shape[0]
    bounds = scatter_parts(indptr, n_parts)
    zero = np.zeros(1, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for p in range(n_parts):
        buf = buffers[p]
        for i in range(buf.shape[0]):
            buf[i] = zero
        for j in range(bounds[p], bounds[p + 1]):
            xj = x[j]
            if unit:
                for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                    buf[np.uintp(indices[k])] += xj
            else:
                for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                    buf[np.uintp(indices[k])] += data[k] * xj
    for i in range(out.shape[0]):
        s = buffers[0, i]
        for p in range(1, n_parts):
            s += buffers[p, i]
        out[i] = s


@numba.njit(**_PAR)
def log_ratio(b, p, out):
    """``out[i] = log(b[i] / p[i])``; 0 where ``p[i] <= 0``; -inf where ``b[i] <= 0 < p[i]``.

    A ray that sees nothing (``p <= 0``) changes nothing; a zero measurement on
    a ray that sees something drives its cells to zero. ``out`` may be ``p``.
    """
    zero = np.zeros(1, dtype=out.dtype)[0]
    ninf = np.full(1, -np.inf, dtype=out.dtype)[0]
    for i in numba.prange(out.shape[0]):
        pi = p[i]
        bi = b[i]
        if pi > 0:
            out[i] = math.log(bi / pi) if bi > 0 else ninf
        else:
            out[i] = zero


@numba.njit(**_JIT)
def log_ratio_serial(b, p, out):
    """:func:`log_ratio` on the calling thread: the same body, the same result."""
    zero = np.zeros(1, dtype=out.dtype)[0]
    ninf = np.full(1, -np.inf, dtype=out.dtype)[0]
    for i in range(out.shape[0]):
        pi = p[i]
        bi = b[i]
        if pi > 0:
            out[i] = math.log(bi / pi) if bi > 0 else ninf
        else:
            out[i] = zero


@numba.njit(**_PAR)
def forward_log_ratio(indptr, indices, data, x, b, out):
    """:func:`gather_matvec` and :func:`log_ratio` in one pass: ``out = log(b / (A x))``.

    Bitwise the same as the two kernels one after the other, without the
    intermediate vector.
    """
    zero = np.zeros(1, dtype=out.dtype)[0]
    ninf = np.full(1, -np.inf, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for i in numba.prange(out.shape[0]):
        s = zero
        if unit:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += data[k] * x[np.uintp(indices[k])]
        bi = b[i]
        if s > 0:
            out[i] = math.log(bi / s) if bi > 0 else ninf
        else:
            out[i] = zero


@numba.njit(**_JIT)
def forward_log_ratio_serial(indptr, indices, data, x, b, out):
    """:func:`forward_log_ratio` on the calling thread: the same body, the same result."""
    zero = np.zeros(1, dtype=out.dtype)[0]
    ninf = np.full(1, -np.inf, dtype=out.dtype)[0]
    unit = data.shape[0] == 0
    for i in range(out.shape[0]):
        s = zero
        if unit:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[i]), np.uintp(indptr[i + 1])):
                s += data[k] * x[np.uintp(indices[k])]
        bi = b[i]
        if s > 0:
            out[i] = math.log(bi / s) if bi > 0 else ninf
        else:
            out[i] = zero


@numba.njit(**_PAR)
def multiplicative_update(indptr, indices, data, logr, scale, x):
    """``x[j] *= exp(scale[j] * sum_k data[k] * logr[indices[k]])``, ``k`` in row ``j``.

    ``(indptr, indices, data)`` is the CSR of ``A^T`` (one row per cell, ray
    indices into ``logr``). Explicit zero weights are skipped, so ``0 * -inf``
    never appears; a sum of ``-inf`` (a cell seen by a ray that measured zero)
    sets ``x[j] = 0``; a sum of 0 leaves ``x[j]`` as it is. A cell at 0 stays
    at 0 and is skipped (its rays are not read: most cells of a sparse volume
    reach 0 within a few sweeps, and a multiplicative update keeps them there;
    it also never forms ``0 * inf``). Parallel over cells.
    """
    zero = np.zeros(1, dtype=x.dtype)[0]
    unit = data.shape[0] == 0
    for j in numba.prange(x.shape[0]):
        if x[j] == 0:
            continue  # stays 0, whatever its rays say
        s = zero
        if unit:
            for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                s += logr[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                w = data[k]
                if w != 0:
                    s += w * logr[np.uintp(indices[k])]
        if s == -np.inf:
            x[j] = zero
        elif s != 0:
            x[j] *= math.exp(scale[j] * s)


@numba.njit(**_JIT)
def multiplicative_update_serial(indptr, indices, data, logr, scale, x):
    """:func:`multiplicative_update` on the calling thread: the same body, the same result."""
    zero = np.zeros(1, dtype=x.dtype)[0]
    unit = data.shape[0] == 0
    for j in range(x.shape[0]):
        if x[j] == 0:
            continue  # stays 0, whatever its rays say
        s = zero
        if unit:
            for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                s += logr[np.uintp(indices[k])]
        else:
            for k in range(np.uintp(indptr[j]), np.uintp(indptr[j + 1])):
                w = data[k]
                if w != 0:
                    s += w * logr[np.uintp(indices[k])]
        if s == -np.inf:
            x[j] = zero
        elif s != 0:
            x[j] *= math.exp(scale[j] * s)


@numba.njit(**_PAR)
def mart_disjoint_step(indptr, indices, data, b, mu, x):
    """One MART block whose rays share no cell, in place: ``x_j *= (b_i / (A x)_i)^(mu w_ij)``.

    ``(indptr, indices, data)`` is the block's CSR (one row per ray of the
    block, ``len(b)`` rows); every cell lies on at most one of its rows, which
    the caller guarantees: each ray then reads and writes only its own cells, so
    the rays run in parallel without races, and the result equals the
    sequential one. ``mu`` is a scalar of the dtype of ``x``. A ray with ``(A
    x)_i <= 0`` changes nothing; ``b_i = 0`` on a lit ray sets its cells (of
    nonzero weight) to zero. Where ``mu * w == 1`` the power is a multiplication.
    """
    zero = np.zeros(1, dtype=x.dtype)[0]
    one = zero + 1
    unit = data.shape[0] == 0
    plain = unit and mu == 1
    for i in numba.prange(b.shape[0]):
        lo = np.uintp(indptr[i])
        hi = np.uintp(indptr[i + 1])
        s = zero
        if unit:
            for k in range(lo, hi):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(lo, hi):
                s += data[k] * x[np.uintp(indices[k])]
        if s > 0:
            r = b[i] / s
            if plain:
                for k in range(lo, hi):
                    x[np.uintp(indices[k])] *= r
            else:
                for k in range(lo, hi):
                    e = mu * (one if unit else data[k])
                    j = np.uintp(indices[k])
                    if e == 1:
                        x[j] *= r
                    elif e != 0:
                        x[j] *= r ** e


@numba.njit(**_JIT)
def mart_disjoint_step_serial(indptr, indices, data, b, mu, x):
    """:func:`mart_disjoint_step` on the calling thread: the same body, the same result."""
    zero = np.zeros(1, dtype=x.dtype)[0]
    one = zero + 1
    unit = data.shape[0] == 0
    plain = unit and mu == 1
    for i in range(b.shape[0]):
        lo = np.uintp(indptr[i])
        hi = np.uintp(indptr[i + 1])
        s = zero
        if unit:
            for k in range(lo, hi):
                s += x[np.uintp(indices[k])]
        else:
            for k in range(lo, hi):
                s += data[k] * x[np.uintp(indices[k])]
        if s > 0:
            r = b[i] / s
            if plain:
                for k in range(lo, hi):
                    x[np.uintp(indices[k])] *= r
            else:
                for k in range(lo, hi):
                    e = mu * (one if unit else data[k])
                    j = np.uintp(indices[k])
                    if e == 1:
                        x[j] *= r
                    elif e != 0:
                        x[j] *= r ** e
