"""A synthetic case frame by frame (``CaseFrames``).

Oracles: :func:`run_case` (frames 0 and 1, bit for bit: images, particles,
true volumes), a manual RK4 advection for frame 2, and the source itself read
again in another order and after a pickle round trip.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.core.protocols import FrameSource
from tomorecon.io.cases import parse_case
from tomorecon.synthesis.case import run_case, true_volume, used_rig, world_pixel_size
from tomorecon.synthesis.flows import advect, make_flow
from tomorecon.synthesis.frames import CaseFrames

# Noise on (read and shot) so that every frame's random stream shows in its images, a
# rotation so that the particles move, and a calibration error so that the used rig
# differs from the true one.
TINY = {
    "name": "tiny-frames", "seed": 11,
    "rig": {"arrangement": "cross", "tilt": "30 deg", "distance": "500 mm",
            "focal_length": "50 mm", "pixel_pitch": "10 um", "image_size": [40, 32]},
    "volume": {"center": "0 0 0 mm", "size": "3 3 1 mm", "voxel_size": "0.1 mm"},
    "seeding": {"count": 40},
    "imaging": {"particle_diameter": "3 px", "background": 10, "read_noise": 2.0,
                "shot_noise": True, "bit_depth": 12},
    "flow": {"kind": "rotation", "omega": "0 0 200 rad/s", "dt": "1 ms"},
    "calibration_error": {"translation_mm": [[0.01, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]},
}


@pytest.fixture(scope="module")
def case():
    return parse_case(TINY)


@pytest.fixture(scope="module")
def experiment(case):
    return run_case(case)


def test_frames_0_and_1_are_run_case_bit_for_bit(case, experiment):
    src = CaseFrames(case, 3)
    assert isinstance(src, FrameSource)
    for k in (0, 1):
        got = src.read(k)
        assert len(got) == len(experiment.images[k]) == 4
        for img, ref in zip(got, experiment.images[k], strict=True):
            assert img.dtype == np.float32
            np.testing.assert_array_equal(img, ref.image.astype(np.float32))
        p, ref = src.particles(k), experiment.particles[k]
        np.testing.assert_array_equal(p.positions, ref.positions)
        np.testing.assert_array_equal(p.intensities, ref.intensities)
        np.testing.assert_array_equal(src.true_volume(k), experiment.volumes[k])
    # the frames really differ: noise streams and motion
    assert not np.array_equal(src.read(0)[0], src.read(1)[0])
    assert not np.array_equal(src.particles(0).positions, src.particles(1).positions)


def test_frame_2_is_frame_1_advected_once_more(case):
    src = CaseFrames(case, 3)
    p1, p2 = src.particles(1), src.particles(2)
    flow = make_flow(case.flow.kind, **case.flow.params)
    manual = advect(p1.positions, flow, case.flow.dt, n_steps=case.flow.n_steps,
                    t0=case.flow.dt)
    np.testing.assert_array_equal(p2.positions, manual)
    np.testing.assert_array_equal(p2.intensities, p1.intensities)
    # an independent check of the motion: a solid-body rotation by omega * dt about z
    angle = 200.0 * case.flow.dt
    c, s = np.cos(angle), np.sin(angle)
    x, y = p1.positions[:, 0], p1.positions[:, 1]
    expected = np.column_stack([c * x - s * y, s * x + c * y, p1.positions[:, 2]])
    # RK4's first neglected term of exp(h omega) is (h omega)^5 / 120 = 2.6e-9 per step of
    # 0.05 rad: 4 steps at a radius of at most 2.2 mm (the 3 x 3 mm box's corner) 2.3e-8 mm
    rk4_tol_mm = 3e-8
    np.testing.assert_allclose(p2.positions, expected, rtol=0, atol=rk4_tol_mm)
    sigma_mm = case.imaging.diameter_px / 4.0 * world_pixel_size(src.rig, src.grid.center)
    np.testing.assert_array_equal(
        src.true_volume(2), true_volume(src.grid, p2.positions, p2.intensities, sigma_mm))


def test_deterministic_in_any_order_and_after_pickling(case):
    forward = CaseFrames(case, 5)
    reference = [forward.read(k) for k in range(5)]
    backward = CaseFrames(case, 5)
    for k in (4, 2, 3, 0, 1, 4):
        for a, b in zip(backward.read(k), reference[k], strict=True):
            np.testing.assert_array_equal(a, b)
    state = pickle.dumps(forward)
    assert len(state) < 20_000  # no particle sets or images travel with it
    clone = pickle.loads(state)
    for k in (3, 1):
        for a, b in zip(clone.read(k), reference[k], strict=True):
            np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(clone.particles(4).positions,
                                  forward.particles(4).positions)


def test_properties_describe_and_errors(case):
    src = CaseFrames(case, 4)
    assert src.frames == (0, 1, 2, 3) and len(src) == 4
    assert src.camera_names == tuple(cam.name for cam in src.rig)
    assert src.image_shapes == ((32, 40),) * 4  # (height, width) of a 40 x 32 px image
    assert src.bit_depth == 12
    assert src.describe() == {"kind": "synthetic", "case": "tiny-frames", "seed": 11,
                              "frames": 4}
    used = src.used_rig
    np.testing.assert_array_equal(used[0].center, used_rig(case)[0].center)
    assert not np.allclose(used[0].center, src.rig[0].center)
    assert len(repr(src).splitlines()) == 1 and "CaseFrames(" in repr(src)
    with pytest.raises(TomoreconError, match=r"frame: 4 is not a frame of case 'tiny-frames'"):
        src.read(4)
    with pytest.raises(TomoreconError, match=r"frame: -1"):
        src.particles(-1)
    with pytest.raises(TomoreconError, match=r"n_frames must be an integer >= 1"):
        CaseFrames(case, 0)
    with pytest.raises(TomoreconError, match=r"rendering case 'tiny-frames' frame by frame"):
        CaseFrames(case, 2, max_memory=1000)
    with pytest.raises(TypeError):
        CaseFrames(TINY)
