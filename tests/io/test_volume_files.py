"""Volume files of :mod:`tomorecon.io.volume_files`: ``STEM.vti`` and ``STEM.npz`` side by side.

Convention under test: ``origin`` is the grid corner with the smallest
coordinates and voxel ``(ix, iy, iz)`` is centred at ``origin + (i + 1/2)
voxel_size``. In the ``.vti`` a voxel's value is *point* data at the voxel's
centre (no cell data), so the image's ``Origin`` is the first voxel centre,
``origin + voxel_size / 2``, its ``Spacing`` the voxel size and its
``Dimensions`` the volume's shape.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

import tomorecon.io.volume_files as vf
import tomorecon.io.vtk as vtk_io
from tomorecon.core.errors import TomoreconError
from tomorecon.geometry import VoxelGrid
from tomorecon.io.vtk import load_volume_vtk
from tomorecon.io.writers import save_npz

pyvista = pytest.importorskip("pyvista")

ORIGIN = np.array([-1.2, -1.0, -0.6])
VOXEL = 0.1
SHAPE = (5, 4, 3)


def ramp(shape=SHAPE) -> np.ndarray:
    """Distinct float64 values per voxel (not float32-exact), so that a swap of axes shows."""
    return np.arange(np.prod(shape), dtype=np.float64).reshape(shape) / 3.0 + 0.1


def write(tmp_path: Path, volume=None, **kw) -> dict[str, Path]:
    volume = ramp() if volume is None else volume
    return vf.write_volume(tmp_path, volume, origin=ORIGIN, voxel_size=VOXEL, **kw)


# --- NPZ ---------------------------------------------------------------------------------


def test_npz_round_trip_values_origin_spacing_and_metadata(tmp_path):
    files = write(tmp_path, metadata={"case": "tiny", "method": "smart", "quality": 0.9})
    assert files == {"vti": tmp_path / "volume.vti", "npz": tmp_path / "volume.npz"}
    volume, meta = vf.read_volume_npz(files["npz"])
    assert volume.dtype == np.float32 and volume.shape == SHAPE
    np.testing.assert_array_equal(volume, ramp().astype(np.float32))
    assert meta["origin_mm"] == ORIGIN.tolist() and meta["voxel_size_mm"] == VOXEL
    assert meta["shape"] == list(SHAPE)
    assert meta["units"] == "mm" and meta["axis_order"] == "xyz"
    assert meta["format"] == vf.FORMAT and meta["version"] == 1 and meta["name"] == "intensity"
    assert (meta["case"], meta["method"], meta["quality"]) == ("tiny", "smart", 0.9)
    # the raw arrays, as numpy alone reads them
    with np.load(files["npz"], allow_pickle=False) as data:
        assert set(data.files) == {"volume", "origin_mm", "voxel_size_mm", "spacing", "metadata"}
        assert data["volume"].dtype == np.float32
        np.testing.assert_array_equal(data["origin_mm"], ORIGIN)
        assert data["voxel_size_mm"].shape == () and float(data["voxel_size_mm"]) == VOXEL
        np.testing.assert_array_equal(data["spacing"], [VOXEL] * 3)
        assert json.loads(str(data["metadata"][()]))["origin_mm"] == ORIGIN.tolist()


def test_a_grid_gives_origin_voxel_size_and_the_shape_to_check(tmp_path):
    grid = VoxelGrid(ORIGIN, VOXEL, SHAPE)
    files = vf.write_volume(tmp_path / "rec", ramp(), grid)  # a prefix: rec.vti, rec.npz
    assert files == {"vti": tmp_path / "rec.vti", "npz": tmp_path / "rec.npz"}
    _, meta = vf.read_volume_npz(files["npz"])
    assert meta["origin_mm"] == ORIGIN.tolist() and meta["voxel_size_mm"] == VOXEL
    with pytest.raises(TomoreconError, match="grid's shape"):
        vf.write_volume(tmp_path, ramp((3, 4, 5)), grid)


def test_same_volume_gives_the_same_bytes(tmp_path):
    a = vf.write_volume(tmp_path / "a", ramp(), origin=ORIGIN, voxel_size=VOXEL)
    b = vf.write_volume(tmp_path / "b", ramp(), origin=ORIGIN, voxel_size=VOXEL)
    assert a["npz"].read_bytes() == b["npz"].read_bytes()
    assert a["vti"].read_bytes() == b["vti"].read_bytes()


def test_read_volume_npz_reads_synth_volumes_and_refuses_others(tmp_path):
    save_npz(tmp_path / "volume_frame0.npz", volume=ramp().astype(np.float32),
             origin_mm=ORIGIN, voxel_size_mm=np.array(VOXEL))
    volume, meta = vf.read_volume_npz(tmp_path / "volume_frame0.npz")
    assert volume.shape == SHAPE and meta["origin_mm"] == ORIGIN.tolist()
    assert meta["units"] == "mm" and meta["axis_order"] == "xyz"
    save_npz(tmp_path / "other.npz", positions0=np.zeros((2, 3)))
    with pytest.raises(TomoreconError, match="not a volume file"):
        vf.read_volume_npz(tmp_path / "other.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(TomoreconError, match="cannot read"):
        vf.read_volume_npz(tmp_path / "junk.npz")
    with pytest.raises(TomoreconError, match="no such file"):
        vf.read_volume_npz(tmp_path / "missing.npz")


# --- VTI ---------------------------------------------------------------------------------


def test_vti_has_the_dimensions_origin_spacing_and_values(tmp_path):
    files = write(tmp_path)
    image = pyvista.read(files["vti"])
    assert isinstance(image, pyvista.ImageData)
    assert tuple(image.dimensions) == SHAPE
    np.testing.assert_allclose(image.origin, ORIGIN + VOXEL / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(image.spacing, [VOXEL] * 3, rtol=0, atol=1e-15)
    values = np.asarray(image.point_data["intensity"])
    assert values.dtype == np.float32
    np.testing.assert_array_equal(values.reshape(SHAPE, order="F"), ramp().astype(np.float32))
    assert list(image.cell_data.keys()) == []
    assert list(image.field_data["units"]) == ["mm"]
    meta = json.loads(image.field_data["tomorecon_metadata"][0])
    assert meta["origin_mm"] == ORIGIN.tolist() and meta["axis_order"] == "xyz"
    # tomorecon's own reader gives the grid corner back
    volume, origin, vs = load_volume_vtk(files["vti"])
    np.testing.assert_array_equal(volume, ramp().astype(np.float32))
    np.testing.assert_allclose(origin, ORIGIN, rtol=0, atol=1e-12)
    assert vs == pytest.approx(VOXEL, rel=1e-15)


def test_a_voxel_is_point_data_at_its_centre(tmp_path):
    vol = np.zeros(SHAPE)
    index = (3, 1, 2)
    vol[index] = 7.0
    image = pyvista.read(write(tmp_path, vol)["vti"])
    values = np.asarray(image.point_data["intensity"])
    (hot,) = np.flatnonzero(values)
    centre = ORIGIN + (np.array(index) + 0.5) * VOXEL
    np.testing.assert_allclose(image.points[hot], centre, rtol=0, atol=1e-12)
    assert image.n_points == vol.size  # one point per voxel, not per voxel corner


def test_the_array_name_is_the_point_data_name(tmp_path):
    files = write(tmp_path, name="truth_intensity")
    image = pyvista.read(files["vti"])
    assert list(image.point_data.keys()) == ["truth_intensity"]
    assert vf.read_volume_npz(files["npz"])[1]["name"] == "truth_intensity"


# --- atomic ------------------------------------------------------------------------------


def _vtk_fails_halfway(monkeypatch):
    real = vtk_io._run_writer

    def broken(writer):
        real(writer)
        tmp = Path(writer.GetFileName())
        tmp.write_bytes(tmp.read_bytes()[:100])
        raise OSError("disk full")

    monkeypatch.setattr(vtk_io, "_run_writer", broken)


def _npz_fails_halfway(monkeypatch):
    real = vf._save_npz_stream

    def broken(path, arrays):
        real(path, arrays)
        path.write_bytes(path.read_bytes()[:100])
        raise KeyboardInterrupt

    monkeypatch.setattr(vf, "_save_npz_stream", broken)


@pytest.mark.parametrize("fail", [_vtk_fails_halfway, _npz_fails_halfway])
def test_a_failure_mid_write_leaves_no_file(tmp_path, monkeypatch, fail):
    fail(monkeypatch)
    with pytest.raises((OSError, KeyboardInterrupt)):
        write(tmp_path)
    assert list(tmp_path.iterdir()) == []  # neither file, no temporary file


@pytest.mark.parametrize("fail", [_vtk_fails_halfway, _npz_fails_halfway])
def test_a_failure_mid_write_keeps_both_previous_files(tmp_path, monkeypatch, fail):
    files = write(tmp_path)
    before = {k: p.read_bytes() for k, p in files.items()}
    fail(monkeypatch)
    with pytest.raises((OSError, KeyboardInterrupt)):
        write(tmp_path, 2 * ramp())
    assert {k: p.read_bytes() for k, p in files.items()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["volume.npz", "volume.vti"]


# --- bad input and memory ----------------------------------------------------------------


@pytest.mark.parametrize("kw,match", [
    ({"units": "m"}, "units"),
    ({"metadata": {"origin_mm": [0, 0, 0]}}, "set by write_volume"),
    ({"metadata": {"case": object()}}, "JSON"),
    ({"stem": "a/b"}, "stem"),
    ({"name": ""}, "name"),
])
def test_bad_parameters_are_refused_before_writing(tmp_path, kw, match):
    with pytest.raises(TomoreconError, match=match):
        write(tmp_path, **kw)
    assert list(tmp_path.iterdir()) == []


def test_bad_volumes_and_grids_are_refused(tmp_path):
    with pytest.raises(TomoreconError, match="3-D"):
        write(tmp_path, np.zeros((4, 4)))
    with pytest.raises(TomoreconError, match="finite"):
        write(tmp_path, np.full(SHAPE, np.nan))
    with pytest.raises(TomoreconError, match="origin and voxel_size"):
        vf.write_volume(tmp_path, ramp(), origin=ORIGIN)
    with pytest.raises(TomoreconError, match="origin"):
        vf.write_volume(tmp_path, ramp(), origin=[0, 0], voxel_size=VOXEL)
    assert list(tmp_path.iterdir()) == []


def test_non_finite_metadata_becomes_null(tmp_path):
    files = write(tmp_path, metadata={"quality": float("nan"), "q": [np.float32(0.5)]})
    meta = vf.read_volume_npz(files["npz"])[1]
    assert meta["quality"] is None and meta["q"] == [0.5]


def test_memory_is_estimated_before_writing(tmp_path):
    with pytest.raises(TomoreconError, match=r"writing a volume of 5 x 4 x 3 voxels needs about"):
        write(tmp_path, max_memory=1000)
    assert list(tmp_path.iterdir()) == []
    n = 200**3
    assert vf.volume_write_memory(n) >= 8 * n  # float32 + VTK's x-fastest copy


def test_npz_entries_are_zip_deflated_with_a_fixed_date(tmp_path):
    with zipfile.ZipFile(write(tmp_path)["npz"]) as zf:
        for info in zf.infolist():
            assert info.compress_type == zipfile.ZIP_DEFLATED
            assert info.date_time == (1980, 1, 1, 0, 0, 0)
