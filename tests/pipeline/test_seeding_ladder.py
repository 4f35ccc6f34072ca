"""The seeding ladder of ``advise --case``: parsing, the crossing, refinement, seeds, resume.

The statistics are checked against hand-computed values on synthetic
:class:`LadderPoint` lists; the runs use ``data_synth/tiny.toml`` (40 x 40 px,
one seeding well under a second). On tiny the quality Q stays near 0.9 at
every ppp from 0.01 to 1 (it does not cross any level within a ladder), while
the missed fraction grows steadily (0.05 at 0.02 ppp, 0.18 at 0.08, 0.53 at
0.32), so the runs require ``missed<=...``: a requirement that actually
crosses within the ladder.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli import main
from tomorecon.core.errors import TomoreconError
from tomorecon.core.threads import using_threads
from tomorecon.io.cases import load_case
from tomorecon.io.ladder_store import LadderStore
from tomorecon.pipeline.seeding_ladder import (
    MAX_PPP,
    LadderPoint,
    LadderSpec,
    Requirement,
    first_crossing,
    ladder_points,
    next_point,
    parse_ppp_ladder,
    parse_requirements,
    rig_thresholds,
    run_instance,
    run_ladder,
)

TINY = Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml"
LOOSE, STRICT = "missed<=0.25", "missed<=0.12"


@pytest.fixture(scope="module")
def case():
    return load_case(str(TINY))


@pytest.fixture(scope="module")
def spec(case):
    return LadderSpec(case, case.reconstruction.method, trials=2, seed=case.seed)


def _point(ppp, n=3, **measures):
    """A LadderPoint with means ``measures`` (value or (mean, half-width))."""
    mean, half = {}, {}
    for k, v in measures.items():
        m, h = v if isinstance(v, tuple) else (v, math.nan)
        mean[k], half[k] = m, h
    return LadderPoint(ppp, n, 100.0 * ppp, mean, {k: 0.1 for k in mean}, half)


def _comparable(rows):
    return [(r["ppp"], r["trial"], r["measures"]) for r in rows]


# -- parse_requirements --------------------------------------------------------------------


def test_parse_requirements_good():
    reqs = parse_requirements(" Q >= 0.75 , ghosts<=0.2,missed <= 0.1 ,position<=1.5")
    assert [(r.name, r.op, r.value) for r in reqs] == [
        ("Q", ">=", 0.75), ("ghosts", "<=", 0.2), ("missed", "<=", 0.1),
        ("position", "<=", 1.5)]
    assert [r.measure for r in reqs] == ["quality", "ghosts", "missed", "position_error"]
    assert str(reqs[0]) == "Q>=0.75"
    assert reqs[0].margin(0.8) == pytest.approx(0.05)
    assert reqs[1].margin(0.3) == pytest.approx(-0.1)


@pytest.mark.parametrize("text,fault", [
    ("bogus>=0.5", "'bogus' is not a measure"),
    ("Q<=0.5", "Q>=VALUE"),
    ("ghosts>=0.2", "ghosts<=VALUE"),
    ("Q>=1.5", "between 0 and 1"),
    ("ghosts<=-1", "finite and >= 0"),
    ("Q>=0.5,Q>=0.7", "Q is required twice"),
    ("Q>=abc", "'abc' in 'Q>=abc' is not a number"),
    ("Q=0.5", "is not NAME>=VALUE"),
    ("", "must list requirements"),
    ("   ", "must list requirements"),
])
def test_parse_requirements_errors_name_parameter_and_fault(text, fault):
    with pytest.raises(TomoreconError) as info:
        parse_requirements(text, "myparam")
    msg = str(info.value)
    assert msg.startswith("myparam: "), msg
    assert fault in msg, msg
    assert info.value.parameter == "myparam"


# -- parse_ppp_ladder ----------------------------------------------------------------------


def test_parse_ppp_ladder_range_includes_stop():
    assert parse_ppp_ladder("0.01:0.05:0.01") == (0.01, 0.02, 0.03, 0.04, 0.05)
    assert parse_ppp_ladder("0.1:0.3:0.1") == (0.1, 0.2, 0.3)  # float steps land on STOP
    assert parse_ppp_ladder("0.1:0.35:0.1") == (0.1, 0.2, 0.3)


def test_parse_ppp_ladder_list_sorted_unique():
    assert parse_ppp_ladder("0.4, 0.1,0.2,0.1") == (0.1, 0.2, 0.4)
    assert parse_ppp_ladder("0.1,0.1000000001,0.3") == (0.1, 0.3)  # rounded to 6 decimals


@pytest.mark.parametrize("text,fault", [
    ("0.1", "at least two seedings"),
    ("0.1,0.1", "at least two seedings"),
    ("0.2:0.1:0.01", "STOP 0.1 is below START 0.2"),
    ("-0.1,0.2", "every ppp must be positive"),
    ("0.1:0.2:-0.1", "every ppp must be positive"),
    ("0.1:0.2", "is not START:STOP:STEP"),
    ("0.1,x", "'x' is not a number"),
])
def test_parse_ppp_ladder_errors(text, fault):
    with pytest.raises(TomoreconError) as info:
        parse_ppp_ladder(text, "ppp")
    assert str(info.value).startswith("ppp: ")
    assert fault in str(info.value), str(info.value)


# -- first_crossing ------------------------------------------------------------------------


def test_first_crossing_interpolates_between_last_pass_and_first_fail():
    q = parse_requirements("Q>=0.75")
    pts = [_point(0.1, quality=0.9), _point(0.2, quality=0.8), _point(0.4, quality=0.7),
           _point(0.8, quality=0.6)]
    # margins 0.15, 0.05, -0.05: 0.2 + 0.2 * 0.05 / 0.10
    assert first_crossing(pts, q) == pytest.approx(0.3)


def test_first_crossing_of_the_monotone_fit():
    # Q 0.9, 0.7, 0.8, 0.6: the nonincreasing least-squares fit pools 0.7 and 0.8 (equal
    # weights) into 0.75, 0.75; against Q>=0.7 the margins are 0.2, 0.05, 0.05, -0.1, so the
    # crossing is 0.4 + 0.4 * 0.05 / 0.15 (on the raw means it would be 0.1 + 0.1 * 2 / 3)
    q = parse_requirements("Q>=0.7")
    pts = [_point(0.1, quality=0.9), _point(0.2, quality=0.69), _point(0.4, quality=0.81),
           _point(0.8, quality=0.6)]
    assert first_crossing(pts, q) == pytest.approx(0.4 + 0.4 * 0.05 / 0.15)
    # a dip that later recovers is pooled away: Q 0.9, 0.7, 0.9 fits to 0.9, 0.8, 0.8
    pts = [_point(0.1, quality=0.9), _point(0.2, quality=0.7), _point(0.4, quality=0.9)]
    assert first_crossing(pts, parse_requirements("Q>=0.75")) == math.inf


def test_first_crossing_zero_and_inf():
    q = parse_requirements("Q>=0.75")
    assert first_crossing([_point(0.1, quality=0.7), _point(0.2, quality=0.6)], q) == 0.0
    assert first_crossing([_point(0.1, quality=0.9), _point(0.2, quality=0.8)], q) == math.inf


def test_first_crossing_min_over_requirements():
    reqs = parse_requirements("Q>=0.75,ghosts<=0.2")
    pts = [_point(0.1, quality=0.9, ghosts=0.0), _point(0.2, quality=0.8, ghosts=0.3),
           _point(0.4, quality=0.7, ghosts=0.5)]
    # Q alone 0.3; ghosts alone: margins 0.2, -0.1 -> 0.1 + 0.1 * 0.2 / 0.3
    assert first_crossing(pts, reqs[:1]) == pytest.approx(0.3)
    assert first_crossing(pts, reqs[1:]) == pytest.approx(0.1 + 0.1 * 2 / 3)
    assert first_crossing(pts, reqs) == pytest.approx(0.1 + 0.1 * 2 / 3)
    # a requirement failing at the first point makes the answer 0 whatever the others say
    assert first_crossing(pts, parse_requirements("Q>=0.75,ghosts<=0.2,missed<=0.1")) == 0.0


def test_first_crossing_sides_hand_computed():
    q = parse_requirements("Q>=0.75")
    pts = [_point(0.1, quality=(0.9, 0.02)), _point(0.2, quality=(0.8, 0.02)),
           _point(0.4, quality=(0.7, 0.02))]
    mean = first_crossing(pts, q)
    pess = first_crossing(pts, q, "pessimistic")
    opt = first_crossing(pts, q, "optimistic")
    assert mean == pytest.approx(0.3)
    assert pess == pytest.approx(0.2 + 0.2 * 0.03 / 0.1)  # margins 0.13, 0.03, -0.07
    assert opt == pytest.approx(0.2 + 0.2 * 0.07 / 0.1)  # margins 0.17, 0.07, -0.03
    # ghosts (smaller is better): the pessimistic end is the upper end of the interval
    g = parse_requirements("ghosts<=0.2")
    pts = [_point(0.1, ghosts=(0.1, 0.05)), _point(0.2, ghosts=(0.3, 0.05))]
    assert first_crossing(pts, g, "pessimistic") == pytest.approx(0.1 + 0.1 * 0.05 / 0.2)
    assert first_crossing(pts, g) == pytest.approx(0.15)
    assert first_crossing(pts, g, "optimistic") == pytest.approx(0.1 + 0.1 * 0.15 / 0.2)


def _random_points(rng):
    n = int(rng.integers(2, 9))
    ppps = np.sort(rng.choice(np.arange(1, 200), size=n, replace=False)) / 200.0
    return [_point(float(p), quality=(float(rng.uniform(0.3, 1.0)), float(rng.uniform(0, 0.2))),
                   ghosts=(float(rng.uniform(0, 1.0)), float(rng.uniform(0, 0.3))))
            for p in ppps]


def test_first_crossing_monotone_in_requirement_level_random():
    rng = np.random.default_rng(16)
    for _ in range(500):
        pts = _random_points(rng)
        q_lo, q_hi = sorted(float(x) for x in rng.uniform(0.2, 1.0, size=2))
        g_lo, g_hi = sorted(float(x) for x in rng.uniform(0.0, 1.2, size=2))
        for side in ("mean", "pessimistic", "optimistic"):
            loose = first_crossing(pts, [Requirement("Q", ">=", q_lo)], side)
            strict = first_crossing(pts, [Requirement("Q", ">=", q_hi)], side)
            assert strict <= loose, (side, q_lo, q_hi, pts)
            loose = first_crossing(pts, [Requirement("ghosts", "<=", g_hi)], side)
            strict = first_crossing(pts, [Requirement("ghosts", "<=", g_lo)], side)
            assert strict <= loose, (side, g_lo, g_hi, pts)
        both = [Requirement("Q", ">=", q_lo), Requirement("ghosts", "<=", g_hi)]
        a = [first_crossing(pts, both, s) for s in ("pessimistic", "mean", "optimistic")]
        assert a[0] <= a[1] <= a[2], a


# -- next_point ----------------------------------------------------------------------------


def test_next_point_bisects_doubles_halves():
    pts = [_point(0.1), _point(0.2), _point(0.4)]
    assert next_point(pts, 0.3) == pytest.approx(0.3)  # midpoint of (0.2, 0.4)
    assert next_point(pts, 0.15) == pytest.approx(0.15)  # midpoint of (0.1, 0.2)
    assert next_point(pts, math.inf) == pytest.approx(0.8)
    assert next_point(pts, 0.0) == pytest.approx(0.05)
    assert next_point([_point(0.3), _point(0.6)], math.inf) == MAX_PPP  # capped at 1
    assert next_point([_point(0.5), _point(MAX_PPP)], math.inf) is None


def test_next_point_brackets_the_failing_step_when_a_measure_is_missing():
    # a ppp with a measure missing (no peak matched) fails outright, so the answer is the
    # ladder point below it exactly; refinement must bisect the step above, where the
    # failure is (bracket() is half-open)
    req = parse_requirements("position<=1.0")
    pts = [_point(0.1, position_error=0.5), _point(0.2, position_error=0.6), _point(0.4)]
    answer = first_crossing(pts, req)
    assert answer == pytest.approx(0.2)
    assert next_point(pts, answer) == pytest.approx(0.3)


# -- seeds and determinism -----------------------------------------------------------------


def test_instance_seeds_distinct_and_repeatable(spec):
    keys = [(p, t) for p in (0.01, 0.02, 0.04, 0.1234567) for t in range(3)]
    seeds = [spec.instance_case(p, t).seed for p, t in keys]
    assert len(set(seeds)) == len(seeds)
    assert seeds == [spec.instance_case(p, t).seed for p, t in keys]
    c = spec.instance_case(0.04, 1)
    assert c.seeding.ppp == 0.04 and c.seeding.count is None
    # another ladder seed gives other seeds
    other = LadderSpec(spec.case, spec.method, trials=2, seed=spec.seed + 1)
    assert other.instance_case(0.04, 1).seed != c.seed


def test_run_instance_deterministic(spec):
    a = run_instance(spec, 0.04, 1)
    b = run_instance(spec, 0.04, 1)
    assert a["measures"] == b["measures"]
    assert (a["ppp"], a["trial"]) == (0.04, 1)
    assert a["measures"]["particles"] == 64  # 0.04 ppp x 1600 px
    c = run_instance(spec, 0.04, 0)
    assert c["measures"] != a["measures"]  # another seeding, other particles


# -- full runs -----------------------------------------------------------------------------


def _run(spec, path, ladder, require, **kw):
    # one kernel thread: on a shared 2-core machine two spinning threads run far slower,
    # and the rows must not depend on it anyway
    with using_threads(1), LadderStore(path) as store:
        res = run_ladder(spec, ladder, parse_requirements(require), store,
                         thresholds=kw.pop("thresholds", False), **kw)
        rows = store.rows()
    return res, rows


def test_stricter_requirement_never_larger_answer_full_run(spec, tmp_path):
    ladder = (0.02, 0.08, 0.16)
    loose, _ = _run(spec, tmp_path / "loose.sqlite", ladder, LOOSE, refine=2, n_workers=0)
    strict, _ = _run(spec, tmp_path / "strict.sqlite", ladder, STRICT, refine=2, n_workers=0)
    assert 0 < loose.answer < math.inf and 0 < strict.answer < math.inf, (loose, strict)
    assert strict.answer <= loose.answer
    assert len(loose.refined) == len(strict.refined) == 2


@pytest.fixture(scope="module")
def serial_run(spec, tmp_path_factory):
    path = tmp_path_factory.mktemp("serial") / "s.sqlite"
    return _run(spec, path, (0.04, 0.16), "missed<=0.2", refine=1, n_workers=0), path


@pytest.fixture(scope="module")
def dask_runs(spec, tmp_path_factory):
    folder = tmp_path_factory.mktemp("dask")
    return [_run(spec, folder / f"w{n}.sqlite", (0.04, 0.16), "missed<=0.2", refine=1,
                 n_workers=n) for n in (1, 2)]


def test_one_and_two_workers_identical(dask_runs):
    (res1, rows1), (res2, rows2) = dask_runs
    assert len(rows1) == 6
    assert _comparable(rows1) == _comparable(rows2)
    assert res1.answer == res2.answer
    assert res1.interval == res2.interval
    assert res1.refined == res2.refined
    assert not (res1.errors or res2.errors)


def test_workers_identical_to_in_process(dask_runs, serial_run):
    # Q once came from BLAS dot products, whose last bits follow OpenBLAS's thread count
    # (one in a Dask worker, every core in process); its sums now have a fixed order
    (res0, rows0), _ = serial_run
    (res1, rows1), _ = dask_runs
    assert res1.refined == res0.refined
    assert [(r["ppp"], r["trial"]) for r in rows1] == [(r["ppp"], r["trial"]) for r in rows0]
    assert _comparable(rows1) == _comparable(rows0)
    assert res1.answer == res0.answer
    assert res1.interval == res0.interval


def test_refinement_adds_the_bracket_midpoint(serial_run):
    (res, rows), _ = serial_run
    req = parse_requirements("missed<=0.2")
    ladder_rows = [r for r in rows if r["ppp"] in (0.04, 0.16)]
    first = first_crossing(ladder_points(ladder_rows, req), req)
    if 0.0 < first < math.inf:
        expect = 0.1  # midpoint of the only step (0.04, 0.16)
    elif first == math.inf:
        expect = 0.32
    else:
        expect = 0.02
    added = sorted({r["ppp"] for r in rows} - {0.04, 0.16})
    assert added == [expect]
    assert res.refined == (expect,)
    assert sum(r["ppp"] == expect for r in rows) == 2
    assert [p.ppp for p in res.points] == sorted([0.04, 0.16, expect])
    assert res.computed == 6 and res.skipped == 0


def test_store_of_another_ladder_refused_and_unchanged(spec, serial_run):
    _, path = serial_run
    before = path.read_bytes()
    for other, word in ((LadderSpec(spec.case, spec.method, trials=3, seed=spec.seed), "trials"),
                        (LadderSpec(spec.case, "mart", trials=2, seed=spec.seed), "method")):
        with LadderStore(path) as store, pytest.raises(TomoreconError) as info:
            run_ladder(other, (0.04, 0.16), parse_requirements("missed<=0.2"), store,
                       refine=0, n_workers=0, thresholds=False)
        msg = str(info.value)
        assert "another" in msg and word in msg, msg
        assert path.read_bytes() == before
    # the same ladder is accepted and recomputes nothing
    (_res, rows), _ = serial_run
    res2, rows2 = _run(spec, path, (0.04, 0.16), "missed<=0.2", refine=1, n_workers=0)
    assert res2.computed == 0 and res2.skipped == 6
    assert _comparable(rows2) == _comparable(rows)


def test_rig_thresholds_in_case_ppp(case, spec, tmp_path, monkeypatch):
    # the one run with thresholds=True: run_ladder calls rig_thresholds(case, ladder)
    ladder = (0.02, 0.08)
    res, _ = _run(spec, tmp_path / "t.sqlite", ladder, "missed<=0.2", refine=0, n_workers=0,
                  thresholds=True)
    thr = res.thresholds
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    pixels = float(np.mean([cam.n_pixels for cam in rig]))
    assert pixels == 40 * 40
    assert thr["pixels_per_camera"] == 1600
    assert "k_crit" in thr["thresholds"]
    found = 0
    for t in thr["thresholds"].values():
        if t["k"] is not None:
            found += 1
            assert t["ppp"] == pytest.approx(t["k"] / 1600, rel=1e-12)
        else:
            assert t["ppp"] is None
    assert found >= 1
    with using_threads(1):
        direct = rig_thresholds(case, ladder)
    assert json.loads(json.dumps(direct)) == thr  # what run_ladder kept
    with LadderStore(tmp_path / "t.sqlite", read_only=True) as store:
        assert json.loads(store.get_meta("thresholds")) == thr
    n = res.answer_particles()
    assert n is None or n == pytest.approx(res.answer * 1600)

    # a rerun takes them from the store, not from a new computation
    import tomorecon.pipeline.seeding_ladder as sl

    def fail(*a, **k):
        raise AssertionError("thresholds recomputed")

    monkeypatch.setattr(sl, "rig_thresholds", fail)
    again, _ = _run(spec, tmp_path / "t.sqlite", ladder, "missed<=0.2", refine=0, n_workers=0,
                    thresholds=True)
    assert again.thresholds == thr and again.computed == 0


# -- the command line ----------------------------------------------------------------------


def _cli(*args):
    return [sys.executable, "-m", "tomorecon", "advise", "--case", str(TINY), *args]


def _count_rows(path):
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            return con.execute("SELECT count(*) FROM instances").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def test_killed_run_resumes_to_the_same_rows(tmp_path):
    args = ["--ppp", "0.1:0.4:0.05", "--trials", "2", "--refine", "1", "--workers", "0",
            "--require", "missed<=0.4", "--no-thresholds"]
    killed = tmp_path / "killed.sqlite"
    proc = subprocess.Popen(_cli(*args, "--store", str(killed)), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 60
    stored = 0
    while time.time() < deadline and proc.poll() is None:
        if killed.exists() and (stored := _count_rows(killed)) >= 1:
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert stored >= 1
    total = 7 * 2 + 2
    assert _count_rows(killed) < total
    again = subprocess.run(_cli(*args, "--store", str(killed)), capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr
    tail = [ln for ln in again.stdout.splitlines() if "already stored" in ln]
    assert tail, again.stdout
    kept = int(tail[0].split(" seedings computed, ")[1].split()[0])
    assert kept >= stored
    clean = tmp_path / "clean.sqlite"
    full = subprocess.run(_cli(*args, "--store", str(clean)), capture_output=True, text=True,
                          timeout=120)
    assert full.returncode == 0, full.stderr
    with LadderStore(killed, read_only=True) as a, LadderStore(clean, read_only=True) as b:
        ra, rb = a.rows(), b.rows()
        assert a.done() == b.done()
    assert len(ra) == total
    assert _comparable(ra) == _comparable(rb)


def test_cli_end_to_end(tmp_path, capsys):
    out, store = tmp_path / "out", tmp_path / "s.sqlite"
    argv = ["advise", "--case", str(TINY), "--ppp", "0.04,0.16", "--trials", "2", "--refine",
            "1", "--workers", "0", "--require", "missed<=0.2", "--store", str(store),
            "--no-thresholds"]
    assert main([*argv, "-o", str(out)]) == 0
    text = capsys.readouterr().out
    header = next(ln for ln in text.splitlines() if ln.strip().startswith("ppp"))
    assert header.split()[-1] == "meets"
    answer = next(ln for ln in text.splitlines() if ln.startswith("Seed at most"))
    assert "ppp" in answer and "interval" in answer
    assert "Q = <E, E*> / (|E| |E*|)" in text
    assert sorted(p.name for p in out.iterdir()) == [
        "advice.json", "advice.md", "ladder.csv", "ladder.png", "manifest.json"]
    lines = (out / "ladder.csv").read_text().splitlines()
    info = json.loads((out / "advice.json").read_text())
    n_ppp = len(info["ladder"]) + len(info["refined"])
    assert n_ppp == 3
    assert len(lines) - 1 == 2 * n_ppp
    assert lines[0].startswith("ppp,trial,")
    assert main([*argv, "--json"]) == 0
    printed = capsys.readouterr().out
    obj = json.loads(printed)
    assert obj["answer_ppp"] == info["answer_ppp"]
    assert obj["interval_ppp"] == info["interval_ppp"]
    assert obj["skipped"] == 6 and obj["computed"] == 0
