"""``tomorecon reproduce``: every figure in quick mode, its summary checked against its store."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli import main
from tomorecon.io.phase_store import PhaseStore
from tomorecon.metrics.phase import summarize
from tomorecon.pipeline.lattice import lattice_thresholds
from tomorecon.pipeline.paper import (
    FIGURE_NAMES,
    FULL_SCALE,
    fig10_rhos,
    figure_sweeps,
    transition_tasks,
)
from tomorecon.report.paper import figure_files, read_csv

PHASE_FIGURES = ("fig4", "fig8", "fig9", "fig10")


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("paper")
    assert main(["reproduce", "all", "--quick", "-o", str(folder), "--workers", "2"]) == 0
    return folder


@pytest.mark.parametrize("name", FIGURE_NAMES)
def test_every_figure_writes_its_summary_provenance_and_pictures(out, name):
    folder = out / name
    info = json.loads((folder / f"{name}.json").read_text())
    assert info["scale"] == "quick" and info["seed"] == 2013 and info["seconds"] >= 0
    assert info["command"].startswith("tomorecon reproduce")
    assert info["paper"] == FULL_SCALE[name][0]
    for f in figure_files(name):
        data = (folder / f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert read_csv(folder / ("transitions.csv" if name == "transitions" else f"{name}.csv"))
    assert not list(folder.glob(".*.tmp*")), "a temporary file was left behind"


@pytest.mark.parametrize("name", PHASE_FIGURES)
def test_the_summary_is_the_store_summarized(out, name):
    """The CSV against an independent summary of the raw rows (metrics.phase.summarize)."""
    rows = read_csv(out / name / f"{name}.csv")
    for sweep in figure_sweeps(name, quick=True):
        with PhaseStore(out / "stores" / name / f"{sweep.label}.sqlite", read_only=True) as db:
            stored = db.rows()
        assert len(stored) == len(sweep.spec.instances())
        oracle = summarize(stored)
        mine = [r for r in rows if r["sweep"] == sweep.label]
        assert len(mine) == len(oracle)
        for r in mine:
            e = oracle[(r["d"], r["rho"])]
            assert r["trials"] == e["n"] == sweep.spec.trials and r["k"] == e["k"]
            for field in ("p_unique", "p_unique_box", "p_full_rank"):
                assert r[field] == pytest.approx(e[field], rel=1e-5)  # 6 digits in the CSV
            assert r["ratio"] == pytest.approx(e["ratio"], rel=1e-5)


@pytest.mark.parametrize("name", PHASE_FIGURES)
def test_counts_and_intervals_are_consistent(out, name):
    for r in read_csv(out / name / f"{name}.csv"):
        for field in ("unique", "unique_box", "full_rank"):
            s, p = r[field], r[f"p_{field}"]
            assert 0 <= s <= r["trials"] and p == pytest.approx(s / r["trials"], rel=1e-5)
            assert r[f"p_{field}_low"] <= p <= r[f"p_{field}_high"]
        # the box lies in the orthant: unique there means unique in the box
        assert r["unique_box"] >= r["unique"]
        assert r["k"] == round(r["rho"] * r["d"] ** (2 if r["geometry"] == "cube4" else 1))


def test_the_figure_is_drawn_from_the_csv_alone(out, tmp_path):
    """Copy only the summary and provenance: --redraw draws the same picture, byte for byte."""
    for name in ("fig9", "transitions"):
        (tmp_path / name).mkdir()
        for f in (out / name).iterdir():
            if f.suffix in (".csv", ".json"):
                (tmp_path / name / f.name).write_bytes(f.read_bytes())
        assert main(["reproduce", name, "--redraw", "-o", str(tmp_path)]) == 0
        for f in figure_files(name):
            assert (tmp_path / name / f).read_bytes() == (out / name / f).read_bytes()
    assert not (tmp_path / "stores").exists()


def test_a_rerun_resumes_from_the_stores(out):
    before = (out / "fig9" / "fig9.csv").read_text()
    assert main(["reproduce", "fig9", "--quick", "-o", str(out), "--workers", "1"]) == 0
    info = json.loads((out / "fig9" / "fig9.json").read_text())
    assert all(part["instances computed now"] == 0 for part in info["parts"].values())
    assert (out / "fig9" / "fig9.csv").read_text() == before


def test_transition_rows_bracket_their_crossing(out):
    rows = read_csv(out / "transitions" / "transitions.csv")
    points = read_csv(out / "transitions" / "transitions_points.csv")
    assert {r["key"] for r in rows} == {t.key for t in transition_tasks(quick=True)}
    for r in rows:
        mine = sorted((p for p in points if p["key"] == r["key"]), key=lambda p: p["k"])
        assert sum(p["trials"] for p in mine) == r["n_instances"]
        if r["k50"] is None:
            continue
        # the crossing of the fitted rate lies between evaluated points on either side of 1/2
        assert any(p["k"] <= r["k50"] and p["p"] >= 0.5 for p in mine)
        assert any(p["k"] >= r["k50"] and p["p"] < 0.5 for p in mine)
        if r["k_low"] is not None:
            assert r["k_low"] <= r["k50"]
            assert next(p for p in mine if p["k"] == r["k_low"])["p_low"] > 0.5
        if r["k_high"] is not None:
            assert r["k50"] <= r["k_high"]
            assert next(p for p in mine if p["k"] == r["k_high"])["p_high"] < 0.5
        scale = r["d"] ** (2 if r["geometry"] == "cube4" else 1)
        assert r["rho50"] == pytest.approx(r["k50"] / scale, rel=1e-5)


def test_fig10_takes_its_range_per_d_from_the_theory():
    for d in (12, 16, 20, 24, 28):
        rhos = np.array(fig10_rhos(d))
        c = lattice_thresholds("cube4", d)
        assert np.all(np.diff(rhos) > 0) and rhos.size == 12
        assert rhos[0] * d ** 2 == pytest.approx(0.8 * c["tilde_k_delta"].k, abs=0.01 * d ** 2)
        top = min(2.0 * c["k_crit"].k, d ** 3 / 2)
        assert rhos[-1] * d ** 2 == pytest.approx(top, abs=0.01 * d ** 2)
        # the transitions measured so far (1.3 to 1.8 k_crit) lie inside the range
        assert rhos[0] * d ** 2 < 1.3 * c["k_crit"].k and 1.8 * c["k_crit"].k < rhos[-1] * d ** 2


def test_the_full_scale_meets_the_issue_where_it_says_so():
    fig9 = figure_sweeps("fig9")
    fine30 = [s for s in fig9 if s.spec.ds == (30,) and s.label.endswith("fine")]
    assert {s.spec.trials for s in fine30} == {100}  # at least 100 trials near the transitions
    assert {s.spec.perturbed for s in fine30} == {False, True}
    assert {d for s in fig9 for d in s.spec.ds} == {30, 40}
    # every sweep has its own seed stream, shared by plain and perturbed (same particles)
    for name in PHASE_FIGURES:
        sweeps = figure_sweeps(name)
        assert {s.spec.perturbed for s in sweeps} == {False, True}
        assert len({s.label for s in sweeps}) == len(sweeps)
    cams = {t.n_cameras for t in transition_tasks() if t.name == "square"}
    assert cams == set(range(3, 9))


def test_the_summary_csv_reads_back_typed(tmp_path):
    from tomorecon.report.paper import write_csv

    path = write_csv(tmp_path / "x.csv", ("a", "b", "c"), [{"a": 1, "b": 0.5, "c": None}])
    with open(path) as fh:
        assert list(csv.reader(fh)) == [["a", "b", "c"], ["1", "0.5", ""]]
    assert read_csv(path) == [{"a": 1, "b": 0.5, "c": None}]


GALLERY = Path(__file__).resolve().parents[2] / "docs" / "gallery" / "paper"


@pytest.mark.parametrize("name", FIGURE_NAMES)
def test_the_committed_findings_follow_from_the_committed_csv(name):
    """docs/paper.md quotes findings.md; findings.md is what the committed CSV gives."""
    from tomorecon.report.paper import findings_markdown

    folder = GALLERY / name
    assert (folder / "findings.md").is_file(), f"{name}: run tomorecon reproduce {name}"
    info = json.loads((folder / f"{name}.json").read_text())
    assert info["scale"] == "full" and info["seed"] == 2013
    assert findings_markdown(name, folder) in (folder / "findings.md").read_text()
    for f in figure_files(name):
        assert (folder / f).stat().st_size > 50_000


def test_a_figure_folder_with_files_of_the_users_is_refused_before_any_work(tmp_path, capsys):
    (tmp_path / "fig9").mkdir()
    (tmp_path / "fig9" / "my notes.txt").write_text("mine")
    assert main(["reproduce", "fig9", "--quick", "-o", str(tmp_path), "--workers", "1"]) == 2
    assert "my notes.txt" in capsys.readouterr().err
    assert (tmp_path / "fig9" / "my notes.txt").read_text() == "mine"
    assert not (tmp_path / "stores").exists()


def test_a_failed_redraw_leaves_the_folder_as_it_was(out, tmp_path, monkeypatch):
    """The folder is swapped in whole: a drawing that fails half-way changes nothing."""
    import shutil

    from tomorecon.viz import paper_figures

    shutil.copytree(out / "transitions", tmp_path / "transitions")
    before = {p.name: p.read_bytes() for p in (tmp_path / "transitions").iterdir()}

    def broken(*args, **kwargs):
        raise RuntimeError("drawing failed")

    # the cube's picture is drawn, then the square's fails
    monkeypatch.setattr(paper_figures, "plot_transitions_square", broken)
    with pytest.raises(RuntimeError, match="drawing failed"):
        from tomorecon.report.paper import redraw

        redraw("transitions", tmp_path)
    after = {p.name: p.read_bytes() for p in (tmp_path / "transitions").iterdir()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["transitions"]  # no hidden folder left
