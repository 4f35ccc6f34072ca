"""A synthetic case written as a lab recording: every file against an independent reading."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import tifffile

from tomorecon.core import progress
from tomorecon.core.errors import TomoreconError
from tomorecon.geometry.volume import VoxelGrid
from tomorecon.io.cases import load_case
from tomorecon.io.recording_files import (
    check_recording_targets,
    read_recording,
    recording_image,
    write_recording,
)
from tomorecon.io.rig_files import load_rig
from tomorecon.io.target_files import write_target_set
from tomorecon.synthesis.frames import CaseFrames
from tomorecon.synthesis.targets import render_case_target

TINY = Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml"
N_FRAMES = 3


@pytest.fixture(scope="module")
def frames() -> CaseFrames:
    return CaseFrames(load_case(TINY), N_FRAMES)


@pytest.fixture(scope="module")
def written(frames, tmp_path_factory):
    base = tmp_path_factory.mktemp("recording")
    listener = progress.RecordingListener()
    with progress.listening(listener):
        manifests = write_recording(frames, base / "run", base / "truth", case_file=TINY)
    return base / "run", base / "truth", manifests, listener


def _files(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def test_the_recording_holds_what_a_lab_has_and_nothing_else(written, frames, assert_complete):
    run, truth, (run_manifest, truth_manifest), _ = written
    assert run_manifest == run / "manifest.json" and truth_manifest == truth / "manifest.json"
    assert_complete(run, "tomorecon.synth-recording")
    cams = ["cam1", "cam2", "cam3", "cam4"]
    expected = {f"{c}/B{f:05d}.tif" for c in cams for f in range(N_FRAMES)}
    expected |= {f"calibration/{c}/view{v:02d}.tif" for c in cams for v in range(3)}
    expected |= {"calibration/target.toml", "recording.toml", "manifest.json"}
    # the exact set of names: no particles, rig, volume or case file among them
    assert _files(run) == expected
    assert {p.suffix for p in run.rglob("*") if p.is_file()} == {".tif", ".toml", ".json"}


def test_every_frame_image_reads_back_exactly(written, frames):
    run = written[0]
    for frame in range(N_FRAMES):
        for name, image in zip(frames.camera_names, frames.read(frame), strict=True):
            stored = tifffile.imread(run / name / f"B{frame:05d}.tif")
            assert stored.dtype == np.uint16 and stored.shape == image.shape
            # integer counts: exactly equal, no tolerance
            np.testing.assert_array_equal(stored.astype(np.float32), image)


def test_recording_toml_describes_the_set_up(written, frames):
    run = written[0]
    data = tomllib.loads((run / "recording.toml").read_text())
    assert data["images"] == "{camera}/B{frame:05d}.tif"
    assert data["cameras"] == list(frames.camera_names)
    assert data["n_frames"] == N_FRAMES and data["bit_depth"] == 16
    assert data["dt"] == "0.001 s"  # tiny.toml: dt = "1 ms"
    assert data["calibration"] == {"target": "calibration/target.toml",
                                   "images": "calibration/{camera}/view{view:02d}.tif"}
    assert "not measured" in (run / "recording.toml").read_text()
    # tiny.toml's volume: 3.6 x 3.6 x 0.9 mm about the origin, 0.09 mm voxels
    assert data["volume"] == "-1.8 1.8 -1.8 1.8 -0.45 0.45 mm" and data["voxel"] == "0.09 mm"
    box = [float(x) for x in data["volume"].split()[:6]]
    grid = VoxelGrid.from_bounds(box[0::2], box[1::2], float(data["voxel"].split()[0]))
    assert grid.shape == frames.grid.shape
    # the text rounds to 10 significant digits; the grid's corner is a sum of voxels
    np.testing.assert_allclose(grid.origin, frames.grid.origin, rtol=0, atol=1e-12)
    assert read_recording(run) == data


def test_the_truth_is_kept_apart(written, frames, assert_complete):
    _, truth, _, _ = written
    info = assert_complete(truth, "tomorecon.synth-recording-truth")
    assert info["case"] == "tiny" and info["seed"] == 1 and info["n_frames"] == N_FRAMES
    assert _files(truth) == {"case.toml", "rig_true.toml", "particles.npz", "manifest.json",
                             *(f"volume_{f:05d}.npz" for f in range(N_FRAMES))}
    assert (truth / "case.toml").read_bytes() == TINY.read_bytes()
    with np.load(truth / "particles.npz") as p:
        for frame in range(N_FRAMES):
            np.testing.assert_array_equal(p["positions"][frame],
                                          frames.particles(frame).positions)
        np.testing.assert_array_equal(p["intensities"], frames.particles(0).intensities)
    with np.load(truth / "volume_00002.npz") as v:
        assert v["volume"].dtype == np.float32
        np.testing.assert_array_equal(v["volume"], frames.true_volume(2).astype(np.float32))
        np.testing.assert_array_equal(v["origin_mm"], frames.grid.origin)
    rig = load_rig(truth / "rig_true.toml")
    assert [c.name for c in rig] == list(frames.camera_names)
    # the rig file holds floats in their round-trip form: the same projection exactly
    point = np.array([[0.3, -0.2, 0.1]])
    for got, want in zip(rig, frames.rig, strict=True):
        np.testing.assert_array_equal(got.project(point), want.project(point))


def test_the_calibration_is_what_synth_target_writes(written, frames, tmp_path):
    run = written[0]
    target, rig, images = render_case_target(frames.case)
    write_target_set(tmp_path / "st", target, images, rig)
    assert (run / "calibration" / "target.toml").read_bytes() == \
        (tmp_path / "st" / "target.toml").read_bytes()
    for name in frames.camera_names:
        for view in range(len(images)):
            got = tifffile.imread(run / "calibration" / name / f"view{view:02d}.tif")
            want = tifffile.imread(tmp_path / "st" / name / f"view{view:02d}.tif")
            assert got.dtype == want.dtype
            np.testing.assert_array_equal(got, want)


def test_progress_counts_the_frames(written):
    listener = written[3]
    events = [e for e in listener.events if e[1] == "writing frames"]
    assert events[0] == ("start", "writing frames", 0.0, N_FRAMES)
    assert events[-1] == ("finish", "writing frames", float(N_FRAMES), N_FRAMES)


def test_no_truth_volumes(frames, tmp_path):
    write_recording(frames, tmp_path / "run", tmp_path / "truth", truth_volumes=False)
    assert _files(tmp_path / "truth") == {"rig_true.toml", "particles.npz", "manifest.json"}


def test_killed_in_the_middle_leaves_nothing(frames, tmp_path, monkeypatch):
    real = tifffile.imwrite
    calls = []

    def failing(*args, **kwargs):
        calls.append(args[0])
        if len(calls) == 4:
            raise OSError("disk full")
        return real(*args, **kwargs)

    monkeypatch.setattr(tifffile, "imwrite", failing)
    with pytest.raises(OSError, match="disk full"):
        write_recording(frames, tmp_path / "run", tmp_path / "truth")
    assert len(calls) == 4
    # neither folder, nor a hidden temporary one beside them
    assert list(tmp_path.iterdir()) == []


def test_folders_must_be_apart(tmp_path):
    run = tmp_path / "run"
    for truth, how in ((run, "is the recording's folder"),
                       (run / "truth", "lies inside the recording's folder"),
                       (tmp_path, "contains the recording's folder")):
        with pytest.raises(TomoreconError, match=f"^truth_dir: .*{how}"):
            check_recording_targets(run, truth)
    with pytest.raises(TomoreconError, match=r"^argument --truth: "):
        check_recording_targets(run, run, truth_option="argument --truth")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("mine")
    with pytest.raises(TomoreconError, match=r"^truth_dir: .*not a complete tomorecon "
                                            r"synth-recording-truth output"):
        check_recording_targets(run, mine)
    assert check_recording_targets(run, tmp_path / "t") == (run.resolve(),
                                                          (tmp_path / "t").resolve())


def test_a_bad_target_folder_fails_before_rendering(frames, tmp_path, monkeypatch):
    import tomorecon.synthesis.targets as targets

    def no_render(*args, **kwargs):
        raise AssertionError("rendered before the folders were checked")

    monkeypatch.setattr(targets, "render_case_target", no_render)
    (tmp_path / "file").write_text("x")
    with pytest.raises(TomoreconError, match=r"^out_dir: .* is a file"):
        write_recording(frames, tmp_path / "file", tmp_path / "truth")


def test_recording_image_keeps_integer_counts():
    counts = np.array([[0.0, 1.0], [254.0, 255.0]], dtype=np.float32)
    assert recording_image(counts, 8).dtype == np.uint8
    twelve = recording_image(counts * 16, 12)
    assert twelve.dtype == np.uint16 and twelve.max() == 4080
    for bad in (counts + 0.5, np.full((2, 2), 4096.0), -counts - 1):
        with pytest.raises(TomoreconError, match=r"^camera 'c', frame 1: .*from 0 to 4095"):
            recording_image(bad, 12, where="camera 'c', frame 1")
