"""Compact reprs: every public result, config and system object prints in a few hundred
characters, starts with its class name, names its key values, and shows as a table in a
notebook (``_repr_html_``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tomorecon.core.display import MAX_REPR, short_value

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "data_synth" / "tiny.toml"

# (class name, has _repr_html_); the class name is the test id
CLASSES = [
    # synthesis
    ("CaseConfig", True), ("RigConfig", True), ("VolumeConfig", True),
    ("SeedingConfig", True), ("ImagingConfig", True), ("FlowConfig", True),
    ("SyntheticExperiment", True), ("Particles", True), ("RenderedImage", True),
    ("UniformFlow", True), ("SolidBodyRotation", True), ("LambOseen", True),
    ("TaylorGreen", True), ("Shear", True),
    # theory
    ("ExpectedDims", True), ("MonteCarloDims", True), ("CriticalSparsities", True),
    ("Threshold", True), ("TailBound", True), ("SeedingAdvice", True), ("SeedingVerdict", True),
    # solvers
    ("UniquenessVerdict", True), ("ReconstructionConfig", True), ("SolveResult", True),
    # metrics
    ("LatticeGhosts", True), ("ParticleMatch", True),
    # piv
    ("PIVField", True),
    # pipeline
    ("LatticeInstance", True), ("InstanceReport", True), ("CaseReconstruction", True),
    ("PIVCaseResult", True), ("ComparisonRow", True), ("DemoResult", True), ("PhaseSpec", True),
    ("SweepReport", True), ("InstanceTask", True),
    # geometry, camera, projection, io
    ("VoxelGrid", True), ("LatticeGeometry", False), ("PinholeCamera", True),
    ("CameraRig", True), ("ImagingSystem", False), ("ReducedSystem", True),
    ("ActiveSet", True), ("StoredReducedProjector", False), ("FootprintProjector", False),
    ("PhaseStore", False),
]
NAMES = [name for name, _ in CLASSES]
HTML = dict(CLASSES)


def v(value: object) -> str:
    """How a value prints inside a repr."""
    return short_value(value)


@pytest.fixture(scope="module")
def objects(tmp_path_factory) -> dict[str, tuple[object, list[str]]]:
    """One cheap instance of every class, and the texts its repr must contain."""
    from tomorecon.geometry import cube4
    from tomorecon.io.cases import load_case
    from tomorecon.io.phase_store import PhaseStore
    from tomorecon.metrics import lattice_ghosts
    from tomorecon.pipeline import (
        DemoResult,
        PhaseSpec,
        SweepReport,
        compare_methods,
        make_lattice_instance,
        reconstruct_case,
        reconstruct_instance,
        run_piv_case,
    )
    from tomorecon.pipeline.phase import InstanceTask
    from tomorecon.piv import piv3d
    from tomorecon.projection import reduce_system
    from tomorecon.synthesis import make_flow
    from tomorecon.synthesis.case import run_case
    from tomorecon.theory import (
        critical_sparsities,
        expected_dims,
        monte_carlo_dims,
        seeding_advice,
        seeding_verdict,
        zero_measurement_tail,
    )

    case = load_case(TINY)
    exp = run_case(case)
    rec = reconstruct_case(case, experiment=exp, projector="full")
    red_rec = reconstruct_case(case, experiment=exp, thresholds=False)
    free_rec = reconstruct_case(case, experiment=exp, thresholds=False, projector="onthefly")
    piv_case = run_piv_case(case, experiment=exp)
    rng = np.random.default_rng(0)
    a = rng.random((16, 16, 16))
    field = piv3d(a, np.roll(a, 1, axis=0), window=8)

    geom = cube4(4)
    dims = expected_dims(geom)
    mc = monte_carlo_dims(geom.A, [1, 5, 10, 20, 40], 5, rng=0)
    crit = critical_sparsities(geom)
    tail = zero_measurement_tail(dims, 10)
    advice = seeding_advice(crit)
    verdict = seeding_verdict(crit, 10)
    inst = make_lattice_instance(geom, 8, 0)
    report = reconstruct_instance(inst, "lp")
    ghosts = lattice_ghosts(report.result.x, inst.x)
    row = compare_methods(geom, [4], ["lp"], 1)[0]
    red = reduce_system(geom.A, inst.b)
    spec = PhaseSpec("cube4", (4, 6, 8, 10, 12), (0.1, 0.2, 0.3, 0.4, 0.5, 0.6), 3,
                     methods=("lp", "l1", "mart", "smart"), seed=7)
    task = InstanceTask(spec, 6, 2, 1)
    sweep = SweepReport(30, 10, 19, 12.5, errors=["ValueError('boom')"])
    demo = DemoResult(case, exp, camera={"smart": rec}, lattice={("below", "lp"): report},
                      lattice_thresholds=crit, seconds=3.25, lattice_d=4, lattice_k=(3, 9))
    store = PhaseStore(tmp_path_factory.mktemp("reprs") / "sweep.db")

    flows = {"UniformFlow": make_flow("uniform", velocity=(90.0, 0.0, 0.0)),
             "SolidBodyRotation": make_flow("rotation", omega=(0.0, 0.0, 2.5)),
             "LambOseen": make_flow("lamb_oseen", circulation=1500.0, core_radius=1.0),
             "TaylorGreen": make_flow("taylor_green", amplitude=12.0, wavelength=4.0),
             "Shear": make_flow("shear", rate=3.0, flow_axis="x", gradient_axis="z")}
    res, m, img, cam, vu = rec.result, rec.match, exp.images[0][0], exp.rig[0], report.verdict
    out = {
        "CaseConfig": (case, ["name='tiny'", "seed=1", "cross, 4 cameras, 40x40 px",
                              "ppp 0.02", "'uniform'", "'smart'"]),
        "RigConfig": (case.rig, ["arrangement='cross'", "cameras=4", "40x40 px", "tilt=30"]),
        "VolumeConfig": (case.volume, ["size=(3.6, 3.6, 0.9)", "voxel_size=0.09",
                                       "region='box'"]),
        "SeedingConfig": (case.seeding, ["ppp=0.02", "intensity='constant'"]),
        "ImagingConfig": (case.imaging, ["diameter_px=3", "read_noise=1", "bit_depth=16"]),
        "FlowConfig": (case.flow, ["kind='uniform'", "velocity: (90, 0, 0)", "dt=0.001"]),
        "SyntheticExperiment": (exp, ["case='tiny'", "cameras=4", "grid=40x40x10",
                                      f"particles={exp.particles[0].n}"]),
        "Particles": (exp.particles[0], [f"n={exp.particles[0].n}", "intensity_mean=1000"]),
        "RenderedImage": (img, [f"camera_name='{img.camera_name}'", "<array 40x40 uint16>",
                                f"n_visible={img.n_visible}", f"ppp={v(img.ppp)}"]),
        "UniformFlow": (flows["UniformFlow"], ["velocity=(90, 0, 0)"]),
        "SolidBodyRotation": (flows["SolidBodyRotation"], ["omega=(0, 0, 2.5)"]),
        "LambOseen": (flows["LambOseen"], ["circulation=1500", "core_radius=1"]),
        "TaylorGreen": (flows["TaylorGreen"], ["amplitude=12", "wavelength=4"]),
        "Shear": (flows["Shear"], ["rate=3", "flow_axis=0", "gradient_axis=2"]),
        "ExpectedDims": (dims, ["method='closed'", "n_rays=112", "n_cells=64", "n_cameras=4"]),
        "MonteCarloDims": (mc, ["n_rays=112", "n_cells=64", "k=<5 items, 1 .. 40>",
                                "n_trials=5"]),
        "CriticalSparsities": (crit, ["cube4 d=4", "method='closed'",
                                      f"tilde_k_delta={v(crit['tilde_k_delta'].k)}",
                                      f"k_crit={v(crit['k_crit'].k)}"]),
        "Threshold": (crit["tilde_k_delta"], ["name='tilde_k_delta'",
                                              f"k={v(crit['tilde_k_delta'].k)}"]),
        "TailBound": (tail, ["k=10", f"expected_zero_rays={v(tail.expected_zero_rays)}"]),
        "SeedingAdvice": (advice, ["cube4 d=4", "criterion='tilde_k_delta'",
                                   f"k={v(advice.k)}", "message='Seed at most"]),
        "SeedingVerdict": (verdict, [f"prediction='{verdict.prediction}'", "k=10",
                                     "criterion='tilde_k_delta'"]),
        "UniquenessVerdict": (vu, [f"unique={vu.unique}", "evidence='certificate'",
                                   "domain='orthant'", f"ghosts={vu.ghosts.size}"]),
        "ReconstructionConfig": (case.reconstruction, ["method='smart'", "n_sweeps=50"]),
        "SolveResult": (res, [res.method, res.status.value, v(res.n_iter)]),
        "LatticeGhosts": (ghosts, [f"n_ghosts={ghosts.n_ghosts}",
                                   f"n_missed={ghosts.n_missed}"]),
        "ParticleMatch": (m, [f"n_true={m.n_true}", f"n_ghosts={m.n_ghosts}",
                              f"n_missed={m.n_missed}", f"rms_error={v(m.rms_error)}"]),
        "PIVField": (field, [f"shape={'x'.join(map(str, field.shape))}", "window=8",
                             f"passes={field.passes}"]),
        "LatticeInstance": (inst, ["geometry=cube4 d=4", "n_particles=8",
                                   "intensity='binary'"]),
        "InstanceReport": (report, ["cube4 d=4", "particles=8", "method='lp'",
                                    f"status={report.result.status.value}",
                                    f"exact={report.exact}", f"unique={vu.unique}"]),
        "CaseReconstruction": (rec, ["case='tiny'", "method='smart'",
                                     f"status={res.status.value}", f"quality={v(rec.quality)}",
                                     f"n_ghosts={m.n_ghosts}", f"n_missed={m.n_missed}"]),
        "PIVCaseResult": (piv_case, ["case='tiny'", "method='smart'",
                                     f"window={piv_case.field.window}",
                                     f"rms_mm_s={v(piv_case.errors()['rms_mm_s'])}"]),
        "ComparisonRow": (row, ["method='lp'", "particles=4", f"exact_rate={v(row.exact_rate)}"]),
        "DemoResult": (demo, ["case='tiny'", f"smart Q={v(rec.quality)}", "cube4 d=4",
                              "1/1 exact"]),
        "PhaseSpec": (spec, ["name='cube4'", "ds=<5 items, 4 .. 12>", "trials=3",
                             "('lp', 'l1', 'mart', 'smart')"]),
        "SweepReport": (sweep, ["total=30", "computed=19", "errors=1", "boom"]),
        "InstanceTask": (task, ["spec='cube4'", "d=6", "rho=0.3", "trial=1"]),
        "VoxelGrid": (exp.grid, ["shape=40x40x10", "voxel_size=0.09", "n_voxels=16,000"]),
        "LatticeGeometry": (geom, ["cube4", "112", "64"]),
        "PinholeCamera": (cam, [f"name='{cam.name}'", "image_size=40x40 px",
                                f"pixel_pitch={v(cam.pixel_pitch)}"]),
        "CameraRig": (exp.rig, ["n_cameras=4", "[cam1, cam2, cam3, cam4]", "40x40 px"]),
        "ImagingSystem": (rec.system, ["4 cameras", f"{rec.system.n_rays:,}",
                                       f"{rec.system.n_cells:,}"]),
        "ReducedSystem": (red, [str(red.m_red), str(red.n_red)]),
        "ActiveSet": (red_rec.active, [f"{red_rec.active.n_red:,}", "40x40x10"]),
        "StoredReducedProjector": (red_rec.system, [f"{red_rec.system.n_cells:,} voxels"]),
        "FootprintProjector": (free_rec.system, [f"{free_rec.system.n_rays:,} rays"]),
        "PhaseStore": (store, ["sweep.db"]),
    }
    yield out
    store.close()


def test_every_class_has_an_instance(objects):
    assert sorted(objects) == sorted(NAMES)
    for name, (obj, _) in objects.items():
        assert type(obj).__name__ == name


@pytest.mark.parametrize("name", NAMES)
def test_repr_is_short_and_names_key_values(objects, name):
    obj, expected = objects[name]
    text = repr(obj)
    assert len(text) <= MAX_REPR == 300, text
    assert text.startswith(f"{name}("), text
    assert "\n" not in text, text
    missing = [e for e in expected if e not in text]
    assert not missing, f"{text!r} lacks {missing}"


@pytest.mark.parametrize("name", [n for n in NAMES if HTML[n]])
def test_repr_html_is_a_small_table(objects, name):
    obj, _ = objects[name]
    html = obj._repr_html_()
    assert isinstance(html, str)
    assert "<table" in html and name in html
    assert len(html) < 4000  # a table of a few rows, never the arrays themselves


def test_config_objects_keep_equality_hash_and_json():
    from tomorecon.io.cases import load_case
    from tomorecon.pipeline import PhaseSpec
    from tomorecon.synthesis import make_flow

    spec = PhaseSpec("cube4", (4, 6), (0.5, 1.0), 2, methods=("lp",))
    back = PhaseSpec.from_json(spec.to_json())
    assert back == spec and hash(back) == hash(spec)
    assert load_case(TINY) == load_case(TINY)
    assert load_case(TINY).rig == load_case(TINY).rig
    flow = make_flow("lamb_oseen", circulation=1500.0, core_radius=1.0)
    assert make_flow(**flow.to_dict()) == flow and hash(make_flow(**flow.to_dict())) == hash(flow)


def test_repr_of_a_large_result_stays_short():
    from tomorecon.piv import PIVField

    shape = (40, 40, 40)
    f = PIVField(np.zeros((*shape, 3)), np.ones((*shape, 3)), np.full(shape, 2.0),
                 np.zeros(shape, bool), np.zeros(shape, bool), 16, 0.75, 3)
    text = repr(f)
    assert len(text) <= MAX_REPR
    assert "shape=40x40x40" in text and "mean_displacement=(1, 1, 1)" in text


def test_rig_of_many_cameras_prints_in_one_line():
    from dataclasses import replace

    from tomorecon.camera import CameraRig, circular_rig

    ring = circular_rig(16, 30.0, distance=500.0, focal_length=50.0, pixel_pitch=0.01,
                        image_size=(64, 48))
    rig = CameraRig(tuple(replace(c, name=f"camera{i}") for i, c in enumerate(list(ring) * 3)))
    text = repr(rig)
    assert len(text) <= MAX_REPR and "\n" not in text
    assert "n_cameras=48" in text and "64x48 px" in text and "camera47]" in text


@pytest.mark.parametrize(("value", "text"), [
    (np.zeros((100, 3)), "<array 100x3 float64>"),
    (np.array([1.0, -2.5, 3.0]), "[1, -2.5, 3]"),
    (np.float64(0.123456), "0.1235"),
    (123456, "123,456"),
    ((20,), "(20,)"),
    (tuple(range(10)), "<10 items, 0 .. 9>"),
    ({"circulation": 1500.0, "core_radius": 1.0}, "{circulation: 1500, core_radius: 1}"),
    ({"a": np.zeros(100)}, "{a: <array 100 float64>}"),
    ({"a": [1.0, 2.0, 3.0, 4.0, 5.0]}, "{a: <5 items, 1 .. 5>}"),
    ({"a": object()}, "{1 key}"),
    (dict.fromkeys("abcde", 1), "{5 keys}"),
    ("x" * 100, repr("x" * 45 + "...")),
])
def test_short_value(value, text):
    assert short_value(value) == text
