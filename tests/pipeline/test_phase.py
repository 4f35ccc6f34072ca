"""Phase-transition sweeps: Dask, determinism across workers, resume after a kill."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.io.phase_store import PhaseStore
from tomorecon.metrics.phase import half_crossing, summarize
from tomorecon.pipeline.phase import (
    InstanceTask,
    PhaseSpec,
    run_instance,
    run_phase,
    run_phase_serial,
)

SPEC = PhaseSpec("cube4", (6, 8), (0.5, 1.5, 3.0), 2, methods=("lp", "mart"), seed=3)
# columns that must agree between runs (timings differ)
KEYS = ("d", "rho_index", "trial", "rho", "k", "m_red", "n_red", "full_rank",
        "unique_orthant", "unique_box")


def _comparable(rows):
    out = []
    for r in rows:
        methods = {m: (v["error"], v["exact"]) for m, v in r["methods"].items()}
        out.append((tuple(r[k] for k in KEYS), sorted(methods.items())))
    return out


def test_instance_is_a_function_of_its_seed():
    task = InstanceTask(SPEC, 8, 2, 1)
    a, b = run_instance(task), run_instance(task)
    for key in ("k", "m_red", "n_red", "unique", "unique_box", "full_rank"):
        assert a[key] == b[key]
    ma, mb = json.loads(a["methods"]), json.loads(b["methods"])
    for m in ("lp", "mart"):
        assert (ma[m]["error"], ma[m]["exact"]) == (mb[m]["error"], mb[m]["exact"])
    assert a["k"] == round(3.0 * 64)


@pytest.mark.slow
def test_one_and_two_workers_give_identical_stores(tmp_path):
    r1 = run_phase(SPEC, PhaseStore(tmp_path / "one.sqlite"), n_workers=1)
    r2 = run_phase(SPEC, PhaseStore(tmp_path / "two.sqlite"), n_workers=2)
    assert r1.computed == r2.computed == len(SPEC.instances()) and not r1.errors
    serial = run_phase_serial(SPEC, PhaseStore(tmp_path / "serial.sqlite"))
    assert serial.computed == len(SPEC.instances())
    rows = {}
    for name in ("one", "two", "serial"):
        db = PhaseStore(tmp_path / f"{name}.sqlite")
        rows[name] = _comparable(db.rows())
        db.close()
    assert rows["one"] == rows["two"] == rows["serial"]
    # a re-run resumes: nothing left to do
    again = run_phase(SPEC, PhaseStore(tmp_path / "one.sqlite"), n_workers=1)
    assert again.skipped == len(SPEC.instances()) and again.computed == 0


def test_store_rejects_another_sweep(tmp_path):
    run_phase_serial(PhaseSpec("cube4", (4,), (1.0,), 1), PhaseStore(tmp_path / "s.sqlite"))
    with pytest.raises(ValueError, match="holds another sweep"):
        run_phase_serial(PhaseSpec("cube4", (4,), (2.0,), 1), PhaseStore(tmp_path / "s.sqlite"))


@pytest.mark.slow
def test_killed_process_resumes_without_duplicates_or_gaps(tmp_path):
    store = tmp_path / "kill.sqlite"
    argv = [sys.executable, "-m", "tomorecon", "phase", "cube4", "--d", "10,12",
            "--rho", "0.5:4.0:0.5", "--trials", "3", "--workers", "2", "--store", str(store)]
    total = 2 * 8 * 3
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 120
    stored = 0
    while time.time() < deadline:
        time.sleep(0.3)
        if store.exists():
            try:
                stored = sqlite3.connect(store).execute(
                    "SELECT count(*) FROM instances").fetchone()[0]
            except sqlite3.OperationalError:
                continue
            if stored >= 5:
                break
    assert 5 <= stored < total, f"could not catch the sweep mid-way ({stored} rows)"
    os.killpg(proc.pid, signal.SIGKILL)  # the process and its Dask workers, no cleanup
    proc.wait(timeout=30)
    kept = sqlite3.connect(store).execute("SELECT count(*) FROM instances").fetchone()[0]
    assert kept >= stored  # nothing committed was lost
    done = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    assert f"{total}/{total} instances" in done.stdout
    rows = sqlite3.connect(store).execute(
        "SELECT d, rho_index, trial FROM instances").fetchall()
    assert len(rows) == len(set(rows)) == total
    assert set(rows) == {(d, i, t) for d in (10, 12) for i in range(8) for t in range(3)}


def test_summaries_and_half_crossing(tmp_path):
    run_phase_serial(SPEC, PhaseStore(tmp_path / "s.sqlite"))
    db = PhaseStore(tmp_path / "s.sqlite")
    rows = db.rows()
    db.close()
    s = summarize(rows, ["lp", "mart"])
    assert set(s) == {(d, r) for d in (6, 8) for r in (0.5, 1.5, 3.0)}
    for e in s.values():
        assert e["n"] == 2 and 0 <= e["p_unique"] <= 1 and 0 <= e["p_exact_lp"] <= 1
    np.testing.assert_allclose(half_crossing([100, 200, 300], [1.0, 0.6, 0.2]), 225.0)
    assert half_crossing([1, 2], [1.0, 0.9]) is None


def test_bad_specs():
    with pytest.raises(ValueError, match="name"):
        PhaseSpec("cube", (4,), (1.0,), 1)
    with pytest.raises(ValueError, match="rhos"):
        PhaseSpec("cube4", (4,), (0.0,), 1)
    with pytest.raises(ValueError, match="methods"):
        PhaseSpec("cube4", (4,), (1.0,), 1, methods=("art",))
    with pytest.raises(ValueError, match="trials"):
        PhaseSpec("cube4", (4,), (1.0,), 0)


def test_cli_phase_small(tmp_path, capsys):
    from tomorecon.cli import main

    store = tmp_path / "cli.sqlite"
    code = main(["phase", "cube4", "--d", "5", "--rho", "1:2:1", "--trials", "2",
                 "--workers", "1", "--store", str(store)])
    out = capsys.readouterr().out
    assert code == 0 and "4/4 instances" in out
    assert main(["phase", "cube4", "--d", "5", "--rho", "x", "--trials", "2",
                 "--store", str(store)]) == 2


# -- class 4 of the reliability issue: a sweep that cannot succeed, and failed instances --

# (parameters, the parameter named, words of the message); every instance of each would fail
BAD_SWEEPS = [
    ({"name": "cube4", "ds": (0,)}, "ds", "d = 0 is not valid for cube4"),
    ({"name": "cube4", "ds": (4, 1)}, "ds", "d = 1 is not valid"),
    ({"name": "hexagon3", "ds": (5, 6)}, "ds", "d = 6 is not valid for hexagon3"),
    ({"name": "hexagon3-layers", "ds": (4,)}, "ds", "odd"),
    ({"name": "square", "ds": (1,)}, "ds", "d = 1"),
    ({"name": "cube4", "ds": (4,), "n_cameras": 5}, "n_cameras", "must be 4 for cube4"),
    ({"name": "square", "ds": (4,), "n_cameras": 9}, "n_cameras", "3 to 8"),
    ({"name": "cube4", "ds": (4, 4)}, "ds", "lists 4 more than once"),
    ({"name": "cube4", "ds": (4.5,)}, "ds", "integer"),
    ({"name": "cube4", "ds": (4,), "rhos": (1.0, 1.0)}, "rhos", "more than once"),
    ({"name": "cube4", "ds": (4,), "rhos": (float("nan"),)}, "rhos", "positive and finite"),
    ({"name": "cube4", "ds": (4,), "perturbed": "no"}, "perturbed", "true or false"),
    ({"name": "cube4", "ds": (4,), "methods": ("lp", "lp")}, "methods", "more than once"),
    ({"name": "cube4", "ds": (4,), "trials": 0}, "trials", ">= 1"),
]


def test_a_sweep_that_cannot_succeed_is_refused_before_the_store_is_bound(tmp_path):
    path = tmp_path / "s.sqlite"
    for params, parameter, words in BAD_SWEEPS:
        with pytest.raises(TomoreconError, match=words) as info:
            spec = PhaseSpec(**{"rhos": (1.0,), "trials": 1, **params})
            with PhaseStore(path) as store:
                run_phase_serial(spec, store)
        assert info.value.parameter == parameter, params
    # no bad sweep was bound: the corrected one runs in the same store
    with PhaseStore(path) as store:
        report = run_phase_serial(PhaseSpec("cube4", (4,), (1.0,), 1), store)
    assert report.computed == 1


def test_spec_json_from_a_store_is_checked():
    good = json.loads(SPEC.to_json())
    texts = {
        "{not json": "not JSON",
        "[1, 2]": "not a JSON object",
        json.dumps({**good, "colour": "red"}): "unknown keys: colour",
        json.dumps({k: v for k, v in good.items() if k != "ds"}): "lacks the keys: ds",
        json.dumps({**good, "perturbed": "no"}): "perturbed: must be true or false",
        json.dumps({**good, "ds": "6,8"}): "ds: must be a list",
        json.dumps({**good, "trials": True}): "trials",
    }
    for text, words in texts.items():
        with pytest.raises(TomoreconError, match=words):
            PhaseSpec.from_json(text)
    assert PhaseSpec.from_json(SPEC.to_json()) == SPEC


def _one_line_error(capsys):
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert out == "" and len(lines) == 1 and lines[0].startswith("tomorecon: error: "), err
    return lines[0]


def test_cli_phase_refuses_stores_from_outside_before_starting(tmp_path, capsys):
    from tomorecon.cli import main

    (tmp_path / "text.sqlite").write_text("not a database\n")
    (tmp_path / "random.sqlite").write_bytes(os.urandom(4096))
    (tmp_path / "truncated.sqlite").write_bytes(b"SQLite format 3\x00" + bytes(40))
    foreign = tmp_path / "foreign.sqlite"
    con = sqlite3.connect(foreign)
    con.execute("CREATE TABLE t (a)")
    con.commit()
    con.close()
    (tmp_path / "dir.sqlite").mkdir()
    read_only = tmp_path / "ro.sqlite"
    with PhaseStore(read_only) as store:
        store.bind(PhaseSpec("cube4", (4,), (1.0,), 1).to_json())
    read_only.chmod(0o444)
    cases = {"text.sqlite": "not an SQLite database", "random.sqlite": "not an SQLite database",
             "truncated.sqlite": "truncated", "foreign.sqlite": "not a tomorecon phase store",
             "dir.sqlite": "is a directory", "ro.sqlite": "read-only",
             "missing/s.sqlite": "no such folder"}
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    for name, words in cases.items():
        code = main(["phase", "cube4", "--d", "4", "--rho", "1", "--trials", "1",
                     "--store", str(tmp_path / name)])
        line = _one_line_error(capsys)
        assert code == 2 and line.startswith("tomorecon: error: argument --store: ")
        assert words in line
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [*before, "dir.sqlite"])


def test_cli_phase_failures_exit_3_and_the_same_command_retries_them(tmp_path, capsys):
    """Through Dask (one worker): refused sweeps exit 2, failed instances exit 3, rerun 0."""
    from dask.distributed import Client, LocalCluster

    from tomorecon.cli import main

    store = tmp_path / "s.sqlite"
    for d, option in (("0", "--d"), ("5,6", "--d")):
        name = "cube4" if d == "0" else "hexagon3"
        code = main(["phase", name, "--d", d, "--rho", "1", "--trials", "1", "--workers", "1",
                     "--store", str(store)])
        assert code == 2 and f"argument {option}: d = " in _one_line_error(capsys)
    assert not store.exists()  # refused before any store was written or worker started

    flag = tmp_path / "fail"
    flag.write_text("")

    def inject(flag_path):  # runs in the worker: rho index 1 fails while the flag exists
        import os

        import tomorecon.pipeline.phase as phase

        real = phase.run_instance

        def flaky(task):
            if task.rho_index == 1 and os.path.exists(flag_path):
                raise RuntimeError("injected failure")
            return real(task)

        phase.run_instance = flaky

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=50) as cluster, \
            Client(cluster) as client:
        client.run(inject, str(flag))
        argv = ["phase", "cube4", "--d", "4", "--rho", "1,2", "--trials", "2",
                "--scheduler", cluster.scheduler_address, "--store", str(store)]
        code = main(argv)
        out, err = capsys.readouterr()
        assert code == 3, err
        assert out.startswith("incomplete: 2/4 instances")
        assert "2 instance(s) failed and were not stored" in err
        assert "d=4, rho=2.0, trial=" in err and "injected failure" in err
        assert "run the same command again to retry them" in err
        with PhaseStore(store, read_only=True) as db:
            assert {r["rho_index"] for r in db.rows()} == {0}
        flag.unlink()
        code = main(argv)
        out, err = capsys.readouterr()
    assert code == 0 and err == ""
    assert out.startswith("done: 4/4 instances") and "2 already stored, 2 computed" in out


@pytest.mark.parametrize("perturbed", [False, True])
def test_the_box_verdict_of_a_sweep_is_the_box_certificate(perturbed):
    """unique_box skips its LP where the orthant certificate already proved uniqueness;
    against the box certificate computed for every instance."""
    from tomorecon.pipeline.lattice import make_lattice_instance
    from tomorecon.pipeline.phase import InstanceTask, _geometry, run_instance
    from tomorecon.solvers.certificate import certify_unique

    spec = PhaseSpec("cube4", (8,), (1.0, 3.0, 4.5, 6.0), 3, perturbed=perturbed, seed=5)
    geom = _geometry("cube4", 8, None, perturbed, 5)
    seen = set()
    for key in spec.instances():
        row = run_instance(InstanceTask(spec, *key))
        inst = make_lattice_instance(geom, row["k"], np.random.default_rng(
            np.random.SeedSequence(spec.seed, spawn_key=key)))
        box = certify_unique(geom, inst.b, inst.x, box=True)
        assert row["unique_box"] == int(box.unique)
        seen.add((row["unique"], row["unique_box"]))
    assert (1, 1) in seen and any(u == 0 for u, _ in seen)  # both branches ran
