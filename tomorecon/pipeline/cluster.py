"""The Dask cluster the sweeps and time series run on: the only module that imports Dask.

:func:`dask_client` opens a client on a local cluster of single-threaded worker
processes, or on a running scheduler the user names, and closes both however
the block ends; :func:`as_completed` yields futures as they finish.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from tomorecon.core.errors import TomoreconError

__all__ = ["SCHEDULER_TIMEOUT", "as_completed", "check_scheduler", "connect", "dask_client"]

#: How long to wait for a named scheduler to answer.
SCHEDULER_TIMEOUT = "20s"


def connect(scheduler: str):
    """A client of the running scheduler at ``scheduler``, or an error naming ``--scheduler``."""
    from dask.distributed import Client

    try:
        return Client(scheduler, timeout=SCHEDULER_TIMEOUT)
    except OSError as exc:
        raise TomoreconError(f"--scheduler: cannot reach a Dask scheduler at {scheduler!r} "
                             f"({exc})") from None


def check_scheduler(scheduler: str) -> int:
    """Connect to a scheduler and return its worker count, or raise naming ``--scheduler``.

    Called before a run creates anything, so a wrong address costs nothing.
    """
    client = connect(scheduler)
    try:
        n = len(client.scheduler_info().get("workers", {}))
    finally:
        client.close()
    if n == 0:
        raise TomoreconError(f"--scheduler: the cluster at {scheduler!r} has no workers")
    return n


@contextmanager
def dask_client(scheduler: str | None, n_workers: int) -> Iterator[object]:
    """A Dask client: on the scheduler ``scheduler``, or on ``n_workers`` local processes.

    Local workers have one thread each (the compiled kernels take their own
    thread count from the task) and run without Dask's statistical profiler,
    which samples each worker's stack every 10 ms: on benchmark4 frames it cost
    15-25 % of a frame's time, and no one reads it here.
    """
    import dask
    from dask.distributed import Client, LocalCluster

    cluster = None
    try:
        if scheduler is None:
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                       processes=True, dashboard_address=":0",
                                       silence_logs=50, memory_limit=0)
            client = Client(cluster)
        else:
            client = connect(scheduler)
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def as_completed(futures):
    """The futures, each as it finishes (:func:`dask.distributed.as_completed`)."""
    from dask.distributed import as_completed as completed

    return completed(futures)
