"""Peak detection, particle matching and lattice ghost counts on constructed cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from tomorecon.metrics.peaks import detect_peaks, match_particles
from tomorecon.metrics.quality import lattice_ghosts

# The 3-point Gaussian fit (ln a - ln c) / (2 (ln a - 2 ln b + ln c)) recovers the
# centre of a sampled isotropic Gaussian exactly (the Gaussian is separable and
# its logarithm a parabola per axis), so with blobs far enough apart that their
# tails do not reach a neighbour's samples the error is floating-point only.
# Measured: at most 1e-14 voxel over 30 random volumes of 18 blobs; 1e-10 voxel
# leaves four orders of headroom and still fails for any real modelling error
# (a parabolic fit on the same samples is off by 1e-2 to 7e-2 voxel).
FIT_TOL_VOXELS = 1e-10
# positions are computed from exact small integers and decimals: rounding only
EXACT_TOL = 1e-12

SHAPE = (40, 36, 32)
VOXEL = 0.37  # mm, deliberately not 1
ORIGIN = np.array([-5.2, 3.1, 12.7])  # mm, deliberately not 0


def gaussian_volume(centres, amplitudes, sigma, shape=SHAPE):
    """Analytic isotropic Gaussians sampled at the voxel indices (centres in index units)."""
    grid = np.indices(shape, dtype=np.float64)
    vol = np.zeros(shape)
    for c, a in zip(centres, amplitudes, strict=True):
        r2 = sum((grid[i] - c[i]) ** 2 for i in range(3))
        vol += a * np.exp(-r2 / (2 * sigma**2))
    return vol


def to_mm(idx):
    """Voxel (i, j, k) centre at origin + (idx + 1/2) voxel_size."""
    return ORIGIN + (np.asarray(idx, float) + 0.5) * VOXEL


# well separated: at least 10 voxels apart and 6 from the faces, sub-voxel offsets
# in every axis including negative ones and ones near +-0.5
CENTRES = np.array([
    [8.30, 7.70, 6.10],
    [20.45, 8.20, 18.90],
    [31.10, 18.60, 8.55],
    [9.00, 26.00, 24.00],
    [21.80, 27.20, 7.40],
    [32.40, 28.35, 23.62],
])


def nearest(found, truth):
    dist, j = cKDTree(found).query(truth)
    return dist, j


@pytest.mark.parametrize("sigma", [0.8, 1.0, 1.3])
def test_gaussian_blobs_found_at_exact_subvoxel_positions(sigma):
    amps = np.array([1.0, 2.0, 0.7, 1.5, 0.9, 1.2])
    vol = gaussian_volume(CENTRES, amps, sigma)
    pos, heights = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.1)
    assert pos.shape == (len(CENTRES), 3) and heights.shape == (len(CENTRES),)
    truth = to_mm(CENTRES)
    _, j = nearest(pos, truth)
    assert sorted(j) == list(range(len(CENTRES)))  # one detection per blob
    np.testing.assert_allclose(pos[j], truth, rtol=0, atol=FIT_TOL_VOXELS * VOXEL)
    # the heights are the sampled values of the peak voxels (nearest voxel of each blob)
    peak_idx = np.rint(CENTRES).astype(int)
    np.testing.assert_allclose(heights[j], vol[tuple(peak_idx.T)], rtol=0, atol=0)


def test_threshold_excludes_faint_blobs():
    amps = np.array([1.0, 0.3, 1.0, 0.3, 1.0, 0.3])
    vol = gaussian_volume(CENTRES, amps, 1.0)
    # a blob's peak sample is at least amp * exp(-3 * 0.5^2 / 2) = 0.69 amp
    pos, heights = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.5)
    assert len(pos) == 3 and np.all(heights > 0.5)
    dist, _ = nearest(pos, to_mm(CENTRES[amps == 1.0]))
    np.testing.assert_allclose(dist, 0.0, rtol=0, atol=FIT_TOL_VOXELS * VOXEL)
    # below the faint level every blob returns
    pos_all, _ = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.1)
    assert len(pos_all) == len(CENTRES)
    # above the brightest sample nothing is left
    pos_none, h_none = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL,
                                    threshold=float(vol.max()))
    assert pos_none.shape == (0, 3) and h_none.shape == (0,)


@pytest.mark.parametrize("value, threshold", [(0.0, 0.0), (0.0, 0.1), (0.4, 0.5), (1.0, 1.0)])
def test_flat_volume_at_or_below_threshold_has_no_peaks(value, threshold):
    vol = np.full((6, 5, 4), value)
    pos, heights = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=threshold)
    assert pos.shape == (0, 3) and heights.shape == (0,)


def test_single_voxel_spike_sits_at_the_voxel_centre():
    # neighbours are zero, so the parabolic fallback applies: delta = 0 on every axis
    vol = np.zeros((7, 7, 7))
    vol[2, 4, 5] = 3.0
    pos, heights = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=1.0)
    np.testing.assert_allclose(pos, [to_mm([2, 4, 5])], rtol=0, atol=EXACT_TOL)
    np.testing.assert_allclose(heights, [3.0], rtol=0, atol=0)


def test_parabolic_fallback_at_the_border():
    # face voxel: the outside neighbour is padded with 0, so axis 0 uses the parabola
    # through (-1, 0), (0, 1), (1, 0.5): delta = (0 - 0.5) / (2 (0 - 2 + 0.5)) = 1/6
    vol = np.zeros((5, 5, 5))
    vol[0, 2, 2] = 1.0
    vol[1, 2, 2] = 0.5
    pos, _ = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.5)
    np.testing.assert_allclose(pos, [to_mm([1 / 6, 2, 2])], rtol=0, atol=EXACT_TOL)


def test_blob_centred_between_two_voxels_is_one_detection():
    centre = np.array([[10.0, 10.0, 10.5]])
    vol = gaussian_volume(centre, [1.0], 1.0, shape=(21, 21, 21))
    pos, _ = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.1)
    assert len(pos) == 1
    # the plateau's first voxel, refined by the Gaussian fit, lands on the true centre
    np.testing.assert_allclose(pos, to_mm(centre), rtol=0, atol=1e-9)
    flat, _ = detect_peaks(np.ones((5, 5, 5)), origin=ORIGIN, voxel_size=VOXEL, threshold=0.5)
    assert len(flat) == 1  # one plateau, one peak


# --- matching -------------------------------------------------------------------------------

TRUTH = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0]])


def test_known_offsets_give_exact_counts_and_errors():
    offsets = np.array([[0.3, 0.4, 0.0], [0.0, 0.0, -0.8], [1.2, 0.0, 0.0]])
    far = np.array([[20.0, 20.0, 20.0]])
    det = np.vstack([TRUTH[:3] + offsets, far])  # TRUTH[3] gets no detection
    m = match_particles(det, TRUTH, radius=1.0)
    assert (m.n_true, m.n_detected, m.n_matched, m.n_ghosts, m.n_missed) == (4, 4, 2, 2, 2)
    # errors in detection order (no heights): the norms of the two offsets within the radius
    np.testing.assert_allclose(m.position_errors, [0.5, 0.8], rtol=0, atol=EXACT_TOL)
    np.testing.assert_allclose(m.ghost_positions, [TRUTH[2] + offsets[2], far[0]],
                               rtol=0, atol=EXACT_TOL)
    np.testing.assert_allclose(m.rms_error, np.sqrt((0.5**2 + 0.8**2) / 2), rtol=0,
                               atol=EXACT_TOL)
    assert m.radius == 1.0
    d = m.to_dict()
    assert d["n_true"] == 4 and d["n_detected"] == 4 and d["n_matched"] == 2
    assert d["n_ghosts"] == 2 and d["n_missed"] == 2 and d["match_radius_mm"] == 1.0
    np.testing.assert_allclose(d["rms_position_error_mm"], m.rms_error, rtol=0, atol=0)


def test_all_matched_when_every_offset_is_within_the_radius():
    rng = np.random.default_rng(3)
    dirs = rng.normal(size=(4, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    lengths = np.array([0.1, 0.5, 0.9, 1.4])
    det = TRUTH + dirs * lengths[:, None]
    m = match_particles(det[::-1], TRUTH, radius=1.5)
    assert (m.n_matched, m.n_ghosts, m.n_missed) == (4, 0, 0)
    assert m.ghost_positions.shape == (0, 3)
    np.testing.assert_allclose(m.position_errors, lengths[::-1], rtol=0, atol=EXACT_TOL)


def test_two_detections_near_one_particle_brighter_wins():
    truth = TRUTH[:1]
    near, farther = [0.2, 0.0, 0.0], [0.0, 0.5, 0.0]
    det = np.array([near, farther])
    # without heights the first in the list chooses first
    m = match_particles(det, truth, radius=1.0)
    # the other detection lies within the radius of the found particle: a split peak, no ghost
    assert (m.n_matched, m.n_ghosts, m.n_split, m.n_missed) == (1, 0, 1, 0)
    np.testing.assert_allclose(m.position_errors, [0.2], rtol=0, atol=EXACT_TOL)
    assert m.ghost_positions.shape == (0, 3)
    # with heights the brighter one wins even though it is farther
    m = match_particles(det, truth, radius=1.0, heights=np.array([1.0, 3.0]))
    assert (m.n_matched, m.n_ghosts, m.n_split, m.n_missed) == (1, 0, 1, 0)
    np.testing.assert_allclose(m.position_errors, [0.5], rtol=0, atol=EXACT_TOL)


def test_ghosts_and_split_peaks_against_brute_force():
    """An unmatched detection is a ghost iff no true particle lies within the radius."""
    rng = np.random.default_rng(5)
    for _ in range(30):
        truth = rng.uniform(0, 10, (rng.integers(0, 25), 3))
        det = np.vstack([truth[: len(truth) // 2] + rng.normal(0, 0.3, (len(truth) // 2, 3)),
                         rng.uniform(0, 10, (rng.integers(0, 25), 3))])
        m = match_particles(det, truth, radius=1.0, heights=rng.uniform(1, 2, len(det)))
        unmatched = det[~m.detected_matched]
        if len(truth):
            dist = np.linalg.norm(unmatched[:, None, :] - truth[None], axis=2).min(axis=1)
        else:
            dist = np.full(len(unmatched), np.inf)
        assert m.n_ghosts == int(np.count_nonzero(dist > 1.0))
        assert m.n_split == int(np.count_nonzero(dist <= 1.0))
        assert m.n_matched + m.n_ghosts + m.n_split == m.n_detected == len(det)
        assert len(m.ghost_positions) == m.n_ghosts


def test_a_taken_particle_passes_the_detection_to_the_next_nearest():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    det = np.array([[0.45, 0.0, 0.0], [0.1, 0.0, 0.0]])
    m = match_particles(det, truth, radius=0.8, heights=np.array([1.0, 2.0]))
    # the bright one takes particle 0; the faint one's nearest is taken, particle 1 is 0.55 away
    assert (m.n_matched, m.n_ghosts, m.n_missed) == (2, 0, 0)
    np.testing.assert_allclose(m.position_errors, [0.1, 0.55], rtol=0, atol=EXACT_TOL)


def test_more_than_eight_candidates_within_the_radius():
    truth = np.c_[np.arange(9) * 0.1, np.zeros(9), np.zeros(9)]
    det = np.zeros((9, 3))
    m = match_particles(det, truth, radius=5.0)
    assert (m.n_matched, m.n_ghosts, m.n_missed) == (9, 0, 0)


def test_empty_inputs():
    m = match_particles(np.zeros((0, 3)), TRUTH, radius=1.0, heights=np.zeros(0))
    assert (m.n_true, m.n_detected, m.n_matched, m.n_ghosts, m.n_missed) == (4, 0, 0, 0, 4)
    assert m.position_errors.size == 0 and m.ghost_positions.shape == (0, 3)
    assert np.isnan(m.rms_error)

    m = match_particles(TRUTH, np.zeros((0, 3)), radius=1.0)
    assert (m.n_true, m.n_detected, m.n_matched, m.n_ghosts, m.n_missed) == (0, 4, 0, 4, 0)
    np.testing.assert_allclose(m.ghost_positions, TRUTH, rtol=0, atol=0)
    assert np.isnan(m.rms_error)

    m = match_particles([], [], radius=1.0)
    assert (m.n_true, m.n_detected, m.n_matched, m.n_ghosts, m.n_missed) == (0, 0, 0, 0, 0)
    assert np.isnan(m.to_dict()["rms_position_error_mm"])


@pytest.mark.parametrize("radius", [0.0, -1.0])
def test_radius_must_be_positive(radius):
    with pytest.raises(ValueError, match="radius"):
        match_particles(TRUTH, TRUTH, radius=radius)


def test_detect_then_match_round_trip():
    vol = gaussian_volume(CENTRES, np.ones(len(CENTRES)), 1.0)
    pos, heights = detect_peaks(vol, origin=ORIGIN, voxel_size=VOXEL, threshold=0.2)
    m = match_particles(pos, to_mm(CENTRES), radius=2 * VOXEL, heights=heights)
    assert (m.n_matched, m.n_ghosts, m.n_missed) == (len(CENTRES), 0, 0)
    np.testing.assert_allclose(m.rms_error, 0.0, rtol=0, atol=FIT_TOL_VOXELS * VOXEL)


# --- lattice ghosts -------------------------------------------------------------------------


def test_lattice_ghosts_known_cells():
    x_true = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0])
    x_rec = np.array([1.0, 0.5, 0.05, 0.1, 0.9, 0.0, 0.25, 1.2])
    g = lattice_ghosts(x_rec, x_true, threshold=0.1)
    # ghosts: empty cells strictly above 0.1 -> 1 (0.5) and 6 (0.25); cell 3 at 0.1 is not
    # missed: occupied cells at or below 0.1 -> 2 (0.05)
    assert (g.n_ghosts, g.n_missed) == (2, 1)
    np.testing.assert_array_equal(g.ghost_cells, [1, 6])
    np.testing.assert_array_equal(g.missed_cells, [2])
    total = 1.0 + 0.5 + 0.05 + 0.1 + 0.9 + 0.25 + 1.2
    np.testing.assert_allclose(g.ghost_intensity, 0.75, rtol=0, atol=EXACT_TOL)
    np.testing.assert_allclose(g.ghost_fraction, 0.75 / total, rtol=0, atol=EXACT_TOL)
    assert g.threshold == 0.1


def test_lattice_ghosts_threshold_moves_cells():
    x_true = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0])
    x_rec = np.array([1.0, 0.5, 0.05, 0.1, 0.9, 0.0, 0.25, 1.2])
    g = lattice_ghosts(x_rec, x_true, threshold=0.3)
    assert (g.n_ghosts, g.n_missed) == (1, 1)
    np.testing.assert_array_equal(g.ghost_cells, [1])
    np.testing.assert_allclose(g.ghost_intensity, 0.5, rtol=0, atol=EXACT_TOL)
    g = lattice_ghosts(x_rec, x_true, threshold=0.0)
    np.testing.assert_array_equal(g.ghost_cells, [1, 3, 6])
    assert g.n_missed == 0


def test_lattice_ghosts_perfect_and_empty():
    x_true = np.array([0.0, 1.3, 0.0, 0.7])
    g = lattice_ghosts(x_true, x_true)
    assert (g.n_ghosts, g.n_missed) == (0, 0)
    np.testing.assert_allclose([g.ghost_intensity, g.ghost_fraction], [0.0, 0.0], rtol=0, atol=0)
    g = lattice_ghosts(np.zeros(4), x_true)
    assert (g.n_ghosts, g.n_missed) == (0, 2) and g.ghost_fraction == 0.0
    np.testing.assert_array_equal(g.missed_cells, [1, 3])


def test_lattice_ghosts_shape_mismatch():
    with pytest.raises(ValueError, match="same shape"):
        lattice_ghosts(np.zeros(3), np.zeros(4))
