"""The PIV's batches: a memory budget that bounds the work without changing the result,
single-precision accuracy at the lab configuration, progress, and the memory estimate."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from test_piv import render_blobs, rotation_pair

from tomorecon.core import progress
from tomorecon.core.errors import TomoreconError
from tomorecon.core.threads import available_cores, using_threads
from tomorecon.piv import piv3d, piv_memory
from tomorecon.piv.correlation import _batch_bytes

FIELDS = ("centers", "displacement", "peak_ratio", "outlier", "replaced")


@pytest.fixture(scope="module")
def rotation():
    blobs = np.random.default_rng(7).uniform(-4, 52, size=(4000, 3))
    vol_b, _ = rotation_pair(blobs)
    return render_blobs(blobs).astype(np.float32), vol_b.astype(np.float32)


def batches(events, name):
    """The total of the task called ``name``, and the units it ended with."""
    ends = [(total, done) for kind, n, done, total in events if kind == "finish" and n == name]
    assert len(ends) == 1, (name, ends)
    return ends[0]


# ------------------------------------------------------------------------- invariance


@pytest.mark.parametrize("deform", [True, False])
def test_budget_and_threads_leave_every_bit_of_the_field_unchanged(rotation, deform):
    """One batch against 50 or more (and one deformation block against 48 or more), 1
    thread against 2 (batches in flight at once, and blocks): bitwise identical fields.

    Bitwise, not to float32 rounding, because nothing a window's numbers depend on is
    shared with other windows: its gather, mean, norm, FFT (pocketfft transforms each
    window's lines alike whichever thread takes them and however many windows the
    call holds) and peak search see only its own contiguous row, and each deformed
    voxel is sampled on its own. A reduction across windows (a batch-wide scale, say)
    would break it; this test is what would notice.
    """
    a, b = rotation
    runs = {}
    threads = (1, 2) if available_cores() >= 2 else (1,)
    small = _batch_bytes(4, 16, not deform)  # what 4 window pairs of 16^3 take
    for n_threads in threads:
        for budget in (1 << 30, small):  # the 125 windows (5 x 5 x 5) in 1 batch, or many
            rec = progress.RecordingListener()
            with using_threads(n_threads), progress.listening(rec):
                runs[n_threads, budget] = piv3d(a, b, passes=2, deform=deform,
                                                memory_budget=budget)
            total, done = batches(rec.events, "PIV pass 2/2")
            assert done == total
            if budget > small:
                assert total == 1
            else:  # batches of 4 and 1 windows per grid row of 5, or smaller
                assert total >= 50
            if deform:  # 71.5 bytes a voxel: at most a plane of 48 x 48 a block when small
                total, _ = batches(rec.events, "PIV pass 2/2: deformation")
                if budget > small:  # one block, or two per thread
                    assert total == (1 if n_threads == 1 else 4)
                else:
                    assert total >= 48
    reference = runs[1, 1 << 30]
    for key, run in runs.items():
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(run, name), getattr(reference, name),
                                          err_msg=f"{name} at {key}")


def test_deprecated_window_count_still_bounds_batches(rotation):
    a, b = rotation
    whole = piv3d(a, b, passes=1)
    with pytest.warns(DeprecationWarning, match="memory_budget"):
        parts = piv3d(a, b, passes=1, max_windows_per_chunk=7)
    np.testing.assert_array_equal(parts.displacement, whole.displacement)


# ------------------------------------------------------------------------- accuracy

SHAPE = (64, 96, 96)


def vortex(p: np.ndarray) -> np.ndarray:
    """A Lamb-Oseen vortex about axis 0 through the volume centre (core radius 20
    voxels, at most 2.46 voxels at the window centres) plus a slight axial wave."""
    c = (np.array(SHAPE) - 1) / 2
    d = p - c
    r2 = d[..., 1] ** 2 + d[..., 2] ** 2
    rc = 20.0
    g = 2.2 / 0.638 * 1.12 * rc
    f = g * -np.expm1(-r2 / rc**2) / np.maximum(r2, 1e-12)
    f = np.where(r2 > 1e-12, f, g / rc**2)
    return np.stack([0.1 * np.sin(2 * np.pi * p[..., 0] / 64), -d[..., 2] * f, d[..., 1] * f],
                    axis=-1)


def displaced(x: np.ndarray, field) -> np.ndarray:
    """End points with x_b - x_a = field((x_a + x_b) / 2), the midpoint convention."""
    end = x + field(x)
    for _ in range(30):
        end = x + field(0.5 * (x + end))
    return end


def test_lab_windows_recover_a_vortex_and_a_shift_as_the_float64_code_did():
    """Windows of 32^3 at 75 % overlap (the lab configuration), float32 volumes.

    The float64 implementation this one replaced gave, on this very pair, vortex RMS
    0.08854 voxel and uniform-shift RMS 0.02422 voxel (bias 0.0055); the float32 one
    gives the same to five digits, and no vector of it differs from the float64 one
    by more than 7e-7 voxel. The bounds leave 2 % for other CPUs' FFT rounding.
    """
    rng = np.random.default_rng(1)
    n = int(0.02 * np.prod(np.array(SHAPE) + 8))  # 0.02 particles per voxel
    blobs = rng.uniform(-4, np.array(SHAPE) + 4, size=(n, 3))
    a = render_blobs(blobs, SHAPE).astype(np.float32)

    b = render_blobs(displaced(blobs, vortex), SHAPE).astype(np.float32)
    field = piv3d(a, b, window=32, overlap=0.75, passes=3)
    assert field.shape == (5, 9, 9) and not field.outlier.any()
    true = vortex(field.centers)
    rms = np.sqrt(np.mean(np.sum((field.displacement - true) ** 2, axis=-1)))
    assert rms < 1.02 * 0.08854

    shift = np.array([1.3, -2.2, 0.6])
    field = piv3d(a, render_blobs(blobs + shift, SHAPE).astype(np.float32), window=32,
                  overlap=0.75, passes=3)
    err = field.displacement - shift
    assert np.sqrt(np.mean(np.sum(err**2, axis=-1))) < 1.02 * 0.02422
    assert np.max(np.abs(err.reshape(-1, 3).mean(axis=0))) < 0.0056 + 0.001


def test_float32_range_and_constant_windows(rotation):
    """Intensities of 1e30 or 1e-30 give the field of intensities near 1 (the spectra are
    rescaled before their products), and constant windows count as empty."""
    a, b = rotation
    ref = piv3d(a, b, passes=1)
    for scale in (1e30, 1e-30):
        field = piv3d(a * np.float32(scale), b * np.float32(scale), passes=1)
        # float32 rounding of the scaled values: measured 3e-7 voxel
        np.testing.assert_allclose(field.displacement, ref.displacement, atol=1e-5)
        np.testing.assert_allclose(field.peak_ratio, ref.peak_ratio, rtol=1e-5)
    a, b = a.copy(), b.copy()
    a[:, :, :16] = b[:, :, :16] = 5.0  # the first layer of windows along axis 2
    field = piv3d(a, b, passes=1)
    assert field.outlier[:, :, 0].all() and np.all(field.peak_ratio[:, :, 0] == 0)
    assert not field.outlier[:, :, 2:].any()


# ------------------------------------------------------------------------- progress


def test_every_pass_reports_its_batches(rotation):
    a, b = rotation
    rec = progress.RecordingListener()
    with using_threads(1), progress.listening(rec):  # one batch at a time
        piv3d(a, b, passes=3, memory_budget=_batch_bytes(25, 16))  # a grid plane a batch
    assert rec.names() == ["PIV pass 1/3", "PIV pass 2/3", "PIV pass 2/3: deformation",
                           "PIV pass 3/3", "PIV pass 3/3: deformation"]
    for k in (1, 2, 3):
        assert batches(rec.events, f"PIV pass {k}/3") == (5, 5)
    updates = [done for kind, name, done, _ in rec.events
               if kind == "update" and name == "PIV pass 1/3"]
    assert updates == [1, 2, 3, 4, 5]
    tasks = [(kind, name) for kind, name, _, _ in rec.events if kind != "update"]
    # the deformation is a step of its pass: it starts and ends inside it
    assert tasks.index(("start", "PIV pass 2/3")) < tasks.index(
        ("finish", "PIV pass 2/3: deformation")) < tasks.index(("finish", "PIV pass 2/3"))


# ------------------------------------------------------------------------- memory


def measured_peak(f) -> float:
    f()  # warm the caches (FFT plans) up
    tracemalloc.start()
    try:
        f()
        return float(tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(("shape", "window", "overlap", "dtype", "budget"), [
    ((40, 48, 56), 16, 0.5, np.float64, 1 << 30),
    ((64, 80, 96), 32, 0.75, np.float32, 4 << 20),
])
@pytest.mark.parametrize(("passes", "deform"), [(1, True), (2, True), (2, False)])
def test_memory_estimate_bounds_the_traced_peak_within_2x(shape, window, overlap, dtype,
                                                           budget, passes, deform):
    rng = np.random.default_rng(0)
    a = (rng.random(shape) ** 8).astype(dtype)
    b = np.roll(a, 1, axis=0)
    peak = measured_peak(lambda: piv3d(a, b, window=window, overlap=overlap, passes=passes,
                                       deform=deform, memory_budget=budget))
    estimate = piv_memory(shape, window, overlap, passes, deform, memory_budget=budget,
                          dtype=dtype)
    # measured 1.02 to 1.6 times the peak (32^3 to 64 x 80 x 96 voxels, windows 4 to 32,
    # budgets 4 MiB and 1 GiB)
    assert peak <= estimate <= 2 * peak, (estimate, peak)


def test_lab_estimate_fits_the_machine():
    """160 x 1000 x 1000 float32 voxels, windows 32^3 at 75 %: about 2.8 GiB beyond the
    volumes (deformed copies and spline coefficients 2.4 GiB, grid work and fields);
    benchmarks/bench_piv_openpiv.py measured 2.74 GB (2.55 GiB) of resident memory
    above the loaded volumes."""
    est = piv_memory((160, 1000, 1000), 32, 0.75, 3, True, dtype=np.float32)
    assert 2.5 * 2**30 < est < 5 * 2**30


# ------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("budget", [0, -5, 1.5e9, "lots", "0G", True, 100_000])
def test_bad_budget_raises_naming_it(budget):
    vol = np.zeros((32, 32, 32), np.float32)
    with pytest.raises(TomoreconError, match="memory_budget"):
        piv3d(vol, vol, memory_budget=budget)


def test_budget_as_a_size(rotation):
    a, b = rotation
    np.testing.assert_array_equal(piv3d(a, b, passes=1, memory_budget="1M").displacement,
                                  piv3d(a, b, passes=1).displacement)


def test_max_memory_refusal_counts_the_float32_work():
    a = np.zeros((64, 64, 64), np.float32)
    est = piv_memory(a.shape, 16, 0.5, 3, True, dtype=np.float32)
    with pytest.raises(TomoreconError, match=r"PIV of 64 x 64 x 64 voxels .* needs about"):
        piv3d(a, a, max_memory=int(est) - 1)
    piv3d(a, a, passes=1, max_memory=int(est))  # at the estimate: accepted
