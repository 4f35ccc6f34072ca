"""The paper's experiments as sweeps: Figures 4, 5, 8, 9 and 10, and the measured transitions.

Each figure of Section 5 of Petra, Schnörr and Schröder (2013) is defined here
as the phase sweeps (:class:`~tomorecon.pipeline.phase.PhaseSpec`) or Monte
Carlo runs that regenerate it, at two scales:

``quick``
    seconds, for the test suite: the same code path, tiny grids;
``full``
    what this project ran and committed (``docs/gallery/paper/``), sized to
    finish within about two hours on two cores altogether. Where it is smaller
    than the paper's own experiment, :data:`FULL_SCALE` says by how much.

The measured transition (``transitions``) is the 50 % point of certified
uniqueness located by bisection on k for each d
(:func:`~tomorecon.pipeline.uniqueness_point.measure_uniqueness_point`), for
the cube and the square with 3 to 8 cameras, each (geometry, d, matrix) a task
on Dask.

Every sweep and task carries its own seed (:data:`SEED`), so the same command
gives the same numbers whatever the number of workers.

References
----------
.. [1] S. Petra, C. Schnörr, A. Schröder, "Critical parameter values and
   reconstruction properties of discrete tomography: application to
   experimental fluid dynamics", Fundam. Inform. 125, 285-312 (2013),
   doi:10.3233/FI-2013-865
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from tomorecon.core.errors import TomoreconError
from tomorecon.pipeline.phase import PhaseSpec

#: The seed of every reproduction (sweeps and bisections).
SEED = 2013
#: What ``tomorecon reproduce`` regenerates, in the paper's order.
FIGURE_NAMES = ("fig4", "fig5", "fig8", "fig9", "fig10", "transitions")
#: One line per figure: what the paper ran, what the full reproduction runs.
FULL_SCALE = {
    "fig4": ("hexagon, 3 cameras: d = 51, 71, ..., 251, rho = k/d in (0, 0.5) step 0.01, "
             "50 trials per point",
             "d = 51, 71, ..., 251 (as the paper), rho = 0.02 to 0.5 step 0.02 (half the "
             "points), 20 trials per point (2.5x fewer)"),
    "fig5": ("hexagon, 3 cameras: the mean m_red/n_red over d and k/d (trial count not "
             "stated); right, the curves for a wider range of d, hexagon against square",
             "d = 51, 71, ..., 251, k/d = 0.01 to 0.5 step 0.01, 100 Monte-Carlo trials per "
             "point; right panel d = 51 to 551 step 50, from the formulas"),
    "fig8": ("square, 6 cameras: d not stated (the critical curves use d = 50 to 1050), "
             "rho = k/d in (0, 4) step 0.01, 50 trials",
             "d = 20 to 100 step 20, rho = 0.25 to 3.0 step 0.25, 10 trials per point (5x "
             "fewer; an instance beyond the transition takes seconds at d = 100)"),
    "fig9": ("cube, 4 cameras, d = 30 and 40: 500 trials for the full-rank curve, trials "
             "of the uniqueness curves not stated",
             "d = 30: k = 225 to 2475 in steps of 225, 20 trials, and 100 trials at the 4 "
             "points per matrix nearest the transitions; d = 40: k = 800, 1600, 2000, 2400, "
             "2800, 3200, 8 trials, and 24 trials at 2 points per matrix near the uniqueness "
             "transition (100 trials there would take about 5 hours here: an instance beyond "
             "the perturbed transition takes 10 to 30 s)"),
    "fig10": ("cube, 4 cameras: d = 25 to 55, rho = k/d^2 in (0, 4) step 0.01, 50 trials",
              "d = 12, 16, 20, 24, 28, 12 values of rho per d spread over the theory's "
              "range for that d (0.8 tilde k_delta to 2 k_crit), 10 trials per point (5x "
              "fewer); d = 30 and 40 are in Figure 9"),
    "transitions": ("not in the paper",
                    "cube d = 10 to 40 step 5 and square with 3 to 8 cameras at d = 20 to "
                    "100 step 20, plain and perturbed; 6 instances per bisection step, 12 per "
                    "refinement point"),
}


@dataclass(frozen=True)
class Sweep:
    """One phase sweep of a figure: a label (its store's name) and the spec."""

    label: str
    spec: PhaseSpec


def _frange(start: float, stop: float, step: float) -> tuple[float, ...]:
    n = round((stop - start) / step) + 1
    return tuple(round(start + i * step, 10) for i in range(n))


def check_figure(name: str) -> str:
    if name not in FIGURE_NAMES:
        raise TomoreconError(f"figure must be one of {', '.join(FIGURE_NAMES)}, got {name!r}")
    return name


def figure_sweeps(name: str, quick: bool = False) -> list[Sweep]:
    """The phase sweeps of a figure (none for ``fig5`` and ``transitions``)."""
    check_figure(name)
    if name == "fig4":
        ds = (11, 21) if quick else tuple(range(51, 252, 20))
        rhos = (0.1, 0.3, 0.5) if quick else _frange(0.02, 0.5, 0.02)
        trials = 2 if quick else 20
        return [Sweep(kind, PhaseSpec("hexagon3", ds, rhos, trials, perturbed=kind == "perturbed",
                                      seed=SEED))
                for kind in ("plain", "perturbed")]
    if name == "fig8":
        ds = (10, 14) if quick else tuple(range(20, 101, 20))
        rhos = (0.5, 1.5, 3.0) if quick else _frange(0.25, 3.0, 0.25)
        trials = 2 if quick else 10
        return [Sweep(kind, PhaseSpec("square", ds, rhos, trials, n_cameras=6,
                                      perturbed=kind == "perturbed", seed=SEED))
                for kind in ("plain", "perturbed")]
    if name == "fig9":
        return _fig9_sweeps(quick)
    if name == "fig10":
        return _fig10_sweeps(quick)
    return []


#: Figure 9, full scale: (d, coarse rho grid, coarse trials, {matrix: fine rhos}, fine trials).
#: The fine points sit where the transitions were expected: at d = 30 from the
#: measurements of ``tomorecon advise --measure`` (plain uniqueness near k = 1600,
#: perturbed near 1950) and the theory (full rank between k_delta and k_crit); at
#: d = 40 the same multiples of k_crit.
_FIG9 = (
    (30, _frange(0.25, 2.75, 0.25), 20,
     {"plain": (0.8, 1.0, 1.7, 1.8), "perturbed": (1.2, 1.35, 2.1, 2.2)}, 100),
    (40, (0.5, 1.0, 1.25, 1.5, 1.75, 2.0), 8, {"plain": (1.45, 1.55), "perturbed": (1.65, 1.75)},
     24),
)


def _fig9_sweeps(quick: bool) -> list[Sweep]:
    if quick:
        return [Sweep(f"{kind}_d8", PhaseSpec("cube4", (8,), (1.0, 3.0, 5.0), 2,
                                               perturbed=kind == "perturbed", seed=SEED))
                for kind in ("plain", "perturbed")]
    out = []
    for d, coarse, n_coarse, fine, n_fine in _FIG9:
        for kind in ("plain", "perturbed"):
            pert = kind == "perturbed"
            out.append(Sweep(f"{kind}_d{d}", PhaseSpec("cube4", (d,), coarse, n_coarse,
                                                       perturbed=pert, seed=SEED)))
            out.append(Sweep(f"{kind}_d{d}_fine", PhaseSpec("cube4", (d,), fine[kind], n_fine,
                                                            perturbed=pert, seed=SEED + 1)))
    return out


def fig10_rhos(d: int, n: int = 12) -> tuple[float, ...]:
    """Relative sparsities k/d^2 for Figure 10 at ``d``, from the theory's curves.

    From 0.8 tilde k_delta to 2.0 k_crit (the transitions measured before lie
    between 1.3 and 1.8 k_crit for d = 20 to 30; k_1/delta, which the closed form
    puts at 6.5 k_crit for d = 20, would leave most points far beyond them),
    capped at half the cells, in ``n`` even steps rounded to 0.01.
    """
    from tomorecon.pipeline.lattice import lattice_thresholds

    c = lattice_thresholds("cube4", d)
    tilde, crit = c["tilde_k_delta"].k, c["k_crit"].k
    lo = 0.8 * tilde if tilde is not None else 0.25 * d ** 2
    hi = min(2.0 * crit if crit is not None else d ** 3 / 2, d ** 3 / 2)
    return tuple(sorted({round(float(r), 2) for r in np.linspace(lo, hi, n) / d ** 2}))


def _fig10_sweeps(quick: bool) -> list[Sweep]:
    ds = (6, 8) if quick else (12, 16, 20, 24, 28)
    trials = 2 if quick else 10
    n = 3 if quick else 12
    return [Sweep(f"{kind}_d{d}", PhaseSpec("cube4", (d,), fig10_rhos(d, n), trials,
                                            perturbed=kind == "perturbed", seed=SEED))
            for d in ds for kind in ("plain", "perturbed")]


# ---------------------------------------------------------------------------------------
# Figure 5: mean reduced sizes by Monte Carlo (no LP)

def fig5_grid(quick: bool = False) -> tuple[tuple[int, ...], tuple[float, ...], int]:
    """(ds, k/d values, trials) of Figure 5's left panel (hexagon, 3 cameras)."""
    if quick:
        return (11, 21), (0.1, 0.3, 0.5), 4
    return tuple(range(51, 252, 20)), _frange(0.01, 0.5, 0.01), 100


def fig5_wide_ds(quick: bool = False) -> tuple[int, ...]:
    """The d values of Figure 5's right panel (hexagon against square, from the formulas)."""
    return (11, 21, 31) if quick else tuple(range(51, 552, 50))


def fig5_rows(quick: bool = False, progress: Callable[[int, int], None] | None = None
              ) -> list[dict]:
    """Mean m_red, n_red and m_red/n_red per (d, k) on the hexagon, by Monte Carlo."""
    from tomorecon.geometry import hexagon3
    from tomorecon.theory.montecarlo import monte_carlo_dims

    ds, rels, trials = fig5_grid(quick)
    rows = []
    for i, d in enumerate(ds):
        geom = hexagon3(d)
        ks = sorted({max(1, round(r * d)) for r in rels})
        rng = np.random.default_rng(np.random.SeedSequence(SEED, spawn_key=(d,)))
        mc = monte_carlo_dims(geom, ks, trials, rng=rng)
        m, n = mc.m_red.astype(float), mc.n_red.astype(float)
        for j, k in enumerate(ks):
            ratio = m[j] / np.maximum(n[j], 1.0)
            rows.append({"geometry": "hexagon3", "n_cameras": 3, "d": d, "k": k,
                         "k_over_d": round(k / d, 6), "trials": trials,
                         "m_red": float(m[j].mean()), "n_red": float(n[j].mean()),
                         "ratio": float(ratio.mean()), "ratio_std": float(ratio.std()),
                         "ratio_of_means": float(m[j].mean() / max(n[j].mean(), 1e-300))})
        if progress is not None:
            progress(i + 1, len(ds))
    return rows


# ---------------------------------------------------------------------------------------
# The measured transition: bisection on k per (geometry, cameras, matrix, d)

@dataclass(frozen=True)
class TransitionTask:
    """One bisection: the 50 % point of certified uniqueness for one matrix."""

    name: str
    n_cameras: int | None
    perturbed: bool
    d: int
    trials: int
    refine_trials: int

    @property
    def key(self) -> str:
        cams = f"{self.n_cameras}cam_" if self.n_cameras else ""
        return f"{self.name}_{cams}d{self.d}_{'perturbed' if self.perturbed else 'plain'}"


def transition_tasks(quick: bool = False) -> list[TransitionTask]:
    """The bisections of the measured-transition figures, the largest first."""
    if quick:
        cube_ds: Sequence[int] = (6,)
        square = {3: (10,), 6: (10,)}
        trials, refine = 3, 4
    else:
        cube_ds = (10, 15, 20, 25, 30, 35, 40)
        square = {cams: (20, 40, 60, 80, 100) for cams in range(3, 9)}
        trials, refine = 6, 12
    tasks = [TransitionTask("cube4", None, p, d, trials, refine)
             for d in cube_ds for p in (False, True)]
    tasks += [TransitionTask("square", cams, p, d, trials, refine)
              for cams, ds in square.items() for d in ds for p in (False, True)]
    # the costliest first, so that the tail of the run is short
    return sorted(tasks, key=lambda t: -(t.d ** (3 if t.name == "cube4" else 2)
                                         * (t.n_cameras or 4)))


def run_transition(task: TransitionTask) -> dict:
    """Bisect one transition; a row of the transitions table (with its evaluated points)."""
    from tomorecon.pipeline.lattice import lattice_thresholds
    from tomorecon.pipeline.uniqueness_point import measure_uniqueness_point

    point = measure_uniqueness_point(task.name, task.d, perturbed=task.perturbed,
                                     n_cameras=task.n_cameras, trials=task.trials,
                                     refine_trials=task.refine_trials, seed=SEED,
                                     progress=f"bisection {task.key}")
    crit = lattice_thresholds(task.name, task.d, task.n_cameras)
    scale = task.d ** (2 if task.name == "cube4" else 1)
    row = {"key": task.key, "geometry": task.name,
           "n_cameras": task.n_cameras or 4, "d": task.d,
           "matrix": "perturbed" if task.perturbed else "plain",
           "k50": point.k50, "k_low": point.k_interval[0], "k_high": point.k_interval[1],
           "rho50": None if point.k50 is None else point.k50 / scale,
           "n_instances": point.n_instances, "seconds": round(point.seconds, 2)}
    for name in ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta", "k_two_over_l"):
        row[name] = crit[name].k
    row["points"] = [list(r) for r in point.rows]
    return row


def run_transitions(tasks: Sequence[TransitionTask], done: set[str],
                    on_row: Callable[[dict], None], *, scheduler: str | None = None,
                    n_workers: int | None = None) -> list[str]:
    """Run the bisections not in ``done`` on Dask, ``on_row(row)`` for each as it ends.

    Returns the errors (one line per task that failed even after retries).
    """
    import os

    from tomorecon.core.progress import task as progress_task
    from tomorecon.pipeline.cluster import as_completed, dask_client

    todo = [t for t in tasks if t.key not in done]
    errors: list[str] = []
    if not todo:
        return errors
    workers = n_workers or os.cpu_count() or 1
    with progress_task("transitions", len(tasks), "bisection") as bar:
        bar.done = len(tasks) - len(todo)
        if workers == 1 and scheduler is None:
            for t in todo:
                on_row(run_transition(t))
                bar.advance()
            return errors
        with dask_client(scheduler, workers) as client:
            futures = client.map(run_transition, todo, pure=False, retries=1)
            key_of = {f.key: t.key for f, t in zip(futures, todo, strict=True)}
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as exc:  # a task that failed even after its retry
                    errors.append(f"{key_of[fut.key]}: {exc!r}")
                    continue
                on_row(row)
                bar.advance()
    return errors

