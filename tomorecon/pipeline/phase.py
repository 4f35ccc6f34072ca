"""Phase-transition experiments (Section 5 of the paper), on Dask, stored in SQLite.

A sweep is a grid of instances ``(d, rho, trial)`` with ``k = round(rho d^(D-1))``
particles on distinct cells (binary). Every instance gets its own seed,
``SeedSequence(seed, spawn_key=(d, rho_index, trial))``, and perturbed
matrices their own ``SeedSequence(seed, spawn_key=(d, MATRIX_KEY))``, so the
results do not depend on how many workers run them or in which order.

Per instance the store holds: the reduced sizes, whether the reduced system is
overdetermined with full column rank, uniqueness in the nonnegative orthant and
in ``[0, 1]^n`` (the certificate of :func:`certify_unique`), and for each
method the maximal error and whether recovery was exact.

Results go into SQLite, one row per instance, committed as each arrives; a
re-run of the same sweep skips the rows already stored, so an interrupted sweep
(Ctrl-C, a killed worker, a killed process) loses nothing it had stored.

Both runners report a ``"phase sweep"`` task (:mod:`tomorecon.core.progress`) in
instances: it starts at the instances already stored and advances per stored
row, so a progress display estimates the time left from this run's rate.
"""

from __future__ import annotations

import json
import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import MISSING, asdict, dataclass, field, fields
from functools import lru_cache

import numpy as np

from tomorecon.core.checks import check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.memory import MAX_SWEEP_INSTANCES
from tomorecon.core.progress import task as progress_task
from tomorecon.core.protocols import ResultStore

MATRIX_KEY = 1_000_003
#: Recovery counts as exact when max |x - x_true| is at most this (per method).
EXACT_TOL = {"lp": 1e-6, "l1": 1e-6, "mart": 1e-2, "smart": 1e-2, "ipr": 1e-6}
METHOD_OPTIONS = {"lp": {}, "l1": {}, "mart": {"n_sweeps": 500}, "smart": {"n_sweeps": 2000},
                  "ipr": {}}


def _spec_error(parameter: str, detail: str) -> TomoreconError:
    """A bad sweep parameter: ``parameter: detail``; the CLI names its option from the parts."""
    exc = TomoreconError(f"{parameter}: {detail}")
    exc.parameter, exc.detail = parameter, detail
    return exc


@dataclass(frozen=True, repr=False)
class PhaseSpec(CompactRepr):
    """A sweep: geometry, grid of (d, rho), trials, methods, seed.

    The constructor checks each parameter on its own (a bad one raises a
    :class:`TomoreconError` naming it); :func:`check_sweep` checks what needs
    the geometry, that every d (and the camera count) is one it takes.
    """

    _repr_fields = ("name", "ds", "rhos", "trials", "methods", "perturbed", "n_cameras", "seed",
                    "box", "rank")

    name: str
    ds: tuple[int, ...]
    rhos: tuple[float, ...]
    trials: int
    n_cameras: int | None = None
    perturbed: bool = False
    methods: tuple[str, ...] = ()
    seed: int = 0
    box: bool = True
    rank: bool = True

    def __post_init__(self) -> None:
        from tomorecon.geometry.lattice import GEOMETRY_NAMES
        from tomorecon.solvers import METHODS

        if self.name not in GEOMETRY_NAMES:
            raise _spec_error("name", f"must be one of {', '.join(GEOMETRY_NAMES)}, got "
                                      f"{self.name!r}")
        for key in ("ds", "rhos", "methods"):
            value = getattr(self, key)
            if isinstance(value, str | bytes) or not isinstance(value, Sequence):
                raise _spec_error(key, f"must be a list, got {value!r}")
            object.__setattr__(self, key, tuple(value))
        if not self.ds:
            raise _spec_error("ds", "must list at least one d")
        bad_d = [d for d in self.ds if isinstance(d, bool) or not isinstance(d, numbers.Integral)]
        if bad_d:
            raise _spec_error("ds", f"every d must be an integer, got {bad_d[0]!r}")
        object.__setattr__(self, "ds", tuple(int(d) for d in self.ds))
        if not self.rhos:
            raise _spec_error("rhos", "must list at least one rho")
        for r in self.rhos:
            if isinstance(r, bool) or not isinstance(r, numbers.Real) or not (
                    math.isfinite(r) and r > 0):
                raise _spec_error("rhos", f"must be positive and finite, got {r!r}")
        # numpy scalars other than float64 do not pass json.dumps
        object.__setattr__(self, "rhos", tuple(r if type(r) in (int, float) else float(r)
                                               for r in self.rhos))
        for key in ("trials", "seed", "n_cameras"):
            value = getattr(self, key)
            if value is None and key == "n_cameras":
                continue
            try:
                check_int(key, value, minimum={"trials": 1, "seed": 0, "n_cameras": 1}[key])
            except TomoreconError as exc:
                raise _spec_error(key, str(exc).removeprefix(f"{key} ")) from None
        for key in ("perturbed", "box", "rank"):
            if type(getattr(self, key)) is not bool:
                raise _spec_error(key, f"must be true or false, got {getattr(self, key)!r}")
        bad = [m for m in self.methods if m not in METHODS]
        if bad:
            raise _spec_error("methods", f"must be among {', '.join(METHODS)}, "
                                         f"got {', '.join(map(str, bad))}")
        # a bounded sweep (tomorecon.core.memory.MAX_SWEEP_INSTANCES), before the lists
        # are searched for repeats
        n_inst = len(self.ds) * len(self.rhos) * self.trials
        if n_inst > MAX_SWEEP_INSTANCES:
            raise _spec_error("trials", f"{len(self.ds)} d x {len(self.rhos)} rho x "
                                        f"{self.trials:,} trials = {n_inst:,} instances, more "
                                        f"than the {MAX_SWEEP_INSTANCES:,} a sweep may hold")
        for key in ("ds", "rhos", "methods"):
            values = getattr(self, key)
            twice = sorted({v for v in values if values.count(v) > 1}, key=str)
            if twice:
                raise _spec_error(key, f"lists {', '.join(map(str, twice))} more than once")

    def to_json(self) -> str:
        """The spec as JSON, the key a store is bound to."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> PhaseSpec:
        """The spec back from :meth:`to_json`.

        Raises
        ------
        TomoreconError
            If ``text`` is not a JSON object of a spec's keys and valid values
            (the message names the key).
        """
        try:
            data = json.loads(text)
        except (json.JSONDecodeError, TypeError) as exc:
            raise _spec_error("spec", f"is not JSON ({exc})") from None
        if not isinstance(data, dict):
            raise _spec_error("spec", f"is not a JSON object, got {short_value(data)}")
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise _spec_error("spec", f"has unknown keys: {', '.join(unknown)}")
        missing = [n for n, f in known.items() if n not in data
                   and f.default is MISSING and f.default_factory is MISSING]
        if missing:
            raise _spec_error("spec", f"lacks the keys: {', '.join(missing)}")
        return cls(**data)

    def check_rows(self, rows: list[dict]) -> None:
        """Check that stored rows are instances of this sweep, with its rho and methods.

        Raises
        ------
        TomoreconError
            Naming the first row that is not (a store whose rows were edited).
        """
        keys = set(self.instances())
        for row in rows:
            key = (row["d"], row["rho_index"], row["trial"])
            if key not in keys:
                raise _spec_error("rows", f"row {key} is not an instance of the sweep")
            if row["rho"] != self.rhos[row["rho_index"]]:
                raise _spec_error("rows", f"row {key} has rho = {row['rho']!r}, the sweep "
                                          f"{self.rhos[row['rho_index']]!r}")
            if set(row["methods"]) != set(self.methods):
                raise _spec_error("rows", f"row {key} holds the methods "
                                          f"{', '.join(sorted(row['methods'])) or 'none'}, "
                                          f"the sweep {', '.join(self.methods) or 'none'}")

    def dim(self) -> int:
        return 3 if self.name in ("cube4", "hexagon3-layers") else 2

    def particles(self, d: int, rho: float) -> int:
        return round(rho * d ** (self.dim() - 1))

    def instances(self) -> list[tuple[int, int, int]]:
        return [(d, i, t) for d in self.ds for i in range(len(self.rhos))
                for t in range(self.trials)]


@dataclass(repr=False)
class InstanceTask(CompactRepr):
    spec: PhaseSpec
    d: int
    rho_index: int
    trial: int

    def _repr_items(self) -> list[tuple[str, str]]:
        rhos = self.spec.rhos
        rho = rhos[self.rho_index] if 0 <= self.rho_index < len(rhos) else None
        return [("spec", short_value(self.spec.name, 24)), ("d", short_value(self.d)),
                ("rho_index", short_value(self.rho_index)), ("rho", short_value(rho)),
                ("trial", short_value(self.trial))]

    @property
    def key(self) -> tuple[int, int, int]:
        return (self.d, self.rho_index, self.trial)


def check_sweep(spec: PhaseSpec) -> None:
    """Check that every d of the sweep, with its camera count, gives a geometry.

    :func:`run_phase` and :func:`run_phase_serial` call it before the store is
    bound, so that a sweep whose every instance would fail (``d = 0``, an even
    d for a hexagon) is refused before anything is written or started. Each
    geometry is built once per process and dropped (sweeps use sizes that
    build in milliseconds).

    Raises
    ------
    TomoreconError
        Naming ``ds`` (with the d) or ``n_cameras``.
    """
    for d in spec.ds:
        try:
            _check_geometry(spec.name, d, spec.n_cameras)
        except TomoreconError as exc:
            if str(exc).startswith("n_cameras"):
                raise _spec_error("n_cameras", str(exc).removeprefix("n_cameras ")) from None
            raise _spec_error("ds", f"d = {d} is not valid for {spec.name} ({exc})") from None


@lru_cache(maxsize=256)
def _check_geometry(name: str, d: int, n_cameras: int | None) -> None:
    from tomorecon.geometry.lattice import build_geometry

    build_geometry(name, d, n_cameras=n_cameras)


@lru_cache(maxsize=8)
def _geometry(name: str, d: int, n_cameras: int | None, perturbed: bool, seed: int):
    from tomorecon.geometry.lattice import build_geometry

    geom = build_geometry(name, d, n_cameras=n_cameras)
    if perturbed:
        ss = np.random.SeedSequence(seed, spawn_key=(d, MATRIX_KEY))
        geom = geom.perturbed_copy(np.random.default_rng(ss))
    return geom


def _full_columnnumerical_rank(red) -> bool:
    """Whether the reduced matrix is overdetermined with full column rank (per component)."""
    from tomorecon.core.linalg import numerical_rank
    from tomorecon.projection.reduce import system_components

    if red.m_red < red.n_red:
        return False
    k, rl, cl = system_components(red.A)
    for c in range(k):
        rows, cols = np.flatnonzero(rl == c), np.flatnonzero(cl == c)
        if rows.size < cols.size or numerical_rank(red.A[rows][:, cols]) < cols.size:
            return False
    return True


def run_instance(task: InstanceTask) -> dict:
    """Seed, reduce, certify and solve one instance; a row of the store."""
    from tomorecon.pipeline.lattice import make_lattice_instance
    from tomorecon.projection.reduce import reduce_system
    from tomorecon.solvers import solve
    from tomorecon.solvers.certificate import certify_unique

    t0 = time.perf_counter()
    spec = task.spec
    geom = _geometry(spec.name, task.d, spec.n_cameras, spec.perturbed, spec.seed)
    rho = spec.rhos[task.rho_index]
    k = min(spec.particles(task.d, rho), geom.n_cells)
    ss = np.random.SeedSequence(spec.seed, spawn_key=task.key)
    inst = make_lattice_instance(geom, k, np.random.default_rng(ss))
    red = reduce_system(geom.A, inst.b)
    row = {"d": task.d, "rho_index": task.rho_index, "trial": task.trial, "rho": rho,
           "k": k, "m_red": red.m_red, "n_red": red.n_red}
    row["full_rank"] = int(_full_columnnumerical_rank(red)) if spec.rank else None
    v = certify_unique(geom, inst.b, inst.x)
    row["unique"] = None if v.unique is None else int(v.unique)
    if spec.box and row["unique"] == 1:
        # [0, 1]^n lies in the orthant and holds x (binary): unique there, unique here,
        # and the second LP is saved (half of the instances below a transition)
        row["unique_box"] = 1
    elif spec.box:
        vb = certify_unique(geom, inst.b, inst.x, box=True)
        row["unique_box"] = None if vb.unique is None else int(vb.unique)
    else:
        row["unique_box"] = None
    errors = {}
    for m in spec.methods:
        res = solve(geom, inst.b, m, **METHOD_OPTIONS[m])
        err = float(np.max(np.abs(res.x - inst.x))) if k else 0.0
        errors[m] = {"error": err, "exact": bool(res.status.ok and err <= EXACT_TOL[m]),
                     "seconds": res.seconds}
    row["methods"] = json.dumps(errors, sort_keys=True)
    row["seconds"] = time.perf_counter() - t0
    return row


@dataclass(repr=False)
class SweepReport(CompactRepr):
    """What a run did: instances in the sweep, already stored, computed now, seconds.

    ``errors`` holds one line per instance that failed (even after Dask's
    retries), ``"d=.., rho=.., trial=..: <exception>"``; such instances are
    not stored, so running the same sweep again retries them.
    """

    total: int
    skipped: int
    computed: int
    seconds: float
    interrupted: bool = False
    errors: list = field(default_factory=list)

    def _repr_items(self) -> list[tuple[str, str]]:
        items = [(n, short_value(getattr(self, n)))
                 for n in ("total", "skipped", "computed", "seconds", "interrupted")]
        items.append(("errors", str(len(self.errors))))
        if self.errors:
            items.append(("first_error", short_value(str(self.errors[0]), 60)))
        return items


def check_sweep_memory(spec: PhaseSpec, scheduler: str | None, n_workers: int | None,
                        max_memory: int | None) -> None:
    """Refuse a sweep whose local workers cannot each hold the geometry of the largest d.

    :func:`run_phase` calls it before binding the store; a caller that opens a
    store for the sweep calls it first, so that a refused sweep creates no file.
    ``scheduler``, ``n_workers`` as for :func:`run_phase` (a remote cluster's
    workers are not counted: their memory is not this machine's).
    """
    import os

    from tomorecon.geometry.lattice import check_geometry_memory

    workers = 1 if scheduler is not None else (n_workers or os.cpu_count() or 1)
    check_geometry_memory(spec.name, max(spec.ds), n_cameras=spec.n_cameras,
                          perturbed=spec.perturbed, max_memory=max_memory, copies=workers,
                          what=f"a sweep of {spec.name} up to d={max(spec.ds)} on {workers} "
                               f"worker(s)")


def run_phase(spec: PhaseSpec, store: ResultStore, *, scheduler: str | None = None,
              n_workers: int | None = None,
              progress: Callable[[int, int, float | None], None] | None = None,
              max_memory: int | None = None) -> SweepReport:
    """Run (or resume) a sweep on Dask, streaming rows into the SQLite store.

    ``max_memory`` (bytes; default the machine's memory) bounds the geometries
    of the largest d that the local workers hold, one each, estimated first.

    Parameters
    ----------
    spec : PhaseSpec
    store : ResultStore
        Where rows go as they arrive, for example
        :class:`tomorecon.io.phase_store.PhaseStore` (SQLite); bound to
        ``spec.to_json()``, so a store of another sweep is refused, and the rows
        it already holds are skipped. The caller opens and closes it.
    scheduler : str, optional
        Address of an existing Dask scheduler; by default a local cluster with
        one single-threaded worker process per core (or ``n_workers``).
    progress : callable, optional
        ``progress(done, total, eta_seconds)`` after every stored row (kept for
        callers of old; the ``"phase sweep"`` task reports the same to the
        listener of :mod:`tomorecon.core.progress`, which estimates the time left).

    Raises
    ------
    TomoreconError
        If the sweep is not valid (:func:`check_sweep`) or the store holds
        another sweep; checked before the store is bound and Dask starts.
    """
    t0 = time.perf_counter()
    check_sweep(spec)
    check_sweep_memory(spec, scheduler, n_workers, max_memory)
    db = store
    db.bind(spec.to_json())
    done = db.done()
    todo = [InstanceTask(spec, *key) for key in spec.instances() if key not in done]
    total = len(spec.instances())
    skipped = total - len(todo)
    report = SweepReport(total, skipped, 0, 0.0)
    if progress is not None:
        progress(skipped, total, None)
    if not todo:
        report.seconds = time.perf_counter() - t0
        return report
    sweep = progress_task("phase sweep", total, "instance")
    sweep.done = skipped  # starts at the stored rows: the time left follows this run's rate
    with sweep:
        _run_on_dask(todo, db, report, sweep, scheduler, n_workers, progress)
    report.seconds = time.perf_counter() - t0
    return report


def _run_on_dask(todo: list[InstanceTask], db: ResultStore, report: SweepReport, sweep,
                 scheduler: str | None, n_workers: int | None, progress) -> None:
    """Compute ``todo`` on Dask into ``db``, counting in ``report`` and ``sweep``."""
    import os

    from tomorecon.pipeline.cluster import as_completed, dask_client

    skipped, total = report.skipped, report.total
    workers = n_workers or os.cpu_count() or 1
    with dask_client(scheduler, workers) as client:
        try:
            # the largest instances first, so that the tail of the sweep is short
            todo.sort(key=lambda t: (-t.d, -t.rho_index, t.trial))
            futures = client.map(run_instance, todo, pure=False, retries=2)
            task_of = {fut.key: task for fut, task in zip(futures, todo, strict=True)}
            started = time.perf_counter()
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # an instance that failed even after retries
                    report.errors.append(f"{_describe(task_of[fut.key])}: {exc!r}")
                    continue
                db.add(row)
                report.computed += 1
                sweep.advance()
                if progress is not None:
                    rate = report.computed / max(time.perf_counter() - started, 1e-9)
                    left = len(todo) - report.computed
                    progress(skipped + report.computed, total, left / rate if rate else None)
        except KeyboardInterrupt:
            report.interrupted = True


def _describe(task: InstanceTask) -> str:
    return f"d={task.d}, rho={task.spec.rhos[task.rho_index]}, trial={task.trial}"


def run_phase_serial(spec: PhaseSpec, store: ResultStore) -> SweepReport:
    """The same sweep without Dask, in this process (for tests and debugging).

    Checked like :func:`run_phase`; an instance that fails raises, with its traceback.
    """
    t0 = time.perf_counter()
    check_sweep(spec)
    db = store
    db.bind(spec.to_json())
    done = db.done()
    report = SweepReport(len(spec.instances()), len(done), 0, 0.0)
    sweep = progress_task("phase sweep", report.total, "instance")
    sweep.done = report.skipped
    with sweep:
        for key in spec.instances():
            if key in done:
                continue
            db.add(run_instance(InstanceTask(spec, *key)))
            report.computed += 1
            sweep.advance()
    report.seconds = time.perf_counter() - t0
    return report


