"""Where half of random seedings are certified unique: bisection on the particle count.

For a lattice geometry at one resolution ``d``, the probability ``p(k)`` that
``k`` particles on distinct random cells are the only nonnegative solution of
``A x = b`` (the certificate of :func:`~tomorecon.solvers.certificate.certify_unique`;
the LP then recovers them) falls from 1 to 0 as ``k`` grows. This module
locates its 50 % point ``k50`` with few instances:

1. a bracket from the theory: the guarantee (``tilde k_delta`` for the plain
   matrix, ``k_crit`` for the perturbed one, below which ``p`` is near 1)
   and ``k_1/delta`` above (beyond which no guarantee holds), widened until
   the measured rate is at least 1/2 at its low end and below 1/2 at its
   high end;
2. bisection on ``k`` with ``trials`` instances per evaluated ``k``;
3. refinement: a few ``k`` spread over the interval found so far, with more
   instances each.

The estimate is the 1/2 crossing of the monotone (isotonic, decreasing) fit
of every evaluated rate, linearly interpolated. Its interval runs from the
largest evaluated ``k`` below the estimate whose Wilson interval lies above
1/2 to the smallest one above whose Wilson interval lies below 1/2: where the
interval of the success probability contains 1/2, the crossing may be.

Every instance has its own seed, ``SeedSequence([seed, k, trial])``, and the
perturbed matrix ``SeedSequence(seed, spawn_key=(d, MATRIX_KEY))`` as in a
phase sweep (:mod:`tomorecon.pipeline.phase`), so the same seed gives the same
answer, and the plain and perturbed matrices see the same particles.

References
----------
.. [1] E. B. Wilson, "Probable inference, the law of succession, and
   statistical inference", J. Am. Stat. Assoc. 22, 209-212 (1927),
   doi:10.1080/01621459.1927.10502953
.. [2] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to
   experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
   doi:10.3233/FI-2013-865
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from tomorecon.core.checks import check_bool, check_float, check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.progress import task as progress_task
from tomorecon.metrics.phase import (  # wilson_interval: re-exported
    half_crossing,
    monotone_fit,
    wilson_interval,
)
from tomorecon.pipeline.phase import MATRIX_KEY

#: Instances per evaluated k during bisection, by default: cube4 at d = 30
#: answers in a few minutes for both matrices on one core with it.
DEFAULT_TRIALS = 12


_WORKER: dict = {}


def _init_worker(geom, seed: int) -> None:
    _WORKER.update(geom=geom, seed=seed)


def _certified(geom, seed: int, k: int, trial: int) -> bool:
    """Whether instance ``trial`` with ``k`` particles is certified unique."""
    from tomorecon.pipeline.lattice import make_lattice_instance
    from tomorecon.solvers.certificate import certify_unique

    inst = make_lattice_instance(
        geom, k, np.random.default_rng(np.random.SeedSequence([seed, k, trial])))
    return bool(certify_unique(geom, inst.b, inst.x).unique)


def _certified_in_worker(key: tuple[int, int]) -> bool:
    return _certified(_WORKER["geom"], _WORKER["seed"], *key)


def estimate_half_point(rows, confidence: float = 0.95
                        ) -> tuple[float | None, tuple[int | None, int | None]]:
    """The 50 % point of measured rates and its interval.

    Parameters
    ----------
    rows : sequence of (k, trials, successes)
    confidence : float
        Level of the Wilson intervals that bound the estimate.

    Returns
    -------
    k50 : float or None
        The 1/2 crossing of the isotonic (non-increasing) fit of the rates,
        linearly interpolated; None when the fit never falls below 1/2 or
        starts below it.
    (low, high) : tuple of int or None
        The largest evaluated k at or below ``k50`` whose Wilson interval lies
        above 1/2, and the smallest at or above it whose interval lies below
        1/2; None where no evaluated k is so clear.
    """
    rows = sorted((int(k), int(n), int(s)) for k, n, s in rows)
    if not rows:
        raise TomoreconError("rows must hold at least one (k, trials, successes)")
    ks = np.array([r[0] for r in rows], dtype=float)
    n = np.array([r[1] for r in rows], dtype=float)
    s = np.array([r[2] for r in rows], dtype=float)
    fit = monotone_fit(s / n, n, increasing=False)
    k50 = half_crossing(ks, fit) if ks.size > 1 else None
    bounds = [wilson_interval(si, ni, confidence) for _, ni, si in rows]
    ref_lo = k50 if k50 is not None else (ks[-1] if fit[-1] >= 0.5 else ks[0])
    ref_hi = k50 if k50 is not None else ref_lo
    above = [k for (k, _, _), (lo, _) in zip(rows, bounds, strict=True)
             if lo > 0.5 and k <= ref_lo]
    below = [k for (k, _, _), (_, hi) in zip(rows, bounds, strict=True)
             if hi < 0.5 and k >= ref_hi]
    return k50, (max(above) if above else None, min(below) if below else None)


@dataclass(frozen=True, repr=False)
class UniquenessPoint(CompactRepr):
    """The measured 50 % point of certified uniqueness for one lattice matrix.

    Attributes
    ----------
    geometry : dict
        ``name``, ``d``, ``n_cameras``, ``n_cells``.
    perturbed : bool
        Whether the matrix was perturbed.
    k50 : float or None
        Particles at which half of random seedings are certified unique; None
        when the rate never crosses 1/2 within 1 to ``n_cells`` particles.
    k_interval : (int or None, int or None)
        Evaluated particle counts between which the crossing lies (see
        :func:`estimate_half_point`); None where no evaluated count bounds it.
    confidence : float
        Level of the Wilson intervals behind ``k_interval``.
    rows : tuple of (k, trials, successes)
        Every evaluated particle count, increasing.
    bracket : (int, int)
        The theory's starting bracket.
    trials : int
        Instances per k during bisection.
    seed : int
    seconds : float
    """

    geometry: dict
    perturbed: bool
    k50: float | None
    k_interval: tuple[int | None, int | None]
    confidence: float
    rows: tuple[tuple[int, int, int], ...]
    bracket: tuple[int, int]
    trials: int
    seed: int
    seconds: float

    @property
    def n_instances(self) -> int:
        """Instances certified in all."""
        return sum(n for _, n, _ in self.rows)

    def _repr_items(self) -> list[tuple[str, str]]:
        g = self.geometry
        return [("geometry", f"{g['name']} d={g['d']}" + (" perturbed" if self.perturbed
                                                          else "")),
                ("k50", short_value(self.k50)), ("k_interval", short_value(self.k_interval)),
                ("n_instances", short_value(self.n_instances)),
                ("seconds", short_value(self.seconds))]

    def to_dict(self) -> dict:
        return {
            **self.geometry, "perturbed": self.perturbed, "k50": self.k50,
            "k_interval": list(self.k_interval), "confidence": self.confidence,
            "rows": [{"k": k, "trials": n, "successes": s} for k, n, s in self.rows],
            "bracket": list(self.bracket), "trials": self.trials,
            "n_instances": self.n_instances, "seed": self.seed, "seconds": self.seconds,
        }


def measure_uniqueness_point(name: str, d: int, *, perturbed: bool = False,
                             n_cameras: int | None = None, trials: int = DEFAULT_TRIALS,
                             refine_trials: int | None = None, n_refine: int = 3,
                             resolution: float = 0.05, confidence: float = 0.95,
                             seed: int = 0, k_low: int | None = None,
                             k_high: int | None = None, max_memory: int | None = None,
                             n_workers: int = 1,
                             progress: str = "uniqueness point") -> UniquenessPoint:
    """Locate the 50 % point of certified uniqueness on the particle count by bisection.

    Parameters
    ----------
    name, d, n_cameras
        The lattice geometry (:func:`tomorecon.geometry.build_geometry`).
    perturbed : bool
        Measure the perturbed matrix (:func:`tomorecon.geometry.perturb`).
    trials : int
        Instances per evaluated k during bracketing and bisection, at least 2.
    refine_trials : int, optional
        Instances per k in the refinement (default ``2 * trials``).
    n_refine : int
        Particle counts evaluated in the refinement, spread over the interval
        found by bisection (0: none).
    resolution : float
        Bisection stops when the bracket is narrower than ``resolution`` times
        its upper end (or 1 particle), in (0, 1).
    confidence : float
        Level of the Wilson intervals that bound the estimate, in (0, 1).
    seed : int
        Seed of every instance and of the perturbation.
    k_low, k_high : int, optional
        The starting bracket (default: the guarantee, ``tilde k_delta`` or
        ``k_crit``, and ``k_1/delta``); widened when the rates do not
        straddle 1/2.
    max_memory : int, optional
        Bytes the geometry may take (default the machine's memory).
    n_workers : int
        Processes that certify instances side by side (1: in this process).
        The answer does not depend on it: every instance has its own seed.
    progress : str
        Name of the progress task (:mod:`tomorecon.core.progress`), in
        instances.

    Returns
    -------
    UniquenessPoint

    Raises
    ------
    TomoreconError
        For a bad geometry or ``d``, ``trials`` below 2, a negative
        ``n_refine`` or ``seed``, ``resolution`` or ``confidence`` outside
        (0, 1), or a bracket outside 1 to the number of cells or with
        ``k_low >= k_high``; all checked before any instance is solved.
    """
    from tomorecon.geometry.lattice import build_geometry
    from tomorecon.pipeline.lattice import lattice_thresholds

    t0 = time.perf_counter()
    perturbed = check_bool("perturbed", perturbed)
    trials = check_int("trials", trials, minimum=2)
    refine_trials = 2 * trials if refine_trials is None else \
        check_int("refine_trials", refine_trials, minimum=1)
    n_refine = check_int("n_refine", n_refine, minimum=0)
    seed = check_int("seed", seed, minimum=0)
    n_workers = check_int("n_workers", n_workers, minimum=1)
    for label, value in (("resolution", resolution), ("confidence", confidence)):
        v = check_float(label, value, minimum=0.0, maximum=1.0)
        if not 0.0 < v < 1.0:
            raise TomoreconError(f"{label} must lie strictly between 0 and 1, got {value}")
    if not isinstance(progress, str):
        raise TypeError(f"progress must be a task name (str), got {type(progress).__name__}")
    geom = build_geometry(name, d, n_cameras=n_cameras, max_memory=max_memory)
    n_cells = geom.n_cells
    if k_low is not None:
        k_low = check_int("k_low", k_low, minimum=1, maximum=n_cells)
    if k_high is not None:
        k_high = check_int("k_high", k_high, minimum=1, maximum=n_cells)
    if k_low is not None and k_high is not None and k_low >= k_high:
        raise TomoreconError(f"k_low must be below k_high, got {k_low} and {k_high}")
    crit = lattice_thresholds(geom.name, geom.d, geom.n_cameras if geom.name == "square"
                              else None, geom.params.get("n_layers"))
    if perturbed:
        ss = np.random.SeedSequence(seed, spawn_key=(geom.d, MATRIX_KEY))
        geom = geom.perturbed_copy(np.random.default_rng(ss), max_memory=max_memory)
    guarantee = crit["k_crit" if perturbed else "tilde_k_delta"].k
    limit = crit["k_inv_delta"].k
    lo = k_low if k_low is not None else max(1, math.floor(guarantee or 1))
    hi = k_high if k_high is not None else (
        min(n_cells, math.ceil(limit)) if limit is not None else min(n_cells, 4 * lo))
    lo, hi = min(lo, max(1, hi - 1)), max(hi, min(n_cells, lo + 1))
    bracket = (lo, hi)
    counts: dict[int, list[int]] = {}

    pool = nullcontext(None) if n_workers == 1 else ProcessPoolExecutor(
        n_workers, initializer=_init_worker, initargs=(geom, seed))
    with progress_task(progress, None, "instances") as bar, pool as executor:
        def evaluate(k: int, n_more: int) -> float:
            entry = counts.setdefault(k, [0, 0])
            keys = [(k, t) for t in range(entry[0], entry[0] + n_more)]
            results = (map(lambda key: _certified(geom, seed, *key), keys) if executor is None
                       else executor.map(_certified_in_worker, keys))
            for unique in results:
                entry[1] += unique
                bar.advance()
            entry[0] += n_more
            return entry[1] / entry[0]

        # The bracket: rate >= 1/2 at lo, < 1/2 at hi, widened by halving / doubling.
        while evaluate(lo, trials) < 0.5 and lo > 1:
            lo, hi = max(1, lo // 2), lo
        while evaluate(hi, trials) >= 0.5 and hi < n_cells:
            lo, hi = hi, min(n_cells, 2 * hi)
        straddles = counts[lo][1] / counts[lo][0] >= 0.5 > counts[hi][1] / counts[hi][0]
        if straddles:
            while hi - lo > max(1.0, resolution * hi):
                mid = (lo + hi) // 2
                if evaluate(mid, trials) >= 0.5:
                    lo = mid
                else:
                    hi = mid
            k50, (a, b) = estimate_half_point(
                [(k, n, s) for k, (n, s) in counts.items()], confidence)
            a = min(lo, a) if a is not None else max(1, lo - (hi - lo))
            b = max(hi, b) if b is not None else min(n_cells, hi + (hi - lo))
            if n_refine:
                for k in np.unique(np.round(np.linspace(a, b, n_refine + 2)[1:-1])):
                    evaluate(int(k), refine_trials)
                # An open end of the interval: step outwards from the estimate.
                for step in range(1, 5):
                    k50, (a, b) = estimate_half_point(
                        [(k, n, s) for k, (n, s) in counts.items()], confidence)
                    if k50 is None or (a is not None and b is not None):
                        break
                    reach = 2 * resolution * step * k50
                    if a is None:
                        evaluate(max(1, math.floor(k50 - reach)), refine_trials)
                    if b is None:
                        evaluate(min(n_cells, math.ceil(k50 + reach)), refine_trials)
        k50, interval = estimate_half_point([(k, n, s) for k, (n, s) in counts.items()],
                                            confidence)
    rows = tuple(sorted((k, n, s) for k, (n, s) in counts.items()))
    g = {"name": geom.name, "d": geom.d, "n_cameras": geom.n_cameras, "n_cells": n_cells}
    return UniquenessPoint(g, perturbed, k50, interval, float(confidence), rows, bracket,
                           trials, seed, time.perf_counter() - t0)
