"""The terminal side of :mod:`tomorecon.core.progress`: a live display on stderr.

:func:`cli_progress` wraps every command (:func:`tomorecon.cli.main.main`). On a
terminal it installs a :class:`RichListener`; in a log, a pipe, or with
``--json`` it installs nothing, so the command prints no progress at all.

The display is transient: while tasks run, one row each (nested tasks indented
under the one that opened them) shows the name, a bar (a spinner when the
total is unknown), done/total in the task's unit, the time elapsed and the
estimated time left; when a task ends its row goes away. A task opened at the
top level that took a while (:data:`MIN_SUMMARY` seconds) or stopped short of
its total leaves one plain line behind (``phase sweep: 120/120 instance in
3:12``). A user who comes back to a long run then finds what ran and how long
each step took, and the results the command prints afterwards are not buried
under dead bars of every inner loop (weight slabs, solver sweeps) that a final
line per task would leave; a command that ends at once leaves nothing.

This is the only module that imports ``rich``, inside the functions that use it.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from tomorecon.core import progress as core_progress

__all__ = ["RichListener", "cli_progress", "final_line", "format_count", "format_duration"]

#: Seconds between two updates of one row (a loop may advance far more often).
MIN_INTERVAL = 0.1
#: Seconds of history behind the estimated time left: long enough for steps that
#: take minutes each, short enough to follow a rate that changes.
SPEED_WINDOW = 1800.0
#: Seconds a top-level task must take to leave its line (one stopped short always does).
MIN_SUMMARY = 1.0


def format_count(done: float, total: float | None, unit: str = "") -> str:
    """``12/120 instance``, ``12 trial`` when the total is unknown."""
    def number(x: float) -> str:
        x = float(x)
        if math.isfinite(x) and x == int(x):
            return f"{int(x):,}"
        return f"{x:,.1f}"

    text = number(done) if total is None else f"{number(done)}/{number(total)}"
    return f"{text} {unit}" if unit else text


def format_duration(seconds: float | None, digits: int = 1) -> str:
    """``4.2 s`` under a minute (``digits`` decimals), ``1:02:03`` (h:mm:ss) beyond;
    ``-:--:--`` when unknown."""
    if seconds is None or not math.isfinite(seconds):
        return "-:--:--"
    if round(seconds, digits) < 60:
        return f"{seconds:.{digits}f} s"
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours:d}:{minutes:02d}:{secs:02d}"


def final_line(task: core_progress.Task) -> str:
    """The line a finished top-level task leaves: what it did and how long it took."""
    elapsed = format_duration(task.elapsed)
    if task.total is None:  # no total: whether it ran to its end is not known here
        if task.done:
            return f"{task.name}: {format_count(task.done, None, task.unit)} ({elapsed})"
        return f"{task.name} ({elapsed})"
    count = format_count(task.done, task.total, task.unit)
    if task.done < task.total:
        return f"{task.name}: stopped at {count} after {elapsed}"
    return f"{task.name}: {count} in {elapsed}"


def _columns(unicode: bool) -> list:
    """The columns of a row: name, bar or spinner, count, elapsed, time left."""
    from rich.progress import BarColumn, ProgressColumn, SpinnerColumn
    from rich.text import Text

    class Name(ProgressColumn):
        def render(self, task):
            # plain text: a name like "[1/5] ..." is not rich markup
            return Text(task.description, style="progress.description")

    class BarOrSpinner(ProgressColumn):
        def __init__(self):
            super().__init__()
            self.bar = BarColumn(bar_width=30)
            self.spinner = SpinnerColumn("dots" if unicode else "line")

        def render(self, task):
            return (self.spinner if task.total is None else self.bar).render(task)

    class Count(ProgressColumn):
        def render(self, task):
            if task.total is None and not task.completed:
                return Text("")  # a spinner alone: nothing counted yet
            return Text(format_count(task.completed, task.total, task.fields.get("unit", "")),
                        style="progress.download")

    class Elapsed(ProgressColumn):
        def render(self, task):
            return Text(format_duration(time.perf_counter() - task.fields["started"]),
                        style="progress.elapsed")

    class TimeLeft(ProgressColumn):
        def render(self, task):
            if task.total is None:
                return Text("")
            left = 0.0 if task.finished else task.time_remaining  # whole seconds
            return Text(f"eta {format_duration(left, 0)}", style="progress.remaining")

    return [Name(), BarOrSpinner(), Count(), Elapsed(), TimeLeft()]


def _same_terminal(a, b) -> bool:
    """Whether two streams are the same terminal (stdout printed into the display)."""
    try:
        if not (a.isatty() and b.isatty()):
            return False
        sa, sb = os.fstat(a.fileno()), os.fstat(b.fileno())
        return (sa.st_dev, sa.st_ino, sa.st_rdev) == (sb.st_dev, sb.st_ino, sb.st_rdev)
    except (AttributeError, OSError, ValueError):  # a replaced or closed stream
        return False


class RichListener:
    """A :class:`tomorecon.core.progress.Listener` drawing rich progress rows on stderr.

    The display starts with the first task and stops (erased) when the last
    open task finishes; each task finished at the top level prints
    :func:`final_line` above it if it took ``min_summary`` seconds or more or
    stopped short of its total. Updates of one task are drawn at most every
    ``min_interval`` seconds, so a tight loop may advance freely.

    Parameters
    ----------
    console : rich.console.Console, optional
        Where to draw; by default a console on stderr.
    min_interval : float
        Seconds between two redraws of one task's count.
    min_summary : float
        Seconds a top-level task must take to leave its line.
    """

    def __init__(self, console=None, min_interval: float = MIN_INTERVAL,
                 min_summary: float = MIN_SUMMARY):
        self._console = console
        self.min_interval = min_interval
        self.min_summary = min_summary
        self._display = None
        self._rows: dict[core_progress.Task, list] = {}  # task -> [row id, depth, last]
        self._lock = threading.RLock()

    @property
    def console(self):
        """The rich console the rows are drawn on (created on first use)."""
        if self._console is None:
            from rich.console import Console

            self._console = Console(stderr=True)
        return self._console

    def _open_display(self):
        from rich.progress import Progress

        console = self.console
        display = Progress(
            *_columns(console.encoding.lower().startswith("utf")),
            console=console, transient=True, speed_estimate_period=SPEED_WINDOW,
            # stray writes to stderr go above the rows; so do prints to stdout, but only
            # when stdout is this same terminal (never moved out of a file or a pipe)
            redirect_stderr=True, redirect_stdout=_same_terminal(sys.stdout, console.file),
        )
        display.start()
        return display

    def start(self, task: core_progress.Task) -> None:
        with self._lock:
            if self._display is None:
                self._display = self._open_display()
            depth = len(self._rows)
            row = self._display.add_task("  " * depth + task.name, total=task.total,
                                         completed=task.done, unit=task.unit,
                                         started=task.started)
            self._rows[task] = [row, depth, -math.inf]

    def update(self, task: core_progress.Task) -> None:
        with self._lock:
            entry = self._rows.get(task)
            if entry is None or self._display is None:
                return
            now = time.perf_counter()
            end = task.total is not None and task.done >= task.total
            if now - entry[2] < self.min_interval and not end:
                return
            entry[2] = now
            self._display.update(entry[0], completed=task.done, total=task.total)

    def finish(self, task: core_progress.Task) -> None:
        with self._lock:
            entry = self._rows.pop(task, None)
            if entry is None or self._display is None:
                return
            self._display.update(entry[0], completed=task.done, total=task.total)
            self._display.remove_task(entry[0])
            self._display.refresh()  # the row gone before a line is printed above the rest
            short = task.total is not None and task.done < task.total
            if entry[1] == 0 and (short or task.elapsed >= self.min_summary):
                self.console.print(final_line(task), markup=False, highlight=False,
                                   style="dim")
            if not self._rows:
                self.close()

    def close(self) -> None:
        """Stop the display (erasing its rows); tasks still open are dropped."""
        with self._lock:
            display, self._display = self._display, None
            self._rows.clear()
            if display is not None:
                display.stop()


def _stderr_is_terminal() -> bool:
    try:
        return bool(sys.stderr is not None and sys.stderr.isatty())
    except (AttributeError, ValueError):  # a replaced or closed stream
        return False


@contextmanager
def cli_progress(args: object = None) -> Iterator[RichListener | None]:
    """Show the progress of the command's tasks, when someone is watching.

    Installs a :class:`RichListener` when stderr is a terminal and the command
    was not given ``--json`` (``args.json``; ``args`` may have no such
    attribute); otherwise installs nothing, and the command prints no progress.
    Yields the listener, or None.
    """
    if getattr(args, "json", False) or not _stderr_is_terminal():
        yield None
        return
    listener = RichListener()
    try:
        with core_progress.listening(listener):
            yield listener
    finally:
        listener.close()  # erased before an error message or the interrupt line
