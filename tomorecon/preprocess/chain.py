"""The preprocessing chain of recorded particle images, as tomographic PIV uses it.

Recorded images carry a dark level, a background that is constant in time
(reflections, a glowing wall) or slowly varying, cameras of different
sensitivity and noise. Before a reconstruction the images go through a fixed
chain of optional steps (Elsinga et al. 2006, sec. 3; Scarano 2013, sec. 4.2):

1. ``offset``: subtract the dark level, a constant number of counts;
2. ``subtract_minimum``: subtract each pixel's minimum over the whole series
   ("series") or over a few frames around the frame ("sliding");
3. ``local_background``: subtract a local minimum in space, smoothed;
4. ``normalise``: scale the cameras to the same mean intensity;
5. ``smooth``: Gaussian smoothing;
6. ``threshold``: counts at or below it become zero.

:class:`PreprocessConfig` says which steps act; :meth:`PreprocessConfig.fit`
measures what the series steps need (the series minimum, the cameras'
scales) and gives a :class:`FittedPreprocess`, which applies the chain to
any frame of a source. Fitting reads frames only when a step needs
statistics of the series.

References
----------
Elsinga, G. E., Scarano, F., Wieneke, B., van Oudheusden, B. W. (2006).
Tomographic particle image velocimetry. Experiments in Fluids 41, 933-947.
https://doi.org/10.1007/s00348-006-0212-z

Scarano, F. (2013). Tomographic PIV: principles and practice. Measurement
Science and Technology 24, 012001. https://doi.org/10.1088/0957-0233/24/1/012001
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np
import scipy.ndimage as ndi

from tomorecon.core import progress
from tomorecon.core.checks import check_float, check_int
from tomorecon.core.display import CompactRepr, short_value
from tomorecon.core.errors import TomoreconError
from tomorecon.core.protocols import FrameSource

__all__ = ["MINIMUM_MODES", "NORMALISE_MODES", "PREPROCESS_KEYS", "FittedPreprocess",
           "PreprocessConfig", "parse_subtract_minimum", "sliding_window"]

#: The values of ``subtract_minimum``.
MINIMUM_MODES = ("none", "series", "sliding")
#: The values of ``normalise``.
NORMALISE_MODES = ("none", "cameras")
#: The keys of a ``[preprocess]`` table, in the order the steps act.
PREPROCESS_KEYS = ("offset", "subtract_minimum", "minimum_window", "local_background",
                   "normalise", "smooth", "threshold")

#: Gaussian smoothing reaches 4 sigma on each side (scipy's default, named so it stays put).
GAUSSIAN_TRUNCATE = 4.0
DEFAULT_MINIMUM_WINDOW = 5


def _checked_fields(values: Mapping[str, object], where: str) -> dict[str, object]:
    """The fields of a :class:`PreprocessConfig`, checked, messages naming ``where.key``."""
    def name(key: str) -> str:
        return f"{where}.{key}"

    out: dict[str, object] = {}
    out["offset"] = check_float(name("offset"), values["offset"], minimum=0.0)
    mode = values["subtract_minimum"]
    if not isinstance(mode, str) or mode not in MINIMUM_MODES:
        raise TomoreconError(f"{name('subtract_minimum')} must be one of "
                             f"{', '.join(map(repr, MINIMUM_MODES))}, got {mode!r}")
    out["subtract_minimum"] = mode
    out["minimum_window"] = check_int(name("minimum_window"), values["minimum_window"],
                                      minimum=2)
    size = values["local_background"]
    # size 1 would subtract every pixel from itself and leave nothing
    out["local_background"] = None if size is None else check_int(
        name("local_background"), size, minimum=2)
    norm = values["normalise"]
    if not isinstance(norm, str) or norm not in NORMALISE_MODES:
        raise TomoreconError(f"{name('normalise')} must be one of "
                             f"{', '.join(map(repr, NORMALISE_MODES))}, got {norm!r}")
    out["normalise"] = norm
    sigma = values["smooth"]
    out["smooth"] = None if sigma is None else check_float(name("smooth"), sigma,
                                                           minimum=0.0, strict=True)
    out["threshold"] = check_float(name("threshold"), values["threshold"], minimum=0.0)
    return out


def _check_frame(frames: Sequence[int], frame: object) -> int:
    """The position of ``frame`` in ``frames``, or a message naming it."""
    frames = tuple(int(f) for f in frames)
    if not isinstance(frame, bool) and isinstance(frame, numbers.Integral) and (
            int(frame) in frames):
        return frames.index(int(frame))
    raise TomoreconError(f"frame {frame!r} is not one of the source's frames "
                         f"({short_value(list(frames))})")


def sliding_window(frames: Sequence[int], frame: int, window: int) -> tuple[int, ...]:
    """The frames whose minimum the sliding minimum of ``frame`` takes.

    Parameters
    ----------
    frames : sequence of int
        The frames available, ascending (a source's :attr:`~FrameSource.frames`).
    frame : int
        One of ``frames``.
    window : int
        ``N``, >= 1.

    Returns
    -------
    tuple of int
        ``N`` consecutive entries of ``frames`` centred on ``frame``: positions
        ``i - N // 2 .. i - N // 2 + N - 1`` around its position ``i``, shifted
        to stay inside ``frames`` near the ends; all of ``frames`` when there
        are fewer than ``N``. Positions, not frame numbers, so a series with
        gaps in its numbering still gets ``N`` frames.

    Raises
    ------
    TomoreconError
        When ``frame`` is not one of ``frames``.
    """
    frames = tuple(int(f) for f in frames)
    window = check_int("window", window, minimum=1)
    i = _check_frame(frames, frame)
    if len(frames) <= window:
        return frames
    start = min(max(i - window // 2, 0), len(frames) - window)
    return frames[start:start + window]


def parse_subtract_minimum(text: str, option: str) -> tuple[str, int]:
    """``(mode, window)`` from a compact command-line value.

    Parameters
    ----------
    text : str
        ``"none"``, ``"series"``, ``"sliding"`` (the default window) or
        ``"sliding:N"`` with ``N >= 2``.
    option : str
        The option as the user typed it (``"--subtract-minimum"``), for messages.

    Returns
    -------
    mode : {"none", "series", "sliding"}
    window : int
        ``N`` for "sliding:N", else the default window (5), so both go straight
        into :class:`PreprocessConfig` as ``subtract_minimum`` and ``minimum_window``.

    Raises
    ------
    TomoreconError
        For any other text, naming ``option``.
    """
    allowed = "none, series or sliding:N (N >= 2 frames)"
    if not isinstance(text, str):
        raise TomoreconError(f"{option} must be {allowed}, got {text!r}")
    value = text.strip().lower()
    if value in ("none", "series", "sliding"):
        return value, DEFAULT_MINIMUM_WINDOW
    head, sep, tail = value.partition(":")
    if head == "sliding" and sep and tail.strip().isdigit() and int(tail) >= 2:
        return "sliding", int(tail)
    raise TomoreconError(f"{option} must be {allowed}, got {text!r}")


@dataclass(frozen=True, repr=False)
class PreprocessConfig(CompactRepr):
    """Which preprocessing steps act on the camera images, and how; checked when made.

    The steps act in the order of the attributes below, each only when set;
    after every subtraction the counts are clipped at zero. Images are float32
    counts throughout.

    Attributes
    ----------
    offset : float
        Dark level subtracted from every pixel, counts, >= 0.
    subtract_minimum : {"none", "series", "sliding"}
        "series": subtract each pixel's minimum over every frame fitted (the
        time-constant background); "sliding": its minimum over the
        ``minimum_window`` frames around the frame (:func:`sliding_window`),
        which follows a slowly changing background.
    minimum_window : int
        Frames of the sliding minimum, >= 2.
    local_background : int or None
        Size in px of a local background subtracted from each image:
        ``uniform_filter(minimum_filter(image, size), size)``, the local minimum
        smoothed by a box of the same size (DaVis calls this "subtract sliding
        minimum" in space). It removes a background that varies across the image
        on scales larger than ``size``; choose ``size`` a few particle images
        wide. >= 2.
    normalise : {"none", "cameras"}
        "cameras": scale each camera so that its mean over positive pixels (after
        the subtractions, over the frames fitted) is the mean of every camera's;
        one factor per camera for the whole series.
    smooth : float or None
        Sigma of a Gaussian smoothing, px, > 0 (mode "nearest", truncated at
        4 sigma). DaVis' 3 x 3 Gaussian smoothing is about sigma 0.7.
    threshold : float
        Counts at or below it are set to zero, >= 0. It is also the zero
        threshold of the reconstruction's reduction: a pixel at or below it
        measures zero.

    Raises
    ------
    TomoreconError
        For a value out of range, named as in a ``[preprocess]`` TOML table
        (``preprocess.minimum_window``).
    """

    offset: float = 0.0
    subtract_minimum: Literal["none", "series", "sliding"] = "none"
    minimum_window: int = DEFAULT_MINIMUM_WINDOW
    local_background: int | None = None
    normalise: Literal["none", "cameras"] = "none"
    smooth: float | None = None
    threshold: float = 0.0

    def __post_init__(self) -> None:
        checked = _checked_fields({f.name: getattr(self, f.name) for f in fields(self)},
                                  "preprocess")
        for key, value in checked.items():
            object.__setattr__(self, key, value)

    # --- serialisation ---------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Mapping, where: str = "preprocess") -> PreprocessConfig:
        """A config from a ``[preprocess]`` table (keys of :data:`PREPROCESS_KEYS`).

        Missing keys take their defaults (an absent ``local_background`` or
        ``smooth`` is off); unknown keys are rejected by name. ``where`` prefixes
        the messages (the table's name, or a file's).

        Raises
        ------
        TomoreconError
            For an unknown key or a bad value, named ``where.key``.
        """
        if not isinstance(data, Mapping):
            raise TomoreconError(f"{where}: expected a table of preprocessing keys, got "
                                 f"{type(data).__name__}")
        unknown = [k for k in data if k not in PREPROCESS_KEYS]
        if unknown:
            plural = "key" if len(unknown) == 1 else "keys"
            raise TomoreconError(f"{where}: unknown {plural} "
                                 f"{', '.join(repr(str(k)) for k in unknown)}; known: "
                                 f"{', '.join(PREPROCESS_KEYS)}")
        values = {f.name: data.get(f.name, f.default) for f in fields(cls)}
        return cls(**_checked_fields(values, where))

    def to_dict(self) -> dict:
        """The fields as a table :meth:`from_dict` reads back (TOML- and JSON-ready).

        Steps that are off by being ``None`` (``local_background``, ``smooth``) are
        left out, since TOML has no null.
        """
        return {f.name: getattr(self, f.name) for f in fields(self)
                if getattr(self, f.name) is not None}

    def steps(self) -> list[dict]:
        """The steps that act, in the order they act: ``{"step": name, **parameters}``.

        Names are the config keys (``"offset"``, ``"subtract_minimum"``,
        ``"local_background"``, ``"normalise"``, ``"smooth"``, ``"threshold"``);
        parameters carry their units in their names. A threshold of 0 does not
        act (the subtractions already clip at zero), nor does an offset of 0.
        """
        out: list[dict] = []
        if self.offset > 0:
            out.append({"step": "offset", "counts": self.offset})
        if self.subtract_minimum == "series":
            out.append({"step": "subtract_minimum", "mode": "series"})
        elif self.subtract_minimum == "sliding":
            out.append({"step": "subtract_minimum", "mode": "sliding",
                        "window_frames": self.minimum_window})
        if self.local_background is not None:
            out.append({"step": "local_background", "size_px": self.local_background})
        if self.normalise == "cameras":
            out.append({"step": "normalise", "mode": "cameras"})
        if self.smooth is not None:
            out.append({"step": "smooth", "sigma_px": self.smooth,
                        "truncate_sigmas": GAUSSIAN_TRUNCATE})
        if self.threshold > 0:
            out.append({"step": "threshold", "counts": self.threshold})
        return out

    @property
    def needs_series(self) -> bool:
        """Whether :meth:`fit` reads frames (series minimum or camera normalisation)."""
        return self.subtract_minimum == "series" or self.normalise == "cameras"

    # --- fitting ---------------------------------------------------------------------------

    def fit(self, source: FrameSource, frames: Sequence[int] | None = None, *,
            max_frames: int | None = None,
            progress_name: str = "preprocess statistics") -> FittedPreprocess:
        """Measure what the series steps need, and return the chain ready to apply.

        Parameters
        ----------
        source : FrameSource
            Where the images come from.
        frames : sequence of int, optional
            The frames whose statistics count (all of the source's by default).
        max_frames : int, optional
            At most this many evenly spaced ``frames`` for the camera
            normalisation's means (all by default). The series minimum always
            takes every one of ``frames``.
        progress_name : str
            Name of the progress task (one task, one unit per frame read).

        Returns
        -------
        FittedPreprocess

        Raises
        ------
        TomoreconError
            For frames the source does not hold, a bad ``max_frames``, or a camera
            with no positive pixel to normalise by.

        Notes
        -----
        Frames are read only when a step needs them: "series" reads every frame
        once; "cameras" reads the sampled frames (with "sliding", each sampled
        frame's window, each frame read once). Any other config fits without
        reading anything.
        """
        available = tuple(int(f) for f in source.frames)
        if frames is None:
            chosen = available
        else:
            chosen = _checked_frames(frames, available)
        if max_frames is not None:
            max_frames = check_int("max_frames", max_frames, minimum=1)
        if not self.needs_series:
            return FittedPreprocess(self, None, None, ())
        if not chosen:
            raise TomoreconError("frames: no frames to fit the preprocessing statistics on")
        names = tuple(source.camera_names)
        sampled = _evenly_spaced(chosen, max_frames) if self.normalise == "cameras" else ()
        if self.subtract_minimum == "sliding":
            norm_reads = sorted({f for s in sampled
                                 for f in sliding_window(available, s, self.minimum_window)})
        else:
            norm_reads = list(sampled)
        min_reads = chosen if self.subtract_minimum == "series" else ()
        with progress.task(progress_name, total=len(min_reads) + len(norm_reads),
                           unit="frame") as bar:
            minimum = None
            if min_reads:
                minimum = _series_minimum(source, min_reads, self.offset, bar)
            scale = None
            if sampled:
                # the chain up to step 3, as apply_images will run it before scaling
                upto3 = PreprocessConfig(offset=self.offset,
                                         subtract_minimum=self.subtract_minimum,
                                         minimum_window=self.minimum_window,
                                         local_background=self.local_background)
                scale = _camera_scale(FittedPreprocess(upto3, minimum, None, chosen),
                                      source, available, sampled, names, bar)
        return FittedPreprocess(self, minimum, scale, chosen, tuple(sampled))


def _checked_frames(frames: Sequence[int], available: tuple[int, ...]) -> tuple[int, ...]:
    """``frames`` as ascending unique ints, each one the source holds."""
    if isinstance(frames, str | bytes) or not isinstance(frames, Sequence | np.ndarray):
        raise TypeError(f"frames must be a sequence of frame numbers, got "
                        f"{type(frames).__name__}")
    out = []
    for f in frames:
        if isinstance(f, bool) or not isinstance(f, numbers.Integral):
            raise TomoreconError(f"frames must hold integers, got {f!r}")
        out.append(int(f))
    missing = sorted(set(out) - set(available))
    if missing:
        raise TomoreconError(f"frames: the source holds no frame {short_value(missing)} "
                             f"(it holds {short_value(list(available))})")
    return tuple(sorted(set(out)))


def _evenly_spaced(frames: tuple[int, ...], count: int | None) -> tuple[int, ...]:
    """At most ``count`` of ``frames``, evenly spaced, first and last included."""
    if count is None or count >= len(frames):
        return frames
    if count == 1:
        return (frames[len(frames) // 2],)
    idx = np.unique(np.round(np.linspace(0, len(frames) - 1, count)).astype(np.int64))
    return tuple(frames[i] for i in idx)


def _read(source: FrameSource, frame: int, n_cameras: int | None = None) -> list[np.ndarray]:
    """One frame's images as float32 arrays, their number checked."""
    images = [np.asarray(r, dtype=np.float32) for r in source.read(frame)]
    if n_cameras is not None and len(images) != n_cameras:
        raise TomoreconError(f"source: frame {frame} has {len(images)} images for "
                             f"{n_cameras} cameras")
    return images


def _subtract(image: np.ndarray, amount: np.ndarray | np.float32) -> np.ndarray:
    """``image - amount`` clipped at zero, float32, a new array."""
    out = np.subtract(image, amount, dtype=np.float32)
    np.maximum(out, np.float32(0.0), out=out)
    return out


def _series_minimum(source: FrameSource, frames: Sequence[int], offset: float,
                    bar: progress.Task) -> tuple[np.ndarray, ...]:
    """Each camera's per-pixel minimum over ``frames``, after the offset, float32."""
    n_cameras = len(source.camera_names)
    minimum: list[np.ndarray] | None = None
    for f in frames:
        images = _read(source, f, n_cameras)
        if minimum is None:
            minimum = [img.copy() for img in images]
        else:
            for c, img in enumerate(images):
                if img.shape != minimum[c].shape:
                    raise TomoreconError(f"source: camera {source.camera_names[c]!r} "
                                         f"image of frame {f} is {img.shape}, not "
                                         f"{minimum[c].shape}")
                np.minimum(minimum[c], img, out=minimum[c])
        bar.advance()
    assert minimum is not None  # frames is not empty
    # subtracting and clipping are monotone, so the minimum after the offset is the
    # offset subtracted from the minimum: exactly, in floating point too
    off = np.float32(offset)
    return tuple(_subtract(m, off) for m in minimum)


@dataclass(frozen=True, eq=False, repr=False)
class FittedPreprocess(CompactRepr):
    """A preprocessing chain with its series statistics, ready to apply to frames.

    Made by :meth:`PreprocessConfig.fit`. Small and picklable (a Dask worker can
    take it) apart from the series minimum, one image per camera.

    Attributes
    ----------
    config : PreprocessConfig
    series_minimum : tuple of ndarray (height, width) float32, or None
        Each camera's per-pixel minimum over the fitted frames, after the offset
        (what step 2 subtracts); None unless ``subtract_minimum == "series"``.
    camera_scale : tuple of float, or None
        Each camera's normalisation factor; None unless ``normalise == "cameras"``.
    fitted_frames : tuple of int
        The frames the statistics came from (empty when nothing was fitted).
    normalisation_frames : tuple of int
        The frames whose means gave ``camera_scale``: ``fitted_frames``, or the
        evenly spaced sample of them that ``max_frames`` asked for.
    """

    config: PreprocessConfig
    series_minimum: tuple[np.ndarray, ...] | None
    camera_scale: tuple[float, ...] | None
    fitted_frames: tuple[int, ...]
    normalisation_frames: tuple[int, ...] = ()

    _repr_fields = ("config", "camera_scale", "fitted_frames")

    def apply(self, source: FrameSource, frame: int) -> list[np.ndarray]:
        """The preprocessed images of one frame, read from ``source`` now.

        With a sliding minimum the window's frames are read too
        (:func:`sliding_window`; ``minimum_window`` reads in all). The result
        equals :meth:`apply_images` given the same images.

        Returns
        -------
        list of ndarray (height, width) float32
            One per camera, in the source's camera order.
        """
        n_cameras = len(source.camera_names)
        if self.config.subtract_minimum != "sliding":
            _check_frame(source.frames, frame)
            return self.apply_images(_read(source, frame, n_cameras))
        window = sliding_window(source.frames, frame, self.config.minimum_window)
        stack = {f: _read(source, f, n_cameras) for f in window}
        return self.apply_images(stack[int(frame)], [stack[f] for f in window])

    def apply_images(self, images: Sequence[np.ndarray],
                     neighbours: Sequence[Sequence[np.ndarray]] | None = None
                     ) -> list[np.ndarray]:
        """The chain applied to one frame's images given as arrays; nothing is read.

        Parameters
        ----------
        images : sequence of array (height, width)
            One frame's raw counts, one image per camera. Not modified.
        neighbours : sequence of sequence of array, optional
            With a sliding minimum (required then, refused otherwise): the raw
            images of every frame of the window (:func:`sliding_window`), each
            one image per camera. The frame itself always belongs to its window,
            so ``images`` counts whether or not it is among them.

        Returns
        -------
        list of ndarray (height, width) float32

        Raises
        ------
        TomoreconError
            For a number of cameras or an image shape that disagrees with the
            fitted statistics, or ``neighbours`` given or missing wrongly.
        """
        cfg = self.config
        imgs = [np.asarray(r, dtype=np.float32) for r in images]
        n_cameras = len(imgs)
        for c, img in enumerate(imgs):
            if img.ndim != 2:
                raise TomoreconError(f"images[{c}] must be a 2-d image, got shape {img.shape}")
        for name, stats in (("series minimum", self.series_minimum),
                            ("camera scale", self.camera_scale)):
            if stats is not None and len(stats) != n_cameras:
                raise TomoreconError(f"images: {n_cameras} cameras, but the {name} was "
                                     f"fitted for {len(stats)}")
        sliding = cfg.subtract_minimum == "sliding"
        if sliding and neighbours is None:
            raise TomoreconError("neighbours: the sliding minimum needs the images of the "
                                 "frames in the window")
        if not sliding and neighbours is not None:
            raise TomoreconError(f"neighbours are only used by subtract_minimum 'sliding', "
                                 f"not {cfg.subtract_minimum!r}")
        off = np.float32(cfg.offset)
        # 1. dark level; always a new array, so the inputs stay as they were
        out = [_subtract(img, off) if cfg.offset > 0 else img.copy() for img in imgs]
        # 2. minimum in time
        if cfg.subtract_minimum == "series":
            assert self.series_minimum is not None  # fit made it
            for c in range(n_cameras):
                if out[c].shape != self.series_minimum[c].shape:
                    raise TomoreconError(f"images[{c}] is {out[c].shape}, but the series "
                                         f"minimum was fitted on {self.series_minimum[c].shape}")
                out[c] = _subtract(out[c], self.series_minimum[c])
        elif sliding:
            assert neighbours is not None
            for c in range(n_cameras):
                low = imgs[c].copy()
                for k, frame_images in enumerate(neighbours):
                    if len(frame_images) != n_cameras:
                        raise TomoreconError(f"neighbours[{k}] has {len(frame_images)} "
                                             f"images for {n_cameras} cameras")
                    other = np.asarray(frame_images[c], dtype=np.float32)
                    if other.shape != low.shape:
                        raise TomoreconError(f"neighbours[{k}][{c}] is {other.shape}, not "
                                             f"{low.shape}")
                    np.minimum(low, other, out=low)
                # monotone, as for the series minimum: the minimum after the offset
                out[c] = _subtract(out[c], _subtract(low, off))
        # 3. minimum in space, smoothed
        if cfg.local_background is not None:
            size = cfg.local_background
            out = [_subtract(img, ndi.uniform_filter(ndi.minimum_filter(img, size), size))
                   for img in out]
        # 4. cameras to one mean intensity
        if self.camera_scale is not None:
            out = [np.multiply(img, np.float32(s), dtype=np.float32)
                   for img, s in zip(out, self.camera_scale, strict=True)]
        # 5. smoothing
        if cfg.smooth is not None:
            out = [ndi.gaussian_filter(img, cfg.smooth, mode="nearest",
                                       truncate=GAUSSIAN_TRUNCATE) for img in out]
        # 6. threshold: at or below is zero, as the reduction reads it
        if cfg.threshold > 0:
            t = np.float32(cfg.threshold)
            for img in out:
                img[img <= t] = 0.0
        return out

    def provenance(self) -> dict:
        """What was done, JSON-ready: the steps, the frames fitted, the cameras' scales.

        ``{"steps": [...], "fitted_frames": [first, last, count] or None,
        "camera_scale": [...] or None}``, and with a camera normalisation
        ``"normalisation_frames": [first, last, count]`` too.
        """
        def span(frames: tuple[int, ...]) -> list[int] | None:
            return [frames[0], frames[-1], len(frames)] if frames else None

        out = {"steps": self.config.steps(), "fitted_frames": span(self.fitted_frames),
               "camera_scale": list(self.camera_scale) if self.camera_scale is not None
               else None}
        if self.camera_scale is not None:
            out["normalisation_frames"] = span(self.normalisation_frames)
        return out

    def memory(self, image_shapes: Sequence[Sequence[int]]) -> int:
        """Bytes this chain holds for images of ``image_shapes``: the series minimum.

        Applying a sliding minimum also holds ``minimum_window`` frames of images
        for a moment; that is the caller's working memory, not counted here.
        """
        if self.config.subtract_minimum != "series":
            return 0
        return int(sum(4 * int(np.prod(shape)) for shape in image_shapes))


def _camera_scale(partial: FittedPreprocess, source: FrameSource,
                  available: tuple[int, ...], sampled: Sequence[int],
                  names: tuple[str, ...], bar: progress.Task) -> tuple[float, ...]:
    """Each camera's factor to the mean of the cameras' positive-pixel means.

    ``partial`` is the chain up to step 3 (no scale, smoothing or threshold), so
    the means are taken on exactly what :meth:`FittedPreprocess.apply_images`
    scales.
    """
    n_cameras = len(names)
    sums = np.zeros(n_cameras)
    counts = np.zeros(n_cameras, dtype=np.int64)
    cfg = partial.config
    sliding = cfg.subtract_minimum == "sliding"
    cache: dict[int, list[np.ndarray]] = {}
    for f in sampled:
        window = sliding_window(available, f, cfg.minimum_window) if sliding else (f,)
        # windows of ascending frames move forward: a frame that leaves one is never
        # needed again, so each frame is read once and at most a window is held
        for old in [k for k in cache if k not in window]:
            del cache[old]
        for w in window:
            if w not in cache:
                cache[w] = _read(source, w, n_cameras)
                bar.advance()
        if sliding:
            images = partial.apply_images(cache[f], [cache[w] for w in window])
        else:
            images = partial.apply_images(cache[f])
        for c, img in enumerate(images):
            positive = img[img > 0]
            sums[c] += positive.sum(dtype=np.float64)
            counts[c] += positive.size
    empty = [names[c] for c in range(n_cameras) if counts[c] == 0]
    if empty:
        raise TomoreconError(f"preprocess.normalise: camera(s) {', '.join(empty)} have no "
                             f"counts above zero in the frames fitted; nothing to "
                             f"normalise by")
    means = sums / counts
    return tuple(float(s) for s in means.mean() / means)
