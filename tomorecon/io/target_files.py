"""Calibration target files, target image series, and synthetic target sets.

Target file
-----------
A TOML table of the keys of
:meth:`CalibrationTarget.from_dict <tomorecon.camera.targets.CalibrationTarget.from_dict>`,
units in the key names::

    # tomorecon calibration target. Lengths in mm; the plate defines the world frame.
    pitch_mm = 1.0
    dot_diameter_mm = 0.4
    n_dots = [21, 21]
    fiducial = "large"            # or "missing"
    fiducial_scale = 1.6
    fiducial_index = [10, 10]
    level_step_mm = 0.5           # a two-level plate (absent: one level)
    z_positions_mm = [-1.75, 0.0, 1.75]

Target images
-------------
:func:`read_target_images` reads one image per camera and view from a path
pattern with a ``{camera}`` and a ``{view}`` field, for example
``"DIR/{camera}/view{view:02d}.tif"``: the cameras are the names that fill
``{camera}`` in the files that exist (sorted), and each must have every view
``0 .. n_views - 1``. TIFF (``.tif``, ``.tiff``, through tifffile) and PNG
(``.png``, through OpenCV) are read with their bit depth.

Synthetic target set
--------------------
:func:`write_target_set` writes, whole or not at all
(:class:`tomorecon.io.output_set.OutputSet`, kind ``synth-target``)::

    DIR/target.toml
    DIR/{camera}/view{NN}.tif      # 16-bit TIFF (8-bit for 8-bit images), per camera and view
    DIR/truth/dots.npz             # the true dot image positions, kept aside
    DIR/truth/rig.toml             # the rig that rendered the images
    DIR/manifest.json

``dots.npz`` holds, per camera ``C`` and view ``K``: ``C/viewK/points_px``
(M, 2), ``C/viewK/in_frame`` (M,), and per view ``viewK/world_mm`` (M, 3) and
``viewK/ids`` (M, 3) ``(ix, iy, level)``; and ``cameras`` (the names, in rig
order). :func:`save_target_images` writes the first two alone (no truth), into a
folder the caller makes whole: ``tomorecon synth-recording`` writes a
recording's ``calibration/`` folder with it.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from glob import glob
from pathlib import Path

import numpy as np

from tomorecon.camera.targets import CalibrationTarget
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import read_toml_file
from tomorecon.io.frame_files import path_pattern
from tomorecon.io.writers import atomic_path, save_npz

__all__ = ["IMAGE_SUFFIXES", "TARGET_HEADER", "load_target", "parse_target",
           "read_target_image", "read_target_images", "save_target",
           "save_target_images", "write_target_set"]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png")
TARGET_HEADER = ("# tomorecon calibration target. Lengths in mm; the plate defines the world "
                 "frame.")


def parse_target(data: dict, where: str = "target") -> CalibrationTarget:
    """A :class:`CalibrationTarget` from a parsed TOML table; ``where`` prefixes errors."""
    return CalibrationTarget.from_dict(data, where=where)


def load_target(path: str | Path) -> CalibrationTarget:
    """Read a target TOML file.

    Raises
    ------
    TomoreconError
        Naming the file, and the key for an unknown, missing or bad one.
    """
    path = Path(path)
    return parse_target(read_toml_file(path, "target"), where=path.name)


def save_target(target: CalibrationTarget, path: str | Path) -> Path:
    """Write ``target`` as TOML (atomically, deterministically); :func:`load_target` reads it."""
    from tomorecon.io.rig_files import to_toml

    if not isinstance(target, CalibrationTarget):
        raise TypeError(f"target must be a CalibrationTarget, got {type(target).__name__}")
    path = Path(path)
    if path.suffix != ".toml":
        raise TomoreconError(f"path: {str(path)!r} must end in .toml")
    text = to_toml(target.to_dict(), header=TARGET_HEADER)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path


# --- images --------------------------------------------------------------------------------


def read_target_image(path: str | Path) -> np.ndarray:
    """One grey image (TIFF or PNG), shape (height, width), with its own dtype."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise TomoreconError(f"images: {str(path)!r} is not a TIFF or PNG file "
                             f"({', '.join(IMAGE_SUFFIXES)})")
    if suffix == ".png":
        from tomorecon.io.writers import load_png

        img = load_png(path)
    else:
        import tifffile

        try:
            img = tifffile.imread(path)
        except (OSError, ValueError, tifffile.TiffFileError) as exc:
            raise TomoreconError(f"images: cannot read {str(path)!r} ({exc})") from None
    img = np.asarray(img)
    if img.ndim != 2:
        raise TomoreconError(f"images: {str(path)!r} must be one grey image, got an array of "
                             f"shape {img.shape}")
    return img


def _pattern_parts(pattern: str) -> tuple[str, re.Pattern]:
    """The glob and the regular expression of a ``{camera}``/``{view}`` pattern."""
    glob_text, regex, _fields = path_pattern(
        pattern, {"camera": "text", "view": "digits"}, required=("camera", "view"),
        option="images", example="DIR/{camera}/view{view:02d}.tif")
    return glob_text, regex


def read_target_images(pattern: str, target: CalibrationTarget | int) -> dict[str, list]:
    """Every camera's image of every view of a target, from a path pattern.

    Parameters
    ----------
    pattern : str
        A path with a ``{camera}`` field and a ``{view}`` field (format specs
        allowed: ``{view:02d}``), e.g. ``"DIR/{camera}/view{view:02d}.tif"``.
    target : CalibrationTarget or int
        The target (its number of views), or the number of views.

    Returns
    -------
    dict
        ``{camera_name: [image of view 0, view 1, ...]}``, cameras sorted.

    Raises
    ------
    TomoreconError
        For a pattern without both fields, no camera found, a camera without
        every view (naming the missing files) or an unreadable image.
    """
    n_views = target.n_views if isinstance(target, CalibrationTarget) else int(target)
    if n_views < 1:
        raise TomoreconError(f"target: needs at least one view, got {n_views}")
    glob_text, regex = _pattern_parts(str(pattern))
    cameras = set()
    for found in glob(glob_text):
        m = regex.fullmatch(found)
        if m is not None:
            cameras.add(m.group("camera"))
    if not cameras:
        raise TomoreconError(f"images: no file matches {str(pattern)!r}")
    out: dict[str, list] = {}
    missing = []
    for cam in sorted(cameras):
        paths = [Path(str(pattern).format(camera=cam, view=k)) for k in range(n_views)]
        absent = [str(p) for p in paths if not p.is_file()]
        if absent:
            missing.append(f"camera {cam!r}: {', '.join(absent)}")
            continue
        out[cam] = [read_target_image(p) for p in paths]
    if missing:
        raise TomoreconError(f"images: every camera needs all {n_views} view(s) of the target; "
                             f"missing: {'; '.join(missing)}")
    return out


# --- synthetic target sets -----------------------------------------------------------------


def write_target_set(out_dir: str | Path, target: CalibrationTarget, images: Sequence,
                     rig=None, *, overwrite: bool = False,
                     manifest: dict | None = None) -> Path:
    """Write rendered target images, the target and their truth as one set.

    Parameters
    ----------
    out_dir : str or Path
        Absent, empty, an earlier ``synth-target`` output, or anything (but a
        file, the current or the home folder) with ``overwrite``.
    target : CalibrationTarget
    images : list of list of TargetImage
        ``images[view][camera]``, from
        :func:`tomorecon.synthesis.targets.render_target_images`.
    rig : CameraRig, optional
        The rig that rendered them, saved to ``truth/rig.toml``.
    overwrite : bool
    manifest : dict, optional
        Extra keys for ``manifest.json``.

    Returns
    -------
    Path
        ``out_dir/manifest.json``.
    """
    from tomorecon.io.output_set import MANIFEST, OutputSet
    from tomorecon.io.rig_files import save_rig

    names = _camera_names(images)
    truth: dict[str, np.ndarray] = {"cameras": np.array(names)}
    for view, row in enumerate(images):
        truth[f"view{view}/world_mm"] = row[0].world
        truth[f"view{view}/ids"] = row[0].ids
        for im in row:
            truth[f"{im.camera_name}/view{view}/points_px"] = im.points_px
            truth[f"{im.camera_name}/view{view}/in_frame"] = im.in_frame
    with OutputSet(out_dir, "synth-target", overwrite=overwrite,
                   option="argument -o/--out", overwrite_option="--overwrite") as out:
        d = out.dir
        save_target_images(d, target, images)
        (d / "truth").mkdir()
        save_npz(d / "truth" / "dots.npz", **truth)
        if rig is not None:
            save_rig(rig, d / "truth" / "rig.toml")
        out.manifest.update({"cameras": names, "n_views": len(images),
                             "image_pattern": "{camera}/view{view:02d}.tif",
                             **(manifest or {})})
    return out.final(MANIFEST)


def _camera_names(images: Sequence) -> list[str]:
    """The camera names of ``images[view][camera]``, checked to differ."""
    if not images or not images[0]:
        raise TomoreconError("images: nothing to write")
    names = [im.camera_name for im in images[0]]
    if len(set(names)) != len(names):
        raise TomoreconError(f"images: camera names must differ, got {names}")
    return names


def save_target_images(folder: str | Path, target: CalibrationTarget,
                       images: Sequence) -> list[str]:
    """Write a target and its images into an existing folder, without their truth.

    Writes ``folder/target.toml`` and ``folder/{camera}/view{NN}.tif``: 16-bit
    TIFF (8-bit for 8-bit images), one per camera and view, the layout
    :func:`read_target_images` reads with the pattern
    ``"folder/{camera}/view{view:02d}.tif"``. The part of
    :func:`write_target_set` that a calibration folder of a recording shares
    (``tomorecon synth-recording``); the caller makes it whole or not at all
    (an :class:`~tomorecon.io.output_set.OutputSet`'s folder).

    Parameters
    ----------
    folder : str or Path
        An existing folder without the camera folders.
    target : CalibrationTarget
    images : list of list of TargetImage
        ``images[view][camera]``, from
        :func:`tomorecon.synthesis.targets.render_target_images`.

    Returns
    -------
    list of str
        The camera names, in the images' order.

    Raises
    ------
    TomoreconError
        For no images or cameras of the same name.
    """
    import tifffile

    names = _camera_names(images)
    d = Path(folder)
    save_target(target, d / "target.toml")
    for name in names:
        (d / name).mkdir()
    for view, row in enumerate(images):
        for im in row:
            img = np.asarray(im.image)  # 8-bit images as 8-bit files, others 16-bit
            if img.dtype != np.uint8:
                img = img.astype(np.uint16)
            tifffile.imwrite(d / im.camera_name / f"view{view:02d}.tif", img,
                             photometric="minisblack", metadata=None)
    return names
