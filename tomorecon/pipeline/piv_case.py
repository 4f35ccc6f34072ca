"""Volumetric PIV end to end: a case's image pair -> two volumes -> a velocity field.

The true flow of the synthetic case gives the reference: every window centre is
advected over the time step with the case's RK4 integrator, and the measured
displacement is compared with that one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core.display import CompactRepr, shape_text, short_value
from tomorecon.pipeline.case import CaseReconstruction, reconstruct_case
from tomorecon.synthesis.case import CaseConfig, SyntheticExperiment, run_case


@dataclass(frozen=True, eq=False, repr=False)
class PIVCaseResult(CompactRepr):
    """A measured velocity field of a case, with its errors against the true flow."""

    case: CaseConfig
    experiment: SyntheticExperiment
    reconstructions: tuple  # (CaseReconstruction frame 0, frame 1)
    field: object  # PIVField
    positions: np.ndarray  # (N, 3) mm, window centres
    velocity: np.ndarray  # (N, 3) mm/s, measured
    true_velocity: np.ndarray  # (N, 3) mm/s, (X(t + dt) - X(t)) / dt of the centres
    seconds: float
    piv_seconds: float

    @property
    def error(self) -> np.ndarray:
        return self.velocity - self.true_velocity

    @property
    def ok(self) -> bool:
        """Whether both reconstructions ended with a solution their method stands behind.

        When not, the velocity field correlates volumes that are not solutions
        (an infeasible LP returns zeros) and its errors mean nothing.
        """
        return all(r.result.status.ok for r in self.reconstructions)

    def failures(self) -> list[str]:
        """One line per reconstruction that did not succeed: frame, method, status, message."""
        out = []
        for frame, r in enumerate(self.reconstructions):
            res = r.result
            if not res.status.ok:
                status = res.status.value
                message = res.message.splitlines()[0] if res.message else ""
                message = message.removeprefix(status).lstrip(": ")
                text = f"frame {frame}: {res.method} ended {status}"
                out.append(f"{text} ({message})" if message else text)
        return out

    def _repr_items(self) -> list[tuple[str, str]]:
        f, err = self.field, self.errors()
        return [("case", short_value(self.case.name, 24)),
                ("method", short_value(self.reconstructions[0].result.method)),
                ("grid", shape_text(f.shape)), ("window", short_value(f.window)),
                ("quality", short_value(tuple(r.quality for r in self.reconstructions))),
                ("rms_mm_s", short_value(err["rms_mm_s"])),
                ("rms_voxels", short_value(err["rms_voxels"])),
                ("relative_rms", short_value(err["relative_rms"])),
                ("outliers_replaced", short_value(int(np.count_nonzero(f.replaced)))),
                ("seconds", short_value(self.seconds))]

    def errors(self) -> dict:
        """RMS and bias of the velocity error, in mm/s and in voxels per time step."""
        e = self.error
        scale = self.case.flow.dt / self.experiment.grid.voxel_size  # mm/s -> voxels
        speed = np.linalg.norm(self.true_velocity, axis=1)
        rms = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        return {
            "rms_mm_s": rms, "rms_voxels": rms * scale,
            "rms_component_mm_s": np.sqrt(np.mean(e**2, axis=0)).tolist(),
            "bias_mm_s": e.mean(axis=0).tolist(),
            "bias_voxels": (e.mean(axis=0) * scale).tolist(),
            "max_true_speed_mm_s": float(speed.max()) if speed.size else 0.0,
            "relative_rms": rms / float(speed.max()) if speed.size and speed.max() > 0 else None,
        }

    def to_dict(self) -> dict:
        f = self.field
        r0 = self.reconstructions[0]
        m = r0.match
        return {
            "case": self.case.name, "method": r0.result.method,
            "ok": self.ok, "status": [r.result.status.value for r in self.reconstructions],
            "failures": self.failures(),
            "particles": int(self.experiment.particles[0].n), "ppp": self.experiment.ppp,
            "quality": [r.quality for r in self.reconstructions],
            "n_ghosts": m.n_ghosts, "n_missed": m.n_missed,
            "ghost_fraction": m.n_ghosts / max(m.n_detected, 1),
            "window": f.window, "overlap": f.overlap, "passes": f.passes,
            "n_vectors": int(self.positions.shape[0]),
            "outliers_replaced": int(np.count_nonzero(f.replaced)),
            "errors": self.errors(),
            "seeding": None if r0.seeding is None else r0.seeding.to_dict(),
            "verdict": r0.verdict().to_dict(),
            "piv_seconds": self.piv_seconds, "seconds": self.seconds,
        }


def default_window(shape: tuple[int, ...]) -> int:
    """16 voxels, or the largest even size that fits the thinnest axis."""
    return int(min(16, max(4, (min(shape) // 2) * 2)))


def true_displacement(case: CaseConfig, positions: np.ndarray) -> np.ndarray:
    """``X(t + dt) - X(t)`` of points advected by the case's flow (RK4), mm."""
    from tomorecon.synthesis.flows import advect, make_flow

    flow = make_flow(case.flow.kind, **case.flow.params)
    return advect(positions, flow, case.flow.dt, n_steps=case.flow.n_steps) - positions


def run_piv_case(case: CaseConfig, method: str | None = None, *, window: int | None = None,
                 overlap: float = 0.5, passes: int = 3,
                 experiment: SyntheticExperiment | None = None,
                 progress=None, max_memory: int | None = None,
                 memory_budget: int | None = None, projector: str = "auto",
                 threads: int | None = None, rig: CameraRig | None = None,
                 thresholds: bool = True) -> PIVCaseResult:
    """Reconstruct both frames of a case, correlate them, and score the field.

    ``max_memory`` (bytes; default the machine's memory) bounds every stage,
    each estimated before it allocates. ``memory_budget`` (bytes; default
    :func:`~tomorecon.piv.piv3d`'s 1 GiB) bounds the PIV's batched work.
    ``projector`` and ``threads`` are :func:`reconstruct_case`'s; the thread
    count holds for the correlation too. ``rig`` reconstructs both frames with
    that rig instead of the case's (see :func:`reconstruct_case`). ``thresholds``
    False skips the seeding verdict of frame 0 (its Monte-Carlo thresholds).
    """
    from tomorecon.core.threads import using_threads

    if rig is not None:
        if experiment is None:
            experiment = run_case(case, max_memory=max_memory)
        experiment = experiment.with_rig(rig)
    with using_threads(threads):
        return _run_piv_case(case, method, window, overlap, passes, experiment, progress,
                             max_memory, memory_budget, projector, thresholds)


def _run_piv_case(case, method, window, overlap, passes, experiment, progress, max_memory,
                  memory_budget, projector, thresholds=True) -> PIVCaseResult:
    from tomorecon.core import progress as tasks
    from tomorecon.piv import piv3d

    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    exp = experiment if experiment is not None else run_case(case, max_memory=max_memory)
    say("reconstructing frame 0")
    with tasks.task("reconstructing frame 0/2"):
        rec0: CaseReconstruction = reconstruct_case(case, method, experiment=exp, frame=0,
                                                    max_memory=max_memory, projector=projector,
                                                    thresholds=thresholds)
    say("reconstructing frame 1")
    with tasks.task("reconstructing frame 1/2"):  # its own active set: the images differ
        rec1 = reconstruct_case(case, method, experiment=exp, frame=1, system=rec0.system,
                                thresholds=False, max_memory=max_memory, projector=projector)
    g = exp.grid
    w = window or default_window(g.shape)
    say(f"correlating {g.shape} voxels, windows of {w}, overlap {overlap:g}, {passes} passes")
    t1 = time.perf_counter()
    budget = {} if memory_budget is None else {"memory_budget": memory_budget}
    field = piv3d(rec0.volume, rec1.volume, window=w, overlap=overlap, passes=passes,
                  max_memory=max_memory, **budget)
    piv_s = time.perf_counter() - t1
    pos, vel = field.to_world(g.origin, g.voxel_size, case.flow.dt)
    true_vel = true_displacement(case, pos) / case.flow.dt
    return PIVCaseResult(case, exp, (rec0, rec1), field, pos, vel, true_vel,
                         time.perf_counter() - t0, piv_s)


def piv_failures(result: PIVCaseResult, sweep_rows: list[dict] | None = None) -> list[str]:
    """Every reconstruction of a run and its sweep that did not succeed, one line each."""
    return result.failures() + [f"at ppp {r['ppp']:g}, {f}" for r in sweep_rows or []
                                for f in r.get("failures", ())]


def seeding_sweep(case: CaseConfig, ppps, method: str | None = None, **kw) -> list[dict]:
    """The same case at several seedings: Q, ghosts and velocity error against ppp.

    Each row also says whether both reconstructions succeeded (``ok``) and, when
    not, why (``failures``, as :meth:`PIVCaseResult.failures`).
    """
    rows = []
    for ppp in ppps:
        c = replace(case, seeding=replace(case.seeding, ppp=float(ppp), count=None))
        res = run_piv_case(c, method, **kw)
        d = res.to_dict()
        s = d["seeding"] or {}
        rows.append({"ppp": float(ppp), "ok": d["ok"], "failures": d["failures"],
                     "particles": d["particles"], "n_ghosts": d["n_ghosts"],
                     "n_missed": d["n_missed"], "verdict": d["verdict"]["summary"],
                     "quality": d["quality"][0], "ghost_fraction": d["ghost_fraction"],
                     "rms_voxels": d["errors"]["rms_voxels"],
                     "relative_rms": d["errors"]["relative_rms"],
                     "prediction": s.get("prediction"), "safe_k": s.get("safe_k")})
    return rows
