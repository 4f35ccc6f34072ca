"""``tomorecon psf`` and ``--method ipr`` from the command line, as a user runs them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tomorecon.cli.main import main
from tomorecon.io.cases import load_case
from tomorecon.io.rig_files import load_rig, save_rig
from tomorecon.synthesis.frames import CaseFrames

ROOT = Path(__file__).resolve().parents[2]
B4 = ROOT / "data_synth" / "benchmark4.toml"
TINY = ROOT / "data_synth" / "tiny.toml"


@pytest.fixture(scope="module")
def sparse_recording(tmp_path_factory):
    """benchmark4 sparsely seeded (isolated particle images), two frames as 16-bit TIFF."""
    import tifffile

    case = load_case(B4)
    case = replace(case, seeding=replace(case.seeding, ppp=0.015, count=None))
    source = CaseFrames(case, 2)
    d = tmp_path_factory.mktemp("psfrun")
    for f in source.frames:
        for name, img in zip(source.camera_names, source.read(f), strict=True):
            (d / "run" / name).mkdir(parents=True, exist_ok=True)
            tifffile.imwrite(d / "run" / name / f"B{f:05d}.tif", img.astype(np.uint16))
    save_rig(source.used_rig, d / "rig.toml")
    return d, case


def test_psf_measures_the_particle_image_width_and_stores_it(sparse_recording, capsys):
    d, case = sparse_recording
    out = d / "rig_psf.toml"
    rc = main(["psf", "--rig", str(d / "rig.toml"), "--images",
               str(d / "run" / "{camera}" / "B{frame:05d}.tif"), "--regions", "2x2",
               "-o", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "d_tau" in text and str(out) in text
    rig = load_rig(out)
    assert rig.psfs is not None and len(rig.psfs) == len(rig)
    for psf in rig.psfs:
        assert psf.sigma_px.shape == (2, 2)
        # the case draws its particle images with d_tau = 3 px: sigma 0.75 px, within 5 %
        np.testing.assert_allclose(psf.sigma_px, case.imaging.diameter_px / 4, rtol=0.05)
    # the cameras themselves are the input rig's, to the bit
    before = load_rig(d / "rig.toml")
    assert [c.to_dict() for c in rig.cameras] == [c.to_dict() for c in before.cameras]


def test_reconstruct_case_with_ipr(capsys):
    rc = main(["reconstruct", "--case", str(TINY), "--method", "ipr", "--json"])
    assert rc == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["method"] == "ipr" and info["path"] == "particles"
    assert info["m_red"] is None and info["nnz"] is None  # no weights, no reduced system
    pf = info["particles_found"]
    assert pf["n_matched"] >= 0.9 * pf["n_true"] and info["quality"] > 0.9


def _series_args(d, rig, out):
    return ["reconstruct", "--rig", str(rig), "--images",
            str(d / "run" / "{camera}" / "B{frame:05d}.tif"), "--volume",
            "-7 7 -7 7 -1.75 1.75 mm", "--voxel", "0.1mm", "--offset", "50", "--threshold",
            "10", "--method", "ipr", "--workers", "0", "-o", str(out)]


def test_a_recorded_series_by_ipr_needs_the_rig_psf(sparse_recording, tmp_path, capsys):
    d, _ = sparse_recording
    rc = main(_series_args(d, d / "rig.toml", tmp_path / "v.zarr"))
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--method" in err[0] and "tomorecon psf" in err[0]
    assert not (tmp_path / "v.zarr").exists()  # refused before anything was made


def test_a_recorded_series_by_ipr_with_the_measured_psf(sparse_recording, tmp_path, capsys):
    from tomorecon.io.volume_store import VolumeStore

    d, case = sparse_recording
    rig = tmp_path / "rig_psf.toml"
    assert main(["psf", "--rig", str(d / "rig.toml"), "--images",
                 str(d / "run" / "{camera}" / "B{frame:05d}.tif"), "-o", str(rig)]) == 0
    out = tmp_path / "v.zarr"
    assert main(_series_args(d, rig, out)) == 0
    capsys.readouterr()
    store = VolumeStore.open(out)
    assert store.done_frames() == {0, 1}
    n_true = round(case.seeding.ppp * 160 * 160)
    for f in (0, 1):
        vol = store.read_frame(f)
        assert vol.shape == (140, 140, 35) and float(vol.max()) > 0
    import json

    records = [json.loads(p.read_text()) for p in sorted((out / ".tomorecon" / "frames")
                                                           .glob("*.json"))]
    assert len(records) == 2
    for r in records:
        assert r["method"] == "ipr"
        # the particles it found: the seeded count, within 10 %
        assert abs(r["n_particles"] - n_true) <= 0.1 * n_true
