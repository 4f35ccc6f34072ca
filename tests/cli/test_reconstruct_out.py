"""``tomorecon reconstruct --case CASE.toml -o OUT``: the volume, the report, the manifest."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

import tomorecon.pipeline.case as case_module
from tomorecon.cli import main
from tomorecon.io.volume_files import read_volume_npz
from tomorecon.io.vtk import load_volume_vtk
from tomorecon.metrics.quality import reconstruction_quality

ROOT = Path(__file__).resolve().parents[2]
TINY = str(ROOT / "data_synth" / "tiny.toml")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def strict_json(text: str):
    """JSON as a strict reader takes it: NaN and infinities refused."""
    def refuse(name):
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """One run with --write-truth and --json: ``(OUT, stdout)``, for the tests that read it."""
    out = tmp_path_factory.mktemp("rec") / "OUT"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["reconstruct", "--case", TINY, "-o", str(out), "--write-truth", "--json"])
    assert code == 0
    return out, buf.getvalue()


@pytest.fixture(scope="module")
def tiny_rec():
    """The tiny case reconstructed once, for stand-ins of reconstruct_case."""
    from tomorecon.io.cases import load_case

    return case_module.reconstruct_case(load_case(TINY))


@pytest.fixture
def quick(monkeypatch, tiny_rec):
    """reconstruct_case replaced by one that returns ``tiny_rec``: the CLI's own work only."""
    monkeypatch.setattr(case_module, "reconstruct_case", lambda *a, **kw: tiny_rec)


def test_writes_the_volume_the_report_and_the_manifest(tmp_path, capsys, assert_complete):
    out = tmp_path / "OUT"
    code, stdout, err = run(capsys, "reconstruct", "--case", TINY, "-o", str(out))
    assert code == 0, err
    manifest = assert_complete(out, "tomorecon.reconstruct")
    assert set(manifest["files"]) == {"volume.vti", "volume.npz", "report.json",
                                      "depth_profile.png"}
    assert manifest["case"] == "tiny" and manifest["method"] == "smart"
    assert manifest["truth"] is False and manifest["frame"] == 0
    assert "wrote" in stdout and "volume.vti" in stdout
    report = strict_json((out / "report.json").read_text())
    assert report["case"] == "tiny" and report["method"] == "smart"
    volume, meta = read_volume_npz(out / "volume.npz")
    assert list(volume.shape) == manifest["grid_shape"] == meta["shape"]
    assert meta["origin_mm"] == manifest["origin_mm"]
    assert meta["voxel_size_mm"] == manifest["voxel_size_mm"]
    assert (meta["case"], meta["method"], meta["kind"]) == ("tiny", "smart", "reconstruction")
    assert meta["quality"] == pytest.approx(report["quality"], rel=1e-12)
    assert meta["units"] == "mm" and meta["value_units"] == "counts"
    # the .vti holds the same float32 values, on the same grid
    vti, origin, vs = load_volume_vtk(out / "volume.vti")
    np.testing.assert_array_equal(vti, volume)
    np.testing.assert_allclose(origin, meta["origin_mm"], rtol=0, atol=1e-12)
    assert vs == pytest.approx(meta["voxel_size_mm"], rel=1e-12)


def test_write_truth_and_the_json_report(written, assert_complete):
    written, stdout = written
    manifest = assert_complete(written, "tomorecon.reconstruct")
    assert set(manifest["files"]) == {"volume.vti", "volume.npz", "truth.vti", "truth.npz",
                                      "report.json", "depth_profile.png"}
    assert manifest["truth"] is True
    report = strict_json((written / "report.json").read_text())
    rec, _ = read_volume_npz(written / "volume.npz")
    truth, meta = read_volume_npz(written / "truth.npz")
    assert meta["kind"] == "truth" and meta["particles"] == report["particles"]
    assert truth.shape == rec.shape and truth.max() > 0
    # the files reproduce the report's Q (up to float32 rounding)
    q = reconstruction_quality(rec.astype(np.float64), truth.astype(np.float64))
    assert q == pytest.approx(report["quality"], abs=1e-4)
    assert strict_json(stdout) == report  # --json prints what report.json holds


def test_refuses_a_non_empty_folder_without_overwrite(tmp_path, capsys, assert_complete,
                                                      quick):
    out = tmp_path / "OUT"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    code, stdout, err = run(capsys, "reconstruct", "--case", TINY, "-o", str(out))
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and "argument -o/--out" in err and "--overwrite" in err
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    code, _, err = run(capsys, "reconstruct", "--case", TINY, "-o", str(out), "--overwrite")
    assert code == 0, err
    assert set(assert_complete(out, "tomorecon.reconstruct")["files"]) == {
        "volume.vti", "volume.npz", "report.json",
        "depth_profile.png"}  # replaced whole: notes.txt is gone


def test_an_earlier_output_is_replaced_whole(written, tmp_path, capsys, assert_complete,
                                            quick):
    import shutil

    out = tmp_path / "OUT"
    shutil.copytree(written[0], out)
    code, _, err = run(capsys, "reconstruct", "--case", TINY, "-o", str(out))
    assert code == 0, err
    assert set(assert_complete(out, "tomorecon.reconstruct")["files"]) == {
        "volume.vti", "volume.npz", "report.json", "depth_profile.png"}  # no stale truth.* left


@pytest.mark.parametrize("value", ["0", "-2", "x", "1.5"])
def test_bad_threads_exits_2_naming_the_option(tmp_path, capsys, value):
    code, stdout, err = run(capsys, "reconstruct", "--case", TINY, "--threads", value,
                            "-o", str(tmp_path / "OUT"))
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and "--threads" in err
    assert not (tmp_path / "OUT").exists()


def test_threads_above_the_cores_exits_2(capsys):
    code, _, err = run(capsys, "reconstruct", "--case", TINY, "--threads", "100000")
    assert code == 2 and err.count("\n") == 1 and "argument --threads" in err


@pytest.mark.parametrize("argv,option", [
    (["--geometry", "cube4", "--d", "6", "--particles", "5", "-o", "OUT"], "-o/--out"),
    (["--geometry", "cube4", "--d", "6", "--particles", "5", "--threads", "1"], "--threads"),
    (["--geometry", "cube4", "--d", "6", "--particles", "5", "--projector", "stored"],
     "--projector"),
    (["--case", TINY, "--write-truth"], "--write-truth"),
    (["--case", TINY, "--overwrite"], "--overwrite"),
    (["--case", TINY, "--projector", "fast"], "--projector"),
])
def test_options_out_of_place_exit_2_in_one_line(tmp_path, monkeypatch, capsys, argv, option):
    monkeypatch.chdir(tmp_path)
    code, stdout, err = run(capsys, "reconstruct", *argv)
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and option in err
    assert list(tmp_path.iterdir()) == []


def test_projector_and_threads_reach_reconstruct_case(monkeypatch, capsys, tiny_rec):
    seen = {}

    def taking(case, method=None, *, projector="auto", threads=None, **kw):
        seen.update(projector=projector, threads=threads)
        return tiny_rec

    monkeypatch.setattr(case_module, "reconstruct_case", taking)
    code, _, err = run(capsys, "reconstruct", "--case", TINY, "--projector", "onthefly",
                       "--threads", "1", "--json")
    assert code == 0, err
    assert seen == {"projector": "onthefly", "threads": 1}


def test_the_matrix_free_projector_writes_the_same_volume(tmp_path, capsys):
    out = {}
    for kind in ("stored", "onthefly"):
        code, stdout, err = run(capsys, "reconstruct", "--case", TINY, "--projector", kind,
                                "--json", "-o", str(tmp_path / kind))
        assert code == 0, err
        out[kind] = json.loads(stdout)
        assert out[kind]["projector"]["projector"] == kind
    a = np.load(tmp_path / "stored" / "volume.npz")["volume"]
    b = np.load(tmp_path / "onthefly" / "volume.npz")["volume"]
    np.testing.assert_allclose(b, a, rtol=1e-6, atol=1e-6 * float(a.max()))
    assert out["stored"]["quality"] == pytest.approx(out["onthefly"]["quality"], abs=1e-9)
