"""``tomorecon advise NAME --d D --measure``: one table, the guarantee beside the measurement."""

from __future__ import annotations

import json

from tomorecon.cli import main


def test_measure_table_and_json(capsys):
    argv = ["advise", "cube4", "--d", "6", "--measure", "--trials", "2", "--seed", "2"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    header = next(i for i, line in enumerate(lines) if "measured 50 % k" in line)
    assert "guarantee k" in lines[header] and "interval" in lines[header]
    assert lines[header + 1].split()[0] == "plain"
    assert lines[header + 2].split()[0] == "perturbed"
    assert "holds with high probability" in out and "half of random seedings" in out
    assert main([*argv, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    plain, perturbed = info["matrices"]
    assert (plain["matrix"], perturbed["matrix"]) == ("plain", "perturbed")
    assert plain["guarantee"]["criterion"] == "tilde_k_delta"
    assert perturbed["measured"]["perturbed"] is True
    assert plain["measured"]["trials"] == 2 and plain["measured"]["seed"] == 2
    # the table prints the JSON's estimate
    k50 = plain["measured"]["k50"]
    assert k50 is None or f"{k50:.0f}" in lines[header + 1]
