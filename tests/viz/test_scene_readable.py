"""The 3D scenes read at a glance (issue 16, point 6): a visible volume beside the rig, mm axes.

Each render goes through the public functions; ``_screenshot`` is wrapped to
look at the plotter after it has drawn (its views, their legends, their axes)
before the function closes it.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tomorecon.camera import cross_rig
from tomorecon.geometry import VoxelGrid, box_region
from tomorecon.viz import scene

SIZE = (480, 200)  # two views of 240 x 200: small windows render fast on llvmpipe
# the zoomed view frames the volume: its projected width is a good part of the view's,
# while in the overview (cameras 500 mm away from a 3 mm volume) it is a few pixels
MIN_ZOOM_FRACTION = 0.3
MAX_OVERVIEW_FRACTION = 0.05


@pytest.fixture(scope="module")
def rig():
    return cross_rig(30, distance=500, focal_length=50, pixel_pitch=0.01, image_size=(40, 40))


@pytest.fixture(scope="module")
def true_positions():
    return np.random.default_rng(3).uniform([-1.5, -1.5, -0.4], [1.5, 1.5, 0.4], size=(25, 3))


def projected_width_fraction(renderer, bounds) -> float:
    """Width of the bounding box's 8 corners on screen over the view's width."""
    xs = []
    for corner in itertools.product(bounds[0:2], bounds[2:4], bounds[4:6]):
        renderer.SetWorldPoint(*corner, 1.0)
        renderer.WorldToDisplay()
        xs.append(renderer.GetDisplayPoint()[0])
    return (max(xs) - min(xs)) / renderer.GetSize()[0]


def legend_entries(renderer) -> list[str]:
    legend = renderer.legend
    return [legend.GetEntryString(i) for i in range(legend.GetNumberOfEntries())]


@pytest.fixture
def seen(monkeypatch):
    """What each view of the last rendered scene shows, recorded as it is saved."""
    record: list[dict] = []
    original = scene._screenshot

    def looking(pl, path):
        out = original(pl, path)  # renders first: display coordinates are then valid
        views = []
        for ren in pl.renderers:
            axes = ren.cube_axes_actor
            views.append({
                "renderer": ren,
                "legend": legend_entries(ren) if ren.legend is not None else [],
                "axis_titles": None if axes is None else
                (axes.GetXTitle(), axes.GetYTitle(), axes.GetZTitle()),
                "width": {name: projected_width_fraction(ren, b)
                          for name, b in record[-1]["bounds"].items()} if record else {},
            })
        record[-1]["views"] = views
        return out

    monkeypatch.setattr(scene, "_screenshot", looking)
    return record


def test_rig_scene_shows_the_volume_at_a_readable_size_in_its_second_view(
        tmp_path, rig, true_positions, seen):
    region = box_region([-1.6, -1.6, -0.5], [1.6, 1.6, 0.5])
    seen.append({"bounds": {"volume": [-1.6, 1.6, -1.6, 1.6, -0.5, 0.5]}})
    scene.render_particles(true_positions, rig=rig, region=region, path=tmp_path / "rig.png",
                           window_size=SIZE)
    overview, zoom = seen[-1]["views"]
    assert zoom["width"]["volume"] >= MIN_ZOOM_FRACTION
    assert overview["width"]["volume"] <= MAX_OVERVIEW_FRACTION  # why the second view exists
    # each legend lists what its view shows: the particles only where they are visible
    assert overview["legend"] == ["cameras", "volume"]
    assert zoom["legend"] == ["true (25)", "region", "cameras"]


def test_volume_with_rig_gets_the_same_second_view(tmp_path, rig, seen):
    vol = np.zeros((16, 16, 6))
    vol[8, 8, 3] = 1.0
    origin = np.array([-0.8, -0.8, -0.3])
    seen.append({"bounds": {"volume": [-0.8, 0.8, -0.8, 0.8, -0.3, 0.3]}})
    scene.render_volume(vol, origin=origin, voxel_size=0.1, rig=rig,
                        region=VoxelGrid(origin, 0.1, vol.shape), path=tmp_path / "v.png",
                        window_size=SIZE)
    overview, zoom = seen[-1]["views"]
    assert zoom["width"]["volume"] >= MIN_ZOOM_FRACTION
    assert overview["legend"] == ["cameras", "volume"]


@pytest.mark.parametrize("kind", ["particles", "particles+rig", "volume", "isosurface"])
def test_every_3d_scene_has_axes_titled_in_mm(tmp_path, rig, true_positions, seen, kind):
    seen.append({"bounds": {}})
    if kind.startswith("particles"):
        scene.render_particles(true_positions, rig=rig if "rig" in kind else None,
                               path=tmp_path / "p.png", window_size=SIZE)
    else:
        ix, iy, iz = np.meshgrid(np.arange(12), np.arange(10), np.arange(6), indexing="ij")
        vol = np.exp(-((ix - 6) ** 2 + (iy - 5) ** 2 + (iz - 3) ** 2) / 4.0)
        scene.render_volume(vol, origin=[0, 0, 0], voxel_size=0.1, mode=kind,
                            path=tmp_path / "v.png", window_size=SIZE)
    for view in seen[-1]["views"]:
        assert view["axis_titles"] == ("x (mm)", "y (mm)", "z (mm)")
