"""The depth profile of a volume and its slab SNR (``tomorecon.metrics.depth``).

Oracles: a brute-force loop over voxels for the profile, hand-computed means for
the SNR, and an analytic blurred top-hat (erf edges) for the detected slab.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import erf

from tomorecon.core.errors import TomoreconError
from tomorecon.geometry.volume import VoxelGrid
from tomorecon.metrics import depth_profile, depth_summary, detect_slab, slab_snr

# sums of a few hundred float64 values in a different order than the loop's
SUM_RTOL = 1e-12


def _brute_profile(vol, origin, voxel, axis):
    n = vol.shape[axis]
    means = []
    for k in range(n):
        total, count = 0.0, 0
        for idx in np.ndindex(vol.shape):
            if idx[axis] == k:
                total += float(vol[idx])
                count += 1
        means.append(total / count)
    return origin[axis] + (np.arange(n) + 0.5) * voxel, np.array(means)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_depth_profile_matches_a_brute_force_loop(axis):
    rng = np.random.default_rng(3)
    vol = rng.random((5, 4, 6)).astype(np.float32)
    origin, voxel = np.array([-1.0, 0.5, -0.3]), 0.25
    z, mean = depth_profile(vol, (origin, voxel), axis=axis)
    z_ref, mean_ref = _brute_profile(vol, origin, voxel, axis)
    np.testing.assert_allclose(z, z_ref, rtol=SUM_RTOL)
    np.testing.assert_allclose(mean, mean_ref, rtol=SUM_RTOL)
    # a VoxelGrid says the same as its (origin, voxel_size)
    grid = VoxelGrid(origin, voxel, vol.shape)
    z_g, mean_g = depth_profile(vol, grid, axis=axis)
    np.testing.assert_array_equal(z_g, z)
    np.testing.assert_array_equal(mean_g, mean)


def test_slab_snr_of_a_known_profile():
    z = np.arange(10) + 0.5  # 0.5 .. 9.5
    profile = np.where((z >= 2.5) & (z <= 5.5), 3.0, 1.0)
    profile[0] = 0.0  # outside: 0, 1, 1, 1, 1, 1 -> mean 5/6
    res = slab_snr(z, profile, 2.5, 5.5)  # plane centres on the edges count as inside
    assert (res.n_inside, res.n_outside) == (4, 6)
    np.testing.assert_allclose(res.inside, 3.0, rtol=SUM_RTOL)
    np.testing.assert_allclose(res.outside, 5.0 / 6.0, rtol=SUM_RTOL)
    np.testing.assert_allclose(res.snr, 3.0 / (5.0 / 6.0), rtol=SUM_RTOL)
    d = res.to_dict()
    assert d["z0_mm"] == 2.5 and d["z1_mm"] == 5.5
    # nothing outside but something inside: infinite; no plane outside: undefined
    assert slab_snr(z, np.where(profile == 3.0, 3.0, 0.0), 2.5, 5.5).snr == math.inf
    assert math.isnan(slab_snr(z, profile, 0.0, 10.0).snr)


def test_detect_slab_finds_the_edges_of_a_blurred_top_hat():
    # a sheet [z0, z1] blurred by Gaussian particle images (sigma s) on a ghost floor:
    # its half level between floor and plateau lies on the edges exactly
    z0, z1, s, floor, level = -0.62, 0.91, 0.08, 0.3, 2.0
    z = -2.0 + (np.arange(40) + 0.5) * 0.1
    profile = floor + level * 0.5 * (erf((z - z0) / (s * math.sqrt(2)))
                                     - erf((z - z1) / (s * math.sqrt(2))))
    lo, hi = detect_slab(z, profile)
    # the intermeans threshold sits a little off the exact half level (the planes of the
    # edges fall on either side of it and move both means), and the crossing is
    # interpolated linearly between planes 1.25 s apart: measured 0.02 of a plane off
    edge_atol = 0.05 * 0.1
    np.testing.assert_allclose([lo, hi], [z0, z1], atol=edge_atol)
    # a flat profile has no edge, and a noisy one whose bright planes are not twice as
    # bright as the dark ones shows no sheet: the whole range
    assert detect_slab(z, np.ones_like(z)) == (z[0], z[-1])
    noisy = 1.0 + 0.3 * np.random.default_rng(0).random(z.size)
    assert detect_slab(z, noisy) == (z[0], z[-1])
    assert detect_slab(z, noisy, min_contrast=1.0) != (z[0], z[-1])


def test_depth_summary_declared_and_detected():
    vol = np.zeros((3, 3, 10))
    vol[:, :, 3:7] = 2.0
    vol[:, :, :3] = 0.1
    out = depth_summary(vol, (np.zeros(3), 0.1), slab=(0.3, 0.7))
    assert out["snr"]["slab"] == "declared"
    np.testing.assert_allclose(out["depth_profile"]["z_mm"], (np.arange(10) + 0.5) * 0.1,
                               rtol=SUM_RTOL)
    assert out["snr"]["n_inside"] == 4
    np.testing.assert_allclose(out["snr"]["snr"], 2.0 / (0.3 / 6), rtol=SUM_RTOL)
    found = depth_summary(vol, (np.zeros(3), 0.1))
    assert found["snr"]["slab"] == "detected"
    # half level between 2 and the floor: halfway between the planes at 0.25 and 0.35
    # (and 0.65 and 0.75); the floor below it is 0.1 on one side, 0 on the other
    np.testing.assert_allclose([found["snr"]["z0_mm"], found["snr"]["z1_mm"]],
                               [0.3, 0.7], atol=0.01)


@pytest.mark.parametrize("call, match", [
    (lambda: depth_profile(np.zeros((2, 2)), (np.zeros(3), 0.1)), "3-D"),
    (lambda: depth_profile(np.zeros((2, 2, 2)), (np.zeros(3), 0.1), axis=3), "axis"),
    (lambda: depth_profile(np.zeros((2, 2, 2)), (np.zeros(3), -1.0)), "voxel_size"),
    (lambda: slab_snr([0.0, 1.0], [1.0], 0.0, 1.0), "one value per z"),
    (lambda: slab_snr([0.0, 1.0], [1.0, 2.0], 1.0, 0.0), "z0 <= z1"),
    (lambda: slab_snr([0.0, 1.0], [1.0, 2.0], 0.2, 0.8), "no plane centre"),
    (lambda: detect_slab([1.0, 0.0], [1.0, 2.0]), "increase"),
])
def test_bad_inputs_are_named(call, match):
    with pytest.raises(TomoreconError, match=match):
        call()


def test_a_grid_of_the_wrong_kind_is_a_type_error():
    with pytest.raises(TypeError, match="grid_or_origin_voxel"):
        depth_profile(np.zeros((2, 2, 2)), 0.1)
