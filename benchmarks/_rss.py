"""Peak resident memory of a subprocess, and of the steps of the process itself.

Two helpers of ``benchmarks/bench_scale.py`` (usable by any benchmark):

* :func:`run_measured` runs a command in a subprocess and returns its exit
  status, output, wall time and peak RSS. The peak is the operating system's
  (``os.wait4`` of the child: ``ru_maxrss``, the high-water mark of its
  resident set), read even when the child fails; a sampler also polls the
  child's current RSS (``/proc/PID/status`` ``VmRSS``) so the result carries a
  coarse memory timeline.
* :class:`StepPeaks` records, inside a process, the peak RSS of each call of
  some functions ("steps"): before a step the kernel's high-water mark is reset
  (``echo 5 > /proc/self/clear_refs``, Linux 4.0 and later) and after it the
  mark (``VmHWM``) is the step's own peak, the largest resident set the process
  had during the step. Resetting the mark also resets the process's
  ``ru_maxrss``, so the process peak is tracked here: the largest of every
  reading (steps and the gaps between them). Where the mark cannot be reset,
  steps get no peak and the process peak is the usual one.

Linux only (``/proc``); elsewhere the peaks are ``None``.
"""

from __future__ import annotations

import functools
import os
import subprocess
import tempfile
import threading
import time

_STATUS = "/proc/self/status"


def _status_kb(field: str, path: str = _STATUS) -> int | None:
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def rss_bytes(pid: int | None = None) -> int | None:
    """Current resident set (``VmRSS``) of a process (default this one), bytes."""
    kb = _status_kb("VmRSS", _STATUS if pid is None else f"/proc/{pid}/status")
    return None if kb is None else kb * 1024


def hwm_bytes() -> int | None:
    """The high-water mark of this process's resident set (``VmHWM``), bytes."""
    kb = _status_kb("VmHWM")
    return None if kb is None else kb * 1024


def reset_hwm() -> bool:
    """Reset this process's high-water mark to its current RSS; whether it worked."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class StepPeaks:
    """Time and peak RSS of every call of the wrapped functions, in call order.

    ``wrap(module, name, label)`` replaces ``module.name`` by a wrapper that
    records ``{"step": label, "seconds", "peak_bytes"}`` (a repeated label gets a
    suffix: ``solve#2``). Calls nested in a wrapped call are not recorded
    separately. What runs between steps counts in ``between_peak_bytes`` and in
    the process peak (:meth:`peak_bytes`).
    """

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled  # False: wrap nothing, reset nothing (the plain process peak)
        self.steps: list[dict] = []
        self.between_peak_bytes: int | None = None
        self.can_reset = enabled and reset_hwm()
        self._peak = hwm_bytes()
        self._section: int | None = None
        self._depth = 0
        self._counts: dict[str, int] = {}

    def _read(self) -> int | None:
        """The mark since the last reset (folded into the peaks), then a reset."""
        mark = hwm_bytes()
        if mark is not None:
            self._peak = mark if self._peak is None else max(self._peak, mark)
            self._section = mark if self._section is None else max(self._section, mark)
        if self.can_reset:
            reset_hwm()
        return mark

    def peak_bytes(self) -> int | None:
        """The process's peak RSS so far, bytes (over every reset)."""
        self._read()
        return self._peak

    def start_section(self) -> None:
        """Start a section: :meth:`section_peak_bytes` is then the peak since now."""
        self._read()
        self._section = None

    def section_peak_bytes(self) -> int | None:
        """The peak RSS since :meth:`start_section`, bytes (None where it cannot tell)."""
        self._read()
        return self._section if self.can_reset else None

    def wrap(self, module, name: str, label: str | None = None) -> bool:
        """Wrap ``module.name`` (if it exists); whether it did."""
        fn = getattr(module, name, None)
        if not self.enabled or fn is None or getattr(fn, "_step_peaks", False):
            return False
        label = label or name

        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            if self._depth:
                return fn(*args, **kwargs)
            between = self._read()
            if self.can_reset and between is not None:
                self.between_peak_bytes = max(self.between_peak_bytes or 0, between)
            self._depth += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                seconds = time.perf_counter() - t0
                self._depth -= 1
                peak = self._read()
                n = self._counts[label] = self._counts.get(label, 0) + 1
                self.steps.append({"step": label if n == 1 else f"{label}#{n}",
                                   "seconds": seconds,
                                   "peak_bytes": peak if self.can_reset else None})

        wrapper._step_peaks = True
        setattr(module, name, wrapper)
        return True


def run_measured(cmd: list[str], *, sample_seconds: float = 0.5, timeout: float | None = None,
                 cwd: str | None = None, env: dict | None = None) -> dict:
    """Run ``cmd``; its exit status, stdout, stderr, wall time and peak RSS.

    Returns a dict: ``returncode``, ``stdout``, ``stderr``, ``wall_seconds``,
    ``peak_rss_bytes`` (``ru_maxrss`` of the child from ``os.wait4``),
    ``user_seconds``, ``system_seconds``, ``timed_out`` and ``rss_timeline``
    (``[seconds, MB]`` pairs, MB = 10^6 bytes, of the child's current RSS every
    ``sample_seconds``; the peak may fall between two samples). Output goes
    through files, so a full pipe cannot stall the child. With ``timeout``
    (seconds) the child is killed when it runs longer.

    A child that resets its own high-water mark (:class:`StepPeaks`) also
    lowers its ``ru_maxrss``: the kernel keeps only the mark since the last
    reset. Such a child must report its own peak (:meth:`StepPeaks.peak_bytes`).
    """
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, cwd=cwd, env=env)
        timeline: list[list[float]] = []
        done = threading.Event()
        killed = threading.Event()

        def sample() -> None:  # beside the blocking wait: the wall time stays exact
            while not done.is_set():
                now = time.perf_counter() - t0
                rss = rss_bytes(proc.pid)
                if rss is not None:
                    timeline.append([round(now, 2), round(rss / 1e6, 1)])
                if timeout is not None and now > timeout and not killed.is_set():
                    killed.set()
                    proc.kill()  # our own child, by its pid
                done.wait(sample_seconds)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)  # reap it here, for its own rusage
        finally:
            done.set()
            sampler.join()
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return {"returncode": proc.returncode, "stdout": out.read(), "stderr": err.read(),
                "wall_seconds": wall, "peak_rss_bytes": usage.ru_maxrss * 1024,  # KiB on Linux
                "user_seconds": usage.ru_utime, "system_seconds": usage.ru_stime,
                "timed_out": killed.is_set(), "rss_timeline": timeline}


#: Decimal gigabyte: the benchmarks' tables state memory in decimal units.
GB = 1e9


def format_bytes(n) -> str:
    """``1.23 GB`` or ``456 MB`` (decimal units), ``-`` when not measured."""
    if n is None:
        return "-"
    return f"{n / GB:.2f} GB" if n >= GB else f"{n / 1e6:.0f} MB"


def format_seconds(t) -> str:
    """Seconds with two, one or no decimals as they grow, ``-`` when not measured."""
    if t is None:
        return "-"
    return f"{t:.2f} s" if t < 10 else f"{t:.1f} s" if t < 100 else f"{t:.0f} s"


def machine_facts(repo) -> dict:
    """When, where and on what a benchmark ran: date, host, cores, memory, Python, git commit."""
    import os
    import platform
    import subprocess
    import time

    try:
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    try:
        with open("/proc/meminfo") as f:
            mem = int(f.readline().split()[1]) * 1024
    except OSError:
        mem = None
    return {"date": time.strftime("%Y-%m-%d %H:%M"), "host": platform.node(),
            "cpus": os.cpu_count(), "memory_bytes": mem, "platform": platform.platform(),
            "python": platform.python_version(), "git": rev}


# -- process trees (a command and its Dask workers) -------------------------------------

def _children_map() -> dict[int, list[int]]:
    """Parent pid -> child pids, from /proc/*/stat (field 4 after the command's parens)."""
    kids: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                text = f.read()
        except OSError:
            continue
        ppid = int(text[text.rfind(")") + 2:].split()[1])
        kids.setdefault(ppid, []).append(int(entry))
    return kids


def _rss(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


def tree_rss(pid: int) -> tuple[int, int]:
    """Summed RSS of ``pid`` and every descendant now, and how many processes that is."""
    kids = _children_map()
    todo, total, n = [pid], 0, 0
    while todo:
        p = todo.pop()
        total += _rss(p)
        n += 1
        todo.extend(kids.get(p, ()))
    return total, n


def run_tree(cmd: list[str], *, timeout: float | None = None, sample: float = 0.2,
             cwd: str | None = None) -> dict:
    """Run ``cmd``: exit status, output, wall time, wait4 peak and the sampled tree peak."""
    import tempfile

    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, text=True, cwd=cwd)
        peak = {"bytes": 0, "processes": 0}
        done = threading.Event()

        def poll() -> None:
            while not done.is_set():
                total, n = tree_rss(proc.pid)
                if total > peak["bytes"]:
                    peak["bytes"] = total
                peak["processes"] = max(peak["processes"], n)
                if timeout is not None and time.perf_counter() - t0 > timeout:
                    proc.kill()  # our own child, by its pid
                done.wait(sample)

        sampler = threading.Thread(target=poll, daemon=True)
        sampler.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        finally:
            done.set()
            sampler.join()
        wall = time.perf_counter() - t0
        out.seek(0)
        err.seek(0)
        return {"returncode": os.waitstatus_to_exitcode(status), "stdout": out.read(),
                "stderr": err.read(), "wall_seconds": wall,
                "wait4_peak_bytes": usage.ru_maxrss * 1024,  # KiB on Linux
                "tree_peak_bytes": peak["bytes"], "max_processes": peak["processes"],
                "user_seconds": usage.ru_utime, "system_seconds": usage.ru_stime}



LOAD_LIMIT, LOAD_WAIT = 1.5, 120.0


def wait_for_load() -> dict:
    """Wait (up to LOAD_WAIT s) while the 1-minute load is above LOAD_LIMIT."""
    t0 = time.perf_counter()
    before = os.getloadavg()[0]
    while os.getloadavg()[0] > LOAD_LIMIT and time.perf_counter() - t0 < LOAD_WAIT:
        time.sleep(5)
    return {"load_first": before, "load_before": os.getloadavg()[0],
            "waited_seconds": time.perf_counter() - t0}
