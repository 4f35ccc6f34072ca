"""A case's declared calibration error: rendering by the true rig, reconstruction rig perturbed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case, parse_case
from tomorecon.synthesis.case import CalibrationErrorConfig, run_case, used_rig

DATA = Path(__file__).resolve().parents[2] / "data_synth"

TINY = {
    "name": "tiny", "seed": 3,
    "rig": {"arrangement": "cross", "tilt": "30 deg", "distance": "500 mm",
            "focal_length": "50 mm", "pixel_pitch": "10 um", "image_size": [48, 48]},
    "volume": {"center": "0 0 0 mm", "size": "3 3 1 mm", "voxel_size": "0.1 mm"},
    "seeding": {"count": 30},
    "imaging": {"particle_diameter": "3 px"},
    "flow": {"kind": "uniform", "velocity": "0 0 0 mm/s"},
}


def _case(error: dict | None):
    data = dict(TINY)
    if error is not None:
        data["calibration_error"] = error
    return parse_case(data)


def test_miscal_case_renders_benchmark4_images_and_reconstructs_on_the_perturbed_rig():
    plain = run_case(load_case(DATA / "benchmark4.toml"))
    mis = run_case(load_case(DATA / "benchmark4_miscal.toml"))
    # the same seed and the same true rig: the same images, bit for bit
    for a, b in zip(plain.images[0], mis.images[0], strict=True):
        np.testing.assert_array_equal(a.image, b.image)
    for a, b in zip(plain.rig, mis.true_rig, strict=True):
        np.testing.assert_array_equal(a.rvec, b.rvec)
    assert plain.true_rig is plain.rig and plain.calibration_disparity is None
    # the disparity the case reports, against an independent evaluation on random points
    rng = np.random.default_rng(0)
    lo, hi = mis.grid.bounds
    X = lo + rng.random((4000, 3)) * (hi - lo)
    rms = mis.calibration_disparity["rms_px"]
    mx = mis.calibration_disparity["max_px"]
    for c, (t, u) in enumerate(zip(mis.true_rig, mis.rig, strict=True)):
        d = np.linalg.norm(t.project(X) - u.project(X), axis=1)
        # a 4000-point sample of a smooth field against an 11x11x5 lattice: 2 % agreement
        np.testing.assert_allclose(np.sqrt(np.mean(d * d)), rms[c], rtol=0.02)
        assert d.max() <= mx[c] * 1.001
        assert 1.0 <= rms[c] <= 2.0, f"camera {c}: RMS disparity {rms[c]:.3f} px not 1-2 px"
    assert mis.calibration_shift_mm < 0.02  # designed without a common part (0.0097 mm)
    assert "disparity_rms_px" in repr(mis)


def test_rotation_keeps_the_centre_translation_moves_it_focal_scales():
    base = used_rig(_case(None))
    err = CalibrationErrorConfig(rotation_deg=((0, 0, 0.5), (0.1, 0, 0), (0, 0, 0), (0, 0, 0)),
                                 translation_mm=((0, 0, 0), (0, 0, 0), (0.3, -0.2, 0.1),
                                                 (0, 0, 0)),
                                 focal_pct=(0, 0, 0, 1.0))
    used = err.apply(base)
    # about its own z axis: same centre, same optical axis, the image turned about it
    np.testing.assert_allclose(used[0].center, base[0].center, atol=1e-9)
    np.testing.assert_allclose(used[0].optical_axis, base[0].optical_axis, atol=1e-12)
    cos = float(np.clip(np.trace(used[0].R @ base[0].R.T), -1, 3) - 1) / 2
    np.testing.assert_allclose(math.degrees(math.acos(cos)), 0.5, rtol=1e-9)
    # about its own x axis by 0.1 deg: the axis turns by 0.1 deg, the centre stays
    ang = math.degrees(math.acos(np.clip(used[1].optical_axis @ base[1].optical_axis, -1, 1)))
    np.testing.assert_allclose(ang, 0.1, rtol=1e-6)
    np.testing.assert_allclose(used[1].center, base[1].center, atol=1e-9)
    np.testing.assert_allclose(used[2].center - base[2].center, [0.3, -0.2, 0.1], atol=1e-9)
    np.testing.assert_allclose(np.asarray(used[3].focal_px) / base[3].focal_px, 1.01,
                               rtol=1e-12)


def test_toml_errors_name_the_key():
    with pytest.raises(TomoreconError, match=r"calibration_error\.focal_pct: expected 4"):
        _case({"focal_pct": [0.1, 0.2]})
    with pytest.raises(TomoreconError, match=r"calibration_error\.rotation_deg\[1\]"):
        _case({"rotation_deg": [[0, 0, 0], [0, 0], [0, 0, 0], [0, 0, 0]]})
    with pytest.raises(TomoreconError, match=r"calibration_error\.shear: unknown key"):
        _case({"shear": [0, 0, 0, 0]})
    with pytest.raises(TomoreconError, match=r"calibration_error\.random\.tilt: unknown key"):
        _case({"random": {"tilt": 0.1}})
    with pytest.raises(TomoreconError, match=r"calibration_error\.random: give either"):
        _case({"random": {"focal_pct": 0.1}, "focal_pct": [0, 0, 0, 0]})
    with pytest.raises(TomoreconError, match=r"calibration_error\.random\.focal_pct"):
        _case({"random": {"focal_pct": -1}})


def test_random_error_is_drawn_from_its_seed():
    spec = {"random": {"rotation_deg": 0.01, "translation_mm": 0.02, "seed": 5}}
    a = used_rig(_case(spec))
    b = used_rig(_case(spec))
    c = used_rig(_case({"random": {**spec["random"], "seed": 6}}))
    true = used_rig(_case(None))
    for ca, cb, cc, ct in zip(a, b, c, true, strict=True):
        np.testing.assert_array_equal(ca.rvec, cb.rvec)
        assert not np.array_equal(ca.rvec, cc.rvec)
        assert not np.array_equal(ca.rvec, ct.rvec)
    exp = run_case(_case(spec))
    assert all(0 < r < 5 for r in exp.calibration_disparity["rms_px"])
