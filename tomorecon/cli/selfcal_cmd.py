"""``tomorecon selfcal``: volume self-calibration of a rig on a case's particle images."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tomorecon.cli._common import UsageError, load_rig_option
from tomorecon.core.errors import TomoreconError


def _positive_int(option: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
        return value
    parse.__name__ = option
    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def _nonneg_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


#: The figures ``--figures`` writes.
FIGURES = ("disparity_before.png", "disparity_after.png", "disparity_history.png")


def add_selfcal_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "selfcal",
        **common,
        help="correct a rig by volume self-calibration on a case's particle images",
        description=(
            "Render FRAMES fresh seedings of the case with the case's true rig (its [rig], "
            "which renders the images, calibration error or not), detect the particles, "
            "triangulate them with the rig to correct (--rig, or else the rig the case's "
            "reconstruction uses, with its declared [calibration_error]), collect the "
            "disparities in sub-volumes, correct the cameras and repeat (Wieneke 2008). "
            "Prints the disparity per pass and camera and writes the corrected rig, with its "
            "provenance, to OUT (.toml or .json), and with --figures the disparity maps "
            "before and after."
        ),
    )
    p.add_argument("--case", required=True, metavar="CASE.toml",
                   help="the case whose particle images calibrate the rig")
    p.add_argument("--rig", default=None, metavar="RIG.toml",
                   help="the rig to correct (.toml or .json); default the case's "
                        "reconstruction rig")
    p.add_argument("-o", "--out", required=True, metavar="RIG_CORRECTED.toml",
                   help="where to write the corrected rig (.toml or .json)")
    p.add_argument("--frames", type=_positive_int("--frames"), default=10, metavar="N",
                   help="particle images to render and pool (default 10)")
    p.add_argument("--epsilon", type=_positive_float, default=2.0, metavar="PX",
                   help="starting allowed triangulation error, px (default 2; about the "
                        "calibration error expected, or more)")
    p.add_argument("--iterations", type=_nonneg_int, default=8, metavar="N",
                   help="most corrections (default 8)")
    p.add_argument("--bins", default="5x5x3", metavar="NXxNYxNZ",
                   help="sub-volumes along x, y, z (default 5x5x3)")
    p.add_argument("--seed", type=_nonneg_int, default=None, metavar="S",
                   help="seed of the calibration frames and the fit (default from the "
                        "case's seed)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="write the disparity maps before and after as PNGs to DIR")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT (and the figures) if they exist")
    p.set_defaults(func=run_selfcal)


def parse_bins(text: str) -> tuple[int, int, int]:
    """``5x5x3`` as ``(5, 5, 3)``."""
    parts = text.lower().split("x")
    try:
        bins = tuple(int(s) for s in parts)
    except ValueError:
        bins = ()
    if len(bins) != 3 or min(bins) < 1:
        raise UsageError(f"argument --bins: expected NXxNYxNZ such as 5x5x3, got {text!r}")
    return bins  # type: ignore[return-value]


def _check_out(path: Path, overwrite: bool) -> None:
    if path.suffix not in (".toml", ".json"):
        raise TomoreconError(f"argument -o/--out: {str(path)!r} must end in .toml or .json")
    if path.is_dir():
        raise TomoreconError(f"argument -o/--out: {str(path)!r} is a directory")
    if path.exists() and not overwrite:
        raise TomoreconError(f"argument -o/--out: {str(path)!r} exists; give --overwrite to "
                             f"replace it")
    if not path.parent.is_dir():
        raise TomoreconError(f"argument -o/--out: no such folder {str(path.parent)!r}")


def _cameras_line(values) -> str:
    return ", ".join(f"{v:.3f}" for v in values)


def run_selfcal(args: argparse.Namespace) -> int:
    from tomorecon.camera.selfcal import self_calibrate
    from tomorecon.io.cases import load_case
    from tomorecon.io.rig_files import save_rig
    from tomorecon.io.writers import atomic_path
    from tomorecon.synthesis.case import render_calibration_frames, used_rig

    out = Path(args.out)
    _check_out(out, args.overwrite)
    bins = parse_bins(args.bins)
    figdir = None if args.figures is None else Path(args.figures)
    if figdir is not None:
        if figdir.exists() and not figdir.is_dir():
            raise TomoreconError(f"argument --figures: {str(figdir)!r} is not a folder")
        for name in FIGURES:
            if (figdir / name).exists() and not args.overwrite:
                raise TomoreconError(f"argument --figures: {str(figdir / name)!r} exists; "
                                     f"give --overwrite to replace it")
    if not Path(args.case).is_file():
        raise TomoreconError(f"argument --case: no such file {args.case!r}")
    case = load_case(args.case)
    grid = case.volume.build()
    true_rig = case.rig.build(grid.center)
    if args.rig is not None:
        rig = load_rig_option(args.rig)
        if len(rig) != len(true_rig):
            raise TomoreconError(f"argument --rig: the rig has {len(rig)} cameras, the case "
                                 f"{len(true_rig)}")
        for c, (a, b) in enumerate(zip(rig, true_rig, strict=True)):
            if tuple(a.image_size) != tuple(b.image_size):
                raise TomoreconError(f"argument --rig: camera {c} ({a.name!r}) records "
                                     f"{a.image_size[0]} x {a.image_size[1]} px, the case's "
                                     f"{b.image_size[0]} x {b.image_size[1]} px")
        source = str(args.rig)
    else:
        rig = used_rig(case, true_rig)
        source = f"case {case.name!r} reconstruction rig"
    images, _ = render_calibration_frames(case, args.frames, rng=args.seed)

    def report(it) -> None:
        print(f"pass {it.iteration}: epsilon {it.epsilon_px:.3g} px, {it.n_matches} matches; "
              f"disparity RMS per camera {_cameras_line(it.rms_px)} px, max "
              f"{_cameras_line(it.max_px)} px", flush=True)

    result = self_calibrate(rig, images, grid, epsilon_px=args.epsilon, bins=bins,
                            max_iterations=args.iterations,
                            rng=case.seed if args.seed is None else args.seed,
                            callback=report)
    own = {
        "method": "volume self-calibration (Wieneke 2008, doi:10.1007/s00348-008-0521-5)",
        "source_rig": source,
        "case": str(args.case),
        "frames": args.frames,
        "bins": list(bins),
        "epsilon_px": args.epsilon,
        "passes": len(result.iterations),
        "best_pass": result.best_iteration,
        "disparity_rms_before_px": result.before.rms_px.tolist(),
        "disparity_max_before_px": result.before.max_px.tolist(),
        "disparity_rms_after_px": result.after.rms_px.tolist(),
        "disparity_max_after_px": result.after.max_px.tolist(),
    }
    # the calibration it corrects keeps its own keys; self-calibration adds selfcal_*
    provenance = {**rig.provenance, **{f"selfcal_{k}": v for k, v in own.items()}}
    corrected = type(result.rig)(result.rig.cameras, provenance=provenance)
    with atomic_path(out) as tmp:
        save_rig(corrected, tmp)
    print(f"disparity RMS before {_cameras_line(result.before.rms_px)} px, after "
          f"{_cameras_line(result.after.rms_px)} px (pass {result.best_iteration}); wrote {out}")
    if result.best_iteration == 0 and len(result.iterations) > 1:
        print(f"note: no correction lowered the disparity, the rig is written unchanged; the "
              f"matches need an --epsilon above the largest disparity (now {args.epsilon:g} "
              f"px)")
    if figdir is not None:
        from tomorecon.viz.selfcal_figures import plot_disparity_history, plot_disparity_maps

        figdir.mkdir(parents=True, exist_ok=True)
        names = [c.name for c in rig]
        for fname, (what, maps) in zip(FIGURES, (("before", result.before),
                                                 ("after", result.after)), strict=False):
            plot_disparity_maps(maps, figdir / fname, names=names,
                                title=f"disparity {what} self-calibration")
        plot_disparity_history(result, figdir / FIGURES[2], names=names)
        print(f"wrote {', '.join(FIGURES)} to {figdir}")
    return 0
