"""The main job: a small end-to-end tour of tomorecon, as numbers (no files).

Two parts. A 4-camera experiment: seed particles, render the camera images,
build the weight matrix, reduce by the dark pixels, reconstruct with SMART, MART
and l1, find the particles and their ghosts, and place the seeding against
Monte-Carlo critical sparsities of the rig. And the paper's cube with 4
cameras at the same kind of seeding on either side of the transition: LP (with
the uniqueness certificate), l1, MART and SMART, the closed-form thresholds
and the seeding advice. :mod:`tomorecon.report.demo` draws its pictures and turns it into
``report.html`` and ``report.md``.

Each step is a task of :mod:`tomorecon.core.progress` named ``demo N/6: ...`` (the
sixth, the report, is the command's), with the tasks of the library calls it makes
nested inside.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.progress import task as progress_task
from tomorecon.solvers.config import ReconstructionConfig
from tomorecon.synthesis.case import (
    CaseConfig,
    FlowConfig,
    ImagingConfig,
    RigConfig,
    SeedingConfig,
    VolumeConfig,
)

DEMO_CASE = CaseConfig(
    name="demo",
    seed=2013,
    description="4 cameras in a cross at 30 degrees, 64 x 64 px, a box 64 x 64 x 16 voxels",
    rig=RigConfig("cross", distance=500.0, focal_length=50.0, pixel_pitch=0.01,
                  image_size=(64, 64), tilt=30.0),
    volume=VolumeConfig(center=(0.0, 0.0, 0.0), size=(5.76, 5.76, 1.44), voxel_size=0.09),
    seeding=SeedingConfig(ppp=0.05, intensity="normal", intensity_mean=1500.0,
                          intensity_spread=300.0),
    imaging=ImagingConfig(diameter_px=3.0, background=40.0, read_noise=2.0, shot_noise=True,
                          bit_depth=12),
    flow=FlowConfig(kind="lamb_oseen", dt=1e-3,
                    params={"circulation": 1500.0, "core_radius": 1.0}),
    reconstruction=ReconstructionConfig(method="smart", n_sweeps=50, zero_threshold=8.0),
)


@dataclass(repr=False)
class DemoResult(CompactRepr):
    case: CaseConfig
    experiment: object
    camera: dict = field(default_factory=dict)  # method -> CaseReconstruction
    lattice: dict = field(default_factory=dict)  # (label, method) -> InstanceReport
    lattice_thresholds: object = None
    advice_plain: object = None
    advice_perturbed: object = None
    camera_thresholds: object = None
    seconds: float = 0.0
    lattice_d: int = 20
    lattice_k: tuple = ()
    comparison: list = field(default_factory=list)  # ComparisonRow per (method, k)
    threshold_curves: list = field(default_factory=list)  # CriticalSparsities over d
    reduced_model: object = None  # ExpectedDims of cube4 at lattice_d
    reduced_ks: object = None  # the k at which the model is drawn
    reduced_mc: object = None  # MonteCarloDims at a few k
    ladder: object = None  # LadderResult: the measured seeding curve of the rig
    ladder_rows: list = field(default_factory=list)  # its seedings, one row each

    def _repr_items(self) -> list[tuple[str, str]]:
        camera = ", ".join(f"{m} Q={short_value(r.quality)}" for m, r in self.camera.items())
        exact = sum(bool(getattr(r, "exact", False)) for r in self.lattice.values())
        geometry = getattr(self.lattice_thresholds, "geometry", {}).get("name", "cube4")
        return [("case", short_value(self.case.name, 24)), ("camera", f"[{camera}]"),
                ("lattice", f"{geometry} d={self.lattice_d}, k={short_value(self.lattice_k)}, "
                            f"{exact}/{len(self.lattice)} exact"),
                ("seconds", short_value(self.seconds))]


def run_demo(progress: Callable[[str], None] | None = None, quick: bool = False) -> DemoResult:
    """Run the tour. ``quick`` shrinks it (for tests of the report machinery).

    Its four steps are tasks of :mod:`tomorecon.core.progress`, ``demo 1/6: ...``
    to ``demo 4/6: ...``; ``progress(message)``, if given, is also called with a
    line on each step as it starts.
    """
    from dataclasses import replace

    from tomorecon.geometry import cube4
    from tomorecon.pipeline.case import reconstruct_case
    from tomorecon.pipeline.compare import ComparisonRow
    from tomorecon.pipeline.lattice import make_lattice_instance, reconstruct_instance
    from tomorecon.synthesis.case import run_case
    from tomorecon.theory import (
        critical_sparsities,
        expected_dims,
        monte_carlo_dims,
        seeding_advice,
    )

    say = progress or (lambda message: None)
    t0 = time.perf_counter()
    case = DEMO_CASE
    if quick:
        case = replace(case, rig=replace(case.rig, image_size=(40, 40)),
                       volume=replace(case.volume, size=(3.6, 3.6, 0.9)))
    say(f"[1/6] synthesising {case.name}: seeding, flow, rendering 4 camera images")
    with progress_task(f"demo 1/6: synthesising the {case.name} case"):
        exp = run_case(case)
    res = DemoResult(case, exp)
    say(f"[2/6] camera reconstruction: weight matrix, reduction, SMART, MART, l1, and IPR "
        f"({exp.particles[0].n} particles)")
    system = None
    camera_methods = (("smart", {}), ("mart", {"n_sweeps": 10}),
                      ("l1", {"max_iter": 100 if quick else 300}), ("ipr", {}))
    with progress_task(f"demo 2/6: camera reconstruction, {exp.particles[0].n} particles",
                       len(camera_methods), "method") as step:
        for method, opts in camera_methods:
            res.camera[method] = reconstruct_case(
                case, method, experiment=exp, system=None if method == "ipr" else system,
                thresholds=(method == "smart"), **opts)
            if method != "ipr":  # IPR builds no weights
                system = res.camera[method].system
            step.advance()
    res.camera_thresholds = res.camera["smart"].seeding
    d = 10 if quick else 20
    res.lattice_d = d
    geom = cube4(d)
    crit = critical_sparsities(geom)
    res.lattice_thresholds = crit
    res.advice_plain = seeding_advice(crit)
    res.advice_perturbed = seeding_advice(crit, perturbed=True)
    k_low = int(0.8 * crit["tilde_k_delta"].k)
    k_high = int(1.4 * crit["k_crit"].k)
    res.lattice_k = (k_low, k_high)
    say(f"[3/6] cube4 d={d}: LP with the uniqueness certificate, l1, MART, SMART at "
        f"k = {k_low} (below ~k_delta) and k = {k_high} (above k_crit)")
    rng = np.random.default_rng(case.seed)
    lattice_methods = (("lp", {}), ("l1", {}), ("mart", {"n_sweeps": 500}),
                       ("smart", {"n_sweeps": 2000}))
    with progress_task(f"demo 3/6: cube4 d={d} at k = {k_low} and {k_high}",
                       2 * len(lattice_methods), "solve") as step:
        for label, k in (("below", k_low), ("above", k_high)):
            inst = make_lattice_instance(geom, k, rng)
            for method, opts in lattice_methods:
                tol = 1e-6 if method in ("lp", "l1") else 1e-2
                res.lattice[(label, method)] = reconstruct_instance(
                    inst, method, certify=(method == "lp"), exact_tol=tol, **opts)
                step.advance()
    say("[4/6] thresholds, expected reduced sizes and Monte Carlo")
    rows = [ComparisonRow(method, res.lattice_k[0 if label == "below" else 1], 1,
                          float(rep.exact), rep.quality, float(rep.n_ghosts),
                          float(rep.n_missed), rep.result.seconds)
            for (label, method), rep in res.lattice.items()]
    res.comparison = sorted(rows, key=lambda r: (r.method, r.particles))
    with progress_task("demo 4/6: thresholds and Monte Carlo"):
        res.threshold_curves = [critical_sparsities(cube4(dd)) for dd in range(10, 45, 5)]
        res.reduced_model = expected_dims(geom)
        res.reduced_ks = np.geomspace(5, 20 * geom.n_cells ** (2 / 3), 200)
        res.reduced_mc = monte_carlo_dims(
            geom, np.unique(np.geomspace(10, 5 * d**2, 10).astype(int)), 20, rng=0)
    say("[5/6] the measured seeding curve of the rig: a quick ladder of seedings")
    with progress_task("demo 5/6: seeding ladder of the rig"):
        res.ladder, res.ladder_rows = quick_ladder(case, quick)
    res.seconds = time.perf_counter() - t0
    return res


#: The demo's quick ladder: seedings (ppp), seedings per ppp, refinement rounds.
DEMO_LADDER = ((0.0125, 0.025, 0.05, 0.1, 0.2, 0.4), 3, 2)


def quick_ladder(case: CaseConfig, quick: bool = False):
    """The demo rig's measured seeding curve (``advise --case`` in small), in this process."""
    from tomorecon.pipeline.seeding_ladder import (
        DEFAULT_REQUIRE,
        LadderSpec,
        MemoryLadderStore,
        parse_requirements,
        run_ladder,
    )

    ppps, trials, refine = ((0.02, 0.08), 2, 0) if quick else DEMO_LADDER
    spec = LadderSpec(case, case.reconstruction.method, trials=trials, seed=case.seed)
    store = MemoryLadderStore()
    result = run_ladder(spec, ppps, parse_requirements(DEFAULT_REQUIRE), store,
                        refine=refine, n_workers=0, thresholds=not quick)
    rows = store.rows()
    return result, rows
