"""Figures: phase-transition heat maps, method comparison, critical curves, phase-plot CLI."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure

from tomorecon.cli import main
from tomorecon.geometry import cube4
from tomorecon.io.phase_store import PhaseStore
from tomorecon.pipeline.compare import ComparisonRow
from tomorecon.pipeline.phase import PhaseSpec, run_phase_serial
from tomorecon.theory.critical import THRESHOLD_LABELS, THRESHOLD_NAMES, critical_sparsities
from tomorecon.viz.figures import plot_comparison, plot_critical_curves, plot_phase

SPEC = PhaseSpec("cube4", (6, 8), (1.0, 2.0, 3.0), 2, methods=("lp",))
CURVES = ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta")
CURVE_LABELS = [THRESHOLD_LABELS[n] for n in CURVES]
HEAT_TITLES = ["P(unique), x >= 0", "P(unique), x in [0,1]^n", "P(exact recovery), lp"]
# the curves are the closed-form relative sparsities, recomputed by the figure code
# from the same geometry: identical floats
SAME_VALUE_RTOL = 0.0


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("phase") / "tiny.sqlite"
    with PhaseStore(path) as db:  # closed: the rows are in the file, not only in its log
        report = run_phase_serial(SPEC, db)
    assert report.computed == len(SPEC.instances()) == 12
    return path


@pytest.fixture(scope="module")
def spec_rows(store):
    with PhaseStore(store, read_only=True) as db:
        return PhaseSpec.from_json(db.spec_json()), db.rows()


@pytest.fixture(scope="module")
def phase_png(spec_rows, tmp_path_factory):
    path = tmp_path_factory.mktemp("fig") / "phase.png"
    fig = plot_phase(*spec_rows, path)
    return fig, path


def panels(fig):
    """The plotting axes, without the colour bars."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def assert_png(path):
    assert path.is_file()
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    assert float(np.std(img[..., :3])) > 0  # not blank
    return img


def relative(d, name):
    v = critical_sparsities(cube4(d))[name].relative
    return np.nan if v is None else v


def test_plot_phase_panels(phase_png, spec_rows):
    fig, _ = phase_png
    spec, rows = spec_rows
    assert spec == SPEC and len(rows) == 12
    assert isinstance(fig, Figure)
    axes = panels(fig)
    titles = [ax.get_title() for ax in axes]
    assert titles == [*HEAT_TITLES, "mean m_red / n_red", "d = 8"]
    assert "P(unique), x >= 0" in titles and "mean m_red / n_red" in titles
    assert axes[-1].get_xlabel() == "k (particles)"
    for ax in axes[:-1]:
        assert ax.get_xlabel() == "d" and ax.get_ylabel() == "rho = k / d^2"
    assert len(fig.axes) == len(axes) + 4  # one colour bar per heat map
    assert "cube4 (plain), 2 trials per point, seed 0" in fig.get_suptitle()


def test_plot_phase_theory_curves(phase_png):
    fig, _ = phase_png
    for ax in panels(fig)[:3]:
        lines = ax.get_lines()
        assert [ln.get_label() for ln in lines] == CURVE_LABELS
        for ln, name in zip(lines, CURVES, strict=True):
            np.testing.assert_array_equal(ln.get_xdata(), [6, 8])
            np.testing.assert_allclose(ln.get_ydata(), [relative(6, name), relative(8, name)],
                                       rtol=SAME_VALUE_RTOL)
    legend = panels(fig)[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == CURVE_LABELS


def test_plot_phase_heat_maps_hold_the_store(phase_png, spec_rows):
    fig, _ = phase_png
    _, rows = spec_rows
    ax = panels(fig)[0]
    grid = np.asarray(ax.get_images()[0].get_array())
    assert grid.shape == (3, 2)  # rho x d
    for i, rho in enumerate(SPEC.rhos):
        for j, d in enumerate(SPEC.ds):
            vals = [r["unique_orthant"] for r in rows if r["d"] == d and r["rho"] == rho]
            assert len(vals) == 2
            # a mean of two 0/1 values: exact in binary floating point
            assert grid[i, j] == np.mean(vals)


def test_plot_phase_last_panel(phase_png, spec_rows):
    fig, _ = phase_png
    ax = panels(fig)[-1]
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert labels[:4] == [*HEAT_TITLES, "P(overdetermined, full rank)"]
    ks = [SPEC.particles(8, r) for r in SPEC.rhos]  # 64, 128, 192
    for ln in ax.get_lines()[:4]:
        np.testing.assert_array_equal(ln.get_xdata(), ks)
    # threshold markers: vertical lines inside the plotted k range (up to 1.2 k_max)
    crit = critical_sparsities(cube4(8))
    marked = [n for n in CURVES
              if crit[n].k is not None and ks[0] <= crit[n].k <= ks[-1] * 1.2]
    assert len(ax.get_lines()) == 4 + len(marked)
    texts = [t.get_text() for t in ax.texts]
    assert texts == [THRESHOLD_LABELS[n] for n in marked]


def fake_row(d, rho, k, unique, full_rank, m_red, n_red):
    return {"d": d, "rho": rho, "k": k, "unique_orthant": unique, "unique_box": unique,
            "full_rank": full_rank, "m_red": m_red, "n_red": n_red, "methods": {}}


def test_plot_phase_hand_made_rows_mark_thresholds():
    # one d, no methods: four panels; k = 32, 64, 384 brackets tilde k_delta ~ 51.1 and
    # k_crit ~ 377.7 of cube4(8) (k_opt and k_1/delta are absent there)
    spec = PhaseSpec("cube4", (8,), (0.5, 1.0, 6.0), 2)
    rows = [fake_row(8, 0.5, 32, 1, 1, 100, 40), fake_row(8, 0.5, 32, 1, 1, 100, 50),
            fake_row(8, 1.0, 64, 1, 1, 150, 100), fake_row(8, 1.0, 64, 0, 0, 150, 200),
            fake_row(8, 6.0, 384, 0, 0, 200, 400), fake_row(8, 6.0, 384, 0, 0, 200, 400)]
    fig = plot_phase(spec, rows)
    axes = panels(fig)
    assert [ax.get_title() for ax in axes] == [*HEAT_TITLES[:2], "mean m_red / n_red", "d = 8"]
    grid = np.asarray(axes[0].get_images()[0].get_array())
    np.testing.assert_array_equal(grid[:, 0], [1.0, 0.5, 0.0])  # means of 0/1: exact
    ratio = np.asarray(axes[2].get_images()[0].get_array())
    # means of m_red / n_red: 2.5 and 2 -> 2.25; 1.5 and 0.75 -> 1.125; 0.5 (exact binary)
    np.testing.assert_array_equal(ratio[:, 0], [2.25, 1.125, 0.5])
    last = axes[-1]
    lines = last.get_lines()
    assert [ln.get_label() for ln in lines[:3]] == [*HEAT_TITLES[:2],
                                                    "P(overdetermined, full rank)"]
    np.testing.assert_array_equal(lines[2].get_ydata(), [1.0, 0.5, 0.0])
    crit = critical_sparsities(cube4(8))
    assert crit["k_opt"].k is None and crit["k_inv_delta"].k is None
    markers = lines[3:]
    assert len(markers) == 2
    for ln, name in zip(markers, ("tilde_k_delta", "k_crit"), strict=True):
        np.testing.assert_allclose(ln.get_xdata(), [crit[name].k] * 2, rtol=SAME_VALUE_RTOL)
    assert [t.get_text() for t in last.texts] == ["~k_δ", "k_crit"]


def test_plot_phase_png(phase_png):
    _, path = phase_png
    assert_png(path)


def test_plot_phase_without_path_returns_figure(spec_rows):
    fig = plot_phase(*spec_rows)
    assert isinstance(fig, Figure) and len(panels(fig)) == 5


def rows_for(methods, ks):
    return [ComparisonRow(m, k, 2, 1.0 - i * 0.25 - j * 0.1, 0.9 - j * 0.1, float(j), 0.0, 0.01)
            for i, m in enumerate(methods) for j, k in enumerate(ks)]


def test_plot_comparison(tmp_path):
    rows = rows_for(["lp", "mart", "smart"], [10, 40, 80])
    path = tmp_path / "cmp.png"
    fig = plot_comparison(rows, path, title="three methods")
    assert isinstance(fig, Figure)
    axes = fig.axes
    assert len(axes) == 3
    assert [ax.get_ylabel() for ax in axes] == [
        "exact recovery rate", "quality Q (correlation with truth)", "ghost cells"]
    assert all(ax.get_xlabel() == "particles k" for ax in axes)
    for ax, field in zip(axes, ("exact_rate", "quality", "ghosts"), strict=True):
        lines = ax.get_lines()
        assert [ln.get_label() for ln in lines] == ["lp", "mart", "smart"]
        for ln in lines:
            mine = [r for r in rows if r.method == ln.get_label()]
            np.testing.assert_array_equal(ln.get_xdata(), [10, 40, 80])
            np.testing.assert_array_equal(ln.get_ydata(), [getattr(r, field) for r in mine])
    assert fig.get_suptitle() == "three methods"
    assert_png(path)


def test_plot_comparison_one_method():
    fig = plot_comparison(rows_for(["lp"], [5]))
    assert [len(ax.get_lines()) for ax in fig.axes] == [1, 1, 1]


@pytest.fixture(scope="module")
def crit_results():
    return [critical_sparsities(cube4(d)) for d in (20, 30)]


def test_plot_critical_curves(crit_results, tmp_path):
    path = tmp_path / "crit.png"
    fig = plot_critical_curves(crit_results, path)
    assert isinstance(fig, Figure) and len(fig.axes) == 1
    ax = fig.axes[0]
    lines = ax.get_lines()
    assert len(lines) == len(THRESHOLD_NAMES)  # one line per threshold
    assert len({ln.get_label() for ln in lines}) == len(THRESHOLD_NAMES)
    for ln, name in zip(lines, THRESHOLD_NAMES, strict=True):
        np.testing.assert_array_equal(ln.get_xdata(), [20, 30])
        np.testing.assert_allclose(ln.get_ydata(), [relative(20, name), relative(30, name)],
                                   rtol=SAME_VALUE_RTOL)
    assert ax.get_xlabel() == "d" and "k / d^{2}" in ax.get_ylabel()
    assert "cube4 with 4 cameras (closed)" in ax.get_title()
    assert_png(path)


def test_plot_critical_curves_empty():
    with pytest.raises(ValueError, match="at least one"):
        plot_critical_curves([])


def test_cli_phase_plot(store, tmp_path, capsys):
    out_png = tmp_path / "cli.png"
    code = main(["phase-plot", str(store), "-o", str(out_png)])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""
    assert out.strip() == f"figure written to {out_png} (12 instances)"
    assert_png(out_png)


def test_cli_phase_plot_missing_store(tmp_path, capsys):
    missing = tmp_path / "missing.sqlite"
    code = main(["phase-plot", str(missing), "-o", str(tmp_path / "x.png")])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("tomorecon: error: argument store")
    assert not missing.exists() and not (tmp_path / "x.png").exists()


def test_cli_phase_plot_empty_store(tmp_path, capsys):
    path = tmp_path / "empty.sqlite"
    db = PhaseStore(path)
    db.bind(SPEC.to_json())
    db.close()
    code = main(["phase-plot", str(path), "-o", str(tmp_path / "x.png")])
    _, err = capsys.readouterr()
    assert code == 2 and "holds no instances" in err


# -- class 3 of the reliability issue, read side: phase-plot on files from outside --


def _edited_store(store, folder, name, *statements):
    path = folder / name
    shutil.copyfile(store, path)
    con = sqlite3.connect(path)
    for sql in statements:
        con.execute(sql)
    con.commit()
    con.close()
    return path


def test_cli_phase_plot_refuses_files_from_outside_and_changes_nothing(store, tmp_path, capsys):
    data = store.read_bytes()
    (tmp_path / "text.sqlite").write_text("d,rho\n")
    (tmp_path / "random.sqlite").write_bytes(os.urandom(4096))
    (tmp_path / "truncated.sqlite").write_bytes(data[: len(data) // 2 + 7])
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE results (x)")
    con.commit()
    con.close()
    (tmp_path / "dir.sqlite").mkdir()
    spec = json.loads(SPEC.to_json())
    _edited_store(store, tmp_path, "spec-not-json.sqlite",
                  "UPDATE meta SET value = '{oops' WHERE key = 'spec'")
    _edited_store(store, tmp_path, "spec-perturbed-no.sqlite",
                  f"UPDATE meta SET value = '{json.dumps({**spec, 'perturbed': 'no'})}' "
                  f"WHERE key = 'spec'")
    _edited_store(store, tmp_path, "row-flag.sqlite", "UPDATE instances SET unique_box = 7")
    _edited_store(store, tmp_path, "row-outside.sqlite",
                  "UPDATE instances SET rho_index = 9 WHERE trial = 1 AND rho_index = 0 AND d = 6")
    cases = {"text.sqlite": "not an SQLite database", "random.sqlite": "not an SQLite database",
             "truncated.sqlite": "truncated", "foreign.sqlite": "not a tomorecon phase store",
             "dir.sqlite": "is a directory", "spec-not-json.sqlite": "spec: is not JSON",
             "spec-perturbed-no.sqlite": "perturbed: must be true or false",
             "row-flag.sqlite": "unique_box = 7", "row-outside.sqlite": "not an instance",
             "missing.sqlite": "no such file"}
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    for name, words in cases.items():
        code = main(["phase-plot", str(tmp_path / name), "-o", str(tmp_path / "x.png")])
        out, err = capsys.readouterr()
        lines = err.splitlines()
        assert code == 2 and out == "" and len(lines) == 1, err
        assert lines[0].startswith("tomorecon: error: argument store: ") and words in lines[0]
    # nothing written, converted or created (no figure, no -wal or -shm)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before
    assert store.read_bytes() == data


def test_cli_phase_plot_reads_a_read_only_store_without_touching_it(store, tmp_path, capsys):
    folder = tmp_path / "archive"
    folder.mkdir()
    copy = folder / "tiny.sqlite"
    shutil.copyfile(store, copy)
    copy.chmod(0o444)
    folder.chmod(0o555)
    try:
        code = main(["phase-plot", str(copy), "-o", str(tmp_path / "fig.png")])
        assert sorted(p.name for p in folder.iterdir()) == ["tiny.sqlite"]
    finally:
        folder.chmod(0o755)
    assert code == 0 and "(12 instances)" in capsys.readouterr().out
    assert copy.read_bytes() == store.read_bytes()
    assert_png(tmp_path / "fig.png")
