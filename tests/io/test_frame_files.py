"""Recorded image series (``ImageSeries``): discovery, reading, rig matching, errors.

Oracle: the arrays the tests write themselves with tifffile and OpenCV; a read
must give them back exactly (as float32, which holds every 16-bit count).
"""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import tifffile

from tomorecon.camera.pinhole import PinholeCamera
from tomorecon.camera.rig import CameraRig
from tomorecon.core.errors import TomoreconError
from tomorecon.core.protocols import FrameSource
from tomorecon.io import frame_files
from tomorecon.io.frame_files import ImageSeries, natural_key

H, W = 9, 12  # image shape (height, width): not square, so a transposition shows


def _images(rng, n_cams, n_frames, high, dtype):
    return [[rng.integers(0, high, (H, W)).astype(dtype) for _ in range(n_frames)]
            for _ in range(n_cams)]


def _write(path, img, **kw):
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".png":
        assert cv2.imwrite(str(path), img)
    else:
        tifffile.imwrite(path, img, photometric="minisblack", metadata=None, **kw)


def _series(tmp_path, cams=("1", "2"), frames=(0, 1, 2), high=65536, dtype=np.uint16,
            suffix=".tif", seed=0, **kw):
    """Write cams x frames images under run/cam{camera}/B{frame:05d}; return pattern, arrays."""
    imgs = _images(np.random.default_rng(seed), len(cams), len(frames), high, dtype)
    for c, cam in enumerate(cams):
        for i, f in enumerate(frames):
            _write(tmp_path / "run" / f"cam{cam}" / f"B{f:05d}{suffix}", imgs[c][i], **kw)
    return str(tmp_path / "run" / f"cam{{camera}}/B{{frame:05d}}{suffix}"), imgs


def _rig(names, shape=(H, W)):
    cams = [PinholeCamera(name=n, rvec=(0.0, 0.0, 0.0), tvec=(0.0, 0.0, 500.0),
                          focal_px=(5000.0, 5000.0),
                          principal_point=((shape[1] - 1) / 2, (shape[0] - 1) / 2),
                          image_size=(shape[1], shape[0])) for n in names]
    return CameraRig(tuple(cams))


@pytest.mark.parametrize("suffix, high, dtype, depth, kw", [
    (".tif", 256, np.uint8, 8, {}),
    (".tif", 65536, np.uint16, 16, {}),
    # 12 bits in 16-bit samples, as cameras write them, with the MaxSampleValue tag set
    (".tiff", 4096, np.uint16, 12, {"extratags": [(281, "H", 1, 4095, True)]}),
    (".png", 256, np.uint8, 8, {}),
    (".png", 65536, np.uint16, 16, {}),
])
def test_reads_every_format_exactly(tmp_path, suffix, high, dtype, depth, kw):
    pattern, imgs = _series(tmp_path, high=high, dtype=dtype, suffix=suffix, **kw)
    s = ImageSeries(pattern)
    assert isinstance(s, FrameSource)
    assert s.camera_names == ("1", "2") and s.frames == (0, 1, 2) and len(s) == 3
    assert s.image_shapes == ((H, W), (H, W)) and s.bit_depth == depth
    for i, f in enumerate(s.frames):
        got = s.read(f)
        assert len(got) == 2
        for c in range(2):
            assert got[c].dtype == np.float32
            np.testing.assert_array_equal(got[c], imgs[c][i].astype(np.float32))
    d = s.describe()
    assert d == {"kind": "images", "pattern": pattern, "cameras": {"1": "1", "2": "2"},
                 "match": None, "frames": [0, 2, 3], "bit_depth": depth,
                 "format": "png" if suffix == ".png" else "tiff"}
    assert len(repr(s).splitlines()) == 1 and "ImageSeries(" in repr(s)


def test_float_tiff_is_16_bit_and_read_as_float32(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.random((H, W)).astype(np.float32)
    _write(tmp_path / "a" / "f0.tif", img)
    s = ImageSeries(str(tmp_path / "{camera}" / "f{frame}.tif"))
    assert s.bit_depth == 16
    np.testing.assert_array_equal(s.read(0)[0], img)


def _pack12(img):
    """TIFF's packed 12-bit samples (MSB first, two samples in three bytes)."""
    v = img.reshape(-1, 2).astype(np.uint32)
    return np.stack([v[:, 0] >> 4, ((v[:, 0] & 15) << 4) | (v[:, 1] >> 8), v[:, 1] & 255],
                    axis=1).astype(np.uint8).tobytes()


def test_bits_per_sample_12_tag_gives_12_bit(tmp_path):
    # tifffile cannot write packed 12-bit samples here, so write 16-bit and repack by hand
    img = np.random.default_rng(2).integers(0, 4096, (H, W)).astype(np.uint16)
    path = tmp_path / "c" / "x0.tif"
    _write(path, img)
    packed = _pack12(img)
    with tifffile.TiffFile(path, mode="r+b") as tif:
        page = tif.pages[0]
        offset = page.dataoffsets[0]
        page.tags["BitsPerSample"].overwrite(12)
        page.tags["StripByteCounts"].overwrite(len(packed))
        tif.filehandle.seek(offset)
        tif.filehandle.write(packed)
    s = ImageSeries(str(tmp_path / "{camera}" / "x{frame}.tif"))
    assert s.bit_depth == 12  # from the header alone
    try:
        import imagecodecs  # noqa: F401  (tifffile unpacks 12-bit samples only with it)
    except ImportError:
        with pytest.raises(TomoreconError, match=r"x0\.tif.*imagecodecs"):
            s.read(0)
    else:
        np.testing.assert_array_equal(s.read(0)[0], img.astype(np.float32))


def test_multipage_tiff_one_file_per_camera(tmp_path):
    rng = np.random.default_rng(3)
    stacks = [rng.integers(0, 65536, (4, H, W)).astype(np.uint16) for _ in range(2)]
    for cam, stack in zip(("a", "b"), stacks, strict=True):
        tifffile.imwrite(tmp_path / f"cam_{cam}.tif", stack, photometric="minisblack")
    s = ImageSeries(str(tmp_path / "cam_{camera}.tif"))
    assert s.frames == (0, 1, 2, 3) and s.describe()["format"] == "multipage-tiff"
    for f in (3, 0, 2):  # any order
        for c in range(2):
            np.testing.assert_array_equal(s.read(f)[c], stacks[c][f].astype(np.float32))
    sub = ImageSeries(str(tmp_path / "cam_{camera}.tif"), frames=[2, 1])
    assert sub.frames == (1, 2)
    np.testing.assert_array_equal(sub.read(2)[1], stacks[1][2].astype(np.float32))
    # a camera with fewer pages lacks frames
    tifffile.imwrite(tmp_path / "cam_b.tif", stacks[1][:2], photometric="minisblack")
    with pytest.raises(TomoreconError, match=r"camera 'b' lacks 2 of the 4 frames: 2 \(page 2"):
        ImageSeries(str(tmp_path / "cam_{camera}.tif"))


def test_natural_camera_order_and_selection(tmp_path):
    pattern, imgs = _series(tmp_path, cams=("10", "2", "1"), frames=(4, 7))
    s = ImageSeries(pattern)
    assert s.camera_names == ("1", "2", "10") and s.frames == (4, 7)
    np.testing.assert_array_equal(s.read(7)[2], imgs[0][1].astype(np.float32))  # camera "10"
    assert sorted(["cam10", "cam2", "Cam1"], key=natural_key) == ["Cam1", "cam2", "cam10"]
    picked = ImageSeries(pattern, cameras=["10", "1"], frames=[7])
    assert picked.camera_names == ("10", "1") and picked.frames == (7,)
    np.testing.assert_array_equal(picked.read(7)[1], imgs[2][1].astype(np.float32))
    with pytest.raises(TomoreconError, match=r"cameras: '3' not found.*'1', '2', '10'"):
        ImageSeries(pattern, cameras=["3"])
    with pytest.raises(TomoreconError, match=r"frames: 5 not in the series"):
        ImageSeries(pattern, frames=[4, 5])


def test_frame_width_other_than_the_pattern_still_found(tmp_path):
    img = np.arange(H * W, dtype=np.uint16).reshape(H, W)
    _write(tmp_path / "c1" / "B7.tif", img)
    s = ImageSeries(str(tmp_path / "c{camera}" / "B{frame:05d}.tif"))
    assert s.frames == (7,)
    # two files for one frame: the one the pattern spells exactly
    _write(tmp_path / "c1" / "B00007.tif", img + 1)
    s = ImageSeries(str(tmp_path / "c{camera}" / "B{frame:05d}.tif"))
    np.testing.assert_array_equal(s.read(7)[0], (img + 1).astype(np.float32))
    with pytest.raises(TomoreconError, match=r"frame 7 of camera '1' is in more than one"):
        ImageSeries(str(tmp_path / "c{camera}" / "B{frame:03d}.tif"))


def test_match_rig_by_name_suffix_and_order(tmp_path):
    pattern, imgs = _series(tmp_path, cams=("1", "2", "3"), frames=(0,))
    s = ImageSeries(pattern)
    # by name: the texts are the rig's names, in another order
    m = s.match_rig(_rig(["3", "1", "2"]))
    assert m.camera_names == ("3", "1", "2") and m.describe()["match"] == "name"
    np.testing.assert_array_equal(m.read(0)[0], imgs[2][0].astype(np.float32))
    # by suffix after a common prefix
    m = s.match_rig(_rig(["cam2", "cam3", "cam1"]))
    assert m.describe()["cameras"] == {"cam2": "2", "cam3": "3", "cam1": "1"}
    assert m.describe()["match"] == "suffix"
    got = m.read(0)
    for c, src in enumerate((1, 2, 0)):
        np.testing.assert_array_equal(got[c], imgs[src][0].astype(np.float32))
    # by natural order, recorded
    m = s.match_rig(_rig(["left", "right", "top"]))
    assert m.describe()["cameras"] == {"left": "1", "right": "2", "top": "3"}
    assert m.describe()["match"] == "order"
    assert s.camera_names == ("1", "2", "3")  # the original is unchanged
    # a matched series pickles and matches again
    again = pickle.loads(pickle.dumps(m)).match_rig(_rig(["cam3", "cam1", "cam2"]))
    np.testing.assert_array_equal(again.read(0)[0], imgs[2][0].astype(np.float32))


def test_match_rig_errors(tmp_path):
    pattern, _ = _series(tmp_path, cams=("1", "2"), frames=(0,))
    s = ImageSeries(pattern)
    with pytest.raises(TomoreconError, match=r"rig: has 3 cameras.*hold 2"):
        s.match_rig(_rig(["a", "b", "c"]))
    with pytest.raises(TomoreconError,
                       match=r"camera 'cam2' \(images '2'\) records 13 x 9 px, its images are "
                             r"12 x 9 px"):
        s.match_rig(CameraRig((*_rig(["cam1"]), *_rig(["cam2"], shape=(H, W + 1)))))
    with pytest.raises(TypeError):
        s.match_rig(["cam1", "cam2"])


def test_missing_frames_named_with_count(tmp_path):
    pattern, _ = _series(tmp_path, cams=("1", "2"), frames=tuple(range(8)))
    for f in (1, 2, 3, 5, 6, 7):
        (tmp_path / "run" / "cam2" / f"B{f:05d}.tif").unlink()
    with pytest.raises(TomoreconError) as info:
        ImageSeries(pattern)
    msg = str(info.value)
    assert "camera '2' lacks 6 of the 8 frames" in msg and "and 2 more" in msg
    assert "1 (" in msg and "B00001.tif" in msg and "camera '1'" not in msg


def test_bad_input_errors(tmp_path):
    with pytest.raises(TomoreconError, match=r"pattern: no file matches"):
        ImageSeries(str(tmp_path / "{camera}" / "{frame}.tif"))
    with pytest.raises(TomoreconError, match=r"needs a \{camera\} field"):
        ImageSeries(str(tmp_path / "x{frame}.tif"))
    with pytest.raises(TomoreconError, match=r"only \{camera\} and \{frame\}.*\{view\}"):
        ImageSeries(str(tmp_path / "{camera}{view}.tif"))
    with pytest.raises(TomoreconError, match=r"must end in one of \.tif"):
        ImageSeries(str(tmp_path / "{camera}{frame}.jpg"))
    with pytest.raises(TomoreconError, match=r"only a TIFF"):
        ImageSeries(str(tmp_path / "{camera}.png"))
    # colour images, TIFF and PNG, named
    (tmp_path / "rgb" / "c1").mkdir(parents=True)
    tifffile.imwrite(tmp_path / "rgb" / "c1" / "0.tif", np.zeros((H, W, 3), np.uint8),
                     photometric="rgb")
    with pytest.raises(TomoreconError, match=r"0\.tif' is not one grey image"):
        ImageSeries(str(tmp_path / "rgb" / "c{camera}" / "{frame}.tif"))
    assert cv2.imwrite(str(tmp_path / "rgb" / "c1" / "0.png"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(TomoreconError, match=r"0\.png' is not a grey image"):
        ImageSeries(str(tmp_path / "rgb" / "c{camera}" / "{frame}.png"))
    # a double-frame TIFF where one image per file is expected
    (tmp_path / "dbl" / "c1").mkdir(parents=True)
    tifffile.imwrite(tmp_path / "dbl" / "c1" / "0.tif", np.zeros((2, H, W), np.uint16),
                     photometric="minisblack")
    with pytest.raises(TomoreconError, match=r"c1/0\.tif' holds 2 images"):
        ImageSeries(str(tmp_path / "dbl" / "c{camera}" / "{frame}.tif"))


def test_read_errors_name_the_frame_and_file(tmp_path):
    pattern, _ = _series(tmp_path, frames=(0, 1, 2))
    s = ImageSeries(pattern)
    with pytest.raises(TomoreconError, match=r"frame: 3 is not in the series"):
        s.read(3)
    # a frame whose size changed after construction
    bad = tmp_path / "run" / "cam2" / "B00001.tif"
    _write(bad, np.zeros((H + 1, W), np.uint16))
    with pytest.raises(TomoreconError, match=r"B00001\.tif' \(frame 1\).*\(10, 12\).*\(9, 12\)"):
        s.read(1)
    # truncated TIFF and PNG
    data = (tmp_path / "run" / "cam1" / "B00002.tif").read_bytes()
    (tmp_path / "run" / "cam1" / "B00002.tif").write_bytes(data[:len(data) // 2])
    with pytest.raises(TomoreconError, match=r"cam1/B00002\.tif'.*truncated or corrupt"):
        s.read(2)
    png_pattern, _ = _series(tmp_path / "p", suffix=".png", dtype=np.uint8, high=256)
    p = ImageSeries(png_pattern)
    png = tmp_path / "p" / "run" / "cam2" / "B00000.png"
    png.write_bytes(png.read_bytes()[:40])
    with pytest.raises(TomoreconError, match=r"cam2/B00000\.png'.*truncated or corrupt"):
        p.read(0)


def test_lazy_construction_and_reads(tmp_path, monkeypatch):
    pattern, imgs = _series(tmp_path, cams=("1", "2", "3"), frames=(0, 1, 2, 3))
    calls = []
    real = frame_files._read_pixels

    def counting(path, fmt, page):
        calls.append(path)
        return real(path, fmt, page)

    monkeypatch.setattr(frame_files, "_read_pixels", counting)
    s = ImageSeries(pattern)
    assert calls == []  # headers only
    # the pixel data of a frame not read may even vanish
    for cam in ("1", "2", "3"):
        (tmp_path / "run" / f"cam{cam}" / "B00003.tif").write_bytes(b"")
    got = s.read(2)
    assert len(calls) == 3 and all(c.endswith("B00002.tif") for c in calls)
    np.testing.assert_array_equal(got[1], imgs[1][2].astype(np.float32))


def test_pickle_round_trip(tmp_path):
    pattern, imgs = _series(tmp_path)
    s = ImageSeries(pattern).match_rig(_rig(["cam1", "cam2"]))
    t = pickle.loads(pickle.dumps(s))
    assert t.describe() == s.describe() and t.frames == s.frames
    for a, b in zip(s.read(1), t.read(1), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(t.read(1)[1], imgs[1][1].astype(np.float32))
