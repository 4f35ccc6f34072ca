"""Progress on the command line: a live display on a terminal, nothing in a log or --json."""

from __future__ import annotations

import argparse
import fcntl
import io
import json
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time

import pytest

from tomorecon.cli import main
from tomorecon.cli import progress as cli_progress_module
from tomorecon.cli.progress import (
    RichListener,
    cli_progress,
    final_line,
    format_count,
    format_duration,
)
from tomorecon.core import progress
from tomorecon.core.progress import RecordingListener

ANSI = re.compile(r"\x1b(\[[0-?]*[ -/]*[@-~]|[@-_])")
#: Small, fast command lines (about a second each, the sweep a few with Dask's start).
MC = ["thresholds", "cube4", "--d", "6", "--method", "mc", "--trials", "5"]
# long enough (about 3 s) to leave its last line: a sweep under RichListener's
# min_summary (1 s) ends without one, and two tiny hexagon instances ran in 0.8 s
SWEEP = ["phase", "cube4", "--d", "20", "--rho", "2.5", "--trials", "8", "--workers", "1",
         "--no-box", "--store", "sweep.sqlite"]


def _plain(text: str) -> str:
    return ANSI.sub("", text)


def _terminal_env() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("NO_COLOR", "FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE",
                        "TERM", "COLUMNS", "LINES")}
    return env | {"TERM": "xterm-256color", "COLUMNS": "120", "LINES": "40"}


def _run_on_terminal(argv: list[str], cwd, *, stdout_too: bool = False,
                     timeout: float = 180) -> tuple[int, str, str]:
    """Run ``tomorecon argv`` with stderr (and stdout, if ``stdout_too``) on a pseudo-terminal.

    Returns the exit status, what the terminal received and what stdout's pipe did.
    """
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
    try:
        proc = subprocess.Popen([sys.executable, "-m", "tomorecon", *argv], cwd=cwd,
                                stdin=subprocess.DEVNULL,
                                stdout=slave if stdout_too else subprocess.PIPE,
                                stderr=slave, env=_terminal_env())
    finally:
        os.close(slave)
    chunks, deadline = [], time.monotonic() + timeout
    try:
        while True:
            if time.monotonic() > deadline:
                proc.kill()
                raise AssertionError(f"tomorecon {' '.join(argv)} took over {timeout} s")
            ready, _, _ = select.select([master], [], [], 0.1)
            if ready:
                try:
                    data = os.read(master, 65536)
                except OSError:  # EIO: every writer has closed the terminal
                    data = b""
                if not data:
                    break
                chunks.append(data)
            elif proc.poll() is not None:
                break
        out = "" if stdout_too else proc.stdout.read().decode()
        code = proc.wait(timeout=30)
    finally:
        os.close(master)
        if proc.stdout is not None:
            proc.stdout.close()
    return code, b"".join(chunks).decode("utf-8", "replace"), out


# -- the listener and the switch ---------------------------------------------------------


def test_counts_and_durations_read_well():
    assert format_count(12, 120, "instance") == "12/120 instance"
    assert format_count(1234.0, None, "trial") == "1,234 trial"
    assert format_count(2.5, 10) == "2.5/10"
    assert [format_duration(s) for s in (0.04, 4.25, 59.94, 59.96, 3725)] == [
        "0.0 s", "4.2 s", "59.9 s", "0:01:00", "1:02:05"]
    assert format_duration(None) == format_duration(float("nan")) == "-:--:--"
    t = progress.Task(None, "phase sweep", 4, "instance")
    t.done = 3
    assert final_line(t).startswith("phase sweep: stopped at 3/4 instance after ")
    t.done = 4
    assert re.fullmatch(r"phase sweep: 4/4 instance in \d\.\d s", final_line(t))
    assert re.fullmatch(r"report \(\d\.\d s\)",
                        final_line(progress.Task(None, "report", None, "")))
    t = progress.Task(None, "peaks", None, "peak")
    t.done = 7
    assert re.fullmatch(r"peaks: 7 peak \(\d\.\d s\)", final_line(t))


def _console(buf: io.StringIO):
    from rich.console import Console

    return Console(file=buf, force_terminal=True, width=120, color_system=None)


def test_rich_listener_leaves_a_line_per_top_level_task_only():
    buf = io.StringIO()
    listener = RichListener(_console(buf), min_interval=0.0, min_summary=0.0)
    with progress.listening(listener):
        with progress.task("outer [1/2]", 2, "step") as outer:  # not rich markup
            for _ in range(2):
                with progress.task("inner", None) as inner:
                    inner.advance()
                outer.advance()
        assert listener._display is None  # the display stops with its last task
        with progress.task("second", 3, "trial") as t:
            t.set(1)  # stopped short
    text = _plain(buf.getvalue())
    assert re.search(r"outer \[1/2\]: 2/2 step in \d\.\d s\n", text)
    assert re.search(r"second: stopped at 1/3 trial after \d\.\d s\n", text)
    assert "inner:" not in text  # nested tasks leave no line
    assert "  inner" in text  # but were drawn, indented under their parent
    assert listener._display is None


def test_a_quick_task_leaves_no_line_unless_it_stopped_short():
    buf = io.StringIO()
    listener = RichListener(_console(buf), min_summary=3600)
    with progress.listening(listener):
        with progress.task("quick", 1, "d") as t:
            t.advance()
        with progress.task("spinner"):
            pass
        with progress.task("cut", 2, "d"):
            pass
    text = _plain(buf.getvalue())
    assert "quick:" not in text and "spinner:" not in text
    assert "cut: stopped at 0/2 d after" in text


def test_rich_listener_redraws_a_busy_task_at_most_every_interval():
    buf = io.StringIO()
    listener = RichListener(_console(buf), min_interval=3600, min_summary=0.0)
    calls = []
    with progress.listening(listener):
        with progress.task("busy", 10_000, "trial") as t:
            real = listener._display.update
            listener._display.update = lambda *a, **k: (calls.append(k), real(*a, **k))[1]
            for _ in range(10_000):
                t.advance()
    # the first update, the one reaching the total, and the last one at finish
    assert [c["completed"] for c in calls] == [1, 10_000, 10_000]
    assert "busy: 10,000/10,000 trial in" in _plain(buf.getvalue())


def test_cli_progress_listens_only_on_a_terminal_without_json(monkeypatch):
    rec = RecordingListener()
    with progress.listening(rec):
        # pytest's captured stderr is no terminal: nothing installed, the outer one stays
        with cli_progress(argparse.Namespace(json=False)) as listener:
            assert listener is None and progress.task("x").listener is rec
        monkeypatch.setattr(cli_progress_module, "_stderr_is_terminal", lambda: True)
        with cli_progress(argparse.Namespace(json=True)) as listener:
            assert listener is None and progress.task("x").listener is rec
        with cli_progress(argparse.Namespace()) as listener:  # a command without --json
            assert isinstance(listener, RichListener)
            assert progress.task("x").listener is listener
        assert progress.task("x").listener is rec


def test_stderr_that_is_not_a_stream_is_no_terminal(monkeypatch):
    monkeypatch.setattr(sys, "stderr", None)
    assert cli_progress_module._stderr_is_terminal() is False


# -- what the commands report ------------------------------------------------------------


def test_commands_report_their_long_steps_as_tasks(capsys, tmp_path):
    rec = RecordingListener()
    with progress.listening(rec):  # off a terminal main() installs nothing: rec hears all
        assert main([*MC[:3], "6,8", *MC[4:]]) == 0
        assert main(["compare", "cube4", "--d", "6", "--particles", "5", "--methods", "lp",
                     "--trials", "2", "-o", str(tmp_path / "cmp")]) == 0
    assert capsys.readouterr().err == ""
    # other stages may report tasks of their own inside these (weights, solvers)
    mine = {"thresholds of cube4", "Monte Carlo", "compare"}
    events = [e for e in rec.events if e[1] in mine and e[0] != "update"]
    assert [(kind, name) for kind, name, _, _ in events] == [
        ("start", "thresholds of cube4"), ("start", "Monte Carlo"), ("finish", "Monte Carlo"),
        ("start", "Monte Carlo"), ("finish", "Monte Carlo"),
        ("finish", "thresholds of cube4"), ("start", "compare"), ("finish", "compare")]
    # every task ends at its total: 2 d, k x 5 trials of Monte Carlo per d, 2 instances
    assert all(done == total for kind, _, done, total in events if kind == "finish")
    assert {name: total for kind, name, _, total in events
            if kind == "start" and name != "Monte Carlo"} == {"thresholds of cube4": 2,
                                                              "compare": 2}
    assert all(total % 5 == 0 for kind, name, _, total in events if name == "Monte Carlo")


def test_a_resumed_sweep_starts_at_the_stored_instances(tmp_path):
    import sqlite3

    from tomorecon.io.phase_store import PhaseStore
    from tomorecon.pipeline.phase import PhaseSpec, run_phase_serial

    spec = PhaseSpec("cube4", (4,), (0.5, 1.0), 2, box=False)
    with PhaseStore(tmp_path / "s.sqlite") as db:
        run_phase_serial(spec, db)
    with sqlite3.connect(tmp_path / "s.sqlite") as con:
        con.execute("DELETE FROM instances WHERE rho_index = 1 AND trial = 1")
    con.close()
    rec = RecordingListener()
    with progress.listening(rec), PhaseStore(tmp_path / "s.sqlite") as db:
        report = run_phase_serial(spec, db)
    assert report.computed == 1
    assert rec.events == [("start", "phase sweep", 3, 4), ("update", "phase sweep", 4, 4),
                          ("finish", "phase sweep", 4, 4)]


# -- as a user sees it -------------------------------------------------------------------


def test_no_progress_when_stderr_is_a_pipe(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tomorecon", *MC], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=_terminal_env())
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert "cube4 d=6" in proc.stdout


@pytest.mark.slow
def test_a_sweep_on_a_terminal_shows_its_progress(tmp_path):
    code, terminal, out = _run_on_terminal(SWEEP, tmp_path)
    assert code == 0, terminal
    plain = _plain(terminal)
    assert re.search(r"phase sweep .*\d/8 instance", plain), plain  # a live row
    assert re.search(r"phase sweep: 8/8 instance in \d", plain), plain  # and its last line
    assert out.startswith("done: 8/8 instances in sweep.sqlite")  # stdout: results only


def test_monte_carlo_on_a_terminal_shows_its_progress(tmp_path):
    code, terminal, _ = _run_on_terminal(MC, tmp_path, stdout_too=True)
    assert code == 0, terminal
    plain = _plain(terminal)
    assert re.search(r"thresholds of cube4 .*/1 d", plain), plain  # the rows, nested
    assert re.search(r"  Monte Carlo .*/\d+ trial", plain), plain
    assert "cube4 d=6" in plain  # stdout on the same terminal, after the display


def test_json_on_a_terminal_prints_the_json_alone(tmp_path):
    code, terminal, _ = _run_on_terminal([*MC, "--json"], tmp_path, stdout_too=True)
    assert code == 0, terminal
    assert "\x1b" not in terminal  # no display drawn at all
    data = json.loads(terminal.replace("\r\n", "\n"))  # the terminal got one JSON object
    assert data["name"] == "cube4" and data["method"] == "mc"
