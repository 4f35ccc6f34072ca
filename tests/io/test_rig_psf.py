"""Camera rig files with particle image models (PSFs): round trips, old files, validation."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from tomorecon.camera.psf import GaussianPSF
from tomorecon.camera.rig import CameraRig, cross_rig
from tomorecon.io.rig_files import load_rig, save_rig, to_toml

RIG_KW = {"distance": 750.0, "focal_length": 50.0, "pixel_pitch": 0.0065,
          "image_size": (320, 240), "target": (1.5, -2.0, 10.0)}


def _rig_with_psfs() -> CameraRig:
    varying = GaussianPSF([[0.7012345678901234, 0.81], [0.93, 1.0000000000000002]],
                          image_size_px=(320, 240), n_particles=[[12, 40], [0, 7]],
                          notes=("region (1, 0): 0 particle image(s); given the global median",))
    return cross_rig(30.0, **RIG_KW).with_psfs([varying, None, GaussianPSF(0.75), None])


def _assert_same_psf(a: GaussianPSF | None, b: GaussianPSF | None) -> None:
    assert (a is None) == (b is None)
    if a is None:
        return
    np.testing.assert_array_equal(a.sigma_px, b.sigma_px)  # exact: shortest round-trip floats
    assert a.regions == b.regions and a.image_size_px == b.image_size_px and a.notes == b.notes
    if a.n_particles is None:
        assert b.n_particles is None
    else:
        np.testing.assert_array_equal(a.n_particles, b.n_particles)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_psfs_round_trip_exactly(tmp_path, suffix):
    rig = _rig_with_psfs()
    back = load_rig(save_rig(rig, tmp_path / f"rig{suffix}"))
    for a, b in zip(rig.psfs, back.psfs, strict=True):
        _assert_same_psf(a, b)
    assert back.to_dict() == rig.to_dict()
    first = (tmp_path / f"rig{suffix}").read_bytes()
    assert save_rig(back, tmp_path / f"again{suffix}").read_bytes() == first


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_rigs_without_psfs_write_and_load_as_before(tmp_path, suffix):
    rig = cross_rig(30.0, **RIG_KW)
    assert rig.psfs is None
    data = rig.to_dict()
    assert all("psf" not in c for c in data["cameras"])
    back = load_rig(save_rig(rig, tmp_path / f"rig{suffix}"))
    assert back.psfs is None and back.to_dict() == data
    # a rig whose PSFs are all None is a rig without PSFs
    assert rig.with_psfs([None] * 4).psfs is None


def test_toml_holds_the_psf_as_a_camera_sub_table(tmp_path):
    text = save_rig(_rig_with_psfs(), tmp_path / "rig.toml").read_text()
    assert text.count("[cameras.psf]") == 2
    data = tomllib.loads(text)
    assert data["cameras"][0]["psf"]["sigma_px"] == [[0.7012345678901234, 0.81],
                                                     [0.93, 1.0000000000000002]]
    assert data["cameras"][2]["psf"] == {"model": "gaussian", "sigma_px": 0.75,
                                         "regions": [1, 1]}
    assert "psf" not in data["cameras"][1]
    js = json.loads(save_rig(_rig_with_psfs(), tmp_path / "rig.json").read_text())
    assert js["cameras"][0]["psf"]["regions"] == [2, 2]


def test_hand_written_psf_table_loads(tmp_path):
    text = save_rig(cross_rig(30.0, **RIG_KW), tmp_path / "rig.toml").read_text()
    first = text.index("[[cameras]]", text.index("[[cameras]]") + 1)  # before the second camera
    text = (text[:first] + '[cameras.psf]\nsigma_px = [[0.6, 0.9]]\nregions = [1, 2]\n'
            'image_size_px = [320, 240]\n\n' + text[first:])
    (tmp_path / "hand.toml").write_text(text)
    rig = load_rig(tmp_path / "hand.toml")
    assert rig.psfs[1:] == (None, None, None)
    np.testing.assert_array_equal(rig.psfs[0].sigma_px, [[0.6, 0.9]])


@pytest.mark.parametrize(("psf", "message"), [
    ({"sigma_px": 0.0}, "sigma_px"),
    ({"sigma_px": 0.5, "diameter": 2.0}, "diameter"),
    ({"sigma_px": [[0.5, 0.6]], "regions": [1, 2]}, "image_size_px"),
    ({"sigma_px": 0.5, "image_size_px": [100, 100]}, "image"),
    ({"sigma_px": 0.5, "model": "airy"}, "model"),
])
def test_bad_psf_tables_raise_naming_the_key(tmp_path, psf, message):
    data = cross_rig(30.0, **RIG_KW).to_dict()
    data["cameras"][2]["psf"] = psf
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(ValueError, match=message):
        load_rig(tmp_path / "bad.json")


def test_rig_checks_its_psfs_and_keeps_them_through_recalibration():
    rig = _rig_with_psfs()
    with pytest.raises(ValueError, match="psfs"):
        CameraRig(rig.cameras, {}, (GaussianPSF(0.5),))
    with pytest.raises(ValueError, match="psfs"):
        CameraRig(rig.cameras, {}, (0.5, None, None, None))
    assert rig.psf(2).sigma_px[0, 0] == 0.75 and rig.psf(1) is None
    assert rig.replace_cameras(rig.cameras, step="selfcal").psfs == rig.psfs
    assert rig.replace_cameras(rig.cameras[:2]).psfs is None
    assert cross_rig(30.0, **RIG_KW).psf(0) is None


def test_emitter_still_refuses_other_nested_tables():
    with pytest.raises(ValueError, match="nested"):
        to_toml({"cameras": [{"psf": {"sigma_px": {"deep": 1}}}]})
    with pytest.raises(ValueError, match="nested"):
        to_toml({"cameras": [{"lens": {"f": 1.0}}]})
    with pytest.raises(ValueError, match="nested"):
        to_toml({"provenance": {"psf": {"a": 1}}})
