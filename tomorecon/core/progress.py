"""Progress of long steps, reported to whoever listens.

Library code opens a task around a long loop and advances it::

    with progress.task("weights", total=n_slabs, unit="slab") as t:
        for slab in slabs:
            ...
            t.advance()

Nothing listens by default, so a library call stays silent. The command line
listens with a progress display on a terminal (:mod:`tomorecon.cli.progress`);
a test listens with :class:`RecordingListener`. The listener is held in a
context variable, so concurrent calls in other contexts never see each other's
tasks.
"""

from __future__ import annotations

import contextvars
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Protocol

__all__ = ["Listener", "RecordingListener", "Task", "listening", "task"]


class Listener(Protocol):
    """What receives progress: a task starts, advances, finishes."""

    def start(self, task: Task) -> None: ...

    def update(self, task: Task) -> None: ...

    def finish(self, task: Task) -> None: ...


_LISTENER: contextvars.ContextVar[Listener | None] = contextvars.ContextVar(
    "tomorecon_progress", default=None)


class Task:
    """One long step: ``done`` of ``total`` units (``total`` None when unknown)."""

    def __init__(self, listener: Listener | None, name: str, total: float | None, unit: str):
        self.listener = listener
        self.name = name
        self.total = total
        self.unit = unit
        self.done = 0.0
        self.started = time.perf_counter()

    @property
    def elapsed(self) -> float:
        """Seconds since the task started."""
        return time.perf_counter() - self.started

    def advance(self, n: float = 1) -> None:
        """``n`` more units done."""
        self.done += n
        if self.listener is not None:
            self.listener.update(self)

    def set(self, done: float, total: float | None = None) -> None:
        """``done`` units done so far (and a new total, when one is given)."""
        self.done = float(done)
        if total is not None:
            self.total = total
        if self.listener is not None:
            self.listener.update(self)

    def __enter__(self) -> Task:
        if self.listener is not None:
            self.listener.start(self)
        return self

    def __exit__(self, *exc) -> None:
        if self.listener is not None:
            self.listener.finish(self)


def task(name: str, total: float | None = None, unit: str = "") -> Task:
    """A task reported to the current listener (a silent one when nobody listens)."""
    return Task(_LISTENER.get(), name, total, unit)


@contextmanager
def listening(listener: Listener | None) -> Iterator[Listener | None]:
    """Report the tasks opened inside the block to ``listener`` (None: silence)."""
    token = _LISTENER.set(listener)
    try:
        yield listener
    finally:
        _LISTENER.reset(token)


class RecordingListener:
    """A listener that keeps every event, ``(kind, name, done, total)``: for tests."""

    def __init__(self) -> None:
        self.events: list[tuple[str, str, float, float | None]] = []

    def start(self, task: Task) -> None:
        self.events.append(("start", task.name, task.done, task.total))

    def update(self, task: Task) -> None:
        self.events.append(("update", task.name, task.done, task.total))

    def finish(self, task: Task) -> None:
        self.events.append(("finish", task.name, task.done, task.total))

    def names(self) -> list[str]:
        """The names of the tasks started, in order."""
        return [name for kind, name, _, _ in self.events if kind == "start"]
