"""Zarr stores of recorded experiments: the volume store (filled frame by frame, resumable)
and the vector store (written whole).

The oracles are independent of the module: xarray and zarr read the stores
back; coordinates are the voxel-centre formula evaluated index by index;
the data must equal what was written bit for bit (float32 in, float32 out).
"""

from __future__ import annotations

import multiprocessing
import pickle
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from tomorecon.core.errors import TomoreconError
from tomorecon.io.volume_store import VolumeStore, read_vector_store, write_vector_store

FRAMES = (5, 6, 7)  # frame numbers need not start at 0
SHAPE = (6, 5, 4)
ORIGIN = (-1.5, 2.0, 0.25)
VOXEL = 0.2
DT = 0.01
RUN = {"method": "mart", "grid": {"shape": [6, 5, 4]}, "preprocessing": {"threshold": 3.0}}
# exact tolerance for coordinates computed two ways in float64: the same formula
# in a different order of operations differs by at most a few ulps of ~3 mm
COORD_RTOL = 1e-12


def args(**changes) -> dict:
    base = {"frames": FRAMES, "shape": SHAPE, "origin_mm": ORIGIN, "voxel_mm": VOXEL,
            "run": RUN, "dt": DT, "chunks": (4, 4, 4)}  # several chunks per frame
    return {**base, **changes}


def volume(seed: int, shape=SHAPE) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, 100.0, shape).astype(np.float32)


def hidden(path: Path) -> list[Path]:
    """Hidden work folders beside ``path`` (``.NAME.tmp-*`` and the like)."""
    return sorted(path.parent.glob(f".{path.name}.*"))


def strict_open(path: Path) -> xr.Dataset:
    """``xarray.open_zarr`` with every warning an error (no consolidation complaint)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return xr.open_zarr(path).load()


def test_xarray_reads_the_volume_store(tmp_path):
    path = tmp_path / "OUT.zarr"
    store = VolumeStore.create(path, **args())
    written = {5: volume(1), 7: volume(2)}
    for frame, vol in written.items():
        store.write_frame(frame, vol)
        store.mark_done(frame, {"seconds": 0.5})
    assert (path / ".tomorecon" / "frames" / "5.json").is_file()  # the markers are in the store

    ds = strict_open(path)
    assert dict(ds.sizes) == {"frame": 3, "x": 6, "y": 5, "z": 4}
    assert ds["intensity"].dims == ("frame", "x", "y", "z")
    assert ds["intensity"].dtype == np.float32
    np.testing.assert_array_equal(ds["frame"].values, FRAMES)
    for axis, o, n in zip("xyz", ORIGIN, SHAPE, strict=True):
        expected = [o + (i + 0.5) * VOXEL for i in range(n)]  # voxel centres, index by index
        np.testing.assert_allclose(ds[axis].values, expected, rtol=COORD_RTOL)
        assert ds[axis].attrs["units"] == "mm"
    np.testing.assert_allclose(ds["time"].values, [f * DT for f in FRAMES], rtol=COORD_RTOL)
    assert "time" in ds.coords and ds["time"].attrs["units"] == "s"
    assert ds["frame"].attrs["units"] == "1"
    assert ds["intensity"].attrs["units"] == "counts"
    assert ds["intensity"].attrs["long_name"] == "reconstructed intensity"
    np.testing.assert_array_equal(ds["intensity"].sel(frame=5).values, written[5])
    np.testing.assert_array_equal(ds["intensity"].sel(frame=7).values, written[7])
    assert np.isnan(ds["intensity"].sel(frame=6).values).all()  # not reconstructed yet
    np.testing.assert_array_equal(ds["done"].values, [True, False, True])
    meta = ds.attrs["tomorecon"]
    assert meta["kind"] == "volumes" and meta["run"] == RUN and meta["shape"] == list(SHAPE)
    assert meta["origin_mm"] == list(ORIGIN) and meta["voxel_size_mm"] == VOXEL

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        group = zarr.open_group(path, mode="r")
        assert {"intensity", "done", "frame", "x", "y", "z", "time"} <= set(group.keys())
        assert tuple(group["intensity"].metadata.dimension_names) == ("frame", "x", "y", "z")
        assert group["intensity"].chunks == (1, 4, 4, 4)
        np.testing.assert_array_equal(group["intensity"][2], written[7])


def test_done_frames_and_frame_info_round_trip(tmp_path):
    store = VolumeStore.create(tmp_path / "OUT.zarr", **args())
    assert store.done_frames() == set() and store.frame_info(6) is None
    info = {"seconds": {"solve": 1.25, "write": 0.5}, "status": "converged", "n_particles": 812}
    store.write_frame(6, volume(3))
    # NumPy scalars are written as numbers; NaN (a metric that does not apply) survives
    store.mark_done(6, {**info, "n_particles": np.int64(812), "residual": float("nan")})
    again = VolumeStore.open(tmp_path / "OUT.zarr")
    assert again.done_frames() == {6}
    record = again.frame_info(6)
    assert np.isnan(record.pop("residual")) and record == info and again.frame_info(5) is None
    with pytest.raises(TomoreconError, match="run must be JSON-ready"):
        VolumeStore.create(tmp_path / "bad.zarr", **args(run={"threshold": float("nan")}))
    with pytest.raises(TomoreconError, match="info must be JSON-ready"):
        store.mark_done(5, {"when": object()})
    assert not (tmp_path / "bad.zarr").exists() and store.done_frames() == {6}
    np.testing.assert_array_equal(again.read_frame(6), volume(3))
    assert again.read_frame(6).dtype == np.float32
    assert (again.frames, again.shape, again.voxel_mm, again.dt, again.run) == \
        (FRAMES, SHAPE, VOXEL, DT, RUN)
    np.testing.assert_array_equal(again.origin_mm, ORIGIN)
    for axis, values in again.coordinates().items():
        np.testing.assert_allclose(values, strict_open(again.path)[axis].values, rtol=COORD_RTOL)
    assert again.memory_per_frame() == 4 * 6 * 5 * 4
    with pytest.raises(TomoreconError, match=r"frame 5 .* is not done"):
        again.read_frame(5)
    with pytest.raises(TomoreconError, match="frame 9 is not in the store"):
        again.frame_info(9)
    with pytest.raises(TomoreconError, match="open for reading"):
        again.write_frame(5, volume(1))
    with pytest.raises(TomoreconError, match=r"volume: shape \(6, 5\) does not match"):
        store.write_frame(5, np.zeros((6, 5)))


def test_create_or_resume(tmp_path):
    path = tmp_path / "OUT.zarr"
    store, resumed = VolumeStore.create_or_resume(path, **args())
    assert not resumed
    store.write_frame(5, volume(1))
    store.mark_done(5, {"seconds": 1.0})

    # the same run (tuples where JSON has lists are the same run) resumes, frames kept
    same = {**RUN, "grid": {"shape": (6, 5, 4)}}
    store, resumed = VolumeStore.create_or_resume(path, **args(run=same))
    assert resumed and store.mode == "r+" and store.done_frames() == {5}
    np.testing.assert_array_equal(store.read_frame(5), volume(1))

    with pytest.raises(TomoreconError, match=r"-o/--out: .* holds another run: method is 'mart' "
                                              r"there, 'smart' here; give another -o/--out or "
                                              r"--overwrite"):
        VolumeStore.create_or_resume(path, **args(run={**RUN, "method": "smart"}))
    with pytest.raises(TomoreconError, match=r"another run: grid.shape is \[6, 5, 4\] there"):
        VolumeStore.create_or_resume(path, **args(run={**RUN, "grid": {"shape": [6, 5, 5]}}))
    with pytest.raises(TomoreconError, match=r"another run: preprocessing is .* not set here"):
        VolumeStore.create_or_resume(path, **args(run={"method": "mart",
                                                       "grid": RUN["grid"]}))
    # a subset or a superset of the frames is another run too
    for frames in ((5, 6), (5, 6, 7, 8)):
        with pytest.raises(TomoreconError, match="another run: frames is"):
            VolumeStore.create_or_resume(path, **args(frames=frames))
    with pytest.raises(TomoreconError, match=r"^argument -o/--out: .* give another -o/--out or"):
        VolumeStore.create_or_resume(path, **args(run={}), option="argument -o/--out")
    for key, value in (("voxel_mm", 0.25), ("origin_mm", (0, 0, 0)), ("dt", 0.02)):
        with pytest.raises(TomoreconError, match=f"another run: {key} is"):
            VolumeStore.create_or_resume(path, **args(**{key: value}))
    assert VolumeStore.open(path).done_frames() == {5}  # the refusals changed nothing

    # overwrite starts again: nothing done, the old data gone
    store, resumed = VolumeStore.create_or_resume(path, **args(run={**RUN, "method": "smart"},
                                                               overwrite=True))
    assert not resumed and store.done_frames() == set() and store.run["method"] == "smart"
    assert np.isnan(strict_open(path)["intensity"].values).all()
    assert hidden(path) == []


def test_paths_that_are_not_volume_stores_are_refused(tmp_path):
    foreign = tmp_path / "data"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    a_file = tmp_path / "file.zarr"
    a_file.write_text("not a store")
    vectors = write_vector_store(tmp_path / "V.zarr", pairs=[(0, 1)], x=[0.0], y=[0.0],
                                 z=[0.0], fields={"speed": np.ones((1, 1, 1, 1))},
                                 units={"speed": "mm/s"})
    for path, reason in ((foreign, "a folder that is not a tomorecon store"),
                         (a_file, "a file"),
                         (vectors, "a tomorecon vector store, not a volume store")):
        for make in (VolumeStore.create, VolumeStore.create_or_resume):
            with pytest.raises(TomoreconError, match=f"--out-dir: .* {reason}; name another "
                                                     f"store, or pass --overwrite"):
                make(path, **args(), option="--out-dir")
        with pytest.raises(TomoreconError, match=f"path: '{path}' is "):
            VolumeStore.open(path)
    assert (foreign / "notes.txt").read_text() == "mine" and a_file.read_text() == "not a store"

    store = VolumeStore.create(tmp_path / "OUT.zarr", **args())
    with pytest.raises(TomoreconError, match="holds a tomorecon volume store already"):
        VolumeStore.create(store.path, **args())
    with pytest.raises(TomoreconError, match="does not exist"):
        VolumeStore.open(tmp_path / "missing.zarr")
    with pytest.raises(TomoreconError, match="is the current folder"):
        VolumeStore.create(".", **args(), overwrite=True)

    # an empty folder is taken; overwrite replaces someone's folder whole
    (tmp_path / "empty").mkdir()
    assert VolumeStore.create(tmp_path / "empty", **args()).done_frames() == set()
    VolumeStore.create(foreign, **args(), overwrite=True)
    assert not (foreign / "notes.txt").exists() and VolumeStore.open(foreign).frames == FRAMES


def test_a_failed_creation_leaves_nothing(tmp_path, monkeypatch):
    def fail(*_, **__):
        raise RuntimeError("disk full")

    monkeypatch.setattr(zarr, "consolidate_metadata", fail)  # the skeleton's last step
    path = tmp_path / "new" / "OUT.zarr"
    with pytest.raises(RuntimeError, match="disk full"):
        VolumeStore.create(path, **args())
    assert not path.exists() and not (tmp_path / "new").exists()  # parents made for nothing
    assert list(tmp_path.iterdir()) == []

    monkeypatch.undo()
    old = VolumeStore.create(tmp_path / "OUT.zarr", **args())
    old.write_frame(5, volume(1))
    old.mark_done(5, {})
    monkeypatch.setattr(zarr, "consolidate_metadata", fail)
    with pytest.raises(RuntimeError, match="disk full"):
        VolumeStore.create(old.path, **args(run={"method": "smart"}), overwrite=True)
    assert hidden(old.path) == []
    monkeypatch.undo()
    np.testing.assert_array_equal(VolumeStore.open(old.path).read_frame(5), volume(1))


def test_a_frame_written_but_not_marked_is_not_done(tmp_path):
    store = VolumeStore.create(tmp_path / "OUT.zarr", **args())
    store.write_frame(7, volume(4))  # the worker died before mark_done
    again, resumed = VolumeStore.create_or_resume(store.path, **args())
    assert resumed and again.done_frames() == set() and again.frame_info(7) is None
    with pytest.raises(TomoreconError, match="not done"):
        again.read_frame(7)
    assert not strict_open(store.path)["done"].values.any()
    again.write_frame(7, volume(5))  # the resume writes it again
    again.mark_done(7, {"attempt": 2})
    np.testing.assert_array_equal(again.read_frame(7), volume(5))

    # rewriting a done frame unmarks it until it is marked again
    again.write_frame(7, volume(6))
    assert again.done_frames() == set()
    assert not strict_open(store.path)["done"].values.any()


def chunk_bytes(path: Path) -> dict[str, bytes]:
    folder = path / "intensity"
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_pickled_store_writes_from_other_processes(tmp_path):
    store = VolumeStore.create(tmp_path / "OUT.zarr", **args())
    copy = pickle.loads(pickle.dumps(store))
    assert (copy.path, copy.frames, copy.shape, copy.run, copy.dt, copy.mode) == \
        (store.path, store.frames, store.shape, store.run, store.dt, store.mode)
    np.testing.assert_array_equal(copy.origin_mm, store.origin_mm)

    # bound methods pickle the store: each worker opens the zarr arrays by path itself
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=context) as pool:
        writes = [pool.submit(store.write_frame, f, volume(f)) for f in (5, 7)]
        for w in writes:
            w.result()
        marks = [pool.submit(store.mark_done, f, {"pid": "worker"}) for f in (5, 7)]
        for m in marks:
            m.result()
    assert store.done_frames() == {5, 7}
    ds = strict_open(store.path)
    for f in (5, 7):
        np.testing.assert_array_equal(ds["intensity"].sel(frame=f).values, volume(f))
    first = chunk_bytes(store.path)

    # the same volume written again (here, by this process) gives the same bytes
    for f in (5, 7):
        store.write_frame(f, volume(f))
    assert chunk_bytes(store.path) == first


def test_sparse_volumes_compress(tmp_path):
    shape = (64, 64, 32)
    rng = np.random.default_rng(7)
    sparse = np.zeros(shape, np.float32)
    lit = rng.choice(sparse.size, sparse.size // 100, replace=False)  # 1% of voxels lit
    sparse.flat[lit] = rng.uniform(1.0, 4095.0, lit.size)
    store = VolumeStore.create(tmp_path / "OUT.zarr", **args(frames=(0,), shape=shape,
                                                             chunks=None))
    store.write_frame(0, sparse)
    on_disk = sum(len(b) for name, b in chunk_bytes(store.path).items() if name != "zarr.json")
    ratio = sparse.nbytes / on_disk
    assert ratio > 3, f"compression ratio {ratio:.1f}"
    store.mark_done(0, {"ratio": ratio})
    np.testing.assert_array_equal(store.read_frame(0), sparse)  # lossless


# --- the vector store -----------------------------------------------------------------------


def vector_fields(n_pairs=2, grid=(3, 4, 2)):
    rng = np.random.default_rng(11)
    return {
        "velocity": rng.normal(size=(n_pairs, *grid, 3)),
        "vorticity": rng.normal(size=(n_pairs, *grid, 3)).astype(np.float32),
        "q_criterion": rng.normal(size=(n_pairs, *grid)),
        "replaced": rng.random((n_pairs, *grid)) < 0.2,
    }


UNITS = {"velocity": "mm/s", "vorticity": "1/s", "q_criterion": "1/s^2"}
AXES = {"x": [0.5, 1.5, 2.5], "y": [-1.0, 0.0, 1.0, 2.0], "z": [3.0, 4.0]}


def test_vector_store_round_trip(tmp_path):
    path = tmp_path / "VECTORS.zarr"
    fields = vector_fields()
    attrs = {"piv": {"window": [16, 16, 16], "overlap": 0.5}}
    assert write_vector_store(path, pairs=[(10, 11), (11, 12)], **AXES, fields=fields,
                              units=UNITS, attrs=attrs,
                              components={"velocity": ("u", "v", "w")}) == path

    ds = strict_open(path)
    assert dict(ds.sizes) == {"pair": 2, "x": 3, "y": 4, "z": 2}
    assert set(ds.data_vars) == {"u", "v", "w", "vorticity_x", "vorticity_y", "vorticity_z",
                                 "q_criterion", "replaced"}
    for k, name in enumerate("uvw"):
        assert ds[name].dims == ("pair", "x", "y", "z") and ds[name].attrs["units"] == "mm/s"
        np.testing.assert_array_equal(ds[name].values, fields["velocity"][..., k])
    for k, axis in enumerate("xyz"):
        np.testing.assert_array_equal(ds[f"vorticity_{axis}"].values,
                                      fields["vorticity"][..., k])
        assert ds[f"vorticity_{axis}"].dtype == np.float32
        np.testing.assert_array_equal(ds[axis].values, AXES[axis])
        assert ds[axis].attrs["units"] == "mm"
    assert ds["q_criterion"].attrs["units"] == "1/s^2" and ds["replaced"].dtype == bool
    np.testing.assert_array_equal(ds["frame_a"].values, [10, 11])
    np.testing.assert_array_equal(ds["frame_b"].values, [11, 12])
    assert {"frame_a", "frame_b"} <= set(ds.coords)

    back = read_vector_store(path)
    np.testing.assert_array_equal(back["pairs"], [[10, 11], [11, 12]])
    for name, data in fields.items():
        np.testing.assert_array_equal(back[name], data)
        assert back[name].dtype == data.dtype
    assert back["units"] == {**UNITS, "replaced": None} and back["attrs"] == attrs

    # an earlier vector store is replaced whole; someone's folder is not
    write_vector_store(path, pairs=[(0, 1)], **AXES, fields={"speed": np.ones((1, 3, 4, 2))},
                       units={"speed": "mm/s"})
    assert set(strict_open(path).data_vars) == {"speed"} and hidden(path) == []
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "a.txt").write_text("keep")
    with pytest.raises(TomoreconError, match=r"-o/--out: .* not a tomorecon store"):
        write_vector_store(foreign, pairs=[(0, 1)], **AXES,
                           fields={"speed": np.ones((1, 3, 4, 2))}, units={"speed": "mm/s"})
    assert (foreign / "a.txt").read_text() == "keep"
    with pytest.raises(TomoreconError, match=r"path: .* is not a tomorecon vector store"):
        read_vector_store(foreign)


def test_vector_store_refuses_bad_fields(tmp_path):
    path = tmp_path / "V.zarr"
    good = {"pairs": [(0, 1)], **AXES}
    field = np.zeros((1, 3, 4, 2))
    cases = [
        ({"speed": field}, {}, None, "units: no units for the field 'speed'"),
        ({"speed": field}, {"speed": "mm/s", "u": "mm/s"}, None, "units: 'u' is not one"),
        ({"speed": np.zeros((1, 3, 4))}, {"speed": "mm/s"}, None, r"has shape \(1, 3, 4\)"),
        ({"velocity": np.zeros((1, 3, 4, 2, 3)), "u": field},
         {"velocity": "mm/s", "u": "mm/s"}, {"velocity": ("u", "v", "w")}, "'u' is used twice"),
        ({"x": field}, {"x": "mm"}, None, "'x' is a name the store uses itself"),
    ]
    for fields, units, components, message in cases:
        with pytest.raises(TomoreconError, match=message):
            write_vector_store(path, **good, fields=fields, units=units, components=components)
        assert not path.exists() and hidden(path) == []
