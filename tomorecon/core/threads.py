"""How many threads the compiled kernels and the FFTs use.

The kernels (:mod:`tomorecon.core.sparse_kernels`,
:mod:`tomorecon.projection.kernels`) run their parallel loops on numba's
thread pool; the 3D PIV's FFTs take ``workers=`` from :func:`get_threads`.
The default is every core the process may use. Results never depend on the
count: every parallel reduction splits its work into a fixed number of parts,
whatever the number of threads.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from tomorecon.core.checks import check_int

__all__ = ["available_cores", "get_threads", "prefer_passive_waiting", "set_threads",
           "using_threads"]

_THREADS: int | None = None


def prefer_passive_waiting() -> None:
    """Let idle kernel threads sleep instead of spinning (unless the user chose otherwise).

    numba's OpenMP thread pool spins between parallel loops by default. When
    anything else runs on the machine, a spinning thread takes the core from
    the one doing the work, and a kernel of a few milliseconds took five to
    ten times longer on two threads than on one (measured here with one core
    busy; ``OMP_WAIT_POLICY=PASSIVE`` brought two threads back under one).
    The kernel modules call this before their first parallel loop; an
    ``OMP_WAIT_POLICY`` already in the environment is kept.
    """
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def available_cores() -> int:
    """Cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def get_threads() -> int:
    """The thread count in force: :func:`set_threads`'s, else every available core."""
    return _THREADS if _THREADS is not None else available_cores()


def set_threads(threads: int | None) -> int:
    """Use ``threads`` threads from now on (None: every available core); returns the count.

    Raises
    ------
    TomoreconError
        For a count below 1 or above the cores available (naming ``threads``).
    """
    global _THREADS
    cores = available_cores()
    n = cores if threads is None else check_int("threads", threads, minimum=1, maximum=cores)
    _THREADS = None if threads is None else n
    import numba

    numba.set_num_threads(n)
    return n


@contextmanager
def using_threads(threads: int | None) -> Iterator[int]:
    """Run the block with ``threads`` threads (None: leave the count as it is)."""
    if threads is None:
        yield get_threads()
        return
    before = _THREADS
    n = set_threads(threads)
    try:
        yield n
    finally:
        set_threads(before)
