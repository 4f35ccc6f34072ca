"""``tomorecon reconstruct --images``: a recorded series of frames into a Zarr volume store.

The command-line side of :func:`tomorecon.pipeline.series.reconstruct_series`:
the images (:class:`tomorecon.io.frame_files.ImageSeries`), the rig, the volume
and the preprocessing from the options or a run file (``--config RUN.toml``,
:mod:`tomorecon.io.series_files`), the store
(:class:`tomorecon.io.volume_store.VolumeStore`), and the table at the end.
Exit status 3 when some frames failed: they are not marked done, so running the
same command again retries them and skips the rest.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tomorecon.cli._common import UsageError, dump_json, format_table, load_rig_option, memory_limit
from tomorecon.core.errors import TomoreconError

#: Exit status of a series in which some frames failed.
RUN_FAILED = 3

#: What the preprocessing options set, as (dest, PreprocessConfig key).
_PREPROCESS_OPTIONS = (("offset", "offset"), ("local_background", "local_background"),
                       ("normalise", "normalise"), ("smooth", "smooth"),
                       ("threshold", "threshold"))


def add_series_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the recorded form of ``reconstruct``."""
    g = p.add_argument_group(
        "recorded images (--images or --config)",
        "Reconstruct every frame of recorded camera images with a calibrated rig into a Zarr "
        "store OUT.zarr (one volume per frame, coordinates in mm; open it with "
        "xarray.open_zarr). A killed run resumes: frames already in OUT.zarr are skipped.")
    g.add_argument("--images", default=None, metavar="PATTERN",
                   help="image files with a {camera} and a {frame} field, e.g. "
                        "'run/cam{camera}/B{frame:05d}.tif' (TIFF 8/12/16-bit or PNG); without "
                        "{frame}, one multi-page TIFF per camera")
    g.add_argument("--config", default=None, metavar="RUN.toml",
                   help="a run file holding these options (the command line wins)")
    g.add_argument("--volume", default=None, metavar='"X0 X1 Y0 Y1 Z0 Z1 mm"',
                   help="the reconstructed box in world coordinates")
    g.add_argument("--voxel", default=None, metavar="SIZE", help="voxel edge, e.g. 0.1mm")
    g.add_argument("--frames", default=None, metavar="A:B",
                   help="frames A to B-1 (either end optional), A, or A,B,C (default: all)")
    g.add_argument("--dt", default=None, metavar="TIME",
                   help="time between frames, e.g. 1ms, stored for 'tomorecon piv --volumes'")
    g.add_argument("--vti", default=None, metavar="DIR",
                   help="also write each frame's volume as DIR/frame_NNNNN.vti for ParaView")
    g.add_argument("--workers", default=None, metavar="N",
                   help="local Dask worker processes (default: one per core); 0 runs the frames "
                        "in this process without Dask")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on the Dask cluster of this scheduler (tcp://host:8786) instead; "
                        "its workers must see the images and OUT.zarr at the same paths")
    pre = p.add_argument_group(
        "preprocessing (recorded images)",
        "Applied in this order, each step optional, each named in the store's provenance.")
    pre.add_argument("--offset", default=None, metavar="COUNTS",
                     help="subtract a constant dark level")
    pre.add_argument("--subtract-minimum", default=None, metavar="none|series|sliding:N",
                     help="subtract each pixel's minimum over the series, or over a sliding "
                          "window of N frames")
    pre.add_argument("--local-background", default=None, metavar="PX",
                     help="subtract a local background: the minimum over PX x PX pixels, "
                          "smoothed over as many")
    pre.add_argument("--normalise", default=None, choices=("none", "cameras"),
                     help="scale the cameras to the same mean intensity")
    pre.add_argument("--smooth", default=None, metavar="SIGMA",
                     help="Gaussian smoothing, sigma in px (0.7 is about a 3 x 3 kernel)")
    pre.add_argument("--threshold", default=None, metavar="COUNTS",
                     help="counts at or below it are zero, the reduction's zero measurements "
                          "(default 0)")


def series_requested(args: argparse.Namespace) -> bool:
    return args.images is not None or args.config is not None


def _number(option: str, text: str | None, kind=float, minimum: float | None = None):
    if text is None:
        return None
    try:
        value = kind(text)
    except ValueError:
        raise UsageError(f"argument {option}: expected a number, got {text!r}") from None
    if minimum is not None and value < minimum:
        raise UsageError(f"argument {option}: must be >= {minimum:g}, got {text}")
    return value


def _settings(args: argparse.Namespace) -> dict:
    """The run's settings: the run file's values, overridden by the command line."""
    from tomorecon.io.series_files import load_series_file, parse_box, parse_length
    from tomorecon.io.units import parse_quantity_text

    file = None
    if args.config is not None:
        try:
            file = load_series_file(args.config)
        except TomoreconError as exc:
            raise UsageError(f"argument --config: {exc}") from None

    def pick(cli, from_file):
        return cli if cli is not None else from_file

    s: dict = {}
    s["rig"] = pick(args.rig, None if file is None else file.rig)
    s["images"] = pick(args.images, None if file is None else file.images)
    s["frames"] = pick(args.frames, None if file is None else file.frames)
    box = None if file is None else file.box
    if args.volume is not None:
        try:
            box = parse_box("argument --volume", args.volume)
        except TomoreconError as exc:
            raise UsageError(str(exc)) from None
    s["box"] = box
    voxel = None if file is None else file.voxel
    if args.voxel is not None:
        voxel = parse_length("argument --voxel", args.voxel)
    if voxel is not None and not voxel > 0:
        raise UsageError(f"argument --voxel: must be > 0, got {args.voxel}")
    s["voxel"] = voxel
    s["out"] = pick(args.out, None if file is None else file.out)
    dt = None if file is None else file.dt
    if args.dt is not None:
        dt = parse_quantity_text("argument --dt", args.dt, "time")
    if dt is not None and not dt > 0:
        raise UsageError(f"argument --dt: must be > 0, got {args.dt}")
    s["dt"] = dt
    s["vti"] = pick(args.vti, None if file is None else file.vti)
    recon = {} if file is None else dict(file.reconstruction)
    run = {} if file is None else dict(file.run)
    s["method"] = args.method or recon.get("method", "smart")
    s["options"] = {}
    sweeps = args.sweeps if args.sweeps is not None else recon.get("n_sweeps")
    if sweeps is not None:
        s["options"]["n_sweeps"] = int(sweeps)
    if "relaxation" in recon:
        s["options"]["relaxation"] = float(recon["relaxation"])
    if s["options"] and s["method"] not in ("mart", "smart"):
        raise UsageError("argument --sweeps: applies only to --method mart or smart")
    if s["method"] in ("mart", "smart"):  # the solver's defaults, said in the store's run
        from tomorecon.solvers.config import ReconstructionConfig

        default = ReconstructionConfig()
        s["options"].setdefault("n_sweeps", default.n_sweeps)
        s["options"].setdefault("relaxation", default.relaxation)
    s["projector"] = args.projector or recon.get("projector", "auto")
    if s["projector"] == "full":
        raise UsageError("argument --projector: full is for synthetic cases; recorded frames "
                         "use auto, stored or onthefly")
    s["footprint"] = recon.get("footprint", "box")
    workers = _number("--workers", args.workers, int, 0)
    s["workers"] = workers if workers is not None else run.get("workers")
    s["scheduler"] = args.scheduler or run.get("scheduler")
    s["threads"] = args.threads if args.threads is not None else run.get("threads")
    if s["scheduler"] is not None and args.workers is not None:
        raise UsageError("argument --workers: not with --scheduler (the cluster has its own)")
    s["preprocess"] = _preprocess(args, None if file is None else file.preprocess)
    for name, option in (("rig", "--rig"), ("images", "--images"), ("box", "--volume"),
                         ("voxel", "--voxel"), ("out", "-o/--out")):
        if s[name] is None:
            example = {"box": ' "X0 X1 Y0 Y1 Z0 Z1 mm"', "voxel": " 0.1mm",
                       "out": " OUT.zarr"}.get(name, "")
            raise UsageError(f"argument {option}: required with --images{example}")
    return s


def _preprocess(args: argparse.Namespace, from_file):
    from dataclasses import replace

    from tomorecon.preprocess import PreprocessConfig, parse_subtract_minimum

    config = from_file if from_file is not None else PreprocessConfig()
    changes: dict = {}
    for dest, key in _PREPROCESS_OPTIONS:
        text = getattr(args, dest)
        if text is None:
            continue
        option = "--" + dest.replace("_", "-")
        if key == "normalise":
            changes[key] = text
        elif key == "local_background":
            changes[key] = _number(option, text, int, 1)
        else:
            changes[key] = _number(option, text, float, 0.0)
    if args.subtract_minimum is not None:
        try:
            mode, window = parse_subtract_minimum(args.subtract_minimum, "--subtract-minimum")
        except TomoreconError as exc:
            raise UsageError(f"argument {exc}") from None
        changes["subtract_minimum"] = mode
        if window is not None:
            changes["minimum_window"] = window
    try:
        return replace(config, **changes) if changes else config
    except TomoreconError as exc:
        text = str(exc)
        for key in changes:  # name the option the user typed, not the TOML key
            prefix = f"preprocess.{key}"
            if text.startswith(prefix):
                option = {"minimum_window": "subtract_minimum"}.get(key, key).replace("_", "-")
                text = f"argument --{option}" + text[len(prefix):]
                break
        raise UsageError(text) from None


def run_series(args: argparse.Namespace) -> int:
    """``reconstruct --images`` / ``--config``: the whole run."""
    from tomorecon.geometry.volume import VoxelGrid
    from tomorecon.io.frame_files import ImageSeries
    from tomorecon.pipeline.frame import rig_sigmas
    from tomorecon.pipeline.series import series_frames

    s = _settings(args)
    rig = load_rig_option(str(s["rig"]))
    if s["method"] == "ipr" and rig_sigmas(rig) is None:  # before anything is read or made
        raise UsageError("argument --method: ipr draws particles with each camera's particle "
                         "image width, which this rig lacks: measure it with tomorecon psf "
                         "--rig RIG --images PATTERN -o RIG_PSF.toml and pass that rig")
    try:
        source = ImageSeries(s["images"]).match_rig(rig)
    except TomoreconError as exc:
        raise UsageError(f"argument --images: {exc}") from None
    frames = series_frames(source.frames, s["frames"], "argument --frames")
    box = s["box"]
    grid = VoxelGrid.from_bounds(box[0::2], box[1::2], s["voxel"])
    return _run_into_store(args, s, source, rig, grid, frames, box)


def run_case_series(args: argparse.Namespace) -> int:
    """``reconstruct --case CASE.toml -o OUT.zarr``: a synthetic case's frames into a store.

    The case is a frame source like recorded images
    (:class:`tomorecon.synthesis.frames.CaseFrames`: frame k is frame 0's
    particles advected k time steps), reconstructed with its own rig (or
    ``--rig``), grid and method; its images are preprocessed as the synthetic
    path does (the background subtracted, zero at the case's zero threshold),
    unless the preprocessing options say otherwise.
    """
    from tomorecon.io.cases import load_case
    from tomorecon.pipeline.series import series_frames
    from tomorecon.preprocess import PreprocessConfig
    from tomorecon.synthesis.frames import CaseFrames

    for dest, option in (("volume", "--volume"), ("voxel", "--voxel")):
        if getattr(args, dest) is not None:
            raise UsageError(f"argument {option}: not with --case (the case file gives the "
                             f"volume)")
    if args.write_truth:
        raise UsageError("argument --write-truth: not with a .zarr store (the truth of a case "
                         "is 'tomorecon synth-recording --truth')")
    text = args.frames if args.frames is not None else "0:2"
    n_frames = _frames_needed(text)
    case = load_case(args.case)
    source = CaseFrames(case, n_frames, max_memory=memory_limit(args))
    frames = series_frames(source.frames, text, "argument --frames")
    rig = source.used_rig if args.rig is None else load_rig_option(args.rig)
    rc = case.reconstruction
    base = PreprocessConfig(offset=float(case.imaging.background),
                            threshold=float(case.zero_threshold))
    from tomorecon.pipeline.frame import rig_sigmas

    method = args.method or rc.method
    options = {}
    if method == "ipr" and rig_sigmas(rig) is None:  # the case's particle image width
        options = {"sigma_px": case.imaging.diameter_px / 4.0}
    if method in ("mart", "smart"):
        options = {"n_sweeps": int(args.sweeps if args.sweeps is not None else rc.n_sweeps),
                   "relaxation": float(rc.relaxation)}
    elif args.sweeps is not None:
        raise UsageError("argument --sweeps: applies only to --method mart or smart")
    projector = args.projector or "auto"
    if projector == "full":
        raise UsageError("argument --projector: full writes no store; use auto, stored or "
                         "onthefly with a .zarr output")
    workers = _number("--workers", args.workers, int, 0)
    if args.scheduler is not None and workers is not None:
        raise UsageError("argument --workers: not with --scheduler (the cluster has its own)")
    s = {"out": args.out, "dt": case.flow.dt, "vti": args.vti, "method": method,
         "options": options, "projector": projector, "footprint": rc.footprint,
         "workers": workers, "scheduler": args.scheduler, "threads": args.threads,
         "preprocess": _preprocess(args, base)}
    g = source.grid
    box = tuple(float(v) for pair in zip(*g.bounds, strict=True) for v in pair)
    return _run_into_store(args, s, source, rig, g, frames, box)


def _frames_needed(text: str) -> int:
    """How many frames of a case ``--frames`` asks for (a case has as many as one renders)."""
    s = text.strip()
    try:
        if ":" in s:
            b = s.partition(":")[2]
            if not b.strip():
                raise UsageError(f"argument --frames: a case has no last frame; give A:B, got "
                                 f"{text!r}")
            return max(int(b), 1)
        return max(int(v) for v in s.split(",")) + 1
    except ValueError:
        raise UsageError(f"argument --frames: expected A:B, A or A,B,C (frame numbers), got "
                         f"{text!r}") from None


def _run_into_store(args, s: dict, source, rig, grid, frames, box) -> int:
    """Fit the preprocessing, open (or resume) the store, run the series, report."""
    from tomorecon.io.volume_store import VolumeStore
    from tomorecon.pipeline.series import check_scheduler, reconstruct_series

    limit = memory_limit(args)
    if s["scheduler"] is not None:  # before anything is read or created
        check_scheduler(s["scheduler"])
    # series statistics (the minimum, the camera scales) over the whole recording, not just
    # the frames of this run: the minimum of a few frames still holds slow particles' light
    fitted = s["preprocess"].fit(source)
    run = {"source": source.describe(), "rig": {"cameras": [c.to_dict() for c in rig],
                                                "provenance": dict(rig.provenance)},
           "grid": {"origin_mm": grid.origin.tolist(), "voxel_mm": grid.voxel_size,
                    "shape": list(grid.shape), "box_mm": list(box)},
           "preprocess": fitted.provenance(), "method": s["method"],
           "options": s["options"], "projector": s["projector"], "footprint": s["footprint"]}
    store, resumed = VolumeStore.create_or_resume(
        s["out"], frames=frames, shape=grid.shape, origin_mm=grid.origin,
        voxel_mm=grid.voxel_size, run=run, dt=s["dt"], overwrite=args.overwrite,
        option="argument -o/--out")
    report = reconstruct_series(source, rig, grid, store, preprocess=fitted,
                                method=s["method"], options=s["options"], frames=frames,
                                projector=s["projector"], footprint=s["footprint"],
                                scheduler=s["scheduler"], n_workers=s["workers"],
                                threads=s["threads"], max_memory=limit)
    vti_written = _write_vti(store, grid, s["vti"], frames) if s["vti"] is not None else 0
    for line in report.errors:
        print(f"tomorecon: frame failed: {line}", file=sys.stderr)
    info = {"store": str(s["out"]), "resumed": resumed, **report.to_dict(),
            "frames": [frames[0], frames[-1], len(frames)], "grid_shape": list(grid.shape),
            "voxel_mm": grid.voxel_size, "origin_mm": grid.origin.tolist(),
            "preprocess": fitted.provenance(), "method": s["method"], "vti_written": vti_written,
            "source": source.describe()}
    if args.json:
        print(dump_json(info))
    else:
        _print_table(info, report, store, s)
    if report.errors:
        print(f"tomorecon: {len(report.errors)} frame(s) failed; run the same command again to "
              f"retry them (the frames done are kept)", file=sys.stderr)
        return RUN_FAILED
    if report.interrupted:
        return 130
    return 0


def _write_vti(store, grid, folder, frames) -> int:
    from tomorecon.io.vtk import export_volume_vtk

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    done = store.done_frames()
    n = 0
    for f in frames:
        if f in done:
            export_volume_vtk(store.read_frame(f), origin=grid.origin, voxel_size=grid.voxel_size,
                              path=folder / f"frame_{f:05d}.vti")
            n += 1
    return n


def _print_table(info: dict, report, store, s: dict) -> None:
    from tomorecon.cli.progress import format_duration

    steps = ", ".join(step["step"] for step in info["preprocess"]["steps"]) or "none"
    done = len(store.done_frames() & set(store.frames))
    rate = report.frames_per_minute
    corner = ", ".join(f"{v:g}" for v in info["origin_mm"])
    where = (f"cluster at {s['scheduler']}" if s["scheduler"] else
             "this process" if report.workers == 0 else f"{report.workers} local worker(s)")
    src = info["source"]
    what = (f"case {src['case']} (synthetic, seed {src['seed']})" if src.get("kind") == "synthetic"
            else f"{src.get('pattern')} ({src.get('format')}, {src.get('bit_depth')}-bit)")
    rows = [
        ("images", what),
        ("store", f"{info['store']} ({done} of {len(store.frames)} frames done"
                  + (", resumed" if info["resumed"] else "") + ")"),
        ("frames", f"{report.computed} reconstructed, {report.skipped} already in the store, "
                   f"{len(report.errors)} failed"),
        ("volume", f"{' x '.join(map(str, info['grid_shape']))} voxels of "
                   f"{info['voxel_mm']:g} mm, corner at ({corner}) mm"),
        ("preprocessing", steps),
        ("method", info["method"] + (f", {s['options']['n_sweeps']} sweeps"
                                     if "n_sweeps" in s["options"] else "")),
        ("ran on", where),
        ("time", f"{format_duration(report.seconds)}"
                 + (f", {rate:.2f} frames per minute" if rate else "")),
    ]
    if info["vti_written"]:
        rows.append(("vti", f"{info['vti_written']} file(s) in {s['vti']}"))
    print(format_table(rows))
