"""Pictures of a PIV field: the vector slice (matplotlib) and the Q iso-surface (PyVista).

The slice is checked on the Figure before it is saved (which plane, how many arrows,
their components, the labels), then as a PNG; the iso-surface by what the PNG shows:
its size, that it is not blank, and that the surface's colour is there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tomorecon.core.errors import TomoreconError
from tomorecon.piv import derived_fields
from tomorecon.synthesis.flows import LambOseen
from tomorecon.viz.piv_figures import MAX_ARROWS, plot_vector_slice, vector_slice_figure
from tomorecon.viz.scene import BACKGROUND, q_isosurface_png

SIZE = (240, 180)  # small windows keep each render well under a second on llvmpipe


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB")).astype(np.int32)


@pytest.fixture(scope="module")
def vortex():
    """A Lamb-Oseen vortex along z, plus a uniform w = 1 mm/s, on a 13 x 11 x 5 grid."""
    x = np.linspace(-2.0, 2.0, 13)
    y = np.linspace(-1.5, 1.5, 11)
    z = np.linspace(-1.0, 1.0, 5)
    X = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1)
    u = LambOseen(50.0, 0.8).velocity(X.reshape(-1, 3)).reshape(X.shape)
    u[..., 2] += 1.0
    d = derived_fields(u, (x[1] - x[0], y[1] - y[0], z[1] - z[0]))
    return x, y, z, u, d


def quiver_of(fig):
    from matplotlib.quiver import Quiver

    (ax,) = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    (arrows,) = [c for c in ax.collections if isinstance(c, Quiver)]
    return ax, arrows


# --- vector slice --------------------------------------------------------------------------


def test_slice_normal_to_z_shows_every_in_plane_vector_of_the_middle_plane(vortex):
    x, y, z, u, d = vortex
    fig = plot_vector_slice(x, y, z, u, d.vorticity)
    ax, arrows = quiver_of(fig)
    assert arrows.N == x.size * y.size  # every vector of the plane: 13 x 11 < MAX_ARROWS
    # the arrows are the (u, v) components of plane z index 2 (the middle), at (x, y)
    assert not np.any(arrows.Umask)
    np.testing.assert_array_equal(np.asarray(arrows.U).reshape(13, 11), u[:, :, 2, 0])
    np.testing.assert_array_equal(np.asarray(arrows.V).reshape(13, 11), u[:, :, 2, 1])
    np.testing.assert_array_equal(arrows.X.reshape(13, 11),
                                  np.broadcast_to(x[:, None], (13, 11)))
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"
    assert ax.get_aspect() == 1.0
    assert ax.get_title(loc="left") == "plane z = 0 mm"
    assert ax.get_xlim() == (x[0], x[-1]) and ax.get_ylim() == (y[0], y[-1])
    colorbar = [a for a in fig.axes if a is not ax]
    assert colorbar and colorbar[0].get_ylabel() == "omega_z (1/s)"
    from matplotlib.quiver import QuiverKey

    (key,) = [a for a in ax.get_children() if isinstance(a, QuiverKey)]
    # a round speed (1, 2 or 5 x 10^n) no faster than the fastest in-plane arrow
    fastest = np.hypot(u[:, :, 2, 0], u[:, :, 2, 1]).max()
    assert key.U <= fastest < 2.5 * key.U and key.text.get_text() == f"{key.U:g} mm/s"


def test_slice_normal_to_x_uses_y_z_and_the_x_vorticity(vortex):
    x, y, z, u, d = vortex
    fig = plot_vector_slice(x, y, z, u, d.vorticity, axis="x", index=3, title="cut")
    ax, arrows = quiver_of(fig)
    assert arrows.N == y.size * z.size
    np.testing.assert_array_equal(np.asarray(arrows.U).reshape(11, 5), u[3, :, :, 1])
    np.testing.assert_array_equal(np.asarray(arrows.V).reshape(11, 5), u[3, :, :, 2])
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("y (mm)", "z (mm)")
    assert ax.get_title(loc="left") == "cut"
    colorbar = [a for a in fig.axes if a is not ax]
    assert colorbar[0].get_ylabel() == "omega_x (1/s)"


def test_large_planes_show_at_most_max_arrows_per_side():
    n = 2 * MAX_ARROWS + 3  # every third vector: ceil(67 / 32) = 3 -> 23 per side
    c = np.arange(n, dtype=float)
    u = np.zeros((n, n, 2, 3))
    u[..., 0] = 1.0
    fig = plot_vector_slice(c, c, [0.0, 1.0], u, np.zeros_like(u))
    _, arrows = quiver_of(fig)
    per_side = len(range(0, n, 3))
    assert per_side <= MAX_ARROWS and arrows.N == per_side**2


def test_missing_vectors_get_no_arrow(vortex):
    x, y, z, u, d = vortex
    u = u.copy()
    u[4, 5, 2] = np.nan
    fig = plot_vector_slice(x, y, z, u, d.vorticity)
    _, arrows = quiver_of(fig)
    masked = np.broadcast_to(arrows.Umask, (13 * 11,)).reshape(13, 11)  # quiver's own mask
    assert masked[4, 5] and masked.sum() == 1


def test_vector_slice_png_is_written_atomically(vortex, tmp_path):
    x, y, z, u, d = vortex
    out = vector_slice_figure(x, y, z, u, d.vorticity, tmp_path / "slice.png", dpi=50)
    assert out == tmp_path / "slice.png"
    img = read_png(out)
    # figsize 6.4 x 5.2 in at 50 dpi
    assert img.shape == (260, 320, 3)
    assert img.std() > 5.0
    assert [p.name for p in tmp_path.iterdir()] == ["slice.png"]  # no temporary left


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"axis": "w"}, "axis"),
    ({"index": 5}, "index"),
    ({"index": -1}, "index"),
    ({"title": 3}, "title"),
])
def test_bad_slice_options_are_refused_by_name(vortex, kwargs, match):
    x, y, z, u, d = vortex
    with pytest.raises(TomoreconError, match=match):
        plot_vector_slice(x, y, z, u, d.vorticity, **kwargs)


def test_bad_slice_arrays_are_refused_by_name(vortex):
    x, y, z, u, d = vortex
    with pytest.raises(TomoreconError, match="velocity"):
        plot_vector_slice(x, y, z, u[:-1], d.vorticity)
    with pytest.raises(TomoreconError, match="vorticity"):
        plot_vector_slice(x, y, z, u, d.vorticity[..., :2])
    with pytest.raises(TomoreconError, match="y"):
        plot_vector_slice(x, y[::-1], z, u, d.vorticity)


# --- Q iso-surface -------------------------------------------------------------------------


def not_background(img: np.ndarray) -> np.ndarray:
    assert BACKGROUND == "white"
    return img.min(axis=-1) < 240


def blue(img: np.ndarray) -> np.ndarray:
    """The tab10 blue of an uncoloured surface (#1f77b4), shaded: blue well above red."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return (b > r + 40) & (b > g)


def test_q_isosurface_png_shows_the_core(vortex, tmp_path):
    x, y, z, _, d = vortex
    out = q_isosurface_png(x, y, z, d.q, tmp_path / "q.png", window_size=SIZE)
    assert out == tmp_path / "q.png"
    img = read_png(out)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    assert np.mean(not_background(img)) > 0.01 and img.std() > 5.0
    assert np.mean(blue(img)) > 0.005  # the surface itself, not only the outline and text
    assert [p.name for p in tmp_path.iterdir()] == ["q.png"]  # no temporary left


def test_q_isosurface_coloured_by_speed_uses_the_colormap(vortex, tmp_path):
    x, y, z, u, d = vortex
    out = q_isosurface_png(x, y, z, d.q, tmp_path / "q.png", velocity=u,
                           level=0.5 * float(np.nanmax(d.q)), window_size=SIZE)
    img = read_png(out)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    # viridis runs from dark purple to yellow: some of both show (the bar at least)
    assert np.any((b > g + 30) & (r > g) & (r < 120))
    assert np.any((r > 180) & (g > 180) & (b < 100))


def test_no_positive_q_is_refused(vortex, tmp_path):
    x, y, z, _, _ = vortex
    with pytest.raises(TomoreconError, match="no positive value: no vortex core to draw"):
        q_isosurface_png(x, y, z, -np.ones((13, 11, 5)), tmp_path / "q.png", window_size=SIZE)
    assert not (tmp_path / "q.png").exists()


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"level": 0.0}, "level"),
    ({"level": 1e9}, "level"),
    ({"velocity": np.zeros((13, 11, 5, 2))}, "velocity"),
    ({"window_size": (0, 10)}, "window_size"),
    ({"path": "q.jpg"}, "path"),
])
def test_bad_isosurface_options_are_refused_by_name(vortex, tmp_path, kwargs, match):
    x, y, z, _, d = vortex
    args = {"path": tmp_path / "q.png", "window_size": SIZE}
    args.update(kwargs)
    path = args.pop("path")
    with pytest.raises(TomoreconError, match=match):
        q_isosurface_png(x, y, z, d.q, path, **args)


def test_bad_isosurface_grid_is_refused_by_name(vortex, tmp_path):
    x, y, z, _, d = vortex
    with pytest.raises(TomoreconError, match="z"):
        q_isosurface_png(x, y, z[:1], d.q[:, :, :1], tmp_path / "q.png")
    with pytest.raises(TomoreconError, match="q must have shape"):
        q_isosurface_png(x, y, z, d.q[:-1], tmp_path / "q.png")
