"""``tomorecon piv --piv-memory``: parsed before the long run and passed to the PIV."""

from __future__ import annotations

from pathlib import Path

import pytest

from tomorecon.cli import main
from tomorecon.core.errors import TomoreconError

TINY = str(Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml")


class Stop(TomoreconError):
    """Ends the command where the reconstruction would begin (exit status 2)."""


@pytest.mark.parametrize(("text", "budget"), [("512M", 512 << 20), ("2GiB", 2 << 30),
                                              ("1GB", 10**9), (None, None)])
def test_the_budget_reaches_run_piv_case(monkeypatch, capsys, tmp_path, text, budget):
    import tomorecon.pipeline.piv_case as piv_case

    seen = {}

    def fake(case, method, **kw):
        seen.update(kw)
        raise Stop("stopped here")

    monkeypatch.setattr(piv_case, "run_piv_case", fake)
    args = ["piv", "--case", TINY, "-o", str(tmp_path / "out")]
    assert main([*args, "--piv-memory", text] if text else args) == 2
    assert "stopped here" in capsys.readouterr().err
    assert seen.get("memory_budget") == budget  # absent: piv3d's default, 1 GiB


def test_a_bad_size_is_refused_at_once(capsys, tmp_path):
    assert main(["piv", "--case", TINY, "-o", str(tmp_path / "out"), "--piv-memory",
                 "lots"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tomorecon: error: --piv-memory must be a size") and "'lots'" in err
    assert not (tmp_path / "out").exists()
