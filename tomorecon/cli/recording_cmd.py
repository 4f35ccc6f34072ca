"""``tomorecon synth-recording``: a synthetic case written out as a lab recording."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from tomorecon.cli._common import _int_at_least, add_memory_argument, memory_limit, nonneg_int

# two frames at least: a recording of one frame has no motion to measure
_n_frames = _int_at_least(2, "frames")


def add_synth_recording_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "synth-recording",
        **common,
        help="write a synthetic case as a lab recording (TIFF per camera and frame, target "
             "images), its ground truth kept apart",
        description=(
            "Read a TOML case file and write what a lab's acquisition leaves on disk: "
            "RUN/CAMERA/BNNNNN.tif (16-bit TIFF, 8-bit for 8-bit cases) for frames 0 to N-1, "
            "the calibration target and its images in RUN/calibration/ (as synth-target "
            "renders them), RUN/recording.toml (image pattern, cameras, frames, time between "
            "frames, bit depth, the set-up's illuminated volume and voxel size) and "
            "manifest.json. No particle, rig or true volume goes into RUN: the ground truth "
            "(case.toml, rig_true.toml, particles.npz, volume_NNNNN.npz per frame) goes to "
            "TRUTH, a folder apart. Both are written whole or not at all; each may be new, "
            "empty or an earlier output of this command, which is replaced whole. Then "
            "process RUN as a lab would: tomorecon calibrate, reconstruct --images, "
            "piv --volumes (the summary prints the commands)."
        ),
    )
    p.add_argument("case", metavar="CASE.toml", help="the case file")
    p.add_argument("--frames", required=True, type=_n_frames, metavar="N",
                   help="number of frames to record, >= 2 (a time step of the case's flow "
                        "apart)")
    p.add_argument("-o", "--out", required=True, metavar="RUN",
                   help="the recording's folder")
    p.add_argument("--truth", required=True, metavar="TRUTH",
                   help="the ground truth's folder, apart from RUN")
    p.add_argument("--target", default=None, metavar="TARGET.toml",
                   help="the calibration target (default: one sized to the case's volume)")
    p.add_argument("--seed", type=nonneg_int, default=None, metavar="S",
                   help="override the case's seed")
    p.add_argument("--overwrite", action="store_true",
                   help="replace RUN and TRUTH whole even if they are not earlier "
                        "synth-recording outputs")
    p.add_argument("--no-truth-volumes", action="store_true",
                   help="leave the true volumes out of TRUTH (particles and rig only)")
    add_memory_argument(p)
    p.set_defaults(func=run_synth_recording)


def run_synth_recording(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from tomorecon.io.cases import load_case
    from tomorecon.io.recording_files import (
        RECORDING_FILE,
        check_recording_targets,
        read_recording,
        write_recording,
    )
    from tomorecon.io.target_files import load_target
    from tomorecon.synthesis.frames import CaseFrames

    # both folders before anything is rendered: a bad one fails at once
    check_recording_targets(args.out, args.truth, overwrite=args.overwrite,
                            option="argument -o/--out", truth_option="argument --truth",
                            overwrite_option="--overwrite")
    case = load_case(args.case)
    if args.seed is not None:
        case = replace(case, seed=args.seed)
    target = load_target(args.target) if args.target is not None else None
    frames = CaseFrames(case, args.frames, max_memory=memory_limit(args))
    write_recording(frames, args.out, args.truth, target=target,
                    truth_volumes=not args.no_truth_volumes, overwrite=args.overwrite,
                    case_file=args.case)
    run, truth = Path(args.out), Path(args.truth)
    rec = read_recording(run / RECORDING_FILE)
    names = rec["cameras"]
    h, w = frames.image_shapes[0]
    sizes = (f"{w} x {h} px" if len(set(frames.image_shapes)) == 1 else
             ", ".join(f"{c} {sw} x {sh} px" for c, (sh, sw)
                       in zip(names, frames.image_shapes, strict=True)))
    bits = 8 if rec["bit_depth"] == 8 else 16
    print(f"case {case.name} (seed {case.seed}): {rec['n_frames']} frames, dt {rec['dt']}, "
          f"from {len(names)} cameras ({', '.join(names)}) of {sizes}, "
          f"{rec['bit_depth']}-bit")
    print(f"recording: {rec['n_frames'] * len(names)} {bits}-bit TIFF images, the calibration "
          f"target and its images, {RECORDING_FILE} and manifest.json in {run}")
    volumes = "" if args.no_truth_volumes else ", the true volumes"
    print(f"truth (for checking only): the case, the true rig, the particles{volumes} and "
          f"manifest.json in {truth}")

    def q(path) -> str:
        return shlex.quote(str(path))

    cal = rec["calibration"]
    print(f"next: tomorecon calibrate --target {q(run / cal['target'])} "
          f"--images {q(run / cal['images'])} -o rig.toml")
    cam = rec.get("camera", {})
    pre = ""
    if "dark_level" in cam and "read_noise" in cam:  # the camera's offset; zero below 3 sigma
        pre = (f" --offset {cam['dark_level']:g} --threshold {3.0 * cam['read_noise']:g}")
    print(f"      tomorecon reconstruct --rig rig.toml --images {q(run / rec['images'])} "
          f"--volume {q(rec['volume'])} --voxel {q(rec['voxel'])}{pre} --dt {q(rec['dt'])} "
          f"-o volumes.zarr")
    print("      tomorecon piv --volumes volumes.zarr -o vectors.zarr --figures figures")
    return 0
