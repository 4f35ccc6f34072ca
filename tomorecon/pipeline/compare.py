"""Algorithm comparison on identical synthetic lattice instances."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.checks import check_int
from tomorecon.core.display import CompactRepr
from tomorecon.core.progress import task as progress_task
from tomorecon.pipeline.lattice import make_lattice_instance, reconstruct_instance
from tomorecon.pipeline.phase import EXACT_TOL, METHOD_OPTIONS

COLUMNS = ("method", "particles", "trials", "exact_rate", "quality", "ghosts", "missed",
           "seconds")


@dataclass(frozen=True, repr=False)
class ComparisonRow(CompactRepr):
    method: str
    particles: int
    trials: int
    exact_rate: float
    quality: float
    ghosts: float
    missed: float
    seconds: float


def compare_methods(geom, particles: Sequence[int], methods: Sequence[str], trials: int,
                    seed: int = 0, progress=None) -> list[ComparisonRow]:
    """Run every method on the same instances (one seed per (k, trial)) and average.

    Exact recovery uses the tolerances of :data:`tomorecon.pipeline.phase.EXACT_TOL`
    and MART/SMART run the sweeps of ``METHOD_OPTIONS`` (500 and 2000).

    Reports a ``"compare"`` task (:mod:`tomorecon.core.progress`) in instances;
    ``progress(done, total, None)``, if given, is also called after every instance.
    """
    trials = check_int("trials", trials, minimum=1)
    results: dict[tuple[str, int], list] = {}
    total, done = len(particles) * trials, 0
    with progress_task("compare", total, "instance") as task:
        for ki, k in enumerate(particles):
            k = check_int("particles", k, minimum=1, maximum=geom.n_cells)
            for t in range(trials):
                ss = np.random.SeedSequence(seed, spawn_key=(ki, t))
                inst = make_lattice_instance(geom, k, np.random.default_rng(ss))
                for m in methods:
                    rep = reconstruct_instance(inst, m, certify=False, exact_tol=EXACT_TOL[m],
                                               **METHOD_OPTIONS[m])
                    results.setdefault((m, k), []).append(
                        (rep.exact, rep.quality, rep.n_ghosts, rep.n_missed,
                         rep.result.seconds))
                done += 1
                task.advance()
                if progress is not None:
                    progress(done, total, None)
    rows = []
    for m in methods:
        for k in particles:
            arr = np.array(results[(m, k)], dtype=float)
            rows.append(ComparisonRow(m, int(k), trials, *arr.mean(axis=0)))
    return rows


