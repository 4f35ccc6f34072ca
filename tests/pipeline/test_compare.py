"""Method comparison on identical lattice instances: rows, files and the CLI."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
import pytest

from tomorecon.cli import main
from tomorecon.geometry import cube4
from tomorecon.pipeline.compare import COLUMNS, ComparisonRow, compare_methods
from tomorecon.report.comparison import write_comparison

HEADER = ["method", "particles", "trials", "exact_rate", "quality", "ghosts", "missed",
          "seconds"]
MD_HEADER = "| method | particles | trials | exact recovery | Q | ghost cells | missed | seconds |"
# an LP reconstruction at k = 10 on 512 cells is exact: Q = 1 up to HiGHS rounding
LP_Q_TOL = 1e-9
# Q is a normalised inner product: at most 1 but for the rounding of its sums
Q_ROUNDING = 1e-12
# the CSV writes exact_rate with 4 decimals, quality with 6, ghosts/missed with 3
CSV_TOL = {"exact_rate": 5e-5, "quality": 5e-7, "ghosts": 5e-4, "missed": 5e-4}
PARTICLES = [10, 60]
TRIALS = 2


def outcome(row: ComparisonRow) -> tuple:
    """Everything but the wall-clock time."""
    return (row.method, row.particles, row.trials, row.exact_rate, row.quality, row.ghosts,
            row.missed)


@pytest.fixture(scope="module")
def geom():
    return cube4(8)


@pytest.fixture(scope="module")
def rows(geom):
    return compare_methods(geom, PARTICLES, ["lp", "mart"], TRIALS)


def test_rows(rows, geom):
    assert len(rows) == 4
    assert [(r.method, r.particles) for r in rows] == [
        ("lp", 10), ("lp", 60), ("mart", 10), ("mart", 60)]
    for r in rows:
        assert r.trials == TRIALS
        assert 0.0 <= r.exact_rate <= 1.0
        assert r.exact_rate in (0.0, 0.5, 1.0)  # a mean of two booleans, exact in binary
        assert 0.0 <= r.quality <= 1.0 + Q_ROUNDING  # Q of nonnegative volumes, Cauchy-Schwarz
        assert 0 <= r.ghosts <= geom.n_cells and 0 <= r.missed <= r.particles
        assert r.seconds > 0
    lp10 = rows[0]
    assert lp10.exact_rate == 1.0 and lp10.ghosts == 0.0 and lp10.missed == 0.0
    np.testing.assert_allclose(lp10.quality, 1.0, rtol=0, atol=LP_Q_TOL)


def test_same_seed_same_result(rows, geom):
    again = compare_methods(geom, PARTICLES, ["lp", "mart"], TRIALS, seed=0)
    assert [outcome(r) for r in again] == [outcome(r) for r in rows]


def test_instances_do_not_depend_on_the_method_list(rows, geom):
    # every method sees the same instances: a method's results are the same whether it
    # runs alone, first or second
    alone = compare_methods(geom, PARTICLES, ["mart"], TRIALS)
    swapped = compare_methods(geom, PARTICLES, ["mart", "lp"], TRIALS)
    assert [outcome(r) for r in alone] == [outcome(r) for r in rows[2:]]
    assert [outcome(r) for r in swapped] == [outcome(r) for r in rows[2:] + rows[:2]]


def test_another_seed_draws_other_instances(geom):
    # mart's Q at k = 60 depends on the instance; three seeds cannot all agree
    qs = {compare_methods(geom, [60], ["mart"], 1, seed=s)[0].quality for s in (0, 1, 2)}
    assert len(qs) > 1


def test_progress_is_called_per_instance(geom):
    calls = []
    compare_methods(geom, [5, 7], ["lp"], 3, progress=lambda d, t, eta: calls.append((d, t)))
    assert calls == [(i, 6) for i in range(1, 7)]


@pytest.mark.parametrize("kwargs, match", [
    ({"particles": [0]}, "particles"),
    ({"particles": [513]}, "particles"),
    ({"trials": 0}, "trials"),
])
def test_bad_arguments(geom, kwargs, match):
    args = {"particles": [10], "methods": ["lp"], "trials": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        compare_methods(geom, **args)


def test_write_comparison(rows, tmp_path):
    out = tmp_path / "nested" / "cmp"
    files = write_comparison(rows, out, "cube4 d=8 test")
    for key, name in (("markdown", "compare.md"), ("csv", "compare.csv"),
                      ("figure", "compare.png")):
        assert files[key] == out / name and files[key].is_file()
        assert files[key].stat().st_size > 0
    assert list(COLUMNS) == HEADER
    with open(out / "compare.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert table[0] == HEADER
    body = [dict(zip(HEADER, line, strict=True)) for line in table[1:]]
    assert [(b["method"], int(b["particles"])) for b in body] == [
        (r.method, r.particles) for r in rows]
    assert len({(b["method"], b["particles"]) for b in body}) == len(body) == 4
    for b, r in zip(body, rows, strict=True):
        assert int(b["trials"]) == r.trials
        for field, tol in CSV_TOL.items():
            np.testing.assert_allclose(float(b[field]), getattr(r, field), rtol=0, atol=tol)
    md = (out / "compare.md").read_text().splitlines()
    assert md[0] == "# cube4 d=8 test"
    assert MD_HEADER in md
    i = md.index(MD_HEADER)
    assert md[i + 1] == "|---|---|---|---|---|---|---|---|"
    assert len(md) == i + 2 + len(rows) + 2  # the rows, a blank line, Q's definition
    assert md[-1].startswith("Q = <E, E*>")
    assert md[i + 2].startswith("| lp | 10 | 2 | 1.00 | 1.0000 | 0.0 | 0.0 |")
    assert files["table"].splitlines()[0] == MD_HEADER
    assert (out / "compare.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_write_comparison_into_existing_folder(rows, tmp_path):
    write_comparison(rows[:1], tmp_path, "one row")
    with open(tmp_path / "compare.csv", newline="") as fh:
        assert len(list(csv.reader(fh))) == 2
    # a second write replaces the files
    write_comparison([dataclasses.replace(rows[0], method="l1"), *rows[1:2]], tmp_path, "two")
    with open(tmp_path / "compare.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert [t[0] for t in table] == ["method", "l1", "lp"]


def test_cli_compare(capsys, tmp_path):
    code = main(["compare", "cube4", "--d", "8", "--particles", "10,40", "--methods",
                 "lp,smart", "--trials", "2", "-o", str(tmp_path)])
    out, err = capsys.readouterr()
    assert code == 0 and err == ""  # no progress bar when stderr is not a terminal
    for name in ("compare.md", "compare.csv", "compare.png"):
        assert (tmp_path / name).is_file()
    with open(tmp_path / "compare.csv", newline="") as fh:
        table = list(csv.reader(fh))
    assert table[0] == HEADER
    assert [(t[0], t[1], t[2]) for t in table[1:]] == [
        ("lp", "10", "2"), ("lp", "40", "2"), ("smart", "10", "2"), ("smart", "40", "2")]
    assert out.startswith("cube4 d=8, 4 cameras, plain, 2 trials\n")
    assert MD_HEADER in out and "wrote " in out


@pytest.mark.parametrize("methods", ["lp,foo", ",", "LP"])
def test_cli_compare_bad_methods(capsys, tmp_path, methods):
    code = main(["compare", "cube4", "--d", "8", "--particles", "10", "--methods", methods,
                 "-o", str(tmp_path / "c")])
    out, err = capsys.readouterr()
    assert code == 2 and out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("tomorecon: error: argument --methods")
    assert not (tmp_path / "c").exists()
