"""The time series: frames into a volume store, on Dask or here, and what it must not depend on."""

from __future__ import annotations

import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tomorecon.io.cases import load_case
from tomorecon.io.volume_store import VolumeStore
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.pipeline.frame import reconstruct_images
from tomorecon.pipeline.series import reconstruct_series, series_frames
from tomorecon.preprocess import PreprocessConfig
from tomorecon.synthesis.case import run_case
from tomorecon.synthesis.frames import CaseFrames

N_FRAMES = 3
TINY = Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml"


@pytest.fixture(scope="module")
def tiny():
    return load_case(TINY)


def _run(case, path, n_workers, frames=None):
    source = CaseFrames(case, N_FRAMES)
    grid = source.grid
    fitted = PreprocessConfig(offset=case.imaging.background,
                              threshold=case.zero_threshold).fit(source)
    store, _ = VolumeStore.create_or_resume(path, frames=source.frames, shape=grid.shape,
                                            origin_mm=grid.origin, voxel_mm=grid.voxel_size,
                                            run={"case": case.name}, dt=case.flow.dt)
    report = reconstruct_series(source, source.used_rig, grid, store, preprocess=fitted,
                                method="smart", options={"n_sweeps": 20}, n_workers=n_workers,
                                frames=frames, threads=1)
    return store, report


def test_one_and_two_workers_and_no_dask_give_the_same_store(tiny, tmp_path):
    stores = {}
    for workers in (0, 1, 2):
        store, report = _run(tiny, tmp_path / f"w{workers}.zarr", workers)
        assert report.errors == [] and report.computed == N_FRAMES
        assert report.workers == workers
        stores[workers] = store
    for f in range(N_FRAMES):
        ref = stores[0].read_frame(f)
        assert np.count_nonzero(ref) > 0
        for workers in (1, 2):
            # bitwise: every frame is deterministic whatever process ran it
            np.testing.assert_array_equal(stores[workers].read_frame(f), ref)
    assert stores[2].frame_info(1)["method"] == "smart"


def test_a_resumed_run_skips_the_frames_done(tiny, tmp_path):
    path = tmp_path / "v.zarr"
    store, first = _run(tiny, path, 0, frames=(0,))
    assert (first.computed, first.skipped) == (1, 0)
    store, second = _run(tiny, path, 0)
    assert (second.computed, second.skipped) == (N_FRAMES - 1, 1)
    assert store.done_frames() == set(range(N_FRAMES))


def test_frame_from_the_series_equals_the_synthetic_path(tiny):
    """Frame 0 through CaseFrames and the chain = reconstruct_case's frame 0.

    reconstruct_case subtracts the background in float64 and the chain in
    float32; the counts are integers below 2^16, so both are exact and the
    reconstructions agree to float32 rounding of the solver's sums.
    """
    rec = reconstruct_case(tiny, "smart", thresholds=False, n_sweeps=20)
    source = CaseFrames(tiny, 2)
    fitted = PreprocessConfig(offset=tiny.imaging.background,
                              threshold=tiny.zero_threshold).fit(source)
    images = fitted.apply(source, 0)
    exp = run_case(tiny)
    for a, b in zip(images, exp.images[0], strict=True):
        above = np.clip(b.image - tiny.imaging.background, 0, None)
        np.testing.assert_array_equal(a, np.where(above > tiny.zero_threshold, above, 0))
    frame = reconstruct_images(images, source.used_rig, source.grid, method="smart",
                               zero_threshold=tiny.zero_threshold, n_sweeps=20)
    assert frame.active.n_red == rec.n_red and frame.active.m_red == rec.m_red
    # float32 against float64 arithmetic in the solver's ratios over 20 sweeps
    np.testing.assert_allclose(frame.volume, rec.volume, rtol=1e-4, atol=1e-4 * rec.volume.max())


def test_series_task_pickles(tiny, tmp_path):
    source = CaseFrames(tiny, 2)
    fitted = PreprocessConfig(subtract_minimum="series").fit(source)
    back = pickle.loads(pickle.dumps(fitted))
    np.testing.assert_array_equal(back.apply(source, 1)[0], fitted.apply(source, 1)[0])


@pytest.mark.parametrize(("text", "want"), [(None, (0, 1, 2, 3, 4)), ("1:3", (1, 2)),
                                            (":2", (0, 1)), ("3:", (3, 4)), ("2", (2,)),
                                            ("4,0", (0, 4))])
def test_series_frames(text, want):
    assert series_frames(range(5), text) == want


@pytest.mark.parametrize("text", ["3:1", "a:b", "7", "9:12", "1,9"])
def test_series_frames_refuses_bad_text_naming_the_option(text):
    from tomorecon.core.errors import TomoreconError

    with pytest.raises(TomoreconError, match="--frames"):
        series_frames(range(5), text)


def test_store_shape_must_match_the_grid(tiny, tmp_path):
    from tomorecon.core.errors import TomoreconError

    source = CaseFrames(tiny, 2)
    g = source.grid
    store = VolumeStore.create(tmp_path / "s.zarr", frames=(0, 1), shape=(2, 2, 2),
                               origin_mm=g.origin, voxel_mm=g.voxel_size, run={})
    with pytest.raises(TomoreconError, match="store"):
        reconstruct_series(source, source.used_rig, replace(g), store,
                           preprocess=PreprocessConfig().fit(source))


def test_workers_beyond_the_memory_limit_are_refused_before_they_start(tiny, tmp_path):
    from tomorecon.core.errors import TomoreconError
    from tomorecon.pipeline.series import frame_memory

    source = CaseFrames(tiny, 2)
    g = source.grid
    fitted = PreprocessConfig(subtract_minimum="sliding", minimum_window=2).fit(source)
    plain = frame_memory(g, source)
    # the sliding window's images and nothing else come on top
    pixels = sum(h * w for h, w in source.image_shapes)
    assert frame_memory(g, source, fitted) == plain + 4.0 * pixels * 2
    store = VolumeStore.create(tmp_path / "s.zarr", frames=(0, 1), shape=g.shape,
                               origin_mm=g.origin, voxel_mm=g.voxel_size, run={})
    with pytest.raises(TomoreconError, match="2 worker"):
        reconstruct_series(source, source.used_rig, g, store, preprocess=fitted, n_workers=2,
                           max_memory=int(1.5 * frame_memory(g, source, fitted)))
    assert store.done_frames() == set()


def test_progress_counts_frames_from_those_already_stored(tiny, tmp_path):
    from tomorecon.core import progress

    path = tmp_path / "p.zarr"
    _run(tiny, path, 0, frames=(0,))
    rec = progress.RecordingListener()
    with progress.listening(rec):
        _run(tiny, path, 1)  # on Dask: the bar advances as results arrive
    bar = [(kind, done, total) for kind, name, done, total in rec.events
           if name == "reconstructing frames"]
    assert bar[0] == ("start", 1, N_FRAMES)  # the stored frame counts from the start
    assert bar[-1] == ("finish", N_FRAMES, N_FRAMES)
    assert [d for kind, d, _ in bar if kind == "update"] == list(range(2, N_FRAMES + 1))


def test_each_local_worker_is_held_to_its_share_of_the_memory(tiny, tmp_path, monkeypatch):
    """Two local workers hold each frame to half the limit; one process gives it all."""
    import tomorecon.pipeline.series as series

    seen = []
    real = series.reconstruct_images

    def spy(*args, **kwargs):
        seen.append(kwargs["max_memory"])
        return real(*args, **kwargs)

    monkeypatch.setattr(series, "reconstruct_images", spy)
    source = CaseFrames(tiny, 2)
    g = source.grid
    fitted = PreprocessConfig(offset=10.0, threshold=3.0).fit(source)
    tasks = []
    monkeypatch.setattr(series, "_run_on_dask",
                        lambda todo, *a: tasks.extend(todo))  # no cluster: see the tasks
    store = VolumeStore.create(tmp_path / "s.zarr", frames=(0, 1), shape=g.shape,
                               origin_mm=g.origin, voxel_mm=g.voxel_size, run={})
    reconstruct_series(source, source.used_rig, g, store, preprocess=fitted, n_workers=2,
                       max_memory=8 << 30)
    assert [t.max_memory for t in tasks] == [4 << 30, 4 << 30]
    reconstruct_series(source, source.used_rig, g, store, preprocess=fitted, n_workers=0,
                       max_memory=8 << 30)
    assert seen == [8 << 30, 8 << 30]  # one frame at a time here: all of it
