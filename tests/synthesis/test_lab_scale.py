"""The lab-size case: its geometry as stated, and a synthesis that scales to it.

Nothing here synthesises the 1000 x 1000 x 160 voxel case itself (that takes
seconds and over a gigabyte); a copy of it scaled down by 8 (same rig, same
magnification and proportions, 128 px images) exercises the same code, with
the thresholds that switch to float32 slab accumulation lowered to reach it.
"""

from __future__ import annotations

import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import tomorecon.synthesis.case as case_module
from tomorecon.core import progress
from tomorecon.geometry import VoxelGrid
from tomorecon.io.cases import load_case
from tomorecon.synthesis.case import (
    case_memory,
    run_case,
    true_volume,
    true_volume_memory,
    world_pixel_size,
)
from tomorecon.synthesis.flows import make_flow

ROOT = Path(__file__).resolve().parents[2]
LAB = ROOT / "data_synth" / "lab1024.toml"


def corners(grid: VoxelGrid) -> np.ndarray:
    lo, hi = grid.bounds
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])])


def scaled(case, k: int = 8):
    """The case shrunk ``k`` times: images, volume and vortex, same rig and voxels."""
    w, h = case.rig.image_size
    params = dict(case.flow.params)
    params["core_radius"] = params["core_radius"] / k
    params["circulation"] = params["circulation"] / k  # the same peak velocity
    return replace(case, name=f"{case.name}_small",
                   rig=replace(case.rig, image_size=(w // k, h // k)),
                   volume=replace(case.volume, size=tuple(s / k for s in case.volume.size)),
                   flow=replace(case.flow, params=params))


def test_lab_case_geometry_is_as_stated():
    case = load_case(LAB)
    grid = case.volume.build()
    assert grid.shape == (1000, 1000, 160) and grid.voxel_size == pytest.approx(0.1)
    rig = case.rig.build(grid.center)
    assert len(rig) == 4 and case.rig.arrangement == "cross" and case.rig.tilt == 30.0
    assert all(cam.shape == (1024, 1024) for cam in rig)
    assert case.rig.pixel_pitch == pytest.approx(0.01)
    # a voxel about a pixel, as in benchmark4 (0.11 mm a pixel at the centre)
    assert world_pixel_size(rig, grid.center) == pytest.approx(0.11, rel=0.02)
    for cam in rig:  # every camera sees the whole volume, and it fills most of the image
        uv = cam.project(corners(grid))
        assert np.all(np.isfinite(uv))
        assert np.all(uv >= -0.5) and np.all(uv[:, 0] < cam.width - 0.5)
        assert np.all(uv[:, 1] < cam.height - 0.5)
        extent = uv.max(axis=0) - uv.min(axis=0)
        assert np.all(extent > 0.8 * np.array([cam.width, cam.height]))
    assert case.imaging.diameter_px == 3.0
    # the seeding ladder's choice (the case file gives the ladder): never below 0.025 ppp
    assert case.seeding.ppp == 0.06
    assert case.reconstruction.method == "smart" and case.zero_threshold == 10
    # the vortex moves nothing more than a few voxels between the frames
    flow = make_flow(case.flow.kind, **case.flow.params)
    r = np.linspace(0.0, 75.0, 3001)
    u = np.linalg.norm(flow.velocity(np.c_[r, np.zeros_like(r), np.zeros_like(r)]), axis=1)
    assert 2.0 < u.max() * case.flow.dt / grid.voxel_size < 4.0
    # the estimate of the whole synthesis: two float32 volumes and some, under 5 GB
    est = case_memory(case)
    assert 2 * 4 * grid.n_voxels < est < 5e9


def test_scaled_lab_case_synthesises_with_progress():
    case = scaled(load_case(LAB))
    listener = progress.RecordingListener()
    with progress.listening(listener):
        exp = run_case(case)
    assert exp.grid.shape == (125, 125, 20)
    assert all(r.image.shape == (128, 128) for r in exp.images[0])
    assert np.mean(exp.ppp) == pytest.approx(case.seeding.ppp, rel=0.1)
    assert exp.volumes[0].dtype == np.float64  # a small grid stays float64
    for f in (0, 1):  # the volumes hold the particles' intensity (a few cut by the border)
        total = exp.particles[f].intensities.sum()
        assert 0.9 * total < exp.volumes[f].sum() <= total * (1 + 1e-9)
    names = listener.names()
    for name in ("rendering frame 0", "rendering frame 1", "true volume frame 0",
                 "true volume frame 1"):
        assert name in names
    done = [(d, tot) for kind, name, d, tot in listener.events
            if kind == "finish" and name == "rendering frame 0"]
    assert done == [(4.0, 4)]


def test_float32_slab_volumes_are_the_float64_ones_rounded(monkeypatch):
    case = scaled(load_case(LAB))
    exp64 = run_case(case)
    monkeypatch.setattr(case_module, "FLOAT32_VOXELS", 1000)
    monkeypatch.setattr(case_module, "_VOLUME_SPAN", 20_000)  # many slabs of a few planes
    exp32 = run_case(case)
    for v32, v64 in zip(exp32.volumes, exp64.volumes, strict=True):
        assert v32.dtype == np.float32 and v32.shape == v64.shape
        np.testing.assert_allclose(v32, v64, rtol=2.0**-23, atol=1e-30)
    for a, b in zip(exp32.images[1], exp64.images[1], strict=True):
        assert np.array_equal(a.image, b.image)  # the images do not depend on it


@pytest.mark.parametrize("sigma_mm", [0.08, 0.3, 5.0])
@pytest.mark.parametrize("span", [1, 500, 1 << 23])
def test_float32_true_volume_is_float64_to_rounding(sigma_mm, span, monkeypatch):
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (30, 12, 8))
    rng = np.random.default_rng(5)
    n = 400
    pos = rng.uniform(-0.3, 1.3, (n, 3)) * np.array([3.0, 1.2, 0.8])  # some off the grid
    inten = rng.uniform(100, 2000, n)
    v64 = true_volume(grid, pos, inten, sigma_mm)
    assert v64.dtype == np.float64
    monkeypatch.setattr(case_module, "_VOLUME_SPAN", span)
    monkeypatch.setattr(case_module, "_SLAB_CHUNK_ENTRIES", 5000)  # many chunks
    v32 = true_volume(grid, pos, inten, sigma_mm, dtype=np.float32)
    assert v32.dtype == np.float32
    np.testing.assert_allclose(v32, v64, rtol=2.0**-23, atol=1e-30)
    slabs64 = true_volume(grid, pos, inten, sigma_mm, dtype="float64")
    if span < grid.n_voxels:  # the slab path in float64: the same sums, another order
        np.testing.assert_allclose(slabs64, v64, rtol=1e-12, atol=1e-12)
    else:  # in particle order: bit for bit
        assert np.array_equal(slabs64, v64)
    with pytest.raises(ValueError, match="float32 or float64"):
        true_volume(grid, pos, inten, sigma_mm, dtype=np.int32)


def traced_peak(f) -> float:
    f()
    tracemalloc.start()
    try:
        f()
        return float(tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()


def test_case_memory_bounds_the_traced_peak(monkeypatch):
    case = scaled(load_case(LAB))
    peak = traced_peak(lambda: run_case(case))
    # safe side, and not wildly so: at 0.06 ppp on this small grid the true volumes'
    # per-entry chunk allowance (40 bytes) dominates, about 5x what is traced
    assert peak <= case_memory(case) <= 6 * peak + 2**20
    # and in float32 slabs (the lab case's mode), at a size where the volumes dominate
    monkeypatch.setattr(case_module, "FLOAT32_VOXELS", 1000)
    monkeypatch.setattr(case_module, "_VOLUME_SPAN", 40_000)
    peak = traced_peak(lambda: run_case(case))
    # safe side, and not wildly so: at 0.06 ppp on this small grid the true volumes'
    # per-entry chunk allowance (40 bytes) dominates, about 5x what is traced
    assert peak <= case_memory(case) <= 6 * peak + 2**20
    monkeypatch.undo()  # the default chunks and spans
    grid = VoxelGrid((0.0, 0.0, 0.0), 0.1, (200, 100, 40))
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (3000, 3)) * np.array([20.0, 10.0, 4.0])
    inten = rng.uniform(1000, 2000, 3000)
    for dtype in (np.float32, np.float64):
        peak = traced_peak(lambda d=dtype: true_volume(grid, pos, inten, 0.09, dtype=d))
        est = true_volume_memory(grid, 3000, 0.09, dtype=dtype)
        assert peak <= est <= 3 * peak + 2**20, (dtype, peak, est)
    # the lab grid: a float32 volume (0.64 GB) and bounded slab buffers, not 2 x 1.28 GB
    lab = load_case(LAB).volume.build()
    est = true_volume_memory(lab, 52_429, 0.0825)
    assert 4.0 * lab.n_voxels < est < 1.1 * 4.0 * lab.n_voxels + 2.5e8
