"""tomorecon.preprocess.chain: each step against a plain numpy / scipy oracle written out here."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import scipy.ndimage as ndi

from tomorecon.core import progress
from tomorecon.core.errors import TomoreconError
from tomorecon.core.progress import RecordingListener
from tomorecon.preprocess import (
    FittedPreprocess,
    PreprocessConfig,
    parse_subtract_minimum,
    preprocess,
    sliding_window,
)

SHAPE = (16, 12)  # (height, width)
N_FRAMES = 7
#: float32 counts up to ~5000 carry a rounding of 5000 * 2**-24 ~ 3e-4 per operation; a
#: few operations (subtractions, a filter's sums) stay well inside this absolute tolerance.
F32_ATOL = 2e-3
#: Relative agreement of float32 images against float64 oracles (float32's 2**-24 ~ 6e-8,
#: times the handful of terms a filter sums).
F32_RTOL = 1e-6


class MemorySource:
    """A FrameSource over arrays held in memory, counting its reads."""

    def __init__(self, stack: np.ndarray, frames: tuple[int, ...] | None = None,
                 names: tuple[str, ...] = ("cam0", "cam1")):
        # stack: (n_frames, n_cameras, height, width)
        self.stack = np.asarray(stack, dtype=np.float32)
        self._frames = tuple(range(self.stack.shape[0])) if frames is None else frames
        self._names = names
        self.reads: list[int] = []

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]:
        return tuple(self.stack.shape[2:] for _ in self._names)

    @property
    def frames(self) -> tuple[int, ...]:
        return self._frames

    @property
    def bit_depth(self) -> int:
        return 16

    def read(self, frame: int) -> list[np.ndarray]:
        self.reads.append(frame)
        i = self._frames.index(frame)
        return [self.stack[i, c].copy() for c in range(len(self._names))]

    def describe(self) -> dict:
        return {"kind": "memory", "frames": len(self._frames)}


def make_stack(seed: int = 3, gain: tuple[float, float] = (1.0, 1.7)) -> np.ndarray:
    """7 frames of 2 cameras: a fixed background ramp, noise, a few bright particles."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:SHAPE[0], 0:SHAPE[1]]
    out = np.empty((N_FRAMES, 2, *SHAPE))
    for c in range(2):
        background = 100.0 + 20.0 * c + 3.0 * xx + 2.0 * yy
        for f in range(N_FRAMES):
            img = background + rng.integers(0, 30, SHAPE)
            for _ in range(6):
                y, x = rng.integers(0, SHAPE[0]), rng.integers(0, SHAPE[1])
                img[y, x] += rng.integers(300, 3000)
            out[f, c] = gain[c] * img
    return np.round(out).astype(np.float32)


@pytest.fixture
def stack() -> np.ndarray:
    return make_stack()


@pytest.fixture
def source(stack) -> MemorySource:
    return MemorySource(stack)


def window_by_loop(n: int, i: int, size: int) -> list[int]:
    """Positions of the sliding window, the rule written out: centred, shifted inside."""
    if n <= size:
        return list(range(n))
    start = i - size // 2
    if start < 0:
        start = 0
    if start + size > n:
        start = n - size
    return list(range(start, start + size))


# --- step 2: the minimum in time --------------------------------------------------------


def test_series_minimum_is_the_per_pixel_minimum_subtracted_and_clipped(source, stack):
    fitted = PreprocessConfig(subtract_minimum="series").fit(source)
    assert fitted.fitted_frames == tuple(range(N_FRAMES))
    for c in range(2):
        np.testing.assert_array_equal(fitted.series_minimum[c], np.min(stack[:, c], axis=0))
        assert fitted.series_minimum[c].dtype == np.float32
    for f in (0, 3, 6):
        out = fitted.apply(source, f)
        for c in range(2):
            expected = np.maximum(stack[f, c].astype(np.float64) - stack[:, c].min(axis=0), 0)
            np.testing.assert_allclose(out[c], expected, rtol=0, atol=F32_ATOL)
            assert out[c].dtype == np.float32 and out[c].min() >= 0


def test_series_minimum_over_given_frames_and_after_the_offset(source, stack):
    fitted = PreprocessConfig(offset=110.0, subtract_minimum="series").fit(source, [5, 1, 3])
    assert fitted.fitted_frames == (1, 3, 5)
    minimum = stack[[1, 3, 5]].min(axis=0).astype(np.float64)
    out = fitted.apply(source, 0)  # a frame not fitted is preprocessed as well
    for c in range(2):
        raw = stack[0, c].astype(np.float64)
        expected = np.maximum(np.maximum(raw - 110, 0) - np.maximum(minimum[c] - 110, 0), 0)
        np.testing.assert_allclose(out[c], expected, rtol=0, atol=F32_ATOL)


def test_sliding_window_rule_by_hand():
    frames = tuple(range(7))
    assert sliding_window(frames, 0, 3) == (0, 1, 2)
    assert sliding_window(frames, 1, 3) == (0, 1, 2)
    assert sliding_window(frames, 3, 3) == (2, 3, 4)
    assert sliding_window(frames, 6, 3) == (4, 5, 6)
    assert sliding_window(frames, 0, 4) == (0, 1, 2, 3)
    assert sliding_window(frames, 3, 4) == (1, 2, 3, 4)  # f - N//2 .. f - N//2 + N - 1
    assert sliding_window(frames, 6, 4) == (3, 4, 5, 6)
    assert sliding_window(frames, 2, 9) == frames  # fewer frames than the window: all
    # positions, not numbers: gaps in the numbering still give N frames
    assert sliding_window((10, 20, 30, 40), 40, 3) == (20, 30, 40)
    with pytest.raises(TomoreconError, match="frame 5 is not one of"):
        sliding_window((10, 20), 5, 2)


@pytest.mark.parametrize("window", [2, 3, 4, 7, 9])
def test_sliding_minimum_equals_a_brute_force_loop(source, stack, window):
    fitted = PreprocessConfig(subtract_minimum="sliding", minimum_window=window).fit(source)
    for i in range(N_FRAMES):  # every frame, both ends included
        positions = window_by_loop(N_FRAMES, i, window)
        out = fitted.apply(source, i)
        for c in range(2):
            low = stack[positions[0], c].astype(np.float64).copy()
            for p in positions[1:]:
                for y in range(SHAPE[0]):
                    for x in range(SHAPE[1]):
                        low[y, x] = min(low[y, x], float(stack[p, c, y, x]))
            expected = np.maximum(stack[i, c].astype(np.float64) - low, 0)
            np.testing.assert_allclose(out[c], expected, rtol=0, atol=F32_ATOL)


def test_apply_reads_the_window_and_equals_apply_images_by_hand(source):
    fitted = PreprocessConfig(offset=5.0, subtract_minimum="sliding", minimum_window=3,
                              smooth=0.7, threshold=2.0).fit(source)
    assert source.reads == []
    out = fitted.apply(source, 6)
    assert sorted(source.reads) == [4, 5, 6]  # N reads
    images = source.read(6)
    neighbours = [source.read(f) for f in sliding_window(source.frames, 6, 3)]
    by_hand = fitted.apply_images(images, neighbours)
    for a, b in zip(out, by_hand, strict=True):
        np.testing.assert_array_equal(a, b)


# --- step 3: local background -----------------------------------------------------------


def test_local_background_is_the_smoothed_local_minimum(source, stack):
    fitted = PreprocessConfig(local_background=5).fit(source)
    out = fitted.apply(source, 2)
    for c in range(2):
        img = stack[2, c].astype(np.float64)
        background = ndi.uniform_filter(ndi.minimum_filter(img, 5), 5)
        np.testing.assert_allclose(out[c], np.maximum(img - background, 0), rtol=0,
                                   atol=F32_ATOL)


def test_local_background_removes_a_constant_image():
    flat = np.full((1, 2, *SHAPE), 250.0)
    out = PreprocessConfig(local_background=3).fit(MemorySource(flat)).apply(
        MemorySource(flat), 0)
    for img in out:
        np.testing.assert_array_equal(img, 0.0)


# --- step 4: camera normalisation --------------------------------------------------------


def positive_mean(images: list[np.ndarray]) -> float:
    values = np.concatenate([img[img > 0].astype(np.float64) for img in images])
    return float(values.mean())


def test_normalised_cameras_have_equal_means_and_the_oracle_factors(source, stack):
    cfg = PreprocessConfig(subtract_minimum="series", local_background=3, normalise="cameras")
    fitted = cfg.fit(source)
    # oracle: steps 1-3 written out, then the mean over positive pixels per camera. The
    # images stay float32 as the chain's do: "positive" is decided at the zero boundary,
    # where a float64 filter leaves residues of 1e-16 that float32 rounds to exact zeros
    # (and so counts other pixels); the means themselves are summed in float64.
    minimum = stack.min(axis=0)
    means = []
    for c in range(2):
        imgs = []
        for f in range(N_FRAMES):
            img = np.maximum(stack[f, c] - minimum[c], np.float32(0))
            imgs.append(np.maximum(img - ndi.uniform_filter(ndi.minimum_filter(img, 3), 3),
                                   np.float32(0)))
        means.append(positive_mean(imgs))
    expected = np.mean(means) / np.array(means)
    np.testing.assert_allclose(fitted.camera_scale, expected, rtol=1e-12)  # float64 sums
    after = [fitted.apply(source, f) for f in source.frames]
    cam_means = [positive_mean([a[c] for a in after]) for c in range(2)]
    np.testing.assert_allclose(cam_means[0], cam_means[1], rtol=F32_RTOL)


def test_a_camera_with_doubled_gain_gets_half_the_factor():
    stack = make_stack(seed=8, gain=(1.0, 1.0))
    stack[:, 1] = 2.0 * stack[:, 0]  # the same particles seen by a camera twice as sensitive
    fitted = PreprocessConfig(normalise="cameras").fit(MemorySource(stack))
    # doubling is exact in binary floating point, so the means are exactly 2:1; what is
    # left is the rounding of one division
    np.testing.assert_allclose(fitted.camera_scale[1] / fitted.camera_scale[0], 0.5,
                               rtol=1e-12)
    # means m and 2 m: the mean of means is 1.5 m
    np.testing.assert_allclose(fitted.camera_scale, [1.5, 0.75], rtol=1e-12)


def test_normalisation_samples_max_frames_evenly_and_the_minimum_takes_all(source):
    rec = RecordingListener()
    with progress.listening(rec):
        fitted = PreprocessConfig(subtract_minimum="series", normalise="cameras").fit(
            source, max_frames=3, progress_name="stats")
    assert source.reads == [0, 1, 2, 3, 4, 5, 6, 0, 3, 6]  # all for the minimum, 3 sampled
    assert rec.names() == ["stats"]
    assert rec.events[0] == ("start", "stats", 0.0, 10)
    assert rec.events[-1] == ("finish", "stats", 10.0, 10)
    assert fitted.fitted_frames == tuple(range(N_FRAMES))
    assert fitted.normalisation_frames == (0, 3, 6)
    assert fitted.provenance()["normalisation_frames"] == [0, 6, 3]


def test_normalisation_with_a_sliding_minimum_reads_each_frame_once(source):
    fitted = PreprocessConfig(subtract_minimum="sliding", minimum_window=3,
                              normalise="cameras").fit(source, [0, 1, 5])
    assert source.reads == [0, 1, 2, 4, 5, 6]  # the windows of 0, 1 and 5
    # the factors equal those measured on apply_images' output by hand
    means = []
    for c in range(2):
        imgs = []
        for f in (0, 1, 5):
            window = sliding_window(source.frames, f, 3)
            raw = source.stack
            imgs.append(np.maximum(raw[f, c].astype(np.float64) - raw[list(window), c].min(0), 0))
        means.append(positive_mean(imgs))
    np.testing.assert_allclose(fitted.camera_scale, np.mean(means) / np.array(means),
                               rtol=1e-6)  # float32 chain against a float64 oracle


def test_normalising_a_dark_camera_is_refused(stack):
    stack = stack.copy()
    stack[:, 1] = 7.0
    with pytest.raises(TomoreconError, match=r"normalise: camera.*cam1"):
        PreprocessConfig(subtract_minimum="series", normalise="cameras").fit(
            MemorySource(stack))


# --- steps 5 and 6, and their order ------------------------------------------------------


def test_smoothing_equals_scipy_gaussian_filter(source, stack):
    out = PreprocessConfig(smooth=0.7).fit(source).apply(source, 4)
    for c in range(2):
        expected = ndi.gaussian_filter(stack[4, c].astype(np.float64), 0.7, mode="nearest",
                                       truncate=4.0)
        np.testing.assert_allclose(out[c], expected, rtol=F32_RTOL, atol=F32_ATOL)


def test_threshold_zeroes_at_or_below_and_keeps_above():
    img = np.array([[0.0, 2.9, 3.0, 3.0001, 10.0, 3.5]], dtype=np.float32)
    fitted = PreprocessConfig(threshold=3.0).fit(MemorySource(np.zeros((1, 1, 1, 6)),
                                                              names=("cam0",)))
    (out,) = fitted.apply_images([img])
    np.testing.assert_array_equal(out, np.where(img <= 3.0, 0.0, img).astype(np.float32))
    np.testing.assert_array_equal(  # the input is not modified
        img, np.array([[0.0, 2.9, 3.0, 3.0001, 10.0, 3.5]], dtype=np.float32))


def test_offset_acts_before_the_threshold():
    img = np.array([[14.0, 16.0, 4.0, 30.0]], dtype=np.float32)
    fitted = PreprocessConfig(offset=10.0, threshold=5.0).fit(
        MemorySource(np.zeros((1, 1, 1, 4)), names=("cam0",)))
    (out,) = fitted.apply_images([img])
    # 14 - 10 = 4 <= 5 is zero; thresholding first would have kept 14 as 4
    np.testing.assert_array_equal(out, [[0.0, 6.0, 0.0, 20.0]])


def test_the_whole_chain_in_its_fixed_order(source, stack):
    cfg = PreprocessConfig(offset=50.0, subtract_minimum="series", local_background=3,
                           normalise="cameras", smooth=1.0, threshold=20.0)
    fitted = cfg.fit(source)
    out = fitted.apply(source, 3)
    raw = stack.astype(np.float64)
    minimum = np.maximum(raw.min(axis=0) - 50, 0)
    for c in range(2):
        img = np.maximum(raw[3, c] - 50, 0)
        img = np.maximum(img - minimum[c], 0)
        img = np.maximum(img - ndi.uniform_filter(ndi.minimum_filter(img, 3), 3), 0)
        img = img * fitted.camera_scale[c]
        img = ndi.gaussian_filter(img, 1.0, mode="nearest", truncate=4.0)
        # the threshold decides on float32 values: mark pixels the rounding could flip
        near = np.abs(img - 20.0) < F32_ATOL
        img[img <= 20.0] = 0.0
        np.testing.assert_allclose(out[c][~near], img[~near], rtol=F32_RTOL, atol=F32_ATOL)


# --- steps, provenance, configuration ----------------------------------------------------


def test_steps_and_provenance_list_exactly_the_active_steps(source):
    assert PreprocessConfig().steps() == []
    cfg = PreprocessConfig(offset=3.0, subtract_minimum="sliding", minimum_window=4,
                           smooth=0.7, threshold=1.5)
    assert [s["step"] for s in cfg.steps()] == ["offset", "subtract_minimum", "smooth",
                                                "threshold"]
    assert cfg.steps()[1] == {"step": "subtract_minimum", "mode": "sliding",
                              "window_frames": 4}
    full = PreprocessConfig(offset=1.0, subtract_minimum="series", local_background=5,
                            normalise="cameras", smooth=0.5, threshold=2.0)
    assert [s["step"] for s in full.steps()] == ["offset", "subtract_minimum",
                                                 "local_background", "normalise", "smooth",
                                                 "threshold"]
    fitted = full.fit(source, [2, 3, 4])
    prov = fitted.provenance()
    assert prov["steps"] == full.steps()
    assert prov["fitted_frames"] == [2, 4, 3]
    assert prov["camera_scale"] == list(fitted.camera_scale) and len(prov["camera_scale"]) == 2
    assert prov["normalisation_frames"] == [2, 4, 3]
    assert json.loads(json.dumps(prov)) == prov  # JSON-ready
    free = PreprocessConfig(smooth=0.7).fit(source).provenance()
    assert free == {"steps": [{"step": "smooth", "sigma_px": 0.7, "truncate_sigmas": 4.0}],
                    "fitted_frames": None, "camera_scale": None}


def test_from_dict_round_trip_and_defaults():
    cfg = PreprocessConfig(offset=2.0, subtract_minimum="sliding", minimum_window=3,
                           local_background=7, normalise="cameras", smooth=0.7, threshold=4)
    assert PreprocessConfig.from_dict(cfg.to_dict()) == cfg
    assert PreprocessConfig.from_dict({}) == PreprocessConfig()
    assert "smooth" not in PreprocessConfig().to_dict()  # TOML has no null


def test_from_dict_rejects_unknown_keys_by_name():
    with pytest.raises(TomoreconError,
                       match=r"^preprocess: unknown key 'smoth'; known: offset, "):
        PreprocessConfig.from_dict({"smoth": 0.7})
    with pytest.raises(TomoreconError, match=r"^case\.toml \[preprocess\]: unknown key"):
        PreprocessConfig.from_dict({"thresh": 1}, where="case.toml [preprocess]")


@pytest.mark.parametrize("key,value,message", [
    ("minimum_window", 1, "preprocess.minimum_window must be an integer >= 2, got 1"),
    ("minimum_window", 2.5, "preprocess.minimum_window must be an integer"),
    ("subtract_minimum", "median", "preprocess.subtract_minimum must be one of"),
    ("normalise", "frames", "preprocess.normalise must be one of"),
    ("offset", -1.0, "preprocess.offset must be >= 0.0"),
    ("local_background", 1, "preprocess.local_background must be an integer >= 2"),
    ("smooth", 0.0, "preprocess.smooth must be > 0.0"),
    ("threshold", "3", "preprocess.threshold must be a real number"),
])
def test_bad_values_are_named_as_in_toml(key, value, message):
    with pytest.raises(TomoreconError, match="^" + message.replace(".", r"\.")):
        PreprocessConfig.from_dict({key: value})
    with pytest.raises(TomoreconError, match="^" + message.replace(".", r"\.")):
        PreprocessConfig(**{key: value})
    with pytest.raises(TomoreconError, match=r"^cfg\." + key):
        PreprocessConfig.from_dict({key: value}, where="cfg")


def test_parse_subtract_minimum():
    assert parse_subtract_minimum("none", "--subtract-minimum") == ("none", 5)
    assert parse_subtract_minimum("series", "--subtract-minimum") == ("series", 5)
    assert parse_subtract_minimum("sliding:9", "--subtract-minimum") == ("sliding", 9)
    assert parse_subtract_minimum(" Sliding ", "--subtract-minimum") == ("sliding", 5)
    for bad in ("sliding:1", "sliding:x", "slide:3", "", "sliding:"):
        with pytest.raises(TomoreconError, match=r"^--subtract-minimum must be"):
            parse_subtract_minimum(bad, "--subtract-minimum")


# --- fitting, reading, determinism, pickling ---------------------------------------------


@pytest.mark.parametrize("cfg", [
    PreprocessConfig(),
    PreprocessConfig(offset=4.0, subtract_minimum="sliding", local_background=3, smooth=0.7,
                     threshold=2.0),
])
def test_fit_reads_nothing_without_a_series_step(source, cfg):
    rec = RecordingListener()
    with progress.listening(rec):
        fitted = cfg.fit(source)
    assert source.reads == [] and rec.events == []
    assert fitted.series_minimum is None and fitted.camera_scale is None
    assert fitted.fitted_frames == ()
    assert fitted.memory(source.image_shapes) == 0


def test_memory_counts_the_series_minimum(source):
    fitted = PreprocessConfig(subtract_minimum="series").fit(source)
    assert fitted.memory(source.image_shapes) == sum(m.nbytes for m in fitted.series_minimum)
    assert fitted.memory(source.image_shapes) == 2 * 16 * 12 * 4


def test_results_are_deterministic_and_inputs_untouched(stack):
    cfg = PreprocessConfig(offset=20.0, subtract_minimum="sliding", minimum_window=3,
                           local_background=3, normalise="cameras", smooth=0.7, threshold=3)
    runs = []
    for _ in range(2):
        src = MemorySource(stack)
        fitted = cfg.fit(src)
        runs.append((fitted.camera_scale, [fitted.apply(src, f) for f in (0, 3, 6)]))
    assert runs[0][0] == runs[1][0]
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(stack, make_stack())


def test_pickle_round_trip(source):
    fitted = PreprocessConfig(subtract_minimum="series", normalise="cameras",
                              smooth=0.7).fit(source)
    back = pickle.loads(pickle.dumps(fitted))
    assert isinstance(back, FittedPreprocess)
    assert back.config == fitted.config and back.camera_scale == fitted.camera_scale
    assert back.fitted_frames == fitted.fitted_frames
    for a, b in zip(back.apply(source, 2), fitted.apply(source, 2), strict=True):
        np.testing.assert_array_equal(a, b)
    assert len(pickle.dumps(PreprocessConfig(smooth=0.7).fit(source))) < 1000  # small


def test_bad_calls_are_refused(source):
    series = PreprocessConfig(subtract_minimum="series").fit(source)
    sliding = PreprocessConfig(subtract_minimum="sliding").fit(source)
    images = source.read(0)
    with pytest.raises(TomoreconError, match="neighbours are only used"):
        series.apply_images(images, [images])
    with pytest.raises(TomoreconError, match="neighbours: the sliding minimum"):
        sliding.apply_images(images)
    with pytest.raises(TomoreconError, match="1 cameras, but the series minimum"):
        series.apply_images(images[:1])
    with pytest.raises(TomoreconError, match="frame 9 is not one of"):
        series.apply(source, 9)
    with pytest.raises(TomoreconError, match="frame 9 is not one of"):
        sliding.apply(source, 9)
    with pytest.raises(TomoreconError, match="frames: the source holds no frame"):
        PreprocessConfig(subtract_minimum="series").fit(source, [1, 12])
    with pytest.raises(TomoreconError, match="max_frames must be an integer >= 1"):
        PreprocessConfig(normalise="cameras").fit(source, max_frames=0)


def test_the_one_line_preprocess_still_works():
    out = preprocess([np.array([[1.0, 5.0]])], 2.0)
    np.testing.assert_array_equal(out[0], [[0.0, 3.0]])
