"""``reconstruct --images`` and ``piv --volumes``: a recorded series as a lab user runs it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli.main import main
from tomorecon.io.cases import load_case
from tomorecon.io.rig_files import save_rig
from tomorecon.io.volume_store import VolumeStore
from tomorecon.synthesis.frames import CaseFrames

ROOT = Path(__file__).resolve().parents[2]
TINY = ROOT / "data_synth" / "tiny.toml"
N_FRAMES = 4
#: SMART sweeps that make one tiny frame last about half a second (the kill test's clock)
KILL_SWEEPS = "1000"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The tiny case's first frames as 16-bit TIFF per camera and frame, and its rig."""
    import tifffile

    case = load_case(TINY)
    source = CaseFrames(case, N_FRAMES)
    d = tmp_path_factory.mktemp("recording")
    for f in source.frames:
        for name, img in zip(source.camera_names, source.read(f), strict=True):
            (d / "run" / name).mkdir(parents=True, exist_ok=True)
            tifffile.imwrite(d / "run" / name / f"B{f:05d}.tif", img.astype(np.uint16))
    save_rig(source.used_rig, d / "rig.toml")
    lo, hi = source.grid.bounds
    box = " ".join(f"{v:.6g}" for pair in zip(lo, hi, strict=True) for v in pair) + " mm"
    return {"dir": d, "case": case, "source": source, "box": box,
            "voxel": f"{source.grid.voxel_size:g}mm",
            "pattern": str(d / "run" / "{camera}" / "B{frame:05d}.tif"),
            "threshold": f"{case.zero_threshold:g}", "offset": f"{case.imaging.background:g}"}


def _args(rec, out, *extra):
    return ["reconstruct", "--rig", str(rec["dir"] / "rig.toml"), "--images", rec["pattern"],
            "--volume", rec["box"], "--voxel", rec["voxel"], "--offset", rec["offset"],
            "--threshold", rec["threshold"], "--sweeps", "20", "-o", str(out), *extra]


def test_reconstruct_images_writes_a_store_xarray_opens(recording, tmp_path, capsys):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "vol.zarr"
    rc = main(_args(recording, out, "--workers", "0", "--dt", "1ms", "--vti",
                    str(tmp_path / "vti")))
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "4 reconstructed" in text and "offset, threshold" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = xr.open_zarr(out)
    grid = recording["source"].grid
    assert ds["intensity"].dims == ("frame", "x", "y", "z")
    assert ds["intensity"].shape == (N_FRAMES, *grid.shape)
    np.testing.assert_allclose(ds["x"].values,  # voxel centres, mm
                               grid.origin[0] + (np.arange(grid.shape[0]) + 0.5) * grid.voxel_size)
    assert ds["x"].attrs["units"] == "mm"
    assert float(ds["intensity"].sel(frame=2).max()) > 0
    assert sorted(p.name for p in (tmp_path / "vti").iterdir()) == [
        f"frame_{f:05d}.vti" for f in range(N_FRAMES)]
    store = VolumeStore.open(out)
    steps = [s["step"] for s in store.run["preprocess"]["steps"]]
    assert steps == ["offset", "threshold"]
    assert store.dt == pytest.approx(1e-3)


def test_the_same_command_again_skips_every_frame(recording, tmp_path, capsys):
    out = tmp_path / "vol.zarr"
    assert main(_args(recording, out, "--workers", "0", "--frames", "0:2")) == 0
    capsys.readouterr()
    assert main(_args(recording, out, "--workers", "0", "--frames", "0:2")) == 0
    assert "0 reconstructed, 2 already in the store" in capsys.readouterr().out


def test_another_run_into_the_same_store_is_refused(recording, tmp_path, capsys):
    out = tmp_path / "vol.zarr"
    assert main(_args(recording, out, "--workers", "0", "--frames", "0:1")) == 0
    capsys.readouterr()
    assert main(_args(recording, out, "--workers", "0", "--frames", "0:1", "--smooth",
                      "0.7")) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-o/--out" in err[0]


def test_a_killed_run_resumes_with_nothing_lost_or_duplicated(recording, tmp_path):
    """SIGKILL after the first frame is stored; the rerun gives a clean run's store."""
    # many sweeps make each frame last long enough to kill the run between two frames
    slow = ("--workers", "0", "--sweeps", KILL_SWEEPS)
    ref = tmp_path / "ref.zarr"
    assert main([*_args(recording, ref), *slow]) == 0
    out = tmp_path / "killed.zarr"
    cmd = [sys.executable, "-m", "tomorecon", *_args(recording, out), *slow]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.monotonic() + 120
    killed = False
    while time.monotonic() < deadline and proc.poll() is None:
        if out.exists():
            try:
                done = VolumeStore.open(out).done_frames()
            except Exception:  # the store being created
                done = set()
            if done:
                proc.send_signal(signal.SIGKILL)
                killed = True
                break
        time.sleep(0.05)
    proc.wait(timeout=30)
    assert killed and proc.returncode == -signal.SIGKILL, "the run ended before it was killed"
    partial = VolumeStore.open(out).done_frames()
    assert 1 <= len(partial) < N_FRAMES
    # the same command again: only the frames not marked done are reconstructed
    assert main([*_args(recording, out), *slow, "--json"]) == 0
    store, want = VolumeStore.open(out), VolumeStore.open(ref)
    assert store.done_frames() == set(range(N_FRAMES))
    for f in range(N_FRAMES):
        np.testing.assert_array_equal(store.read_frame(f), want.read_frame(f))


def test_piv_volumes_writes_vectors_xarray_and_paraview_open(recording, tmp_path, capsys):
    xr = pytest.importorskip("xarray")
    vol = tmp_path / "vol.zarr"
    assert main(_args(recording, vol, "--workers", "0", "--dt", "1ms", "--sweeps", "50")) == 0
    capsys.readouterr()
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["piv", "--volumes", str(vol), "-o", str(foreign)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "-o/--out" in err[0] and (foreign / "notes.txt").read_text() == "mine"
    out = tmp_path / "vectors.zarr"
    rc = main(["piv", "--volumes", str(vol), "--window", "8", "--passes", "2", "-o", str(out),
               "--figures", str(tmp_path / "fig")])
    text = capsys.readouterr().out
    assert rc == 0, text
    ds = xr.open_zarr(out)
    assert ds["u"].dims[0] == "pair" and ds.sizes["pair"] == N_FRAMES - 1
    assert ds["u"].attrs["units"] == "mm/s"
    # the case's uniform flow: 90 mm/s along x (1 voxel per 1 ms step)
    u = ds["u"].values[:, 1:-1, 1:-1, :]
    assert np.median(u) == pytest.approx(90.0, rel=0.1)
    vti = sorted((tmp_path / "vectors-vti").iterdir())
    assert vti[0].name == "pair_00000_00001.vti"
    import pyvista as pv

    mesh = pv.read(vti[0])
    assert {"velocity", "vorticity", "Q"} <= set(mesh.point_data.keys())
    assert (tmp_path / "fig" / "slice_00000_00001.png").is_file()


def _same_store(a, b, n=N_FRAMES):
    sa, sb = VolumeStore.open(a), VolumeStore.open(b)
    assert sa.done_frames() == sb.done_frames() == set(range(n))
    for f in range(n):
        np.testing.assert_array_equal(sa.read_frame(f), sb.read_frame(f))


def test_a_case_is_a_frame_source_like_the_files(recording, tmp_path, capsys):
    """``--case -o OUT.zarr`` renders in memory what the TIFF files hold: the same store."""
    tiff = tmp_path / "tiff.zarr"
    assert main(_args(recording, tiff, "--workers", "0")) == 0
    mem = tmp_path / "mem.zarr"
    assert main(["reconstruct", "--case", str(TINY), "--frames", f"0:{N_FRAMES}", "--workers",
                 "0", "--sweeps", "20", "-o", str(mem)]) == 0
    assert "case tiny (synthetic" in capsys.readouterr().out
    _same_store(tiff, mem)


def test_a_run_file_gives_what_the_options_give(recording, tmp_path):
    opts = tmp_path / "opts.zarr"
    assert main(_args(recording, opts, "--workers", "0", "--dt", "1ms")) == 0
    d = recording["dir"]
    run_file = tmp_path / "run.toml"
    run_file.write_text(f"""
rig = "{d / 'rig.toml'}"
images = "{recording['pattern']}"
volume = "{recording['box']}"
voxel = "{recording['voxel']}"
out = "from_file.zarr"
dt = "1 ms"

[preprocess]
offset = {recording['offset']}
threshold = {recording['threshold']}

[reconstruction]
method = "smart"
n_sweeps = 20

[run]
workers = 0
""")
    assert main(["reconstruct", "--config", str(run_file)]) == 0
    _same_store(opts, tmp_path / "from_file.zarr")
    # the command line wins over the file
    assert main(["reconstruct", "--config", str(run_file), "--frames", "0:1", "-o",
                 str(tmp_path / "one.zarr")]) == 0
    assert VolumeStore.open(tmp_path / "one.zarr").frames == (0,)


def test_a_cluster_named_by_its_scheduler_gives_the_same_store(recording, tmp_path, capsys):
    from dask.distributed import LocalCluster

    here = tmp_path / "here.zarr"
    assert main(_args(recording, here, "--workers", "0")) == 0
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:
        there = tmp_path / "there.zarr"
        assert main(_args(recording, there, "--scheduler", cluster.scheduler_address)) == 0
    assert f"cluster at {cluster.scheduler_address}" in capsys.readouterr().out
    _same_store(here, there)


def test_an_unreachable_scheduler_is_one_line(recording, tmp_path, capsys, monkeypatch):
    import tomorecon.pipeline.cluster as cluster

    monkeypatch.setattr(cluster, "SCHEDULER_TIMEOUT", "1s")
    rc = main(_args(recording, tmp_path / "v.zarr", "--scheduler", "tcp://127.0.0.1:9"))
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--scheduler" in err[0]
    assert not (tmp_path / "v.zarr").exists()  # refused before anything was created
