"""Fields on a grid of points as VTK ImageData (:func:`tomorecon.io.vtk.export_field_vtk`).

Oracles: PyVista reading the file back (point coordinates and values at known
indices), VTK's own gradient filter (the one behind ParaView's *Gradient*) on an
analytic solid-body rotation, and the file's bytes for the atomic write.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import tomorecon.io.vtk as vtk_io
from tomorecon.core.errors import TomoreconError
from tomorecon.io.vtk import export_field_vtk
from tomorecon.piv import derived_fields

ORIGIN = np.array([-1.5, 0.25, 3.0])  # mm, the first point
SPACING = np.array([0.5, 0.25, 0.75])  # mm, unequal so that a swap of axes shows
SHAPE = (5, 4, 3)
# values pass through VTK's float64 arrays unchanged; coordinates are origin + i * spacing
# computed by VTK in float64, exact to rounding
COORD_RTOL = 1e-12


def read(path: Path):
    import pyvista

    return pyvista.read(str(path))


def distinct(shape=SHAPE) -> np.ndarray:
    """A value per point that names it: 100 i + 10 j + k."""
    i, j, k = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    return 100.0 * i + 10.0 * j + k


def test_point_order_and_coordinates_are_vtks(tmp_path):
    scalar = distinct()
    vector = np.stack([scalar, -scalar, 2 * scalar], axis=-1)
    replaced = np.zeros(SHAPE, bool)
    replaced[3, 1, 2] = True
    out = export_field_vtk(tmp_path / "sub" / "field.vti", origin_mm=ORIGIN, spacing_mm=SPACING,
                           point_data={"velocity": vector, "Q": scalar, "replaced": replaced},
                           field_data={"velocity_units": "mm/s"})
    assert out == tmp_path / "sub" / "field.vti"
    grid = read(out)
    assert tuple(grid.dimensions) == SHAPE
    np.testing.assert_allclose(grid.origin, ORIGIN, rtol=COORD_RTOL)
    np.testing.assert_allclose(grid.spacing, SPACING, rtol=COORD_RTOL)
    points = np.asarray(grid.points)
    for i, j, k in [(0, 0, 0), (4, 0, 0), (1, 2, 0), (3, 1, 2), (4, 3, 2)]:
        # find the point at origin + (i, j, k) * spacing and check the value stored there
        want = ORIGIN + np.array([i, j, k]) * SPACING
        p = int(np.argmin(np.linalg.norm(points - want, axis=1)))
        np.testing.assert_allclose(points[p], want, rtol=COORD_RTOL, atol=1e-12)
        assert grid.point_data["Q"][p] == 100 * i + 10 * j + k
        np.testing.assert_array_equal(grid.point_data["velocity"][p],
                                      [100 * i + 10 * j + k, -(100 * i + 10 * j + k),
                                       2 * (100 * i + 10 * j + k)])
        assert grid.point_data["replaced"][p] == (1 if (i, j, k) == (3, 1, 2) else 0)
    assert grid.point_data["replaced"].dtype == np.uint8
    assert grid.point_data["Q"].dtype == np.float64
    assert grid.point_data.active_vectors_name == "velocity"
    assert list(grid.field_data["velocity_units"]) == ["mm/s"]


def test_float32_is_kept_and_nan_survives(tmp_path):
    speed = distinct().astype(np.float32)
    speed[1, 1, 1] = np.nan
    out = export_field_vtk(tmp_path / "f.vti", origin_mm=(0, 0, 0), spacing_mm=1.0,
                           point_data={"speed": speed})
    grid = read(out)
    values = np.asarray(grid.point_data["speed"]).reshape(SHAPE, order="F")
    assert values.dtype == np.float32
    np.testing.assert_array_equal(values, speed)  # NaN compares equal in array_equal
    np.testing.assert_allclose(grid.spacing, (1.0, 1.0, 1.0), rtol=0)


def test_paraview_gradient_gives_our_vorticity_on_a_solid_body_rotation(tmp_path):
    omega = np.array([0.4, -0.2, 1.3])  # rad/s
    shape = (6, 5, 4)
    axes = [ORIGIN[a] + SPACING[a] * np.arange(shape[a]) for a in range(3)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    u = np.cross(omega, X)  # mm/s
    ours = derived_fields(u, SPACING)
    out = export_field_vtk(tmp_path / "rot.vti", origin_mm=ORIGIN, spacing_mm=SPACING,
                           point_data={"velocity": u, "vorticity": ours.vorticity,
                                       "Q": ours.q})
    grid = read(out)
    theirs = grid.compute_derivative(scalars="velocity", vorticity=True, qcriterion=True)
    # VTK differentiates with its own stencils (first-order one-sided at the faces): both are
    # exact for this linear field, so they agree to rounding of values ~|omega| * 5 mm
    np.testing.assert_allclose(theirs.point_data["vorticity"], grid.point_data["vorticity"],
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(grid.point_data["vorticity"]),
                               np.broadcast_to(2 * omega, (u[..., 0].size, 3)), rtol=1e-10)
    # VTK's Q-criterion is the same (||Omega||^2 - ||S||^2) / 2
    np.testing.assert_allclose(theirs.point_data["qcriterion"], grid.point_data["Q"],
                               rtol=1e-10)


def test_a_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "f.vti"
    target.write_bytes(b"old")

    def fail(_writer):
        raise OSError("disk full")

    monkeypatch.setattr(vtk_io, "_run_writer", fail)
    with pytest.raises(OSError, match="disk full"):
        export_field_vtk(target, origin_mm=(0, 0, 0), spacing_mm=1.0,
                         point_data={"Q": np.zeros(SHAPE)})
    assert target.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.vti"]  # no temporary left


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"point_data": {}}, "point_data"),
    ({"point_data": {"Q": np.zeros((4, 4))}}, r"point_data\['Q'\]"),
    ({"point_data": {"v": np.zeros((*SHAPE, 2))}}, r"point_data\['v'\]"),
    ({"point_data": {"Q": np.zeros(SHAPE), "v": np.zeros((5, 4, 2, 3))}}, "one grid"),
    ({"point_data": {"": np.zeros(SHAPE)}}, "names"),
    ({"origin_mm": (0, 0)}, "origin_mm"),
    ({"origin_mm": 1.0}, "origin_mm"),
    ({"spacing_mm": 0.0}, "spacing_mm"),
    ({"spacing_mm": (1.0, -1.0, 1.0)}, "spacing_mm"),
    ({"spacing_mm": (1.0, np.nan, 1.0)}, "spacing_mm"),
    ({"field_data": {"n": [np.nan]}}, "field_data"),
])
def test_bad_input_is_refused_by_name(tmp_path, kwargs, match):
    args = {"origin_mm": (0, 0, 0), "spacing_mm": 1.0, "point_data": {"Q": np.zeros(SHAPE)}}
    args.update(kwargs)
    with pytest.raises(TomoreconError, match=match):
        export_field_vtk(tmp_path / "f.vti", **args)
    assert not (tmp_path / "f.vti").exists()


def test_wrong_kinds_are_type_errors(tmp_path):
    with pytest.raises(TypeError, match="point_data"):
        export_field_vtk(tmp_path / "f.vti", origin_mm=(0, 0, 0), spacing_mm=1.0,
                         point_data=[np.zeros(SHAPE)])
    with pytest.raises(TypeError, match="point_data"):
        export_field_vtk(tmp_path / "f.vti", origin_mm=(0, 0, 0), spacing_mm=1.0,
                         point_data={"s": np.full(SHAPE, "a")})
    with pytest.raises(TomoreconError, match="path"):
        export_field_vtk(tmp_path / "f.vtk", origin_mm=(0, 0, 0), spacing_mm=1.0,
                         point_data={"Q": np.zeros(SHAPE)})
