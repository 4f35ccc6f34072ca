"""A synthetic case written out as a lab recording, its truth kept apart.

:func:`write_recording` (``tomorecon synth-recording``) writes what a lab's
acquisition leaves on disk, and nothing a lab could not have, to one folder,
and the ground truth to another, for checking only.

The recording, ``RUN/`` (kind ``synth-recording``)::

    RUN/{camera}/B{frame:05d}.tif            16-bit TIFF (8-bit for 8-bit cases), per camera
                                             and frame
    RUN/calibration/target.toml              the calibration target
    RUN/calibration/{camera}/view{NN}.tif    the target images, as ``tomorecon synth-target``
                                             renders them
    RUN/recording.toml                       what the acquisition software records
    RUN/manifest.json

``recording.toml``, paths relative to ``RUN``::

    # tomorecon recording: the acquisition's record of the images in this folder. ...
    images = "{camera}/B{frame:05d}.tif"
    cameras = ["cam1", "cam2", "cam3", "cam4"]
    n_frames = 3
    dt = "0.001 s"
    bit_depth = 16
    # The set-up's illuminated volume and voxel size, as its light-sheet optics give them:
    # ...
    volume = "-1.8 1.8 -1.8 1.8 -0.45 0.45 mm"
    voxel = "0.09 mm"
    # The cameras' dark level and read noise, as a dark image or the data sheet gives them
    [camera]
    dark_level = 10.0
    read_noise = 1.0

    [calibration]
    target = "calibration/target.toml"
    images = "calibration/{camera}/view{view:02d}.tif"

``volume`` is the case grid's box, ``X0 X1 Y0 Y1 Z0 Z1`` (mm); with ``voxel``
it gives the case's grid again
(:meth:`VoxelGrid.from_bounds <tomorecon.geometry.VoxelGrid.from_bounds>`).

The truth, ``TRUTH/`` (kind ``synth-recording-truth``)::

    TRUTH/case.toml                 a copy of the case file (when one is given)
    TRUTH/rig_true.toml             the rig that rendered the images
    TRUTH/particles.npz             positions (n_frames, N, 3) mm, intensities (N,)
    TRUTH/volume_{frame:05d}.npz    the true volume of every frame (unless turned off):
                                    volume float32, origin_mm, voxel_size_mm
    TRUTH/manifest.json

Each folder is written whole or not at all
(:class:`tomorecon.io.output_set.OutputSet`). Both are checked before anything
is rendered; the truth is put in place first, then the recording, so a
recording in place always has its truth beside it (a failure between the two
swaps, rare, leaves a new truth beside the old recording).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tomorecon.core import progress
from tomorecon.core.errors import TomoreconError
from tomorecon.io.cases import read_toml_file
from tomorecon.io.writers import save_npz

if TYPE_CHECKING:
    from tomorecon.camera.targets import CalibrationTarget
    from tomorecon.synthesis.frames import CaseFrames

__all__ = ["CALIBRATION_IMAGES", "CALIBRATION_TARGET", "IMAGE_PATTERN", "RECORDING_FILE",
           "RECORDING_KEYS", "check_recording_targets", "read_recording", "recording_image",
           "write_recording"]

#: Above the cameras' dark level and read noise in ``recording.toml``.
_CAMERA_COMMENT = ("# The cameras' dark level (counts every pixel reads without light) and read "
                   "noise\n# (counts, RMS), as a dark image or the camera's data sheet gives them "
                   "(all cameras alike).")
#: The recording's description, in ``RUN``.
RECORDING_FILE = "recording.toml"
#: The frame images, relative to ``RUN``.
IMAGE_PATTERN = "{camera}/B{frame:05d}.tif"
#: The calibration target and its images, relative to ``RUN``.
CALIBRATION_TARGET = "calibration/target.toml"
CALIBRATION_IMAGES = "calibration/{camera}/view{view:02d}.tif"
#: The top-level keys of ``recording.toml``.
RECORDING_KEYS = ("images", "cameras", "n_frames", "dt", "bit_depth", "volume", "voxel",
                  "calibration")

_HEADER = ("# tomorecon recording: the acquisition's record of the images in this folder.\n"
           "# Paths are relative to this file's folder; dt is the time between frames.")
_SETUP_COMMENT = ("# The set-up's illuminated volume (X0 X1 Y0 Y1 Z0 Z1) and voxel size, as its\n"
                  "# light-sheet optics give them: values of the set-up, not measured from the "
                  "images.")


def check_recording_targets(out_dir: str | Path, truth_dir: str | Path, *,
                            overwrite: bool = False, option: str = "out_dir",
                            truth_option: str = "truth_dir",
                            overwrite_option: str = "overwrite=True") -> tuple[Path, Path]:
    """Check the recording's and the truth's folders before anything is rendered.

    Parameters
    ----------
    out_dir, truth_dir : str or Path
        The recording's and the truth's folders: each as
        :func:`tomorecon.io.output_set.check_target` accepts (kinds
        ``synth-recording`` and ``synth-recording-truth``), and apart: neither
        the same folder nor one inside the other.
    overwrite : bool
        Replace folders that are not earlier outputs of the same kind.
    option, truth_option, overwrite_option : str
        How the user names the two folders and the switch, for the messages
        (the CLI passes ``"argument -o/--out"``, ``"argument --truth"`` and
        ``"--overwrite"``).

    Returns
    -------
    (Path, Path)
        Both folders, resolved.

    Raises
    ------
    TomoreconError
        For a refused folder (naming its option), or folders not apart (naming
        ``truth_option``).
    """
    from tomorecon.io.output_set import check_target

    run = check_target(out_dir, "synth-recording", overwrite=overwrite, option=option,
                       overwrite_option=overwrite_option)
    truth = check_target(truth_dir, "synth-recording-truth", overwrite=overwrite,
                         option=truth_option, overwrite_option=overwrite_option)
    # the truth must not end up among the recording's files, nor the recording among the
    # truth's: each set replaces its folder whole
    if truth == run:
        how = "is the recording's folder"
    elif run in truth.parents:
        how = "lies inside the recording's folder"
    elif truth in run.parents:
        how = "contains the recording's folder"
    else:
        return run, truth
    raise TomoreconError(f"{truth_option}: {str(truth_dir)!r} {how} ({str(out_dir)!r}); the "
                         f"truth is kept apart from the recording: name a folder outside it")


def recording_image(image: np.ndarray, bit_depth: int, *, where: str = "image") -> np.ndarray:
    """A rendered image of integer counts as the integer array a camera's file holds.

    Parameters
    ----------
    image : ndarray, shape (height, width)
        Counts, integers in ``0 .. 2**bit_depth - 1`` (float32 from a frame source).
    bit_depth : int
        8 gives ``uint8``; anything up to 16 ``uint16`` (a 12-bit camera's files hold
        16-bit words).
    where : str
        Names the image in errors (``"camera 'cam1', frame 3"``).

    Returns
    -------
    ndarray, uint8 or uint16

    Raises
    ------
    TomoreconError
        For values that are not integers within the bit depth's range: the
        conversion would change them.
    """
    if not 1 <= int(bit_depth) <= 16:
        raise TomoreconError(f"bit_depth must be from 1 to 16, got {bit_depth}")
    img = np.asarray(image)
    top = 2 ** int(bit_depth) - 1
    if img.size and not (np.all(np.isfinite(img)) and np.all(img == np.round(img))
                         and img.min() >= 0 and img.max() <= top):
        raise TomoreconError(f"{where}: the values must be integer counts from 0 to {top} "
                             f"(bit depth {bit_depth}); got values from {float(np.min(img)):g} "
                             f"to {float(np.max(img)):g}, not all integers or out of range")
    return img.astype(np.uint8 if int(bit_depth) == 8 else np.uint16)


def _number(x: float) -> str:
    """A length as short text (10 significant digits, no minus zero)."""
    return f"{float(x) + 0.0:.10g}"


def _box_text(grid) -> tuple[str, str]:
    """``volume`` and ``voxel`` of ``recording.toml``: short, yet giving ``grid`` again."""
    from tomorecon.geometry.volume import VoxelGrid

    lo, hi = grid.bounds
    # a shift of a millionth of a voxel is what the short text's rounding may leave
    atol = 1e-6 * float(grid.voxel_size)
    for fmt in (_number, repr):  # short text first; the exact one if rounding moved the grid
        ends = [fmt(float(v) + 0.0) for pair in zip(lo, hi, strict=True) for v in pair]
        vox = fmt(float(grid.voxel_size))
        box = [float(e) for e in ends]
        again = VoxelGrid.from_bounds(box[0::2], box[1::2], float(vox))
        if again.shape == tuple(grid.shape) and np.allclose(again.origin, grid.origin,
                                                            rtol=0.0, atol=atol):
            break
    return " ".join(ends) + " mm", f"{vox} mm"


def _recording_text(frames: CaseFrames) -> str:
    from tomorecon.io.rig_files import to_toml

    volume, voxel = _box_text(frames.grid)
    acquisition = {"images": IMAGE_PATTERN, "cameras": list(frames.camera_names),
                   "n_frames": len(frames.frames), "dt": f"{frames.case.flow.dt:.10g} s",
                   "bit_depth": int(frames.bit_depth)}
    im = frames.case.imaging
    camera = {"camera": {"dark_level": float(im.background), "read_noise": float(im.read_noise)}}
    return "\n".join([
        to_toml(acquisition, header=_HEADER),
        to_toml({"volume": volume, "voxel": voxel}, header=_SETUP_COMMENT),
        to_toml(camera, header=_CAMERA_COMMENT),
        to_toml({"calibration": {"target": CALIBRATION_TARGET, "images": CALIBRATION_IMAGES}},
                header=""),
    ])


def read_recording(path: str | Path) -> dict:
    """The table of a ``recording.toml`` (or of ``RUN/recording.toml`` given ``RUN``).

    Returns
    -------
    dict
        The keys of :data:`RECORDING_KEYS`, as written (strings with units);
        ``calibration`` a table with ``target`` and ``images``.

    Raises
    ------
    TomoreconError
        For a missing or unreadable file, or one without those keys.
    """
    path = Path(path)
    if path.is_dir():
        path = path / RECORDING_FILE
    data = read_toml_file(path, "recording")
    missing = [k for k in RECORDING_KEYS if k not in data]
    cal = data.get("calibration")
    if isinstance(cal, dict):
        missing += [f"calibration.{k}" for k in ("target", "images") if k not in cal]
    if missing:
        raise TomoreconError(f"recording: {str(path)!r} has no {', '.join(missing)}")
    return data


def write_recording(frames: CaseFrames, out_dir: str | Path, truth_dir: str | Path, *,
                    target: CalibrationTarget | None = None, truth_volumes: bool = True,
                    overwrite: bool = False,
                    case_file: str | Path | None = None) -> tuple[Path, Path]:
    """Write a synthetic case's frames as a lab recording, and its truth apart.

    Parameters
    ----------
    frames : CaseFrames
        The case and its frames (``0 .. n_frames - 1``), each rendered as it is
        written, so memory holds one frame at a time.
    out_dir : str or Path
        The recording's folder (see the module's description).
    truth_dir : str or Path
        The truth's folder, apart from ``out_dir`` (neither inside the other).
    target : CalibrationTarget, optional
        The calibration target to render; default the one ``tomorecon
        synth-target`` sizes to the case's volume
        (:func:`tomorecon.synthesis.targets.default_target`).
    truth_volumes : bool
        Write every frame's true volume to the truth.
    overwrite : bool
        Replace folders that are not earlier outputs of the same kind.
    case_file : str or Path, optional
        The case file, copied to ``TRUTH/case.toml``.

    Returns
    -------
    (Path, Path)
        ``out_dir/manifest.json`` and ``truth_dir/manifest.json``.

    Raises
    ------
    TomoreconError
        For a refused folder or folders not apart (before anything is
        rendered), a target outside the volume's depth, or images that are
        not integer counts within the bit depth.
    """
    from tomorecon.io.output_set import MANIFEST, OutputSet
    from tomorecon.io.rig_files import save_rig
    from tomorecon.io.target_files import save_target_images
    from tomorecon.synthesis.frames import CaseFrames
    from tomorecon.synthesis.targets import render_case_target

    if not isinstance(frames, CaseFrames):
        raise TypeError(f"frames must be a CaseFrames, got {type(frames).__name__}")
    if case_file is not None and not Path(case_file).is_file():
        raise TomoreconError(f"case_file: no such file {str(case_file)!r}")
    check_recording_targets(out_dir, truth_dir, overwrite=overwrite)
    case, grid = frames.case, frames.grid
    target, _rig, target_images = render_case_target(case, target)
    names = list(frames.camera_names)
    n = len(frames.frames)
    with OutputSet(out_dir, "synth-recording", overwrite=overwrite) as run, \
            OutputSet(truth_dir, "synth-recording-truth", overwrite=overwrite,
                      option="truth_dir") as truth:
        # the truth's set is the inner one: it is swapped in first (see the module's notes)
        r, t = run.dir, truth.dir
        for name in names:
            (r / name).mkdir()
        positions, intensities = [], None
        with progress.task("writing frames", total=n, unit="frame") as bar:
            for frame in frames.frames:
                _write_frame(r, names, frames.read(frame), frames.bit_depth, frame)
                p = frames.particles(frame)
                positions.append(np.asarray(p.positions, dtype=np.float64))
                intensities = np.asarray(p.intensities, dtype=np.float64)
                if truth_volumes:
                    save_npz(t / f"volume_{frame:05d}.npz",
                             volume=np.asarray(frames.true_volume(frame), dtype=np.float32),
                             origin_mm=grid.origin, voxel_size_mm=np.array(grid.voxel_size))
                bar.advance()
        (r / "calibration").mkdir()
        save_target_images(r / "calibration", target, target_images)
        (r / RECORDING_FILE).write_text(_recording_text(frames), encoding="utf-8")
        save_rig(frames.rig, t / "rig_true.toml")
        save_npz(t / "particles.npz", positions=np.stack(positions), intensities=intensities)
        if case_file is not None:
            shutil.copyfile(case_file, t / "case.toml")
        # a lab's record: what was recorded, not how it was made
        run.manifest.update({"cameras": names, "n_frames": n, "bit_depth": frames.bit_depth,
                             "image_shapes": [list(s) for s in frames.image_shapes],
                             "image_pattern": IMAGE_PATTERN,
                             "calibration_images": CALIBRATION_IMAGES,
                             "n_views": len(target_images)})
        truth.manifest.update({
            "case": case.name, "seed": case.seed, "n_frames": n, "cameras": names,
            "n_particles": int(positions[0].shape[0]), "grid_shape": list(grid.shape),
            "origin_mm": grid.origin.tolist(), "voxel_size_mm": grid.voxel_size,
            "dt_s": case.flow.dt, "flow": case.flow.kind, "truth_volumes": bool(truth_volumes),
        })
    return run.final(MANIFEST), truth.final(MANIFEST)


def _write_frame(folder: Path, names: list[str], images: list, bit_depth: int,
                 frame: int) -> None:
    """One frame's images, one TIFF per camera."""
    import tifffile

    if len(images) != len(names):
        raise TomoreconError(f"frame {frame}: {len(images)} images for {len(names)} cameras")
    for name, image in zip(names, images, strict=True):
        img = recording_image(image, bit_depth, where=f"camera {name!r}, frame {frame}")
        # a camera of fewer bits than its container says so, as acquisition software does,
        # in MaxSampleValue (tag 281): readers then know the 12-bit range of a uint16 file
        extra = ([(281, "H", 1, 2 ** int(bit_depth) - 1, False)]
                 if 8 < int(bit_depth) < 16 else [])
        tifffile.imwrite(folder / name / f"B{frame:05d}.tif", img, photometric="minisblack",
                         metadata=None, extratags=extra)
