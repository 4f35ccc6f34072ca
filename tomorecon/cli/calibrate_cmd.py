"""``tomorecon calibrate``: fit a camera rig to images of a calibration target."""

from __future__ import annotations

import argparse
import datetime
import re
from pathlib import Path

import numpy as np

from tomorecon.cli._common import UsageError, format_grid
from tomorecon.core.errors import TomoreconError

_RIG_SUFFIXES = (".toml", ".json")


def add_calibrate_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "calibrate",
        **common,
        help="calibrate a camera rig from images of a dot-grid target",
        description=(
            "Find the dots of the calibration target TARGET.toml in every camera's image of "
            "every view (the files PATTERN names, with the fields {camera} and {view}), fit one "
            "camera model per camera to the dots' world and image positions, print the fit "
            "(dots, outliers dropped, RMS reprojection error in px, overall and per plane), "
            "and write the rig, with the fit's provenance, to RIG.toml. The pinhole model is "
            "OpenCV's with lens distortion (and, with --tilt, a Scheimpflug sensor tilt); the "
            "polynomial is Soloff et al.'s (cubic in X, Y, quadratic in Z), which needs the "
            "target on at least 3 Z planes."
        ),
    )
    p.add_argument("--target", required=True, metavar="TARGET.toml",
                   help="the calibration target (as written by 'tomorecon synth-target')")
    p.add_argument("--images", required=True, metavar="PATTERN",
                   help="the target images, a path with {camera} and {view} fields, e.g. "
                        "'images/{camera}_view{view}.png'")
    p.add_argument("--model", choices=("pinhole", "polynomial"), default="pinhole",
                   help="camera model (default pinhole)")
    p.add_argument("--tilt", action="store_true",
                   help="pinhole: fit a Scheimpflug (tilted-sensor) lens")
    p.add_argument("--distortion", default=None, metavar="TERMS",
                   help="pinhole: the distortion terms to fit among k1,k2,p1,p2,k3, or 'none' "
                        "(default k1,k2)")
    p.add_argument("--equal-focal", action="store_true",
                   help="pinhole: tie fx = fy (square pixels)")
    p.add_argument("--pixel-pitch", default="10 um", metavar="SIZE",
                   help="pixel size kept on the cameras, with a unit (default '10 um')")
    p.add_argument("--outlier-sigma", type=float, default=5.0, metavar="K",
                   help="drop dots whose residual exceeds K robust standard deviations and "
                        "refit (default 5; 0 keeps every dot)")
    p.add_argument("-o", "--out", required=True, metavar="RIG.toml",
                   help="the rig file to write (.toml or .json)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing rig file")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="write two figures per camera: DIR/target_<camera>.png (its first "
                        "target image with the matched dots and the world axes) and "
                        "DIR/residuals_<camera>.png (the fit's residuals)")
    p.set_defaults(func=run_calibrate)


def _file_part(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "camera"


def run_calibrate(args: argparse.Namespace) -> int:
    from tomorecon.camera.calibration import calibrate_rig, parse_distortion
    from tomorecon.camera.target_detection import find_target_points
    from tomorecon.io.rig_files import save_rig
    from tomorecon.io.target_files import load_target, read_target_images
    from tomorecon.io.units import parse_quantity
    from tomorecon.io.writers import atomic_path

    out = Path(args.out)
    if out.suffix.lower() not in _RIG_SUFFIXES:
        raise UsageError(f"argument -o/--out: must name a .toml or .json file, got {args.out!r}")
    if out.exists() and not args.overwrite:
        raise UsageError(f"argument -o/--out: {args.out!r} exists; pass --overwrite to "
                         f"replace it")
    if not out.parent.is_dir():
        raise UsageError(f"argument -o/--out: no such folder {str(out.parent)!r}")
    if args.model == "polynomial":
        for option, given in (("--tilt", args.tilt), ("--distortion", args.distortion),
                              ("--equal-focal", args.equal_focal)):
            if given:
                raise UsageError(f"argument {option}: applies to --model pinhole only")
    if args.distortion is not None:
        try:
            parse_distortion(args.distortion)  # before the images are read, not after
        except TomoreconError as exc:
            raise UsageError(f"argument --distortion: {exc}") from None
    if not (np.isfinite(args.outlier_sigma) and (args.outlier_sigma == 0
                                                 or args.outlier_sigma >= 1)):
        raise UsageError(f"argument --outlier-sigma: must be 0 (off) or a number >= 1, got "
                         f"{args.outlier_sigma!r}")
    pitch = parse_quantity("argument --pixel-pitch", args.pixel_pitch, "length")
    if not pitch > 0:
        raise UsageError(f"argument --pixel-pitch: must be positive, got {args.pixel_pitch!r}")
    if not Path(args.target).is_file():
        raise UsageError(f"argument --target: no such file {args.target!r}")
    figures = None
    if args.figures is not None:
        figures = Path(args.figures)
        if figures.exists() and not figures.is_dir():
            raise UsageError(f"argument --figures: {args.figures!r} is not a folder")

    target = load_target(args.target)
    images = read_target_images(args.images, target)
    matches, sizes, first = {}, {}, {}
    for camera, views in images.items():
        found = [find_target_points(img, target, view, camera_name=camera)
                 for view, img in enumerate(views)]
        first[camera] = (views[0], found[0])
        matches[camera] = (np.concatenate([m.world for m in found]),
                           np.concatenate([m.image for m in found]),
                           np.concatenate([m.plane for m in found]))
        h, w = np.asarray(views[0]).shape[:2]
        sizes[camera] = (int(w), int(h))
    options = {"outlier_sigma": args.outlier_sigma or None}
    if args.model == "pinhole":
        options.update(tilt=args.tilt, equal_focal=args.equal_focal,
                       distortion=args.distortion if args.distortion is not None else "k1k2")
    date = datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()
    result = calibrate_rig(matches, sizes, model=args.model, pixel_pitch=pitch,
                           target=str(args.target), date=date, **options)

    with atomic_path(out) as tmp:  # the rig is written completely or not at all
        save_rig(result.rig, tmp)
    written = [out]
    if figures is not None:
        from tomorecon.viz.calibration_figures import residual_figure, target_figure

        figures.mkdir(parents=True, exist_ok=True)
        for cal in result:
            path = figures / f"target_{_file_part(cal.name)}.png"
            target_figure(*first[cal.name], path)
            written.append(path)
            path = figures / f"residuals_{_file_part(cal.name)}.png"
            residual_figure(cal, path)
            written.append(path)

    planes = list(dict.fromkeys(k for cal in result for k in cal.rms_per_plane))
    header = ["camera", "dots", "outliers", "rms px", *[f"plane {k}" for k in planes]]
    rows = [[cal.name, str(cal.n_points), str(cal.n_outliers), f"{cal.rms_px:.4f}",
             *[f"{cal.rms_per_plane[k]:.4f}" if k in cal.rms_per_plane else "-"
               for k in planes]] for cal in result]
    print(f"{args.model} fit of {len(result)} cameras to the target {args.target}")
    print(format_grid(header, rows))
    print(f"wrote {', '.join(str(p) for p in written)}")
    return 0

