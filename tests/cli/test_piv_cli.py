"""``tomorecon piv`` end to end on the tiny case."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli import main

TINY = str(Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml")


def test_piv_tiny_case_writes_field_and_report(capsys, tmp_path, assert_complete):
    code = main(["piv", "--case", TINY, "-o", str(tmp_path), "--json"])
    out = capsys.readouterr().out
    assert code == 0
    info = json.loads(out)
    for name in ("field.npz", "field.csv", "field.vtp", "field.png", "report.md",
                 "report.json"):
        assert (tmp_path / name).is_file(), name
    f = np.load(tmp_path / "field.npz")
    assert f["positions_mm"].shape == f["velocity_mm_s"].shape == f["true_velocity_mm_s"].shape
    # the tiny case translates by 90 mm/s along x = one voxel per step: the field says so
    v = f["velocity_mm_s"][~f["replaced"].astype(bool)]
    np.testing.assert_allclose(np.median(v, axis=0), [90.0, 0.0, 0.0], atol=9.0)
    true = f["true_velocity_mm_s"]
    np.testing.assert_allclose(true, np.tile([90.0, 0.0, 0.0], (len(true), 1)), atol=1e-9)
    e = info["errors"]
    assert e["rms_voxels"] < 0.3 and info["n_vectors"] > 10  # measured 0.14 voxel
    assert "RMS" in (tmp_path / "report.md").read_text()
    import pyvista as pv

    mesh = pv.read(tmp_path / "field.vtp")
    np.testing.assert_allclose(np.asarray(mesh["velocity"]), f["velocity_mm_s"], rtol=1e-6)
    # a manifest, written last, lists exactly the set with its checksums
    manifest = assert_complete(tmp_path)
    assert manifest["format"] == "tomorecon.piv" and manifest["method"] == "smart"
    assert sorted(manifest["files"]) == ["field.csv", "field.npz", "field.png", "field.vti",
                                         "field.vtp", "report.json", "report.md"]
    # the structured grid: the same vectors, point order x fastest (VTK's), with vorticity
    grid = pv.read(tmp_path / "field.vti")
    assert grid.n_points == len(f["velocity_mm_s"])
    shape = grid.dimensions
    vel = np.asarray(grid["velocity"]).reshape(shape[2], shape[1], shape[0], 3)
    np.testing.assert_allclose(vel.transpose(2, 1, 0, 3).reshape(-1, 3), f["velocity_mm_s"],
                               rtol=1e-6)
    assert {"vorticity", "Q", "true_velocity"} <= set(grid.point_data.keys())
    assert info["ok"] is True and info["status"] == ["completed", "completed"]


def test_piv_seeding_sweep(capsys, tmp_path, assert_complete):
    code = main(["piv", "--case", TINY, "-o", str(tmp_path), "--sweep-ppp", "0.01,0.03"])
    out = capsys.readouterr().out
    assert code == 0 and "ghost fraction" in out
    rows = (tmp_path / "sweep.csv").read_text().splitlines()
    assert rows[0].startswith("ppp,particles,quality,ghost_fraction,rms_voxels")
    assert len(rows) == 3 and (tmp_path / "sweep.png").is_file()
    manifest = assert_complete(tmp_path)  # one set: the field and the sweep
    assert {"sweep.csv", "sweep.md", "sweep.png", "field.npz"} <= set(manifest["files"])
    assert manifest["sweep_ppp"] == [0.01, 0.03]


def test_a_failed_reconstruction_says_so_exits_3_and_writes_nothing(capsys, tmp_path,
                                                                     monkeypatch):
    """Issue 12, class 4 (PIV): an infeasible LP used to exit 0 with 100 % error vectors."""
    import dataclasses

    import tomorecon.pipeline.frame as case_mod  # the reduced path solves there
    from tomorecon.cli.piv_cmd import RUN_FAILED
    from tomorecon.solvers.result import SolveStatus

    def failed_line(err: str) -> str:
        lines = [ln for ln in err.splitlines() if ln.startswith("tomorecon: ")]
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith("tomorecon: piv failed: a reconstruction did not succeed: ")
        return lines[0]

    assert RUN_FAILED == 3
    # LP on the tiny case's noisy images: infeasible in both frames, into a new folder
    new = tmp_path / "new"
    assert main(["piv", "--case", TINY, "-o", str(new), "--method", "lp"]) == 3
    out, err = capsys.readouterr()
    line = failed_line(err)
    assert "frame 0: lp ended infeasible" in line and "(and 1 more)" in line
    assert out == "" and not new.exists()
    # the same over an earlier good output, with --json: the report on stdout, the set kept
    good = tmp_path / "good"
    assert main(["piv", "--case", TINY, "-o", str(good)]) == 0
    capsys.readouterr()
    before = {p.name: p.read_bytes() for p in good.iterdir()}
    assert main(["piv", "--case", TINY, "-o", str(good), "--method", "lp", "--json"]) == 3
    out, err = capsys.readouterr()
    info = json.loads(out)
    assert info["ok"] is False and info["status"] == ["infeasible", "infeasible"]
    assert len(info["failures"]) == 2 and "nothing written" in failed_line(err)
    assert {p.name: p.read_bytes() for p in good.iterdir()} == before
    # the API refuses to write such a result too
    from tomorecon.core import TomoreconError
    from tomorecon.io.cases import load_case
    from tomorecon.pipeline.piv_case import run_piv_case
    from tomorecon.report.piv import write_piv

    res = run_piv_case(load_case(TINY), "lp")
    assert not res.ok and res.failures()[0].startswith("frame 0: lp ended infeasible")
    with pytest.raises(TomoreconError, match="did not succeed"):
        write_piv(res, tmp_path / "api")
    assert not (tmp_path / "api").exists()
    # the main run succeeds but the sweep's reconstruction at one seeding does not
    real = case_mod.solve
    calls = []

    def solve(*args, **kwargs):
        res = real(*args, **kwargs)
        calls.append(res.method)
        if len(calls) > 2:  # frames 0 and 1 of the main run pass, the sweep's do not
            return dataclasses.replace(res, status=SolveStatus.ITERATION_LIMIT,
                                       message="iteration limit reached")
        return res

    monkeypatch.setattr(case_mod, "solve", solve)
    sweep = tmp_path / "sweep"
    assert main(["piv", "--case", TINY, "-o", str(sweep), "--sweep-ppp", "0.03"]) == 3
    line = failed_line(capsys.readouterr().err)
    # the solver's message, then what the reduced path adds (rays left unexplained)
    assert "at ppp 0.03, frame 0: smart ended iteration_limit (iteration limit reached" in line
    assert not sweep.exists() and len(calls) == 4


def test_piv_bad_input(capsys, tmp_path):
    assert main(["piv", "--case", TINY, "-o", str(tmp_path), "--sweep-ppp", "x"]) == 2
    assert main(["piv", "--case", "nope.toml", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("tomorecon: error:") == 2
