"""Recorded camera images of a series of frames, read frame by frame from files.

:class:`ImageSeries` is the :class:`~tomorecon.core.protocols.FrameSource` of
an experiment on disk. It is described by one path pattern with a
``{camera}`` and a ``{frame}`` field (format specs allowed)::

    run/cam{camera}/B{frame:05d}.tif      # one file per camera and frame
    run/cam{camera}.tif                   # one multi-page TIFF per camera, page i = frame i

``{camera}`` matches any text without a path separator, ``{frame}`` a run of
decimal digits (of any width, so ``{frame:05d}`` also finds ``B7.tif``; where
two files give one frame, the one the pattern formats exactly wins). The
cameras are the texts that fill ``{camera}`` in the files that exist, sorted
naturally (``2`` before ``10``); every camera must hold the same frames.

Constructing a series costs a directory listing and one header per camera
(the first frame's, for its shape and bit depth); pixels are read only by
:meth:`ImageSeries.read`, one file per camera. The series holds paths, never
open files, so it pickles cheaply for a Dask worker.

Formats: grey TIFF (``.tif``, ``.tiff``, through tifffile) of 8 bits, 16 bits,
12 bits in 16-bit samples, or floats; grey PNG (``.png``, through OpenCV) of 8
or 16 bits. A colour image is refused, naming the file.

:func:`path_pattern` is the one parser of such patterns
(:func:`tomorecon.io.target_files.read_target_images` uses it too).
"""

from __future__ import annotations

import copy
import os
import re
import string
import struct
from collections.abc import Mapping, Sequence
from glob import escape as glob_escape
from glob import glob
from pathlib import Path
from typing import Literal

import numpy as np

from tomorecon.camera.rig import CameraRig
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError

__all__ = ["FRAME_SUFFIXES", "ImageSeries", "natural_key", "path_pattern"]

#: File suffixes an image series reads, and the format each means.
FRAME_SUFFIXES = {".tif": "tiff", ".tiff": "tiff", ".png": "png"}

# Missing frames listed per camera in an error (the message says how many in all).
_SHOWN = 4

# What a field matches: text never crosses a path separator, a number is ASCII digits
# (``\d`` would also take other scripts' digits, which int() reads but no pattern writes).
_SEPARATORS = re.escape("/" + (os.sep if os.sep != "/" else "") + (os.altsep or ""))
_FIELD_REGEX = {"text": f"[^{_SEPARATORS}]+?", "digits": "[0-9]+"}
_FIELD_SAMPLE = {"text": "x", "digits": 0}

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def natural_key(text: str) -> tuple:
    """A sort key that orders the numbers inside text by value (``cam2`` before ``cam10``).

    Text splits into alternating runs of non-digits and digits, so two keys
    compare text with text and numbers with numbers; the text itself breaks
    ties (``cam1`` before ``cam01``).
    """
    parts = re.split(r"([0-9]+)", text)
    return tuple(int(p) if i % 2 else p.lower() for i, p in enumerate(parts)), text


def path_pattern(pattern: str, fields: Mapping[str, Literal["text", "digits"]], *,
                 required: Sequence[str], option: str,
                 example: str) -> tuple[str, re.Pattern, set[str]]:
    """The glob, the regular expression and the fields of a path pattern.

    Parameters
    ----------
    pattern : str
        A path with ``str.format`` fields, e.g. ``"run/cam{camera}/B{frame:05d}.tif"``.
    fields : mapping
        The fields the pattern may hold and what each matches: ``"text"`` (any
        text without a path separator) or ``"digits"``.
    required : sequence of str
        The fields it must hold.
    option : str
        How the user names the pattern, for the messages (``"images"``).
    example : str
        A pattern to show when a required field is missing.

    Returns
    -------
    glob : str
        The pattern with every field a ``*`` and the rest escaped.
    regex : re.Pattern
        Matches a path the glob finds when it fits the pattern, with one named
        group per field (a field repeated must repeat its text).
    found : set of str
        The fields the pattern holds.

    Raises
    ------
    TomoreconError
        For a pattern that does not parse, an unknown field, a format spec the
        field's values cannot take, or a required field missing.
    """
    glob_text, regex = "", ""
    found: set[str] = set()
    try:
        parsed = list(string.Formatter().parse(pattern))
    except ValueError as exc:
        raise TomoreconError(f"{option}: bad pattern {pattern!r} ({exc})") from None
    for literal, name, spec, _conv in parsed:
        glob_text += glob_escape(literal)
        regex += re.escape(literal)
        if name is None:
            continue
        if name not in fields:
            allowed = " and ".join("{" + f + "}" for f in fields)
            raise TomoreconError(f"{option}: the pattern {pattern!r} may hold only {allowed} "
                                 f"fields, got {{{name}}}")
        if spec:
            try:
                format(_FIELD_SAMPLE[fields[name]], spec)
            except ValueError as exc:
                raise TomoreconError(f"{option}: the pattern {pattern!r} has a bad format "
                                     f"{{{name}:{spec}}} ({exc})") from None
        glob_text += "*"
        if name in found:
            regex += f"(?P={name})"
        else:
            regex += f"(?P<{name}>{_FIELD_REGEX[fields[name]]})"
        found.add(name)
    missing = [f for f in required if f not in found]
    if missing:
        needs = " and ".join("a {" + f + "}" for f in required)
        raise TomoreconError(f"{option}: the pattern {pattern!r} needs {needs} field, e.g. "
                             f"{example!r}; missing {', '.join('{' + m + '}' for m in missing)}")
    return glob_text, re.compile(regex), found


# --- headers and pixels ---------------------------------------------------------------------


def _tiff_error(path: str, exc: BaseException) -> TomoreconError:
    if isinstance(exc, NotImplementedError):  # packed 12-bit samples need imagecodecs
        return TomoreconError(f"pattern: cannot read {path!r} ({exc})")
    return TomoreconError(f"pattern: cannot read {path!r}, a truncated or corrupt TIFF file? "
                          f"({exc})")


# What reading a broken TIFF raises: tifffile's own errors are ValueErrors; a short
# file gives OSError or struct.error; a missing page IndexError; packed samples without
# imagecodecs NotImplementedError.
_TIFF_FAILURES = (OSError, ValueError, IndexError, KeyError, struct.error, NotImplementedError)


def _grey_check(path: str, shape: tuple, detail: str = "") -> None:
    if len(shape) != 2:
        raise TomoreconError(f"pattern: {path!r} is not one grey image (array of shape "
                             f"{tuple(shape)}{detail}); tomorecon reads grey images only")


def _depth(path: str, dtype: np.dtype, bits: int, max_value: object) -> int:
    """Bit depth of a sample type: 8, 12 (by the tags) or 16; refuse other types."""
    if dtype == np.uint8:
        return 8
    if dtype == np.uint16:
        twelve = bits == 12 or (isinstance(max_value, int) and 0 < max_value < 4096)
        return 12 if twelve else 16
    if dtype.kind == "f":
        return 16
    raise TomoreconError(f"pattern: {path!r} holds {dtype} samples; expected 8- or 16-bit "
                         f"unsigned integers (12 bits stored in 16) or floats")


def _read_header(path: str, fmt: str) -> tuple[tuple[int, int], int, int]:
    """``((height, width), bit_depth, n_pages)`` of an image file, from its header only."""
    if fmt == "png":
        try:
            with open(path, "rb") as fh:
                head = fh.read(33)
        except OSError as exc:
            raise TomoreconError(f"pattern: cannot read {path!r} ({exc})") from None
        if len(head) < 26 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
            raise TomoreconError(f"pattern: {path!r} is not a PNG file (no PNG header)")
        width, height = struct.unpack(">II", head[16:24])
        bits, colour = head[24], head[25]
        if colour != 0:  # 0 grey; 2 RGB, 3 palette, 4 grey + alpha, 6 RGBA
            raise TomoreconError(f"pattern: {path!r} is not a grey image (PNG colour type "
                                 f"{colour}); tomorecon reads grey images only")
        # OpenCV widens 1-, 2- and 4-bit grey to 8 bits
        return (height, width), 16 if bits == 16 else 8, 1
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            n_pages = len(tif.pages)
            page = tif.pages[0]
            shape, dtype = tuple(page.shape), page.dtype
            samples, bits = page.samplesperpixel, page.bitspersample
            max_value = page.tags.valueof(281)  # MaxSampleValue, where the writer set it
    except _TIFF_FAILURES as exc:
        raise _tiff_error(path, exc) from None
    _grey_check(path, shape, f", {samples} samples per pixel" if samples > 1 else "")
    if dtype is None:
        raise TomoreconError(f"pattern: {path!r} holds samples tifffile cannot read")
    return (int(shape[0]), int(shape[1])), _depth(path, np.dtype(dtype), bits, max_value), n_pages


def _read_pixels(path: str, fmt: str, page: int) -> np.ndarray:
    """The pixels of one image: a PNG, or page ``page`` of a TIFF, in its own dtype."""
    if fmt == "png":
        from tomorecon.io.writers import load_png

        try:
            return load_png(path)
        except TomoreconError:
            raise TomoreconError(f"pattern: cannot read {path!r}, a truncated or corrupt PNG "
                                 f"file?") from None
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            return tif.pages[page].asarray()
    except _TIFF_FAILURES as exc:
        raise _tiff_error(path, exc) from None


# --- the series --------------------------------------------------------------------------


def _size(shape: tuple[int, int]) -> str:
    """``(height, width)`` as users say it: ``"1024 x 768 px"`` (width first)."""
    return f"{shape[1]} x {shape[0]} px"


def _missing_text(camera: str, held: set, frames: Sequence[int], path_of) -> str | None:
    absent = [f for f in frames if f not in held]
    if not absent:
        return None
    shown = ", ".join(f"{f} ({path_of(f)})" for f in absent[:_SHOWN])
    more = f" and {len(absent) - _SHOWN} more" if len(absent) > _SHOWN else ""
    return f"camera {camera!r} lacks {len(absent)} of the {len(frames)} frames: {shown}{more}"


def _suffix_match(names: Sequence[str], values: Sequence[str]) -> list[int] | None:
    """For each rig name, the value it ends with after a prefix common to all names.

    The longest common prefix for which the remainders are the values, one each
    (digits compare by number, so ``cam1`` takes ``01``); None when there is none.
    """
    def key(text: str) -> object:
        return int(text) if text.isascii() and text.isdigit() else text

    by_key: dict = {}
    for i, v in enumerate(values):
        by_key.setdefault(key(v), []).append(i)
    if any(len(ix) > 1 for ix in by_key.values()):  # "1" and "01": ambiguous
        return None
    first = names[0]
    for cut in range(len(first) - 1, -1, -1):
        prefix = first[:cut]
        if not all(n.startswith(prefix) and len(n) > cut for n in names):
            continue
        order = [by_key.get(key(n[cut:]), [None])[0] for n in names]
        if None not in order and len(set(order)) == len(order):
            return order
    return None


class ImageSeries(CompactRepr):
    """The recorded images of a series of frames, from files named by a pattern.

    Parameters
    ----------
    pattern : str or path
        A path with a ``{camera}`` and a ``{frame}`` field, format specs
        allowed (``"run/cam{camera}/B{frame:05d}.tif"``); without ``{frame}``,
        one multi-page TIFF per camera whose page ``i`` is frame ``i``. It
        must end in ``.tif``, ``.tiff`` or ``.png``.
    cameras : sequence of str, optional
        The cameras to use, by the text that fills ``{camera}``, in this
        order; default every camera found, in natural order.
    frames : sequence of int, optional
        The frames to use (each must exist); default every frame.

    Attributes
    ----------
    camera_names : tuple of str
        The cameras, in the order :meth:`read` returns their images: the
        ``{camera}`` texts, or the rig's names after :meth:`match_rig`.
    camera_values : tuple of str
        The ``{camera}`` text of each camera, in the same order.
    image_shapes : tuple of (int, int)
        Each camera's ``(height, width)``, from its first frame's header.
    frames : tuple of int
        The frame numbers, ascending.
    bit_depth : int
        8 for 8-bit images; for 16-bit samples 12 when the TIFF says so (its
        BitsPerSample tag is 12, or its MaxSampleValue tag is below 4096), else
        16; 16 for floats. The highest over the cameras.
    format : {"tiff", "png", "multipage-tiff"}

    Raises
    ------
    TomoreconError
        For a bad pattern; no file matching it; a camera missing some frames
        (one message naming each such camera, its first few missing frames and
        files, and how many); a ``cameras`` or ``frames`` entry absent; a
        colour image, or one whose header does not parse, naming the file.

    Notes
    -----
    The bit depth comes from the tags alone: telling a 12-bit camera from a
    16-bit one by the first frame's brightest pixel would read pixel data at
    construction, and would call a dark 16-bit frame 12-bit. Cameras that
    write 12-bit data into 16-bit TIFFs without saying so read as 16-bit.

    A file per frame must hold one image: a TIFF of several pages (a double
    frame, say) is refused rather than read in part.

    Examples
    --------
    >>> series = ImageSeries("run/cam{camera}/B{frame:05d}.tif")   # doctest: +SKIP
    >>> series = series.match_rig(rig)                              # doctest: +SKIP
    >>> images = series.read(series.frames[0])                      # doctest: +SKIP
    """

    def __init__(self, pattern: str | os.PathLike, *, cameras: Sequence[str] | None = None,
                 frames: Sequence[int] | None = None):
        if not isinstance(pattern, str | os.PathLike):
            raise TypeError(f"pattern must be a str or a path, got {type(pattern).__name__}")
        text = os.fspath(pattern)
        suffix = Path(text).suffix.lower()
        if suffix not in FRAME_SUFFIXES:
            raise TomoreconError(f"pattern: {text!r} must end in one of "
                                 f"{', '.join(FRAME_SUFFIXES)} (TIFF or PNG images)")
        glob_text, regex, fields = path_pattern(
            os.path.expanduser(text), {"camera": "text", "frame": "digits"},
            required=("camera",), option="pattern", example="run/cam{camera}/B{frame:05d}.tif")
        multipage = "frame" not in fields
        if multipage and suffix == ".png":
            raise TomoreconError(f"pattern: {text!r} has no {{frame}} field, so each camera's "
                                 f"frames would be the pages of one file, which only a TIFF "
                                 f"holds; add a {{frame}} field")
        self._pattern = text
        self._format = "multipage-tiff" if multipage else FRAME_SUFFIXES[suffix]
        self._multipage = multipage
        found: dict[str, dict[int, list[str]]] = {}
        for path in glob(glob_text):
            m = regex.fullmatch(path)
            if m is not None and os.path.isfile(path):
                frame = int(m.group("frame")) if not multipage else 0
                found.setdefault(m.group("camera"), {}).setdefault(frame, []).append(path)
        if not found:
            raise TomoreconError(f"pattern: no file matches {text!r}")
        values = self._select_cameras(found, cameras)
        # the series holds absolute paths: a worker may run in another folder
        files = {v: {f: os.path.abspath(self._one_file(v, f, paths))
                     for f, paths in found[v].items()} for v in values}
        headers = {}
        if multipage:
            for v in values:
                headers[v] = _read_header(files[v][0], "tiff")
            held = {v: set(range(headers[v][2])) for v in values}
        else:
            held = {v: set(files[v]) for v in values}
        every = sorted(set().union(*held.values()))
        wanted = self._select_frames(every, frames)

        def path_of(v: str):
            if multipage:
                return lambda f: f"page {f} of {files[v][0]}"
            return lambda f: self._format_path(v, f)

        problems = [t for v in values
                    if (t := _missing_text(v, held[v], wanted, path_of(v))) is not None]
        if problems:
            raise TomoreconError(f"pattern: every camera must hold the same frames of "
                                 f"{text!r}; {'; '.join(problems)}")
        if multipage:
            self._paths = tuple((files[v][0],) * len(wanted) for v in values)
        else:
            self._paths = tuple(tuple(files[v][f] for f in wanted) for v in values)
            for v, paths in zip(values, self._paths, strict=True):
                headers[v] = _read_header(paths[0], self._format)
                if headers[v][2] != 1:
                    raise TomoreconError(
                        f"pattern: {paths[0]!r} holds {headers[v][2]} images (TIFF pages); "
                        f"a pattern with {{frame}} reads one image per file (leave {{frame}} "
                        f"out to read the pages of one TIFF per camera as its frames)")
        self._values = tuple(values)
        self._names = tuple(values)
        self._frames = tuple(wanted)
        self._index = {f: i for i, f in enumerate(wanted)}
        self._shapes = tuple(headers[v][0] for v in values)
        self._bit_depth = max(headers[v][1] for v in values)
        self._match: str | None = None

    # --- construction helpers ---

    def _format_path(self, value: str, frame: int) -> str:
        try:
            return self._pattern.format(camera=value, frame=frame)
        except (ValueError, IndexError, KeyError):  # a spec the text cannot take
            return f"{self._pattern} with camera {value!r}, frame {frame}"

    def _one_file(self, value: str, frame: int, paths: list[str]) -> str:
        if len(paths) == 1:
            return paths[0]
        exact = os.path.expanduser(self._format_path(value, frame))
        if exact in paths:
            return exact
        shown = ", ".join(repr(p) for p in sorted(paths))
        raise TomoreconError(f"pattern: frame {frame} of camera {value!r} is in more than one "
                             f"file ({shown}); keep one or write the pattern's frame width "
                             f"({{frame:05d}}, say)")

    @staticmethod
    def _select_cameras(found: dict, cameras: Sequence[str] | None) -> list[str]:
        if cameras is None:
            return sorted(found, key=natural_key)
        if isinstance(cameras, str):
            raise TypeError("cameras must be a sequence of camera texts, not one string")
        values = [str(c) for c in cameras]
        if not values:
            raise TomoreconError("cameras: needs at least one camera")
        if len(set(values)) != len(values):
            raise TomoreconError(f"cameras: {values} names a camera twice")
        absent = [v for v in values if v not in found]
        if absent:
            have = ", ".join(repr(v) for v in sorted(found, key=natural_key))
            raise TomoreconError(f"cameras: {', '.join(repr(v) for v in absent)} not found; "
                                 f"the files hold cameras {have}")
        return values

    @staticmethod
    def _select_frames(every: list[int], frames: Sequence[int] | None) -> list[int]:
        if frames is None:
            return every
        if isinstance(frames, str):
            raise TypeError("frames must be a sequence of frame numbers")
        wanted = []
        for f in frames:
            if isinstance(f, bool) or not isinstance(f, int | np.integer):
                raise TomoreconError(f"frames: expected frame numbers, got {f!r}")
            wanted.append(int(f))
        if not wanted:
            raise TomoreconError("frames: needs at least one frame")
        held = set(every)
        absent = [f for f in wanted if f not in held]
        if absent:
            raise TomoreconError(f"frames: {', '.join(map(str, absent[:_SHOWN]))}"
                                 f"{' ...' if len(absent) > _SHOWN else ''} not in the series "
                                 f"(it holds frames {every[0]} to {every[-1]}, "
                                 f"{len(every)} in all)")
        return sorted(set(wanted))

    # --- the FrameSource protocol ---

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def camera_values(self) -> tuple[str, ...]:
        return self._values

    @property
    def image_shapes(self) -> tuple[tuple[int, int], ...]:
        return self._shapes

    @property
    def frames(self) -> tuple[int, ...]:
        return self._frames

    @property
    def bit_depth(self) -> int:
        return self._bit_depth

    @property
    def format(self) -> str:
        return self._format

    @property
    def pattern(self) -> str:
        return self._pattern

    def __len__(self) -> int:
        return len(self._frames)

    def paths(self, frame: int) -> tuple[str, ...]:
        """The file of each camera for ``frame`` (for a multi-page TIFF, the file)."""
        return tuple(p[self._frame_index(frame)] for p in self._paths)

    def _frame_index(self, frame: int) -> int:
        try:
            return self._index[frame]
        except (KeyError, TypeError):  # TypeError: an unhashable frame
            raise TomoreconError(f"frame: {frame!r} is not in the series {self._pattern!r} "
                                 f"(frames {self._frames[0]} to {self._frames[-1]}, "
                                 f"{len(self._frames)} in all)") from None

    def read(self, frame: int) -> list[np.ndarray]:
        """Every camera's image of one frame, float32 counts, read from disk now.

        Raises
        ------
        TomoreconError
            For a frame not in :attr:`frames`; a file that is truncated,
            corrupt, colour, or whose shape differs from its camera's first
            frame, naming the file.
        """
        i = self._frame_index(frame)
        fmt = "tiff" if self._multipage else self._format
        page = int(frame) if self._multipage else 0
        out = []
        for paths, shape in zip(self._paths, self._shapes, strict=True):
            img = np.asarray(_read_pixels(paths[i], fmt, page))
            _grey_check(paths[i], img.shape)
            if img.shape != shape:
                raise TomoreconError(f"pattern: {paths[i]!r} (frame {frame}) has an image of "
                                     f"shape {img.shape} (height, width), the camera's first "
                                     f"frame {shape}")
            out.append(img.astype(np.float32))
        return out

    def describe(self) -> dict:
        """What the series is, for provenance (JSON-ready)."""
        return {"kind": "images", "pattern": self._pattern,
                "cameras": dict(zip(self._names, self._values, strict=True)),
                "match": self._match,
                "frames": [self._frames[0], self._frames[-1], len(self._frames)],
                "bit_depth": self._bit_depth, "format": self._format}

    # --- rigs ---

    def match_rig(self, rig: CameraRig) -> ImageSeries:
        """This series with its cameras in the rig's order, named as the rig's cameras.

        The ``{camera}`` texts are matched to the rig's camera names by the
        first rule that applies:

        1. ``"name"``: the texts are the names;
        2. ``"suffix"``: every name is a prefix common to all names followed by
           a text, one each (rig ``cam1 .. cam4``, texts ``1 .. 4``; numbers
           compare by value, so ``01`` matches ``cam1``);
        3. ``"order"``: the series' order (natural unless ``cameras`` gave
           one) is the rig's; :meth:`describe` records it.

        Raises
        ------
        TomoreconError
            When the counts differ (naming both), or a camera's images differ
            in size from the rig's camera (naming the camera and both sizes,
            width x height).
        TypeError
            If ``rig`` is not a :class:`~tomorecon.camera.rig.CameraRig`.
        """
        if not isinstance(rig, CameraRig):
            raise TypeError(f"rig must be a CameraRig, got {type(rig).__name__}")
        names = [cam.name for cam in rig]
        values = self._values
        if len(names) != len(values):
            raise TomoreconError(f"rig: has {len(names)} cameras, the images {self._pattern!r} "
                                 f"hold {len(values)} ({', '.join(repr(v) for v in values)})")
        if set(names) == set(values):
            order, how = [values.index(n) for n in names], "name"
        elif (order := _suffix_match(names, values)) is not None:
            how = "suffix"
        else:
            order, how = list(range(len(values))), "order"
        bad = []
        for cam, c in zip(rig, order, strict=True):
            if self._shapes[c] != tuple(cam.shape):
                bad.append(f"camera {cam.name!r} (images {values[c]!r}) records "
                           f"{_size(tuple(cam.shape))}, its images are {_size(self._shapes[c])}")
        if bad:
            raise TomoreconError(f"rig: the images do not fit the rig (cameras matched by "
                                 f"{how}): {'; '.join(bad)}")
        new = copy.copy(self)
        new._values = tuple(values[c] for c in order)
        new._names = tuple(names)
        new._paths = tuple(self._paths[c] for c in order)
        new._shapes = tuple(self._shapes[c] for c in order)
        new._match = how
        return new

    def _repr_items(self) -> list[tuple[str, str]]:
        f = self._frames
        sizes = sorted({_size(s) for s in self._shapes})
        return [("pattern", short_value(self._pattern, 60)),
                ("cameras", short_value(self._names)),
                ("frames", f"{f[0]}..{f[-1]} ({len(f)})"),
                ("images", short_value(", ".join(sizes), 40)),
                ("bit_depth", str(self._bit_depth)), ("format", self._format)] + (
            [] if self._match is None else [("match", self._match)])
