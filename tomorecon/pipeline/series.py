"""Time series: every frame of a recorded (or synthetic) experiment reconstructed into a store.

A frame source (:class:`~tomorecon.core.protocols.FrameSource`: TIFF or PNG
files, or a synthetic case) gives each frame's camera images; a fitted
preprocessing chain (:class:`~tomorecon.preprocess.FittedPreprocess`) turns them
into counts above the background with zeros where nothing was recorded; each
frame is reconstructed on its own (:func:`tomorecon.pipeline.frame.reconstruct_images`)
and written into a frame store (:class:`~tomorecon.core.protocols.FrameStore`,
the Zarr volume store of :mod:`tomorecon.io.volume_store`).

Frames are independent, so they run in parallel on Dask: a local cluster of
single-threaded worker processes, or a cluster the caller names by its
scheduler address. Each worker reads its own frames from the files and writes
its own volumes into the store; this process only marks frames done, after
their volume is written. A killed run therefore resumes from the frames marked
done, and rewrites any frame it was in the middle of. Every frame's result is
deterministic and independent of the worker and thread counts, so the store is
the same whatever ran it.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core.checks import check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import check_memory
from tomorecon.core.progress import task as progress_task
from tomorecon.core.protocols import FrameSource, FrameStore
from tomorecon.core.threads import available_cores, using_threads
from tomorecon.geometry.volume import VoxelGrid
from tomorecon.pipeline.cluster import as_completed, check_scheduler, dask_client
from tomorecon.pipeline.frame import reconstruct_images

__all__ = [
    "SeriesReport",
    "SeriesTask",
    "check_scheduler",
    "reconstruct_frame_task",
    "reconstruct_series",
    "series_frames",
]

#: Memory a frame's reconstruction takes beyond its reduced system, per voxel of the
#: grid: the float32 volume the projector returns, its float32 copy for the store and
#: the compressor's buffers (about one chunk-sized copy per chunk in flight).
_FRAME_BYTES_PER_VOXEL = 12


@dataclass(frozen=True, eq=False)
class SeriesTask:
    """One frame to reconstruct: everything a worker needs, picklable."""

    source: FrameSource
    preprocess: object  # FittedPreprocess
    rig: CameraRig
    grid: VoxelGrid
    store: FrameStore
    frame: int
    method: str
    options: dict
    projector: str
    footprint: str
    threads: int | None
    max_memory: int | None


def reconstruct_frame_task(task: SeriesTask) -> dict:
    """Read, preprocess and reconstruct one frame, and write its volume into the store.

    Runs in a worker; returns the frame's record (JSON-ready), which the caller
    gives to :meth:`FrameStore.mark_done`.
    """
    t0 = time.perf_counter()
    with using_threads(task.threads):
        t = time.perf_counter()
        images = task.preprocess.apply(task.source, task.frame)
        read_seconds = time.perf_counter() - t
        rec = reconstruct_images(images, task.rig, task.grid, method=task.method,
                                 zero_threshold=float(task.preprocess.config.threshold),
                                 footprint=task.footprint, projector=task.projector,
                                 max_memory=task.max_memory, **task.options)
        t = time.perf_counter()
        vol = np.asarray(rec.volume, dtype=np.float32)
        task.store.write_frame(task.frame, vol)
        write_seconds = time.perf_counter() - t
    info = rec.to_dict()
    info["timings"] = {"read_preprocess": read_seconds, **info["timings"],
                       "write": write_seconds}
    info.update(frame=int(task.frame), seconds=time.perf_counter() - t0,
                volume_max=float(vol.max()) if vol.size else 0.0,
                volume_mean=float(vol.mean(dtype=np.float64)) if vol.size else 0.0,
                n_nonzero=int(np.count_nonzero(vol)))
    # the ghost level without ground truth: the sheet a synthetic case declares, or the
    # slab detected from the profile (recorded data)
    from tomorecon.metrics.depth import depth_summary

    case = getattr(task.source, "case", None)
    info.update(depth_summary(vol, (task.grid.origin, task.grid.voxel_size),
                              getattr(case, "light_sheet", None)))
    return info


@dataclass(eq=False, repr=False)
class SeriesReport(CompactRepr):
    """What a run of :func:`reconstruct_series` did."""

    total: int
    skipped: int
    computed: int = 0
    seconds: float = 0.0
    workers: int = 0
    errors: list[str] = field(default_factory=list)
    interrupted: bool = False
    records: dict = field(default_factory=dict)  # frame -> the frame's record, this run

    @property
    def frames_per_minute(self) -> float | None:
        return 60.0 * self.computed / self.seconds if self.computed and self.seconds else None

    def _repr_items(self) -> list[tuple[str, str]]:
        return [("total", short_value(self.total)), ("skipped", short_value(self.skipped)),
                ("computed", short_value(self.computed)), ("workers", short_value(self.workers)),
                ("errors", short_value(len(self.errors))),
                ("seconds", short_value(self.seconds))]

    def to_dict(self) -> dict:
        return {"total": self.total, "skipped": self.skipped, "computed": self.computed,
                "seconds": self.seconds, "workers": self.workers,
                "frames_per_minute": self.frames_per_minute, "errors": list(self.errors),
                "interrupted": self.interrupted}


def series_frames(available: Sequence[int], text: str | None, option: str = "--frames"
                  ) -> tuple[int, ...]:
    """The frames ``A:B`` (B excluded, either end optional), ``A`` or ``A,B,C`` of ``available``.

    Raises :class:`TomoreconError` naming ``option`` for bad text or frames the
    source does not hold.
    """
    have = tuple(int(f) for f in available)
    if text is None or text.strip() in ("", ":"):
        return have
    s = text.strip()
    try:
        if ":" in s:
            a, _, b = s.partition(":")
            lo = int(a) if a.strip() else (have[0] if have else 0)
            hi = int(b) if b.strip() else (have[-1] + 1 if have else 0)
            if hi <= lo:
                raise TomoreconError(f"{option}: {text!r} is empty (B must exceed A in A:B)")
            want = [f for f in have if lo <= f < hi]
            if not want:
                raise TomoreconError(f"{option}: no frame of {lo}:{hi} is in the images "
                                     f"(they hold frames {_span(have)})")
            return tuple(want)
        want = [int(x) for x in s.split(",")]
    except ValueError:
        raise TomoreconError(f"{option}: expected A:B, A or A,B,C (frame numbers), got "
                             f"{text!r}") from None
    missing = sorted(set(want) - set(have))
    if missing:
        raise TomoreconError(f"{option}: frame(s) {', '.join(map(str, missing[:5]))} not in the "
                             f"images (they hold frames {_span(have)})")
    return tuple(sorted(set(want)))


def _span(frames: Sequence[int]) -> str:
    if not frames:
        return "none"
    return f"{frames[0]} to {frames[-1]} ({len(frames)} frames)"


def frame_memory(grid: VoxelGrid, source: FrameSource, preprocess=None) -> float:
    """A lower bound of the bytes one frame's reconstruction takes in a worker.

    The grid-sized arrays, the images, and what the preprocessing holds (a
    series minimum) or reads at once (the frames of a sliding minimum); the
    reduced system comes on top and is estimated by the worker once it has seen
    the frame's zero pixels.
    """
    pixels = sum(h * w for h, w in source.image_shapes)
    held = 16.0 * pixels
    if preprocess is not None:
        held += float(preprocess.memory(source.image_shapes))
        if preprocess.config.subtract_minimum == "sliding":
            held += 4.0 * pixels * preprocess.config.minimum_window
    return float(_FRAME_BYTES_PER_VOXEL) * grid.n_voxels + held


def reconstruct_series(source: FrameSource, rig: CameraRig, grid: VoxelGrid, store: FrameStore,
                       *, preprocess, method: str = "smart", options: dict | None = None,
                       frames: Sequence[int] | None = None, projector: str = "auto",
                       footprint: str = "box", scheduler: str | None = None,
                       n_workers: int | None = None, threads: int | None = None,
                       max_memory: int | None = None) -> SeriesReport:
    """Reconstruct every frame not yet in ``store``, in parallel on Dask.

    Parameters
    ----------
    source : FrameSource
        Matched to ``rig`` (same cameras in the same order, same image sizes).
    rig : CameraRig
    grid : VoxelGrid
        The reconstructed volume; ``store.shape`` must be ``grid.shape``.
    store : FrameStore
        Frames it already marks done are skipped (a resumed run).
    preprocess : FittedPreprocess
        Its ``config.threshold`` is the zero threshold of the reduction.
    method : str
        ``"smart"`` (the default), ``"mart"``, ``"l1"`` or ``"lp"``.
    options : dict, optional
        Passed to the solver (``n_sweeps``, ``relaxation``).
    frames : sequence of int, optional
        Default ``store.frames``.
    projector, footprint : str
        As :func:`~tomorecon.pipeline.frame.reconstruct_images`.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); its workers
        must be able to read the images and write the store at the same paths.
    n_workers : int, optional
        Local worker processes (default: one per core, at most one per frame to
        do). ``0`` runs the frames here, one after the other, without Dask.
    threads : int, optional
        Threads of each worker's compiled kernels (default: the cores shared
        among the local workers). Results do not depend on it.
    max_memory : int, optional
        Bytes this machine's workers may take together (default its memory):
        the grid-sized arrays of every local worker are checked before they
        start, and each frame's reconstruction estimates its own memory against
        its worker's share (``max_memory / n_workers``), so frames too large to
        run side by side are refused with their estimate (run them with fewer
        workers). On a named cluster each frame is held to ``max_memory``.

    Returns
    -------
    SeriesReport
        With the frames that failed (each with its error) in ``errors``; a
        frame that failed is not marked done, so the next run retries it.
    """
    t0 = time.perf_counter()
    options = dict(options or {})
    frames = tuple(store.frames) if frames is None else tuple(int(f) for f in frames)
    if tuple(store.shape) != tuple(grid.shape):
        raise TomoreconError(f"store: holds volumes of {store.shape}, the grid is {grid.shape}")
    unknown = sorted(set(frames) - set(store.frames))
    if unknown:
        raise TomoreconError(f"frames: {unknown[:5]} are not frames of the store")
    done = store.done_frames()
    todo = [f for f in frames if f not in done]
    report = SeriesReport(total=len(frames), skipped=len(frames) - len(todo))
    if not todo:
        report.seconds = time.perf_counter() - t0
        return report
    local = scheduler is None
    if n_workers is not None:
        check_int("n_workers", n_workers, minimum=0)
    workers = (n_workers if n_workers is not None else available_cores()) if local else 0
    workers = min(workers, len(todo))
    if threads is None and local:
        threads = max(1, available_cores() // max(workers, 1))
    per_frame = frame_memory(grid, source, preprocess)
    if local:
        check_memory(per_frame * max(workers, 1), f"reconstructing {len(todo)} frame(s) on "
                     f"{max(workers, 1)} worker(s)", max_memory,
                     detail=f"{' x '.join(map(str, grid.shape))} voxels per frame; give fewer "
                            f"workers (--workers) or a smaller volume")
    share = max_memory
    if local and workers > 1:
        # the local workers share this machine: each frame is held to its worker's part,
        # so two frames that would not fit together fail with the estimate, not the
        # machine with an out-of-memory kill
        from tomorecon.core.memory import available_memory

        total = max_memory if max_memory is not None else available_memory()
        share = int(total // workers)
    tasks = [SeriesTask(source, preprocess, rig, grid, store, f, method, options, projector,
                        footprint, threads, share) for f in todo]
    bar = progress_task("reconstructing frames", len(frames), "frame")
    bar.done = report.skipped  # the time left follows this run's rate
    with bar:
        if local and workers == 0:
            report.workers = 0
            for task in tasks:
                info = reconstruct_frame_task(task)
                store.mark_done(task.frame, info)
                report.records[task.frame] = info
                report.computed += 1
                bar.advance()
        else:
            report.workers = workers
            _run_on_dask(tasks, store, report, bar, scheduler, workers)
    report.seconds = time.perf_counter() - t0
    return report


def _run_on_dask(tasks: list[SeriesTask], store: FrameStore, report: SeriesReport, bar,
                 scheduler: str | None, workers: int) -> None:
    with dask_client(scheduler, workers) as client:
        if scheduler is not None:
            report.workers = len(client.scheduler_info().get("workers", {}))
        try:
            futures = client.map(reconstruct_frame_task, tasks, pure=False, retries=1)
            frame_of = {fut.key: task.frame for fut, task in zip(futures, tasks, strict=True)}
            for fut in as_completed(futures):
                frame = frame_of[fut.key]
                try:
                    info = fut.result()
                except TomoreconError as exc:
                    report.errors.append(f"frame {frame}: {exc}")
                    continue
                except Exception as exc:  # a frame that failed even after its retry
                    report.errors.append(f"frame {frame}: {exc!r}")
                    continue
                store.mark_done(frame, info)
                report.records[frame] = info
                report.computed += 1
                bar.advance()
        except KeyboardInterrupt:
            report.interrupted = True

