"""Tests of the 3D cross-correlation PIV core against analytic displacements."""

from __future__ import annotations

import numpy as np
import pytest

from tomorecon.piv import PIVField, normalized_median_test, piv3d, replace_outliers

N = 48  # volume edge, voxels
N_BLOBS = 4000  # about 70 particles per 16^3 window
SIGMA = 1.0  # particle image standard deviation, voxels (e^-2 diameter 4 voxels)


def render_blobs(positions: np.ndarray, shape=(N, N, N), sigma: float = SIGMA) -> np.ndarray:
    """Sum of unit Gaussian blobs at ``positions`` (n, 3), voxel index coordinates.

    Each blob is evaluated exactly on the voxels within 3 sigma of its centre, so a
    sub-voxel shift is a re-rendering at the shifted position, not an interpolation.
    """
    shape = np.asarray(shape)
    reach = int(np.ceil(3 * sigma))
    offs = np.arange(-reach, reach + 1)
    idx = np.floor(positions).astype(int)[:, None, :] + offs[None, :, None]  # (n, m, 3)
    g = np.exp(-((idx - positions[:, None, :]) ** 2) / (2 * sigma**2))
    g = g * ((idx >= 0) & (idx < shape))
    idx = np.clip(idx, 0, shape - 1)
    weight = g[:, :, None, None, 0] * g[:, None, :, None, 1] * g[:, None, None, :, 2]
    flat = ((idx[:, :, None, None, 0] * shape[1] + idx[:, None, :, None, 1]) * shape[2]
            + idx[:, None, None, :, 2])
    vol = np.bincount(flat.ravel(), weight.ravel(), minlength=int(np.prod(shape)))
    return vol.reshape(tuple(shape))


@pytest.fixture(scope="module")
def blobs() -> np.ndarray:
    # Seeded beyond the volume so that particles enter as well as leave.
    return np.random.default_rng(7).uniform(-4, N + 4, size=(N_BLOBS, 3))


@pytest.fixture(scope="module")
def vol_a(blobs) -> np.ndarray:
    return render_blobs(blobs)


def rotation_pair(blobs):
    """Solid-body rotation about axis 2 through the volume centre, and its analytic field.

    Particles move from x to R x (about the centre c). The displacement assigned to the
    midpoint m of each path is s(m) = 2 tan(theta/2) J (m - c), J the quarter turn in
    the (0, 1) plane (Cayley transform: (R - I)(R + I)^-1 = tan(theta/2) J). The angle
    gives 2 voxels at the outermost window centre, 16 sqrt(2) voxels from the axis.
    """
    c = (N - 1) / 2
    tan_half = 1.0 / (16 * np.sqrt(2))
    theta = 2 * np.arctan(tan_half)
    rot = np.array([[np.cos(theta), -np.sin(theta), 0], [np.sin(theta), np.cos(theta), 0],
                    [0, 0, 1]])
    vol_b = render_blobs((blobs - c) @ rot.T + c)

    def truth(centers):
        p = centers - c
        return 2 * tan_half * np.stack([-p[..., 1], p[..., 0], np.zeros_like(p[..., 0])], -1)

    return vol_b, truth


# ------------------------------------------------------------------------- uniform shifts


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("shift", [2.0, -3.0, 0.3, -1.7])
def test_uniform_shift_recovered_with_sign(blobs, vol_a, axis, shift):
    s = np.zeros(3)
    s[axis] = shift
    vol_b = render_blobs(blobs + s)  # vol_b(p) = vol_a(p - s)

    one = piv3d(vol_a, vol_b, passes=1)
    multi = piv3d(vol_a, vol_b, passes=3)

    # One pass: particle images cut by the window edge bias the peak toward zero shift,
    # by up to about 8 % of the shift here (1.55 for 1.7); 0.2 voxel bounds it for
    # |s| <= 3 at window 16.
    np.testing.assert_allclose(one.displacement.reshape(-1, 3).mean(axis=0), s, atol=0.2)
    # Multi-pass with symmetric deformation: the residual is measured near zero shift,
    # where that bias vanishes; what is left is sub-voxel fit and cubic-spline
    # interpolation error, measured below 0.01 voxel, so 0.05 (the brief's target) holds
    # with margin.
    mean = multi.displacement.reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(mean, s, atol=0.05)
    assert np.sign(mean[axis]) == np.sign(shift)
    assert not multi.outlier.any()
    # Every single vector, not only the mean: the per-vector error (random, from
    # particle noise and the spline sampling at sub-voxel positions) measured 0.04-0.05
    # voxel RMS with a worst of 0.17 over 125 vectors; 0.3 is about 6 RMS.
    assert np.max(np.abs(multi.displacement - s)) < 0.3


def test_integer_window_offset_recovers_integer_shift(blobs, vol_a):
    s = np.array([0.0, -3.0, 0.0])
    vol_b = render_blobs(blobs + s)
    field = piv3d(vol_a, vol_b, passes=2, deform=False)
    # With the window offset equal to the shift both windows hold the same particles,
    # so the residual peak is at zero; 0.02 voxel covers the Gaussian-fit noise.
    np.testing.assert_allclose(field.displacement.reshape(-1, 3).mean(axis=0), s, atol=0.02)


def test_identical_volumes_give_zero(vol_a):
    field = piv3d(vol_a, vol_a, passes=2)
    # Identical windows give a symmetric correlation peak at zero: rounding only. The
    # correlation is computed in float32, whose rounding (about 1e-7 of the peak) leaves
    # the two neighbours of the peak unequal by that much and moves the fit by up to
    # 1.4e-7 voxel (measured); 1e-6 bounds it (it was 1e-9 in float64).
    np.testing.assert_allclose(field.displacement, 0.0, atol=1e-6)
    assert np.all(field.peak_ratio > 1)


# ------------------------------------------------------------------------- smooth field


def test_solid_body_rotation_matches_analytic_field(blobs, vol_a):
    vol_b, truth = rotation_pair(blobs)
    one = piv3d(vol_a, vol_b, passes=1)
    multi = piv3d(vol_a, vol_b, passes=3)
    true = truth(multi.centers)
    assert np.max(np.linalg.norm(true, axis=-1)) == pytest.approx(2.0)  # voxels

    def rms(field):
        return np.sqrt(np.mean(np.sum((field.displacement - true) ** 2, axis=-1)))

    # Measured over three seeds: one pass 0.18-0.20 voxel RMS (gradient broadening and
    # the edge bias), three passes 0.06-0.07. The bounds leave about 1.7x margin.
    assert rms(multi) < 0.12
    assert rms(multi) < 0.6 * rms(one)
    assert not multi.outlier.any()  # a smooth field has no outliers, edges included


# ------------------------------------------------------------------------- outliers


def _grid_field(shape=(8, 8, 8)):
    """Each component a sinusoid along its own axis: u_k = A_k sin(kappa i_k + phi_k)."""
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), axis=-1)
    kappa = 2 * np.pi / 16
    amp = np.array([1.0, -0.5, 0.8])
    phase = np.array([0.3, 1.1, -0.4])
    return amp * np.sin(kappa * idx + phase), amp, kappa, phase, idx


def test_planted_outliers_are_flagged_and_replaced():
    field, _, kappa, _, _ = _grid_field()
    planted = [(2, 2, 2), (5, 3, 4), (3, 6, 2), (5, 5, 6)]  # interior, not adjacent
    noisy = field.copy()
    for n, p in enumerate(planted):
        noisy[p] += np.array([4.0, -3.0, 2.5]) * (-1) ** n
    mask = normalized_median_test(noisy, threshold=2.0, eps=0.1)
    expected = np.zeros(field.shape[:3], dtype=bool)
    for p in planted:
        expected[p] = True
    np.testing.assert_array_equal(mask, expected)

    fixed = replace_outliers(noisy, mask)
    # Oracle: the mean of the 26 neighbours of sin(kappa i + phi) along one axis is
    # (18 cos(kappa) + 8) / 26 times the centre value (18 neighbours are one step off
    # along that axis, 8 are level with it).
    factor = (18 * np.cos(kappa) + 8) / 26
    for p in planted:
        np.testing.assert_allclose(fixed[p], factor * field[p], rtol=1e-12, atol=1e-12)
        assert np.max(np.abs(fixed[p] - field[p])) < 0.06  # 1 - factor = 0.053, amplitude 1
    untouched = ~expected
    np.testing.assert_array_equal(fixed[untouched], noisy[untouched])
    assert not np.shares_memory(fixed, noisy)


def test_edge_vectors_of_linear_field_not_flagged_and_replaced_exactly():
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in (5, 6, 7)], indexing="ij"), axis=-1)
    gradient = np.array([[0.0, -0.7, 0.0], [0.7, 0.0, 0.1], [0.2, 0.0, 0.3]])
    field = idx @ gradient.T + np.array([0.5, -1.0, 2.0])
    assert not normalized_median_test(field, 2.0, 0.1).any()
    corner = field.copy()
    corner[0, 0, 0] += 5.0
    corner[4, 5, 6] -= 5.0
    mask = normalized_median_test(corner, 2.0, 0.1)
    assert mask[0, 0, 0] and mask[4, 5, 6] and mask.sum() == 2
    # Linear extrapolation completes the corner neighbourhood: exact for a linear field.
    np.testing.assert_allclose(replace_outliers(corner, mask), field, atol=1e-12)


def test_replacement_iterates_into_a_block_of_outliers():
    field = np.full((7, 7, 7, 3), 1.25)
    mask = np.zeros((7, 7, 7), dtype=bool)
    mask[2:5, 2:5, 2:5] = True  # the centre has no valid neighbour in the first sweep
    field[mask] = np.nan
    assert np.array_equal(normalized_median_test(field, 2.0, 0.1), mask)
    np.testing.assert_allclose(replace_outliers(field, mask), 1.25, rtol=0, atol=1e-15)


def test_empty_windows_are_flagged_and_filled(blobs, vol_a):
    s = np.array([1.0, 0.0, 0.0])
    vol_b = render_blobs(blobs + s)
    a = vol_a.copy()
    b = vol_b.copy()
    a[:, :, :16] = 0.0  # the first layer of windows along axis 2 is empty in both
    b[:, :, :16] = 0.0
    first = piv3d(a, b, passes=1)
    assert first.outlier[:, :, 0].all() and first.replaced[:, :, 0].all()
    assert np.all(first.peak_ratio[:, :, 0] == 0)  # exactly empty windows
    # After deformation the cubic-spline prefilter leaks a faint ripple into the empty
    # region, so those windows hold noise rather than nothing; they are still flagged.
    field = piv3d(a, b, passes=2)
    assert field.outlier[:, :, 0].all() and field.replaced[:, :, 0].all()
    assert np.all(np.isfinite(field.displacement))
    np.testing.assert_allclose(field.displacement[:, :, 2:].reshape(-1, 3).mean(0), s,
                               atol=0.05)


# ------------------------------------------------------------------------- chunking, API


@pytest.mark.parametrize("deform", [True, False])
def test_chunked_equals_unchunked(blobs, vol_a, deform):
    vol_b, _ = rotation_pair(blobs)
    whole = piv3d(vol_a, vol_b, passes=2, deform=deform)
    calls = []
    from tomorecon.core import progress
    from tomorecon.piv.correlation import _batch_bytes

    # a budget of what 7 window pairs of 16^3 take: batches of at most 7 windows
    budget = _batch_bytes(7, 16, gathered=not deform)
    rec = progress.RecordingListener()
    with progress.listening(rec):
        parts = piv3d(vol_a, vol_b, passes=2, deform=deform, memory_budget=budget,
                      progress=lambda done, total: calls.append((done, total)))
    for name in ("centers", "displacement", "peak_ratio", "outlier", "replaced"):
        np.testing.assert_array_equal(getattr(parts, name), getattr(whole, name))
    n = whole.peak_ratio.size
    assert calls[-1] == (2 * n, 2 * n)
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    n_batches = next(total for kind, name, _, total in rec.events
                     if kind == "start" and name == "PIV pass 1/2")
    assert len(calls) == 2 * n_batches and n_batches >= -(-n // 7)


def test_grid_and_result_fields(vol_a):
    field = piv3d(vol_a, vol_a, window=16, overlap=0.5, passes=1)
    assert isinstance(field, PIVField)
    assert field.shape == (5, 5, 5)  # (48 - 16) / 8 + 1 windows per axis
    # Window k covers voxels 8k .. 8k + 15, centre 8k + 7.5.
    np.testing.assert_array_equal(field.centers[:, 0, 0, 0], 8 * np.arange(5) + 7.5)
    np.testing.assert_array_equal(field.centers[0, :, 0, 1], 8 * np.arange(5) + 7.5)
    assert (field.window, field.overlap, field.passes) == (16, 0.5, 1)
    assert field.outlier.dtype == bool and field.replaced.dtype == bool
    with pytest.raises(ValueError):
        field.displacement[0, 0, 0, 0] = 1.0  # read-only
    odd = piv3d(vol_a[:45], vol_a[:45], window=12, overlap=0.25, passes=1)
    # step 9: (45 - 12) // 9 + 1 = 4 windows, 6 voxels spare, 3 on each side.
    np.testing.assert_array_equal(odd.centers[:, 0, 0, 0], 3 + 9 * np.arange(4) + 5.5)


def test_to_world_and_flat():
    centers = np.stack(np.meshgrid(*[np.arange(2) * 8 + 7.5] * 3, indexing="ij"), axis=-1)
    disp = np.zeros_like(centers)
    disp[..., 1] = 2.0
    field = PIVField(centers=centers, displacement=disp, peak_ratio=np.full((2, 2, 2), 3.0),
                     outlier=np.zeros((2, 2, 2), bool), replaced=np.zeros((2, 2, 2), bool),
                     window=16, overlap=0.5, passes=1)
    pos, vel = field.to_world(origin=[-10.0, 0.0, 5.0], voxel_size=0.1, dt=1e-3)
    # Voxel index i sits at origin + (i + 1/2) * voxel_size: 7.5 -> origin + 0.8 mm.
    np.testing.assert_allclose(pos[0], [-9.2, 0.8, 5.8])
    np.testing.assert_allclose(vel, np.tile([0.0, 200.0, 0.0], (8, 1)))  # 0.2 mm / 1 ms
    pos2, _ = field.to_world([0, 0, 0], [0.1, 0.2, 0.3], 1.0)
    np.testing.assert_allclose(pos2[-1], [1.6, 3.2, 4.8])
    rows = field.flat()
    assert rows.shape == (8, len(PIVField.columns)) == (8, 9)
    np.testing.assert_array_equal(rows[:, 4], 2.0)
    with pytest.raises(ValueError, match="dt"):
        field.to_world([0, 0, 0], 0.1, 0.0)
    with pytest.raises(ValueError, match="voxel_size"):
        field.to_world([0, 0, 0], -0.1, 1.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"window": 64}, "window"),
        ({"window": 2}, "window"),
        ({"window": 16.0}, "window"),
        ({"overlap": 1.0}, "overlap"),
        ({"overlap": -0.1}, "overlap"),
        ({"passes": 0}, "passes"),
        ({"median_threshold": 0.0}, "median_threshold"),
        ({"median_eps": -1.0}, "median_eps"),
        ({"max_windows_per_chunk": 0}, "max_windows_per_chunk"),
        ({"memory_budget": 0}, "memory_budget"),
        ({"memory_budget": 1000}, "memory_budget"),
        ({"progress": 3}, "progress"),
    ],
)
def test_bad_parameters_raise_naming_them(kwargs, name):
    vol = np.zeros((32, 32, 32))
    with pytest.raises(ValueError, match=name):
        piv3d(vol, vol, **kwargs)


def test_bad_volumes_raise():
    with pytest.raises(ValueError, match="vol_b"):
        piv3d(np.zeros((32, 32, 32)), np.zeros((32, 32, 31)))
    with pytest.raises(ValueError, match="vol_a"):
        piv3d(np.zeros((32, 32)), np.zeros((32, 32)))
    bad = np.zeros((32, 32, 32))
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="vol_b"):
        piv3d(np.zeros((32, 32, 32)), bad)
    with pytest.raises(ValueError, match="field"):
        normalized_median_test(np.zeros((4, 4, 4, 2)))
    with pytest.raises(ValueError, match="threshold"):
        normalized_median_test(np.zeros((4, 4, 4, 3)), threshold=-1.0)
    with pytest.raises(ValueError, match="mask"):
        replace_outliers(np.zeros((4, 4, 4, 3)), np.zeros((4, 4, 3), bool))


def test_inputs_not_modified(blobs, vol_a):
    vol_b = render_blobs(blobs + np.array([0.5, 0, 0]))
    a0, b0 = vol_a.copy(), vol_b.copy()
    piv3d(vol_a, vol_b, passes=2, deform=True)
    np.testing.assert_array_equal(vol_a, a0)
    np.testing.assert_array_equal(vol_b, b0)


def test_trilinear_deformation_also_converges(blobs, vol_a):
    """The faster trilinear resampling: still far better than one pass on a sub-voxel shift."""
    shift = np.array([0.0, -1.7, 0.0])
    vol_b = render_blobs(blobs + shift)
    one = piv3d(vol_a, vol_b, window=16, passes=1)
    lin = piv3d(vol_a, vol_b, window=16, passes=3, interpolation="linear")
    err_one = np.abs(one.displacement.reshape(-1, 3).mean(axis=0) - shift).max()
    err_lin = np.abs(lin.displacement.reshape(-1, 3).mean(axis=0) - shift).max()
    # trilinear sampling smooths the particle images a little; 0.1 voxel bounds what
    # was measured on this volume (about 0.05), below the single-pass bias
    assert err_lin < 0.1 and err_lin < err_one
    with pytest.raises(ValueError, match="interpolation"):
        piv3d(vol_a, vol_b, window=16, interpolation="quintic")
