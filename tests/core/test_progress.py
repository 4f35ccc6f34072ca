"""tomorecon.core.progress: silent by default, nested tasks, listeners per context."""

from __future__ import annotations

import contextvars
import sys
import threading

import pytest

from tomorecon.core import progress
from tomorecon.core.progress import RecordingListener


def test_silent_when_nobody_listens():
    t = progress.task("weights", 3, "slab")
    assert t.listener is None
    with t:
        t.advance()
        t.advance(2)
        t.set(3, total=4)
    assert (t.done, t.total, t.unit, t.name) == (3.0, 4, "slab", "weights")
    assert t.elapsed >= 0


def test_recording_listener_sees_start_updates_and_finish():
    rec = RecordingListener()
    with progress.listening(rec) as installed:
        assert installed is rec
        with progress.task("weights", 4, "slab") as t:
            t.advance()
            t.advance(2)
            t.set(4, total=5)
    assert rec.events == [("start", "weights", 0.0, 4), ("update", "weights", 1.0, 4),
                          ("update", "weights", 3.0, 4), ("update", "weights", 4.0, 5),
                          ("finish", "weights", 4.0, 5)]
    assert rec.names() == ["weights"]


def test_nested_tasks_start_and_finish_inside_their_parent():
    rec = RecordingListener()
    with progress.listening(rec):
        with progress.task("sweep", 2, "instance") as outer:
            for _ in range(2):
                with progress.task("solve", None) as inner:
                    inner.advance()
                outer.advance()
    kinds = [(kind, name) for kind, name, _, _ in rec.events]
    assert kinds == [("start", "sweep"),
                     ("start", "solve"), ("update", "solve"), ("finish", "solve"),
                     ("update", "sweep"),
                     ("start", "solve"), ("update", "solve"), ("finish", "solve"),
                     ("update", "sweep"), ("finish", "sweep")]
    assert rec.names() == ["sweep", "solve", "solve"]
    assert rec.events[-1] == ("finish", "sweep", 2.0, 2)


def test_a_task_finishes_when_its_block_raises():
    rec = RecordingListener()
    with progress.listening(rec), pytest.raises(KeyboardInterrupt):
        with progress.task("sweep", 10) as t:
            t.advance()
            raise KeyboardInterrupt
    assert rec.events[-1] == ("finish", "sweep", 1.0, 10)


def test_listening_is_undone_after_the_block_even_on_error():
    rec = RecordingListener()
    with pytest.raises(RuntimeError), progress.listening(rec):
        raise RuntimeError
    assert progress.task("after").listener is None
    with progress.listening(rec):
        with progress.listening(None):  # silence inside a listened block
            assert progress.task("hushed").listener is None
        assert progress.task("heard").listener is rec
    assert progress.task("after").listener is None


def test_the_listener_is_bound_when_the_task_is_made():
    rec = RecordingListener()
    with progress.listening(rec):
        t = progress.task("made inside")
    with t:  # entered outside: still reports to the listener it was made under
        t.advance()
    assert [kind for kind, *_ in rec.events] == ["start", "update", "finish"]


def test_concurrent_threads_see_only_their_own_tasks():
    n = 50
    barrier = threading.Barrier(2)
    recs: dict[str, RecordingListener] = {}

    def work(name: str) -> None:
        rec = recs[name] = RecordingListener()
        with progress.listening(rec):
            barrier.wait()  # both listening at once
            with progress.task(name, n) as t:
                for i in range(n):
                    t.advance()
                    if i % 10 == 0:
                        barrier.wait()  # interleave the two loops

    threads = [threading.Thread(target=work, args=(name,)) for name in ("a", "b")]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for name, rec in recs.items():
        assert {ev[1] for ev in rec.events} == {name}
        assert len(rec.events) == n + 2 and rec.events[-1] == ("finish", name, n, n)


@pytest.mark.skipif(bool(getattr(sys.flags, "thread_inherit_context", 0)),
                    reason="threads inherit the context on this interpreter")
def test_a_new_thread_does_not_report_to_its_starter_unless_given_the_context():
    rec = RecordingListener()
    seen = {}

    def probe(key: str) -> None:
        seen[key] = progress.task("probe").listener

    with progress.listening(rec):
        plain = threading.Thread(target=probe, args=("plain",))
        ctx = contextvars.copy_context()
        copied = threading.Thread(target=ctx.run, args=(probe, "copied"))
        for th in (plain, copied):
            th.start()
            th.join()
    assert seen == {"plain": None, "copied": rec}
