"""Measured seeding advice for a rig: a ladder of seeding densities, simulated and scored.

``tomorecon advise --case CASE.toml`` answers "how densely may I seed this
rig?" by simulation rather than by theory: the user's case (rig, volume,
imaging, light sheet, reconstruction method) is seeded at a ladder of particle
densities (ppp, particles per pixel), several independent seedings each,
rendered, reconstructed and scored against its ground truth:

* **Q**, the normalised correlation of the reconstructed and the true volume
  (Elsinga et al. 2006; 1 is perfect, 0.75 the usual acceptance level);
* **ghosts**, peaks not matched to a true particle, per lit particle;
* **missed**, the fraction of lit particles no peak was matched to;
* **position error**, the RMS distance of matched peaks to their particles, voxels;
* optionally (``piv=True``) the RMS error of the 3D PIV field of a displaced
  pair, voxels per time step.

The answer is the largest ppp at which the mean over the seedings meets every
requirement (``"Q>=0.75,ghosts<=0.2"``). Each measure's means are fitted
monotone in ppp (isotonic regression: Q can only fall and ghosts only rise as
the seeding grows, and the fit pools the ups and downs of finitely many
seedings), and the answer is the first crossing of the fitted curve, linearly
interpolated between ladder points, with an interval from the 95 %
t-intervals of the means (the crossings of their pessimistic and optimistic
ends, fitted alike). The crossing of a monotone curve moves down as its level
gets stricter, so a stricter requirement never gives a larger answer.

Adaptive: after the ladder, ``refine`` rounds each add one ppp with as many
seedings: the midpoint of the ladder step that brackets the answer, or, when
the answer lies outside the ladder, twice its densest (half its sparsest)
seeding. Trials go near the crossing rather than far from it. Which point a
round adds follows from the rows alone, so a resumed run adds the same points,
and a stricter requirement, whose answer is never larger at any round, keeps
the order of the answers.

Every instance ``(ppp, trial)`` has its own seed,
``SeedSequence(seed, spawn_key=(round(ppp * 10^6), trial))``, so the rows do
not depend on how many workers compute them or in which order; rows go into a
:class:`~tomorecon.io.ladder_store.LadderStore` as they arrive, and a rerun
skips those stored. The rig's Monte-Carlo critical sparsities (converted to
ppp, as the case counts its pixels) are computed once and kept beside them.

References
----------
.. [1] G. E. Elsinga, F. Scarano, B. Wieneke, B. W. van Oudheusden,
   "Tomographic particle image velocimetry", Exp. Fluids 41, 933-947 (2006),
   doi:10.1007/s00348-006-0212-z
.. [2] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to
   experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
   doi:10.3233/FI-2013-865
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from tomorecon.core.display import CompactRepr
from tomorecon.core.errors import TomoreconError
from tomorecon.core.progress import task as progress_task
from tomorecon.metrics.ladder import (  # re-exported: the ladder's statistics
    CONFIDENCE,
    DEFAULT_REQUIRE,
    LABELS,
    MAX_PPP,
    MEASURES,
    PPP_DECIMALS,
    LadderPoint,
    Requirement,
    bracket,
    first_crossing,
    fitted,
    ladder_error,
    ladder_points,
    monotone_fit,
    next_point,
    parse_ppp_ladder,
    parse_requirements,
)
from tomorecon.synthesis.case import CaseConfig

__all__ = [
    "CONFIDENCE", "DEFAULT_PPP", "DEFAULT_REFINE", "DEFAULT_REQUIRE", "DEFAULT_TRIALS",
    "LABELS", "MAX_PPP", "MEASURES", "PPP_DECIMALS", "LadderPoint", "LadderResult",
    "LadderSpec", "MemoryLadderStore", "Requirement", "bracket", "case_key", "case_pixels",
    "check_ladder_memory", "describe_answer", "first_crossing", "fitted", "ladder_points",
    "monotone_fit", "next_point", "parse_ppp_ladder", "parse_requirements", "ppp_key",
    "rig_thresholds", "run_instance", "run_ladder",
]

#: The default ladder (ppp START:STOP:STEP, STOP included), seedings per ppp and rounds.
DEFAULT_PPP = "0.0125,0.025,0.05,0.1,0.2,0.4"
DEFAULT_TRIALS = 3
DEFAULT_REFINE = 3


def case_key(case: CaseConfig) -> dict:
    """The case as plain values, without its seeding density and seed (the ladder sets them)."""
    data = dataclasses.asdict(case)
    data.pop("seed", None)
    for k in ("ppp", "count"):
        data["seeding"].pop(k, None)
    return json.loads(json.dumps(data, default=str, sort_keys=True))


@dataclass(frozen=True, repr=False)
class LadderSpec(CompactRepr):
    """What a ladder's rows depend on: the case, the method, seedings per ppp, seed, PIV."""

    _repr_fields = ("case_name", "method", "trials", "seed", "piv")

    case: CaseConfig
    method: str
    trials: int = DEFAULT_TRIALS
    seed: int = 0
    piv: bool = False

    @property
    def case_name(self) -> str:
        return self.case.name

    def to_json(self) -> str:
        """The key a store is bound to (not the ppp list: a ladder can be extended)."""
        return json.dumps({"case": case_key(self.case), "method": self.method,
                           "trials": self.trials, "seed": self.seed, "piv": self.piv},
                          sort_keys=True)

    def instance_case(self, ppp: float, trial: int) -> CaseConfig:
        """The case of one seeding: this ppp, and a seed of its own."""
        ss = np.random.SeedSequence(self.seed, spawn_key=(ppp_key(ppp), trial))
        seed = int(ss.generate_state(1, dtype=np.uint32)[0])
        return replace(self.case, seed=seed,
                       seeding=replace(self.case.seeding, ppp=float(ppp), count=None))


def case_pixels(case: CaseConfig) -> int:
    """The pixels per camera a case's ppp counts: the mean over its cameras."""
    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    return round(float(np.mean([cam.n_pixels for cam in rig])))


def ppp_key(ppp: float) -> int:
    """The integer a ppp is known by in seeds: ``round(ppp * 10^6)``."""
    return round(float(ppp) * 10**PPP_DECIMALS)


def run_instance(spec: LadderSpec, ppp: float, trial: int, threads: int | None = 1,
                 max_memory: int | None = None) -> dict:
    """Render, reconstruct and score one seeding; a row of the store."""
    from tomorecon.core.threads import using_threads
    from tomorecon.pipeline.case import reconstruct_case

    t0 = time.perf_counter()
    case = spec.instance_case(ppp, trial)
    with using_threads(threads):
        if spec.piv:
            from tomorecon.pipeline.piv_case import run_piv_case

            res = run_piv_case(case, spec.method, thresholds=False, max_memory=max_memory)
            rec = res.reconstructions[0]
            piv_error = res.errors()["rms_voxels"]
        else:
            rec = reconstruct_case(case, spec.method, thresholds=False, max_memory=max_memory)
            piv_error = None
    m = rec.match
    n = max(m.n_true, 1)
    voxel = rec.experiment.grid.voxel_size
    rms = m.rms_error
    snr = rec.depth()["snr"]
    measures = {
        "quality": float(rec.quality), "ghosts": m.n_ghosts / n, "missed": m.n_missed / n,
        "position_error": None if not math.isfinite(rms) else rms / voxel,
        "particles": int(m.n_true), "n_ghosts": int(m.n_ghosts), "n_missed": int(m.n_missed),
        "n_split": int(m.n_split),
        "snr": None if snr.get("snr") is None or not math.isfinite(snr["snr"])
        else float(snr["snr"]),
        "status": rec.result.status.value,
    }
    if spec.piv:
        measures["piv_error"] = None if piv_error is None else float(piv_error)
    return {"ppp": float(ppp), "trial": int(trial), "measures": measures,
            "seconds": time.perf_counter() - t0}


def _run_task(args: tuple) -> dict:
    spec, ppp, trial, max_memory = args
    return run_instance(spec, ppp, trial, threads=1, max_memory=max_memory)


# -- running a ladder --------------------------------------------------------------------


@dataclass(repr=False)
class LadderResult(CompactRepr):
    """What ``advise --case`` measured: points, the answer with its interval, thresholds."""

    _repr_fields = ("case_name", "answer", "interval", "requirements", "n_points", "computed",
                    "seconds")

    spec: LadderSpec
    requirements: tuple[Requirement, ...]
    points: list[LadderPoint]
    answer: float
    interval: tuple[float, float]
    ladder: tuple[float, ...]
    refined: tuple[float, ...]
    thresholds: dict | None
    computed: int = 0
    skipped: int = 0
    seconds: float = 0.0
    errors: list = field(default_factory=list)
    interrupted: bool = False

    @property
    def case_name(self) -> str:
        return self.spec.case.name

    @property
    def n_points(self) -> int:
        return len(self.points)

    def answer_particles(self) -> float | None:
        """The answer in particles (ppp times the case's mean pixels per camera)."""
        if not math.isfinite(self.answer):
            return None
        return self.answer * case_pixels(self.spec.case)

    def to_dict(self) -> dict:
        def num(x: float) -> float | str | None:
            return "beyond the ladder" if x == math.inf else x

        return {
            "case": self.spec.case.name, "method": self.spec.method,
            "seedings_per_ppp": self.spec.trials, "seed": self.spec.seed, "piv": self.spec.piv,
            "requirements": [str(r) for r in self.requirements],
            "answer_ppp": num(self.answer),
            "interval_ppp": [num(self.interval[0]), num(self.interval[1])],
            "confidence": CONFIDENCE, "evidence": "measured simulation",
            "ladder": list(self.ladder), "refined": list(self.refined),
            "points": [p.to_dict() for p in self.points],
            "thresholds": self.thresholds,
            "computed": self.computed, "skipped": self.skipped, "seconds": self.seconds,
            "errors": self.errors,
        }


class MemoryLadderStore:
    """A ladder store in memory (no file): for the demo, and ``advise --case`` without --store.

    The same protocol as :class:`tomorecon.io.ladder_store.LadderStore`
    (``bind``, ``done``, ``add``, ``rows``, ``get_meta``, ``set_meta``); a row's
    measures go through JSON as they would through the file, so the rows read
    back are the same.
    """

    def __init__(self) -> None:
        self._spec: str | None = None
        self._rows: dict[tuple[float, int], dict] = {}
        self._meta: dict[str, str] = {}

    def bind(self, spec_json: str) -> None:
        if self._spec is None:
            self._spec = spec_json
        elif self._spec != spec_json:
            raise TomoreconError("the store holds another seeding ladder")

    def done(self) -> set[tuple[float, int]]:
        return set(self._rows)

    def add(self, row: dict) -> None:
        key = (float(row["ppp"]), int(row["trial"]))
        self._rows.setdefault(key, {**row, "measures": json.loads(json.dumps(row["measures"]))})

    def rows(self) -> list[dict]:
        return [dict(self._rows[k]) for k in sorted(self._rows)]

    def get_meta(self, key: str) -> str | None:
        return self._meta.get(key)

    def set_meta(self, key: str, value: str) -> None:
        self._meta[key] = value

    def __enter__(self) -> MemoryLadderStore:
        return self

    def __exit__(self, *exc) -> None:
        pass


def rig_thresholds(case: CaseConfig, ppps: Sequence[float],
                   max_memory: int | None = None) -> dict | None:
    """The rig's Monte-Carlo critical sparsities, in particles and in the case's ppp.

    Computed from the full weight matrix of the case's rig and grid (as
    :func:`tomorecon.pipeline.reconstruct_case` does for its verdict), over a
    grid of k spanning the ladder. When that matrix would exceed 2 GiB the
    ``thresholds`` are empty and ``note`` says why.
    """
    from tomorecon.pipeline.case import _THRESHOLD_MATRIX_BYTES
    from tomorecon.projection.weights import weight_matrix, weight_matrix_memory
    from tomorecon.theory.critical import THRESHOLD_LABELS, THRESHOLD_NAMES, critical_sparsities

    grid = case.volume.build()
    rig = case.rig.build(grid.center)
    _, nbytes = weight_matrix_memory(rig, grid, footprint=case.reconstruction.footprint)
    pixels = case_pixels(case)
    if nbytes > _THRESHOLD_MATRIX_BYTES:
        return {"pixels_per_camera": pixels, "method": "Monte Carlo", "thresholds": {},
                "note": f"the rig's full weight matrix would take {nbytes / 2**30:.1f} GiB "
                        f"(limit 2 GiB)"}
    A = weight_matrix(rig, grid, footprint=case.reconstruction.footprint, max_memory=max_memory)
    k_lo = max(1, int(min(ppps) * pixels / 8))
    k_hi = max(k_lo + 1, int(max(ppps) * pixels * 16))
    k_grid = np.unique(np.round(np.geomspace(k_lo, k_hi, 16)).astype(int))
    # the zero tolerance as the reconstruction's, relative to a particle's mean intensity
    tol = case.zero_threshold / max(case.seeding.intensity_mean, 1e-12)
    crit = critical_sparsities(A, "mc", n_trials=2, rng=case.seed, tol=tol, k_grid=k_grid,
                               max_memory=max_memory)
    out = {"pixels_per_camera": pixels, "method": "Monte Carlo", "k_range": [k_lo, k_hi],
           "thresholds": {}}
    for name in THRESHOLD_NAMES:
        t = crit[name]
        out["thresholds"][name] = {"label": THRESHOLD_LABELS[name], "k": t.k,
                                   "ppp": None if t.k is None else t.k / pixels,
                                   "reason": t.reason}
    return out


def check_ladder_memory(spec: LadderSpec, n_workers: int, max_memory: int | None) -> None:
    """Refuse a ladder whose workers cannot each hold the densest seeding's case."""
    from tomorecon.core.memory import check_memory
    from tomorecon.synthesis.case import case_memory

    grid = spec.case.volume.build()
    # the rendering and the true volumes, plus the reconstruction's grid-sized arrays
    per = case_memory(spec.case) + 64.0 * grid.n_voxels
    check_memory(per * max(n_workers, 1), f"a seeding ladder of {spec.case.name!r} on "
                                          f"{max(n_workers, 1)} worker(s)", max_memory)


def run_ladder(spec: LadderSpec, ladder: Sequence[float], requirements: Sequence[Requirement],
               store, *, refine: int = DEFAULT_REFINE, scheduler: str | None = None,
               n_workers: int | None = None, max_memory: int | None = None,
               thresholds: bool = True) -> LadderResult:
    """Run (or resume) a seeding ladder and its refinement; the answer with its interval.

    Parameters
    ----------
    spec : LadderSpec
    ladder : sequence of float
        The ppp values of the first pass (at least two, increasing).
    requirements : sequence of Requirement
        From :func:`parse_requirements`.
    store : LadderStore
        Rows go there as they arrive; bound to ``spec.to_json()``.
    refine : int
        Rounds of refinement, each adding one ppp (:func:`next_point`).
    scheduler, n_workers
        A running Dask scheduler, or ``n_workers`` local single-threaded worker
        processes (default one per core); ``n_workers=0`` runs in this process.
    thresholds : bool
        Compute the rig's Monte-Carlo thresholds (once; kept in the store).
    """
    import os

    t0 = time.perf_counter()
    if spec.trials < 2:
        raise ladder_error("trials", f"an interval needs at least 2 seedings per ppp, got "
                               f"{spec.trials}")
    if refine < 0:
        raise ladder_error("refine", f"must be >= 0, got {refine}")
    workers = 0 if n_workers == 0 else (n_workers or os.cpu_count() or 1)
    if scheduler is None:
        check_ladder_memory(spec, workers, max_memory)
    store.bind(spec.to_json())
    crit = None
    if thresholds:
        stored = store.get_meta("thresholds")
        if stored is not None:
            crit = json.loads(stored)
        else:
            crit = rig_thresholds(spec.case, ladder, max_memory=max_memory)
            store.set_meta("thresholds", json.dumps(crit))
    ladder = tuple(sorted({round(float(p), PPP_DECIMALS) for p in ladder}))
    result = LadderResult(spec, tuple(requirements), [], math.nan, (math.nan, math.nan),
                          ladder, (), crit)
    expected = len(ladder) * spec.trials + refine * spec.trials
    bar = progress_task("seeding ladder", expected, "seeding")
    with bar, _Runner(scheduler, workers, max_memory) as runner:
        result.skipped += _run_batch(runner, spec, ladder, store, result, bar)
        used = list(ladder)
        refined: list[float] = []
        for _ in range(refine):
            if result.interrupted or result.errors:
                break
            pts = ladder_points(store.rows(), requirements, used)
            mid = next_point(pts, first_crossing(pts, requirements))
            if mid is None or mid in used:
                break
            used.append(mid)
            refined.append(mid)
            result.skipped += _run_batch(runner, spec, [mid], store, result, bar)
        bar.set(bar.done, bar.done)  # rounds not needed (the answer left the ladder)
    pts = ladder_points(store.rows(), requirements, used)
    result.points = pts
    result.refined = tuple(refined)
    result.answer = first_crossing(pts, requirements)
    result.interval = (first_crossing(pts, requirements, "pessimistic"),
                       first_crossing(pts, requirements, "optimistic"))
    result.seconds = time.perf_counter() - t0
    return result


class _Runner:
    """Instances on a Dask cluster (kept open across rounds) or in this process."""

    def __init__(self, scheduler: str | None, workers: int, max_memory: int | None):
        self.scheduler, self.workers, self.max_memory = scheduler, workers, max_memory
        self._ctx = self.client = None

    def __enter__(self) -> _Runner:
        if self.scheduler is not None or self.workers > 0:
            from tomorecon.pipeline.cluster import dask_client

            self._ctx = dask_client(self.scheduler, max(self.workers, 1))
            self.client = self._ctx.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._ctx is not None:
            self._ctx.__exit__(*exc)

    def map(self, spec: LadderSpec, keys: list[tuple[float, int]]):
        """Yield ``(key, row or exception)`` as instances finish."""
        share = None if self.max_memory is None else self.max_memory // max(self.workers, 1)
        if self.client is None:
            for p, t in keys:
                yield (p, t), run_instance(spec, p, t, threads=None, max_memory=self.max_memory)
            return
        from tomorecon.pipeline.cluster import as_completed

        futures = self.client.map(_run_task, [(spec, p, t, share) for p, t in keys],
                                  pure=False, retries=1)
        key_of = {f.key: k for f, k in zip(futures, keys, strict=True)}
        for fut in as_completed(futures):
            try:
                yield key_of[fut.key], fut.result()
            except Exception as exc:  # an instance that failed even after its retry
                yield key_of[fut.key], exc


def _run_batch(runner: _Runner, spec: LadderSpec, ppps: Sequence[float], store,
               result: LadderResult, bar) -> int:
    """Compute the seedings of ``ppps`` not yet stored; the number skipped."""
    done = store.done()
    keys = [(p, t) for p in ppps for t in range(spec.trials)]
    todo = [k for k in keys if k not in done]
    bar.advance(len(keys) - len(todo))
    # the densest seedings first, so that the tail of the batch is short
    todo.sort(key=lambda k: (-k[0], k[1]))
    try:
        for key, row in runner.map(spec, todo):
            if isinstance(row, Exception):
                result.errors.append(f"ppp={key[0]:g}, seeding {key[1]}: {row!r}")
                continue
            store.add(row)
            result.computed += 1
            bar.advance()
    except KeyboardInterrupt:
        result.interrupted = True
    return len(keys) - len(todo)


def describe_answer(result: LadderResult) -> str:
    """The answer in one sentence, with its interval and what it rests on."""
    req = ", ".join(str(r) for r in result.requirements)
    lo, hi = result.interval

    def show(x: float) -> str:
        return f"{x:.3g}"

    if result.answer == 0.0:
        return (f"Even the sparsest seeding of the ladder, {result.points[0].ppp:g} ppp, misses "
                f"{req}: seed more sparsely than that, or start the ladder lower (--ppp).")
    if result.answer == math.inf:
        return (f"Every seeding of the ladder, up to {result.points[-1].ppp:g} ppp, meets {req}: "
                f"the limit lies beyond it; extend the ladder (--ppp) to find it.")
    hi_text = f"above {result.points[-1].ppp:g}" if hi == math.inf else show(hi)
    lo_text = f"below {result.points[0].ppp:g}" if lo == 0.0 else show(lo)
    n = result.answer_particles()
    parts = f" (about {n:,.0f} particles)" if n is not None else ""
    return (f"Seed at most {show(result.answer)} ppp{parts} to meet {req}; "
            f"{CONFIDENCE:.0%} interval {lo_text} to {hi_text} ppp, from "
            f"{result.spec.trials} independent seedings per ppp (measured simulation of this "
            f"rig, volume, imaging and method).")

