"""One lattice instance at its edges (issue 12, class 5): K = 0 has a defined,
NaN-free answer for every method, and the arguments are checked by name
before anything is built or solved.

K = 0 means b = 0: every cell is crossed by a zero measurement, so x = 0 is the
only solution. Every method must find it exactly, the certificate must call it
unique in the orthant and the box, and Q is 1 (an empty volume reconstructed as
empty; see reconstruction_quality).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from tomorecon.cli import main
from tomorecon.core.errors import TomoreconError
from tomorecon.geometry import cube4
from tomorecon.pipeline.lattice import (
    make_lattice_instance,
    reconstruct_instance,
    run_lattice_instance,
)
from tomorecon.solvers import METHODS


def _strict(text: str):
    """json.loads refusing NaN and Infinity, as strict JSON readers do."""
    def refuse(name):
        raise AssertionError(f"{name} in the output")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name, d", [("cube4", 6), ("square", 8), ("hexagon3", 5)])
@pytest.mark.parametrize("intensity", ["binary", "uniform"])
def test_no_particles_is_exact_unique_and_nan_free(name, d, method, intensity):
    rep = run_lattice_instance(name, d, 0, method, intensity=intensity)
    n = rep.instance.geometry.n_cells
    np.testing.assert_array_equal(rep.result.x, np.zeros(n))
    assert rep.result.ok and rep.exact and rep.max_error == 0.0
    assert rep.quality == 1.0
    assert (rep.n_ghosts, rep.n_missed) == (0, 0)
    assert rep.result.reduced.shape == (0, 0)
    if method == "lp":
        assert rep.verdict.unique is True and "proven empty" in rep.verdict.message
        if intensity == "binary":
            assert rep.verdict_box.unique is True
    info = rep.to_dict()
    _strict(json.dumps(info))  # every value is a number, a string, a bool or null
    assert info["m_red"] == info["n_red"] == 0 and info["quality"] == 1.0


@pytest.mark.parametrize("argv", [
    [],
    ["--json"],
    ["--method", "mart", "--json"],
    ["--method", "l1"],
])
def test_cli_with_no_particles(argv, capsys):
    code = main(["reconstruct", "--geometry", "cube4", "--d", "6", "--particles", "0", *argv])
    out = capsys.readouterr().out
    assert code == 0
    if "--json" in argv:
        info = _strict(out)
        assert info["exact"] is True and info["quality"] == 1.0
        if "--method" not in argv:
            assert info["unique"] is True and info["unique_box"] is True
        return
    # the table: a label, two or more spaces, the value
    lines = dict(re.split(r"\s{2,}", line.strip(), maxsplit=1) for line in out.splitlines())
    assert lines["exact"].startswith("yes")
    assert lines["quality Q"].startswith("1.0000 (correlation with the true volume")
    if "--method" not in argv:
        assert lines["method"] == "lp (HiGHS ipm)"
        assert lines["unique"].startswith("yes") and "proven empty" in lines["unique"]
        assert lines["unique in [0,1]^n"] == "yes"
    assert "nan" not in out.lower()


GEOM = cube4(4)
INST = make_lattice_instance(GEOM, 3, 0)

MAKE_BAD = [
    ({"geom": "cube4"}, TypeError, "geom must be a LatticeGeometry"),
    ({"geom": GEOM.A}, TypeError, "geom must be a LatticeGeometry"),
    ({"n_particles": -1}, TomoreconError, "n_particles must be an integer from 0 to 64"),
    ({"n_particles": GEOM.n_cells + 1}, TomoreconError, "n_particles must be an integer"),
    ({"n_particles": 2.5}, TomoreconError, "n_particles must be an integer"),
    ({"intensity": "grey"}, TomoreconError, "intensity must be 'binary' or 'uniform'"),
    ({"rng": -3}, TomoreconError, "rng must be"),
]


@pytest.mark.parametrize("kwargs, exc, word", MAKE_BAD, ids=range(len(MAKE_BAD)))
def test_make_lattice_instance_names_bad_input(kwargs, exc, word):
    args = {"geom": GEOM, "n_particles": 3, **kwargs}
    with pytest.raises(exc, match=word):
        make_lattice_instance(args.pop("geom"), args.pop("n_particles"), **args)


RECONSTRUCT_BAD = [
    ({"instance": GEOM}, TypeError, "instance must be a LatticeInstance"),
    ({"instance": {"x": INST.x}}, TypeError, "instance must be a LatticeInstance"),
    ({"method": "bogus"}, TomoreconError, "method must be one of"),
    ({"exact_tol": -1e-6}, TomoreconError, "exact_tol must be >= 0"),
    ({"exact_tol": float("nan")}, TomoreconError, "exact_tol must be finite"),
    ({"ghost_threshold": -0.1}, TomoreconError, "ghost_threshold must be >= 0"),
    ({"ghost_threshold": "0.1"}, TomoreconError, "ghost_threshold must be a real number"),
    ({"certify": "yes"}, TomoreconError, "certify must be True or False"),
    ({"time_limit": -1.0}, TomoreconError, "time_limit must be > 0"),
    ({"n_sweeps": 5}, TomoreconError, "unknown option n_sweeps"),
]


@pytest.mark.parametrize("kwargs, exc, word", RECONSTRUCT_BAD, ids=range(len(RECONSTRUCT_BAD)))
def test_reconstruct_instance_names_bad_input(kwargs, exc, word):
    args = {"instance": INST, **kwargs}
    with pytest.raises(exc, match=word):
        reconstruct_instance(args.pop("instance"), **args)


RUN_BAD = [
    ({"seed": -1}, "seed must be an integer >= 0"),
    ({"seed": "0"}, "seed must be an integer"),
    ({"seed": 1.5}, "seed must be an integer"),
    ({"perturbed": "no"}, "perturbed must be True or False"),
    ({"method": "art"}, "method must be one of"),
    ({"intensity": "grey"}, "intensity must be 'binary' or 'uniform'"),
    ({"exact_tol": -1.0}, "exact_tol must be >= 0"),
    ({"ghost_threshold": float("inf")}, "ghost_threshold must be finite"),
    ({"n_particles": -2}, "n_particles must be an integer from 0"),
]


@pytest.mark.parametrize("kwargs, word", RUN_BAD, ids=range(len(RUN_BAD)))
def test_run_lattice_instance_names_bad_input(kwargs, word):
    args = {"name": "cube4", "d": 4, "n_particles": 3, **kwargs}
    with pytest.raises(TomoreconError, match=word):
        run_lattice_instance(args.pop("name"), args.pop("d"), args.pop("n_particles"), **args)
