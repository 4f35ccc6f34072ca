"""The seeding-ladder store of ``advise --case``: rows, meta, and files it must refuse."""

from __future__ import annotations

import sqlite3

import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.io.ladder_store import LadderStore
from tomorecon.io.phase_store import PhaseStore
from tomorecon.pipeline.phase import PhaseSpec, run_phase_serial

SPEC_JSON = '{"case": "tiny", "method": "smart", "trials": 2}'


def _measures(q, particles=32, position=0.4):
    return {"quality": q, "ghosts": 0.125, "missed": 0.0625, "position_error": position,
            "particles": particles, "n_ghosts": 4, "n_missed": 2, "snr": None,
            "status": "completed"}


ROWS = [
    {"ppp": 0.04, "trial": 1, "measures": _measures(0.91, 64), "seconds": 0.25},
    {"ppp": 0.02, "trial": 0, "measures": _measures(0.89, position=None), "seconds": 0.125},
    {"ppp": 0.02, "trial": 1, "measures": _measures(0.9), "seconds": 0.5},
]


@pytest.fixture
def ladder_file(tmp_path):
    path = tmp_path / "ladder.sqlite"
    with LadderStore(path) as store:
        store.bind(SPEC_JSON)
        for r in ROWS:
            store.add(r)
    return path


@pytest.fixture
def phase_file(tmp_path):
    path = tmp_path / "phase.sqlite"
    with PhaseStore(path) as store:
        run_phase_serial(PhaseSpec("cube4", (4,), (1.0,), 1), store)
    return path


def test_round_trip_of_rows(ladder_file):
    with LadderStore(ladder_file, read_only=True) as store:
        rows = store.rows()
        done = store.done()
        assert store.spec_json() == SPEC_JSON
    expect = sorted(ROWS, key=lambda r: (r["ppp"], r["trial"]))
    assert rows == expect  # measures decoded from JSON, None kept, ordered by key
    assert isinstance(rows[0]["measures"], dict)
    assert done == {(0.02, 0), (0.02, 1), (0.04, 1)}
    assert all(type(p) is float and type(t) is int for p, t in done)


def test_a_stored_key_is_kept(ladder_file):
    with LadderStore(ladder_file) as store:
        store.add({**ROWS[0], "measures": _measures(0.1, 64)})
        rows = store.rows()
    assert len(rows) == 3
    assert next(r for r in rows if r["ppp"] == 0.04)["measures"]["quality"] == 0.91


def test_meta(ladder_file):
    with LadderStore(ladder_file) as store:
        assert store.get_meta("thresholds") is None
        store.set_meta("thresholds", '{"pixels_per_camera": 1600}')
        store.set_meta("thresholds", '{"pixels_per_camera": 1601}')  # replaced
        with pytest.raises(ValueError, match="spec"):
            store.set_meta("spec", "{}")
    with LadderStore(ladder_file, read_only=True) as store:
        assert store.get_meta("thresholds") == '{"pixels_per_camera": 1601}'
        assert store.get_meta("spec") == SPEC_JSON
        with pytest.raises(TomoreconError, match="read-only"):
            store.set_meta("x", "y")


def test_rebinding_to_another_ladder_refused(ladder_file):
    with LadderStore(ladder_file) as store, pytest.raises(TomoreconError) as info:
        store.bind('{"case": "tiny", "method": "smart", "trials": 3}')
    assert "trials 2 there, 3 here" in str(info.value)


@pytest.mark.parametrize("read_only", [False, True])
def test_phase_store_refused_as_ladder_store(phase_file, read_only):
    before = phase_file.read_bytes()
    with pytest.raises(TomoreconError) as info:
        LadderStore(phase_file, read_only=read_only, label="argument --store")
    msg = str(info.value)
    assert msg.startswith("argument --store: ")
    assert "not a tomorecon seeding-ladder store" in msg, msg
    assert "left unchanged" in msg
    assert phase_file.read_bytes() == before


@pytest.mark.parametrize("read_only", [False, True])
def test_ladder_store_refused_as_phase_store(ladder_file, read_only):
    before = ladder_file.read_bytes()
    with pytest.raises(TomoreconError) as info:
        PhaseStore(ladder_file, read_only=read_only)
    assert "not a tomorecon phase store" in str(info.value), str(info.value)
    assert ladder_file.read_bytes() == before


def test_text_file_refused(tmp_path):
    path = tmp_path / "notes.sqlite"
    path.write_text("ppp,trial\n0.02,0\n")
    with pytest.raises(TomoreconError, match="not an SQLite database"):
        LadderStore(path)
    assert path.read_text() == "ppp,trial\n0.02,0\n"


def test_edited_row_named(ladder_file):
    con = sqlite3.connect(ladder_file)
    con.execute("UPDATE instances SET measures='{not json' WHERE ppp=0.04 AND trial=1")
    con.commit()
    con.close()
    with LadderStore(ladder_file, read_only=True) as store, \
            pytest.raises(TomoreconError) as info:
        store.rows()
    msg = str(info.value)
    assert "damaged row (0.04, 1)" in msg and "not JSON" in msg, msg


def test_row_lacking_a_measure_named(ladder_file):
    con = sqlite3.connect(ladder_file)
    con.execute("""UPDATE instances SET measures='{"quality": 0.9}' WHERE ppp=0.02 AND trial=0""")
    con.commit()
    con.close()
    with LadderStore(ladder_file, read_only=True) as store, \
            pytest.raises(TomoreconError) as info:
        store.rows()
    assert "damaged row (0.02, 0)" in str(info.value) and "lacks" in str(info.value)


def test_read_only_missing_file(tmp_path):
    path = tmp_path / "missing.sqlite"
    with pytest.raises(TomoreconError, match="no such file"):
        LadderStore(path, read_only=True)
    assert not path.exists()
