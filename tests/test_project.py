"""Project-level promises: the README's two commands, CI, lint, examples."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def readme_command(marker: str) -> str:
    text = (ROOT / "README.md").read_text()
    match = re.search(rf"<!-- {marker} -->\s*```bash\n(.+?)\n```", text, re.S)
    assert match, f"README.md has no code block after <!-- {marker} -->"
    return match.group(1).strip()


def test_readme_has_exactly_two_setup_commands():
    text = (ROOT / "README.md").read_text()
    assert len(re.findall(r"pip install", text)) == 2
    main, test = readme_command("main-command"), readme_command("test-command")
    assert "\n" not in main and "\n" not in test
    assert main.endswith("tomorecon demo")
    assert "'.[test]'" in test and test.endswith("python -m pytest")


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "<!-- test-command -->" in ci and "README.md" in ci
    # the extraction in .ci/run yields exactly the README's command
    awk = re.search(r"cmd=\$\(awk '(.+?)' README\.md\)", ci, re.S).group(1)
    out = subprocess.run(["awk", awk, "README.md"], cwd=ROOT, capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == readme_command("test-command")
    assert "-eq 5" in ci  # pytest's "no tests collected" fails CI


def test_ruff_is_clean():
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent)) or shutil.which("ruff")
    assert ruff, "ruff is part of the test extras"
    proc = subprocess.run([ruff, "check", "--no-cache", str(ROOT)], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr


#: Examples with a test of their own, which checks their results too.
OWN_TEST = {"recorded_experiment.py": "tests/test_recorded_example.py"}


@pytest.mark.parametrize("script", sorted(p for p in (ROOT / "examples").glob("*.py")
                                          if p.name not in OWN_TEST), ids=lambda p: p.name)
def test_example_runs(script, tmp_path):
    # examples that sweep at scale shrink themselves under TOMORECON_EXAMPLE_SMOKE
    env = {**os.environ, "TOMORECON_EXAMPLE_SMOKE": "1"}
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=180, check=False, env=env,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip(), f"{script.name} printed nothing"


def test_import_has_no_side_effects_and_stays_light():
    code = ("import sys, tomorecon; heavy = [m for m in ('pyvista', 'vtk', 'cv2', 'trimesh', "
            "'highspy', 'matplotlib') if m in sys.modules]; print(heavy)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.strip() == "[]"
    assert proc.stderr == ""
