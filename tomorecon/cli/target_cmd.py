"""``tomorecon synth-target``: the calibration target images a case's rig would record."""

from __future__ import annotations

import argparse
from pathlib import Path

from tomorecon.cli._common import nonneg_int


def add_synth_target_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "synth-target",
        **common,
        help="render the calibration target images of a case's rig, with the true dot positions",
        description=(
            "Read a TOML case file, build its rig about the volume's centre and render what "
            "every camera records of a dot-grid calibration target at each of the target's "
            "Z positions, with the case's imaging (blur, background, noise, bit depth). Writes "
            "OUT/target.toml, OUT/CAMERA/viewNN.tif, the true dot image positions in "
            "OUT/truth/dots.npz, the rig in OUT/truth/rig.toml and manifest.json, whole or not "
            "at all. Without --target, a target sized to the volume: about 15 dots across it, "
            "a large fiducial at the origin, Z positions at the volume's front, centre and "
            "back. The target's dot planes must lie within the volume's depth."
        ),
    )
    p.add_argument("case", metavar="CASE.toml", help="the case file")
    p.add_argument("-o", "--out", required=True, metavar="OUT", help="output folder")
    p.add_argument("--target", default=None, metavar="TARGET.toml",
                   help="the calibration target (default: one sized to the case's volume)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT whole even if it is not an earlier synth-target output")
    p.add_argument("--seed", type=nonneg_int, default=None, metavar="S",
                   help="override the case's seed (the image noise)")
    p.set_defaults(func=run_synth_target)


def run_synth_target(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tomorecon.io.cases import load_case
    from tomorecon.io.output_set import check_target
    from tomorecon.io.target_files import load_target, write_target_set
    from tomorecon.synthesis.targets import render_case_target

    check_target(args.out, "synth-target", overwrite=args.overwrite,
                 option="argument -o/--out", overwrite_option="--overwrite")
    case = load_case(args.case)
    if args.seed is not None:
        case = replace(case, seed=args.seed)
    target = load_target(args.target) if args.target is not None else None
    target, rig, images = render_case_target(case, target)
    manifest = write_target_set(args.out, target, images, rig, overwrite=args.overwrite,
                                manifest={"case": case.name, "seed": case.seed})
    out = Path(args.out)
    n_cams, n_views = len(images[0]), len(images)
    zs = ", ".join(f"{z:g}" for z in target.z_positions_mm)
    levels = "" if target.n_levels == 1 else f", two levels {target.level_step_mm:g} mm apart"
    print(f"case {case.name} (seed {case.seed}): {target.n_dots[0]} x {target.n_dots[1]} dots at "
          f"{target.pitch_mm:g} mm pitch, {target.dot_diameter_mm:g} mm dots{levels}, "
          f"Z = {zs} mm")
    seen = ", ".join(f"{im.camera_name} {im.n_in_frame}" for im in images[0])
    print(f"dots in view (view 0): {seen}")
    bits = 8 if case.imaging.bit_depth == 8 else 16
    print(f"wrote {n_cams * n_views} {bits}-bit TIFF images ({n_cams} cameras x {n_views} views), "
          f"target.toml, truth/dots.npz, truth/rig.toml and {manifest.name} to {out}")
    print(f"calibrate with: tomorecon calibrate --target {out / 'target.toml'} "
          f"--images '{out / '{camera}' / 'view{view:02d}.tif'}' -o RIG.toml")
    return 0
