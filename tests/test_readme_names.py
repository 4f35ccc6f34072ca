"""Every name the README's table lists imports from where the table says."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
#: Words in code font in the table that are not importable names: solve's methods,
#: and the method ``lift`` of a reduced system.
NOT_NAMES = {"lp", "l1", "mart", "smart", "ipr", "lift"}


def _table_rows() -> list[tuple[list[str], list[str]]]:
    """(packages, names) per row of the table under "What is here"."""
    text = README.read_text()
    section = text[text.index("## What is here"):]
    rows = []
    for line in section.splitlines():
        if not line.startswith("| ") or line.startswith("| stage") or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        packages = re.findall(r"`(tomorecon[\w.]*)`", cells[1])
        if packages == ["tomorecon"]:
            continue  # the cli row lists commands, not names
        names = []
        for code in re.findall(r"`([^`]+)`", cells[2]):
            name = re.match(r"[A-Za-z_]\w*", code)
            # identifiers, with or without a call signature; not method names or attributes
            if name and (code == name.group(0) or code.startswith(name.group(0) + "(")) and (
                    name.group(0) not in NOT_NAMES):
                names.append(name.group(0))
        rows.append((packages, names))
    return rows


ROWS = _table_rows()
PAIRS = [(pkgs, name) for pkgs, names in ROWS for name in names]


def test_the_table_lists_every_stage():
    listed = {p.split(".")[1] for pkgs, _ in ROWS for p in pkgs}
    assert {"core", "camera", "geometry", "projection", "theory", "solvers", "synthesis",
            "metrics", "piv", "pipeline", "io", "viz", "report"} <= listed
    assert len(PAIRS) > 40


@pytest.mark.parametrize("packages,name", PAIRS, ids=[f"{p[0]}.{n}" for p, n in PAIRS])
def test_readme_name_imports_from_its_package(packages, name):
    found = [p for p in packages if hasattr(importlib.import_module(p), name)]
    assert found, f"{name} is not importable from {' or '.join(packages)}"
