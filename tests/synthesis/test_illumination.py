"""A light sheet thinner than the volume (``[illumination]``) and the depth profile it shows.

Oracles: the profile formulas evaluated by hand on the seeded particles of the same
case without a sheet; the case without a sheet (bitwise) for one whose sheet covers
the whole volume; :class:`CaseFrames` against :func:`run_case`; the declared slab
against the slab detected from the true volume and from the reconstruction.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import load_case, parse_case
from tomorecon.metrics import depth_profile, depth_summary, detect_slab, slab_snr
from tomorecon.pipeline.case import reconstruct_case
from tomorecon.synthesis.case import IlluminationConfig, run_case
from tomorecon.synthesis.frames import CaseFrames

DATA = Path(__file__).resolve().parents[2] / "data_synth"
TINY = tomllib.loads((DATA / "tiny.toml").read_text())
# float64 products of the same two numbers, computed in another order
RTOL = 1e-15


def _tiny(**changes) -> dict:
    """tiny.toml with whole tables replaced (``[volume]`` updated key by key)."""
    d = copy.deepcopy(TINY)
    for key, value in changes.items():
        if value is None:
            d.pop(key, None)
        elif key == "volume":
            d[key] = {**d[key], **value}
        else:
            d[key] = value
    return d


# tiny twice as deep (40 x 40 x 20 voxels of 0.09 mm) with a 0.9 mm top-hat sheet in the
# middle: 10 lit planes, 5 dark ones on each side
SLAB = {"volume": {"size": "3.6 3.6 1.8 mm"},
        "illumination": {"profile": "tophat", "thickness": "0.9 mm"}}


def test_profiles_follow_their_formulas():
    top = IlluminationConfig("tophat", 2.0, 1.0)
    np.testing.assert_array_equal(top.weights(np.array([-0.01, 0.0, 1.0, 2.0, 2.01]), 99.0),
                                  [0.0, 1.0, 1.0, 1.0, 0.0])
    assert top.slab(99.0) == (0.0, 2.0)
    gauss = IlluminationConfig("gaussian", 0.5)  # centred on the volume's centre
    w = gauss.weights(np.array([0.75, 1.0, 1.25, 1.5]), 1.0)
    # half maximum at +-FWHM/2, and exp(-4 ln 2) = 1/16 at +-FWHM
    np.testing.assert_allclose(w, [0.5, 1.0, 0.5, 1.0 / 16.0], rtol=RTOL)
    assert gauss.slab(1.0) == (0.75, 1.25)


def test_intensities_are_the_seeded_ones_times_the_sheet_at_each_frame():
    # a rotation about x moves the particles in z between the frames
    flow = {"kind": "rotation", "omega": "0 0 20 rad/s", "dt": "1 ms"}
    plain = run_case(parse_case(_tiny(flow=flow, seeding={"ppp": 0.05})))
    case = parse_case(_tiny(flow=flow, seeding={"ppp": 0.05},
                            illumination={"profile": "gaussian", "thickness": "0.4 mm",
                                          "center_z": "0.1 mm"}))
    lit = run_case(case)
    frames = CaseFrames(case, 2)
    for f in (0, 1):
        p0, p1 = plain.particles[f], lit.particles[f]
        np.testing.assert_array_equal(p1.positions, p0.positions)  # seeded as before
        z = p0.positions[:, 2]
        expected = p0.intensities * np.exp(-4 * math.log(2) * (z - 0.1) ** 2 / 0.4 ** 2)
        np.testing.assert_allclose(p1.intensities, expected, rtol=RTOL)
        # the frame-by-frame source applies the same sheet: bit for bit
        np.testing.assert_array_equal(frames.particles(f).intensities, p1.intensities)
        for im, r in zip(frames.read(f), lit.images[f], strict=True):
            np.testing.assert_array_equal(im, np.asarray(r.image, np.float32))
        np.testing.assert_array_equal(frames.true_volume(f), lit.volumes[f])
    assert not np.array_equal(lit.images[0][0].image, plain.images[0][0].image)


def test_without_the_table_nothing_changes_bitwise():
    case = load_case(DATA / "tiny.toml")
    assert case.illumination is None and case.light_sheet is None
    ref = run_case(case)
    # a top-hat sheet wider than the volume lights every particle at 1: the case
    # without a table must give the very same images, volumes and particles
    wide = parse_case(_tiny(illumination={"profile": "tophat", "thickness": "10 mm"}))
    exp = run_case(wide)
    for f in (0, 1):
        for a, b in zip(ref.images[f], exp.images[f], strict=True):
            np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(ref.volumes[f], exp.volumes[f])
        np.testing.assert_array_equal(ref.particles[f].intensities,
                                      exp.particles[f].intensities)
    # and no sheet is no scaling at all: the particles themselves
    assert case.lit(ref.particles[0]) is ref.particles[0]


@pytest.mark.parametrize("table, key", [
    ({"profile": "flat", "thickness": "1 mm"}, "illumination.profile"),
    ({"profile": "tophat"}, "illumination.thickness: missing"),
    ({"thickness": "1"}, "illumination.thickness"),
    ({"thickness": "-1 mm"}, "illumination.thickness: must be positive"),
    ({"thickness": "1 s"}, "illumination.thickness"),
    ({"thickness": "1 mm", "center_z": 0}, "illumination.center_z"),
    ({"thickness": "1 mm", "width": "1 mm"}, "illumination.width: unknown key"),
])
def test_toml_errors_name_the_key(table, key):
    with pytest.raises(TomoreconError, match=re.escape(key)):
        parse_case(_tiny(illumination=table))


def test_config_errors_name_the_key():
    with pytest.raises(TomoreconError, match=r"illumination\.thickness"):
        IlluminationConfig("tophat", float("nan"))
    with pytest.raises(TomoreconError, match=r"illumination\.center_z"):
        IlluminationConfig("gaussian", 1.0, float("inf"))


def _slab_case(count: int):
    return parse_case(_tiny(seeding={"count": count, "intensity": "constant",
                                     "intensity_mean": 1000}, **SLAB))


def test_the_profile_recovers_the_sheet_and_ghosts_rise_with_seeding():
    snrs = []
    for count in (300, 900, 1800):  # about 0.09, 0.28 and 0.56 lit particles per pixel
        case = _slab_case(count)
        rec = reconstruct_case(case, thresholds=False)
        g = rec.experiment.grid
        z0, z1 = case.light_sheet
        assert (z0, z1) == (-0.45, 0.45)
        z, truth = depth_profile(rec.experiment.volumes[0], g)
        _, recon = depth_profile(rec.volume, g)
        snr = slab_snr(z, recon, z0, z1).snr
        snrs.append(snr)
        info = rec.to_dict()
        assert info["snr"]["slab"] == "declared"
        np.testing.assert_allclose(info["snr"]["snr"], snr, rtol=RTOL)
        np.testing.assert_allclose(info["depth_profile"]["mean"], recon, rtol=RTOL)
        if count == 300:
            # few ghosts: both profiles show the declared sheet, edges within 1.5 voxels
            # (a sparse seeding leaves the outermost lit plane with few particles)
            edge_atol = 1.5 * g.voxel_size
            np.testing.assert_allclose(detect_slab(z, truth), (z0, z1), atol=edge_atol)
            np.testing.assert_allclose(detect_slab(z, recon), (z0, z1), atol=edge_atol)
            assert slab_snr(z, truth, z0, z1).snr > 10  # only the edges' blur outside
            assert snr > 5
            # the dark particles are not in the images: matched against the lit ones only
            assert 0 < info["particles_lit"] < info["particles"]
            assert (info["particles_found"]["n_matched"] + info["n_missed"]
                    == info["particles_lit"])
    # more particles, more ghosts outside the sheet: the SNR falls
    assert snrs[0] > snrs[1] > snrs[2], snrs


def test_a_case_without_a_sheet_gets_a_detected_slab():
    # lit through its whole depth, tiny shows no sheet: the slab is every plane, and
    # with no plane outside there is no SNR
    rec = reconstruct_case(load_case(DATA / "tiny.toml"), thresholds=False)
    snr = rec.to_dict()["snr"]
    assert snr["slab"] == "detected"
    assert snr["n_outside"] == 0 and math.isnan(snr["snr"])
    # the slab case, its sheet not declared: detected from the reconstruction alone
    d = _tiny(seeding={"count": 300, "intensity": "constant", "intensity_mean": 1000},
              **SLAB)
    case = parse_case(d)
    rec = reconstruct_case(case, thresholds=False)
    snr = depth_summary(rec.volume, rec.experiment.grid)["snr"]
    assert snr["slab"] == "detected"
    edge_atol = 1.5 * rec.experiment.grid.voxel_size  # as in the declared case above
    np.testing.assert_allclose([snr["z0_mm"], snr["z1_mm"]], case.light_sheet, atol=edge_atol)
    assert snr["snr"] > 5


def test_the_series_record_carries_the_depth_profile(tmp_path):
    from tomorecon.io.volume_store import VolumeStore
    from tomorecon.pipeline.series import reconstruct_series
    from tomorecon.preprocess import PreprocessConfig

    case = _slab_case(300)
    source = CaseFrames(case, 1)
    grid = source.grid
    fitted = PreprocessConfig(offset=case.imaging.background,
                              threshold=case.zero_threshold).fit(source)
    store, _ = VolumeStore.create_or_resume(tmp_path / "s.zarr", frames=source.frames,
                                            shape=grid.shape, origin_mm=grid.origin,
                                            voxel_mm=grid.voxel_size, run={"case": case.name},
                                            dt=case.flow.dt)
    report = reconstruct_series(source, source.used_rig, grid, store, preprocess=fitted,
                                method="smart", options={"n_sweeps": 20}, n_workers=0,
                                threads=1)
    info = report.records[0]
    assert info["snr"]["slab"] == "declared"
    assert (info["snr"]["z0_mm"], info["snr"]["z1_mm"]) == case.light_sheet
    ref = depth_summary(store.read_frame(0), grid, case.light_sheet)
    np.testing.assert_allclose(info["depth_profile"]["mean"], ref["depth_profile"]["mean"],
                               rtol=RTOL)
    assert info["snr"]["snr"] > 3  # 20 sweeps here, 50 above: a little more haze outside


def test_the_cli_table_shows_the_depth_profile(capsys):
    from tomorecon.cli import main

    assert main(["reconstruct", "--case", str(DATA / "tiny.toml")]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("depth profile"))
    assert "no SNR" in row and "every plane" in row


def test_the_example_slab_case_declares_a_sheet_half_its_depth():
    case = load_case(DATA / "benchmark4_slab.toml")
    assert case.illumination == IlluminationConfig("tophat", 3.5, 0.0)
    assert case.light_sheet == (-1.75, 1.75)
    assert case.volume.size[2] == 7.0
    assert "illumination" in repr(case)
