"""``tomorecon reconstruct``: a synthetic lattice instance or a camera case, reconstructed and
scored; ``--case CASE.toml -o OUT`` also writes the volume (``.vti``, ``.npz``) and the report."""

from __future__ import annotations

import argparse
import sys

from tomorecon.cli._common import (
    UsageError,
    add_memory_argument,
    dump_json,
    format_table,
    load_rig_option,
    memory_limit,
    nonneg_int,
    parse_int,
    pos_int,
)
from tomorecon.cli.series_cmd import (
    add_series_arguments,
    run_case_series,
    run_series,
    series_requested,
)
from tomorecon.geometry import GEOMETRY_NAMES
from tomorecon.io.output_set import MANIFEST
from tomorecon.solvers import METHODS
from tomorecon.theory.evidence import (
    Q_SHORT,
    certificate_finding,
    exact_finding,
    reconcile,
    threshold_finding,
)

#: Options of the recorded form only: their dest and how the user names them.
_SERIES_ONLY = (("volume", "--volume"), ("voxel", "--voxel"), ("frames", "--frames"),
                ("dt", "--dt"), ("vti", "--vti"), ("workers", "--workers"),
                ("scheduler", "--scheduler"), ("offset", "--offset"),
                ("subtract_minimum", "--subtract-minimum"),
                ("local_background", "--local-background"), ("normalise", "--normalise"),
                ("smooth", "--smooth"), ("threshold", "--threshold"))
#: The choices of ``--projector``; ``auto`` is the default.
PROJECTORS = ("stored", "onthefly", "auto", "full")
#: The output set of ``reconstruct -o``: its manifest's format is ``tomorecon.reconstruct``.
KIND = "reconstruct"
#: Options of the camera form only: their dest, how the user names them, why.
_CASE_ONLY = (
    ("out", "-o/--out", "a lattice instance has no voxel grid to write"),
    ("overwrite", "--overwrite", "it goes with -o/--out"),
    ("write_truth", "--write-truth", "it goes with -o/--out"),
    ("projector", "--projector", "lattice matrices are always stored"),
    ("threads", "--threads", "lattice instances run no compiled kernels"),
    ("rig", "--rig", "lattice geometries have no cameras"),
)


def add_reconstruct_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "reconstruct",
        **common,
        help="reconstruct a lattice instance, a camera case, or recorded images into a Zarr store",
        description=(
            "Lattice form (--geometry, --d, --particles): draw K particles on distinct cells "
            "of a lattice geometry, compute the measurements, reduce the system, reconstruct, "
            "and report reduced sizes, exact recovery, the uniqueness verdict (lp), quality Q, "
            "ghost cells, missed particles, status and time. Camera form (--case CASE.toml): "
            "render the case's images, build the weights (of the voxels the images leave "
            "possible; see --projector), reconstruct frame 0 and report "
            "Q against the true volume and the run time; with -o OUT also write the volume "
            "(volume.vti for ParaView, volume.npz), report.json, depth_profile.png and "
            "manifest.json. OUT is "
            "written whole or not at all; it may be new, empty or an earlier reconstruct "
            "output, which is replaced whole. Recorded form (--rig RIG.toml --images PATTERN "
            "--volume BOX --voxel SIZE -o OUT.zarr, or --config RUN.toml): preprocess and "
            "reconstruct every frame of recorded images into a Zarr store, in parallel on "
            "Dask; a killed run resumes where it stopped."
        ),
    )
    p.add_argument("--case", default=None, metavar="CASE.toml",
                   help="a synthetic camera case (data_synth/*.toml) instead of a lattice")
    p.add_argument("--geometry", default=None, choices=GEOMETRY_NAMES, metavar="NAME",
                   help="one of: " + ", ".join(GEOMETRY_NAMES))
    p.add_argument("--d", default=None, metavar="D", help="resolution parameter d")
    p.add_argument("--cameras", type=int, default=None, metavar="N",
                   help="camera count for 'square', 3 to 8 (default 4)")
    p.add_argument("--layers", type=int, default=None, metavar="L",
                   help="layer count for 'hexagon3-layers' (default d)")
    p.add_argument("--particles", type=int, default=None, metavar="K",
                   help="number of particles, on distinct cells")
    p.add_argument("--perturbed", action="store_true",
                   help="perturb the matrix (uniform in (0.9, 1.1), unit columns)")
    p.add_argument("--intensity", choices=("binary", "uniform"), default=None,
                   help="particle intensities: 1, or uniform in (0.5, 1.5) (default binary)")
    p.add_argument("--method", choices=METHODS, default=None,
                   help="reconstruction method (default lp; for --case the case's method)")
    p.add_argument("--sweeps", type=pos_int, default=None, metavar="S",
                   help="sweeps for mart/smart (default 50)")
    p.add_argument("--ghost-threshold", type=float, default=None, metavar="T",
                   help="intensity above which a cell counts as reconstructed (default 0.1)")
    p.add_argument("--exact-tol", type=float, default=None, metavar="E",
                   help="exact recovery means max |x - x_true| <= E (default 1e-6)")
    p.add_argument("--seed", type=nonneg_int, default=None, metavar="S",
                   help="random seed (default 0; a case file has its own)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("-o", "--out", "--output", dest="out", default=None, metavar="OUT",
                   help="--case: write volume.vti, volume.npz, report.json and "
                        "manifest.json to the folder OUT; --images: the Zarr store OUT.zarr")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT whole even if it is not an earlier reconstruct output")
    p.add_argument("--write-truth", action="store_true",
                   help="with -o: also write the case's true volume (truth.vti, truth.npz) "
                        "to compare against")
    p.add_argument("--projector", choices=PROJECTORS, default=None,
                   help="--case only: the reduced system's weights stored as a matrix "
                        "(stored), computed from the footprints in every sweep (onthefly), or "
                        "stored when they fit in the memory limit (auto, the default); full "
                        "builds the whole weight matrix first and reduces it (the reference "
                        "path, for comparisons; it also gives the seeding verdict)")
    p.add_argument("--rig", default=None, metavar="RIG.toml",
                   help="--case only: reconstruct with this rig (from 'tomorecon calibrate' or "
                        "'tomorecon selfcal') instead of the case's; the images are still the "
                        "case's, and the table says how far the rig is from the true one")
    p.add_argument("--threads", type=pos_int, default=None, metavar="N",
                   help="--case only: threads of the compiled kernels (default: every "
                        "available core)")
    add_series_arguments(p)
    add_memory_argument(p)
    p.set_defaults(func=run_reconstruct)



def run_reconstruct(args: argparse.Namespace) -> int:
    if series_requested(args):
        form = "--images" if args.images is not None else "--config"
        for opt in ("case", "geometry", "d", "particles", "cameras", "layers", "intensity",
                    "ghost_threshold", "exact_tol", "seed"):
            if getattr(args, opt) is not None:
                raise UsageError(f"argument --{opt.replace('_', '-')}: not with {form} "
                                 f"(recorded images)")
        for opt in ("perturbed", "write_truth"):
            if getattr(args, opt):
                raise UsageError(f"argument --{opt.replace('_', '-')}: not with {form} "
                                 f"(recorded images have no truth)")
        return run_series(args)
    if args.case is not None and args.out is not None and str(args.out).endswith(".zarr"):
        return run_case_series(args)  # a synthetic case as a frame source
    for dest, option in _SERIES_ONLY:
        if getattr(args, dest) is not None:
            raise UsageError(f"argument {option}: only with --images or --config (recorded "
                             f"images)")
    if args.case is not None:
        # the options of lattice instances: a case file says all of this itself
        for opt in ("geometry", "d", "particles", "cameras", "layers", "intensity",
                    "ghost_threshold", "exact_tol", "seed"):
            if getattr(args, opt) is not None:
                raise UsageError(f"argument --{opt.replace('_', '-')}: not with --case (the "
                                 f"case file says it)")
        if args.perturbed:
            raise UsageError("argument --perturbed: not with --case (camera weights are not "
                             "lattice matrices)")
        return _run_case(args)
    for opt, name, why in _CASE_ONLY:
        if getattr(args, opt) not in (None, False):
            raise UsageError(f"argument {name}: only with --case ({why})")
    args.intensity = args.intensity or "binary"
    args.ghost_threshold = 0.1 if args.ghost_threshold is None else args.ghost_threshold
    args.exact_tol = 1e-6 if args.exact_tol is None else args.exact_tol
    args.seed = 0 if args.seed is None else args.seed
    for opt in ("geometry", "d", "particles"):
        if getattr(args, opt) is None:
            raise UsageError(f"argument --{opt}: required (or give --case CASE.toml)")
    if args.method is None:
        args.method = "lp"
    from tomorecon.pipeline.lattice import run_lattice_instance

    d = parse_int("--d", args.d)
    options = {}
    if args.sweeps is not None:
        if args.method not in ("mart", "smart"):
            raise UsageError("argument --sweeps: applies only to --method mart or smart")
        options["n_sweeps"] = args.sweeps
    rep = run_lattice_instance(args.geometry, d, args.particles, args.method,
                               n_cameras=args.cameras, n_layers=args.layers,
                               perturbed=args.perturbed, seed=args.seed,
                               intensity=args.intensity, exact_tol=args.exact_tol,
                               ghost_threshold=args.ghost_threshold,
                               max_memory=memory_limit(args), **options)
    geom = rep.instance.geometry
    info = rep.to_dict()
    info["seed"] = args.seed
    findings = [exact_finding(info["exact"], info["max_error"])]
    if rep.verdict is not None:
        findings.append(certificate_finding(rep.verdict))
    if rep.seeding is not None:
        findings.append(threshold_finding(rep.seeding))
    info["verdict"] = reconcile(findings).to_dict()
    _warn(rep.seeding, certified_unique=rep.verdict is not None and rep.verdict.unique is True)
    if args.json:
        print(dump_json(info))
        return 0
    rows = [
        ("instance", f"{geom.name} d={d}, {geom.n_cameras} cameras, "
                     f"{'perturbed' if geom.perturbed else 'plain'} matrix, "
                     f"{info['particles']} particles ({args.intensity}), seed {args.seed}"),
        ("reduced system", f"{info['m_red']:,} x {info['n_red']:,} "
                           f"(full {geom.n_rays:,} x {geom.n_cells:,})"),
        ("method", args.method + (f" (HiGHS {rep.result.info.get('algorithm')})"
                                  if args.method == "lp" else "")),
        ("status", info["status"] if info["message"] == info["status"]
         else f"{info['status']}: {info['message']}"),
        ("exact", f"{'yes' if info['exact'] else 'no'} (max |x - x_true| = "
                  f"{info['max_error']:.3g}, tolerance {info['exact_tol']:g})"),
    ]
    if rep.verdict is not None:
        text = {True: "yes", False: "no", None: "undecided"}[rep.verdict.unique]
        rows.append(("unique", f"{text} ({rep.verdict.evidence}; {rep.verdict.message})"))
        if rep.verdict_box is not None:
            text = {True: "yes", False: "no", None: "undecided"}[rep.verdict_box.unique]
            rows.append(("unique in [0,1]^n", text))
    rows += [
        ("quality Q", f"{info['quality']:.4f} ({Q_SHORT})"),
        ("ghost cells", f"{info['n_ghosts']} (threshold {info['ghost_threshold']:g})"),
        ("missed", str(info["n_missed"])),
        ("residual", f"{info['residual_norm']:.3g}"),
        ("seeding", _verdict_text(rep.seeding)),
        ("verdict", info["verdict"]["summary"]),
        ("seconds", f"{info['seconds']:.3f} (solve {info['solve_seconds']:.3f})"),
    ]
    print(format_table(rows))
    return 0


def _run_case(args: argparse.Namespace) -> int:
    from tomorecon.io.cases import load_case
    from tomorecon.pipeline.case import reconstruct_case

    if args.out is None:
        for opt in ("overwrite", "write_truth"):
            if getattr(args, opt):
                raise UsageError(f"argument --{opt.replace('_', '-')}: only with -o/--out")
    else:
        from tomorecon.io.output_set import check_target

        check_target(args.out, KIND, overwrite=args.overwrite, option="argument -o/--out",
                     overwrite_option="--overwrite")  # before the run, not after it
    engine = _engine_options(args)
    case = load_case(args.case)
    options = {}
    if args.sweeps is not None:
        if (args.method or case.reconstruction.method) not in ("mart", "smart"):
            raise UsageError("argument --sweeps: applies only to --method mart or smart")
        options["n_sweeps"] = args.sweeps
    limit = memory_limit(args)
    if args.rig is not None:
        engine["rig"] = load_rig_option(args.rig)
    rec = reconstruct_case(case, args.method, max_memory=limit, **engine, **options)
    info = rec.to_dict()
    m = info["particles_found"]
    verdict = rec.verdict()
    _warn(rec.seeding, reconciled=verdict)
    written = None if args.out is None else _write_case(rec, info, args, limit)
    if args.json:
        print(dump_json(info))
        return 0
    ppp = ", ".join(f"{x:.4f}" for x in info["ppp"])
    system = f"{_count(info['n_rays'])} pixels x {_count(info['n_cells'])} voxels"
    if info.get("nnz") is not None:  # the full weight matrix was built
        system += f", {info['nnz']:,} weights (built in {info['weight_seconds']:.2f} s)"
    rows = [
        ("case", f"{case.name}: {info['particles']} particles"
                 + ("" if case.illumination is None else
                    f" ({info['particles_lit']} lit by the light sheet)")
                 + f", {info['n_cameras']} cameras, ppp {ppp}"),
        ("system", system),
        ("reduced system", f"{_count(info['m_red'])} x {_count(info['n_red'])} (zero "
                           f"threshold {info['zero_threshold']:g} counts)"
         if info["path"] != "particles" else
         f"none: IPR works on particles in the images ({rec.result.info['ipr']['n_particles']:,}"
         f" particles; memory follows them, not the voxels)"),
    ]
    disparity = info.get("calibration_disparity_px")
    if disparity is not None:  # a rig other than the true one
        rms = ", ".join(f"{x:.3f}" for x in disparity["rms_px"])
        mx = ", ".join(f"{x:.3f}" for x in disparity["max_px"])
        source = args.rig if args.rig is not None else "the case's calibration_error"
        g_rms = ", ".join(f"{x:.3f}" for x in disparity["gauge_rms_px"])
        rows.append(("calibration", f"rig from {source}: off the true rig by RMS {rms} px "
                                    f"(max {mx}) per camera over the volume; up to a common "
                                    f"motion of the cameras (which shifts the volume by at "
                                    f"most {info['calibration_shift_mm']:.3g} mm) RMS {g_rms} "
                                    f"px"))
    chosen = info.get("projector")
    if isinstance(chosen, dict):  # the reduced path: which projector, and why
        rows.append(("projector", f"{chosen.get('projector')} (asked {chosen.get('requested')}"
                                  f"): {_count(chosen.get('nnz_reduced'))} weights, built in "
                                  f"{info['weight_seconds']:.2f} s; {chosen.get('reason')}"))
    seeding = _verdict_text(rec.seeding)
    if rec.seeding is None and info.get("seeding_note"):
        seeding = str(info["seeding_note"])
    rows += [
        ("method", f"{info['method']}: {info['status']}, {info['n_iter']} iterations"),
        ("quality Q", f"{info['quality']:.4f} ({Q_SHORT})"),
        ("particles", f"{m['n_matched']} found, {m['n_missed']} missed, {m['n_ghosts']} ghosts "
                      f"(peaks with no particle within {m['match_radius_mm']:.3g} mm), "
                      f"{m['n_split']} split peaks (second peaks of found particles)"),
        ("seeding", seeding + (
            f"; rough ghost estimate {info['ghost_estimate_per_particle']:.2g} per particle")),
        ("verdict", verdict.summary),
        ("depth profile", _depth_text(info["snr"])),
        ("seconds", f"{info['seconds']:.2f} (solve {info['solve_seconds']:.2f})"),
    ]
    if written is not None:
        rows.append(("wrote", f"{args.out}: {', '.join(written)} and {MANIFEST}"))
    print(format_table(rows))
    return 0


def _depth_text(snr: dict) -> str:
    """The slab SNR row: inside over outside mean intensity, and which slab."""
    where = ("the declared light sheet" if snr["slab"] == "declared"
             else "the slab detected at the profile's half level")
    if not snr["n_outside"]:
        return (f"no SNR: {where}, z {snr['z0_mm']:.3g} to {snr['z1_mm']:.3g} mm, spans every "
                f"plane (no plane outside it to hold ghosts); mean intensity {snr['inside']:.3g}")
    return (f"SNR {snr['snr']:.3g} (mean intensity inside z {snr['z0_mm']:.3g} to "
            f"{snr['z1_mm']:.3g} mm, {where}, over outside: {snr['inside']:.3g} / "
            f"{snr['outside']:.3g}; no ground truth needed)")


def _count(value) -> str:
    """A count with thousands separators, or "-" when the run did not compute it."""
    return "-" if value is None else f"{value:,}"


def _engine_options(args: argparse.Namespace) -> dict:
    """``--projector`` and ``--threads`` as keywords of ``reconstruct_case``."""
    from tomorecon.core.threads import available_cores

    engine: dict = {}
    if args.projector is not None:
        engine["projector"] = args.projector
    if args.threads is not None:
        cores = available_cores()
        if args.threads > cores:
            raise UsageError(f"argument --threads: at most {cores} cores are available to "
                             f"this process, got {args.threads}")
        engine["threads"] = args.threads
    return engine


def _write_case(rec, info: dict, args: argparse.Namespace, limit: int | None) -> list[str]:
    """The output set of ``-o OUT``: the volume(s), report.json, manifest.json; the file names."""
    from tomorecon.io.output_set import OutputSet
    from tomorecon.io.volume_files import write_volume

    exp = rec.experiment
    grid = exp.grid
    common = {"case": info["case"], "frame": 0, "seed": exp.case.seed}
    names = []
    with OutputSet(args.out, KIND, overwrite=args.overwrite, option="argument -o/--out",
                   overwrite_option="--overwrite") as out:
        write_volume(out.dir, rec.volume, grid, stem="volume", value_units="counts",
                     metadata={**common, "kind": "reconstruction", "method": info["method"],
                               "status": info["status"], "quality": info["quality"]},
                     max_memory=limit)
        names += ["volume.vti", "volume.npz"]
        if args.write_truth:
            write_volume(out.dir, exp.volumes[0], grid, stem="truth", value_units="counts",
                         metadata={**common, "kind": "truth",
                                   "particles": info["particles"]},
                         max_memory=limit)
            names += ["truth.vti", "truth.npz"]
        (out.dir / "report.json").write_text(dump_json(info) + "\n")
        names.append("report.json")
        from tomorecon.viz.figures import plot_depth_profile

        plot_depth_profile(rec.depth(), out.dir / "depth_profile.png",
                           title=f"{info['case']}: mean intensity across the depth")
        names.append("depth_profile.png")
        out.manifest.update({
            "case": info["case"], "method": info["method"], "seed": exp.case.seed,
            "frame": 0, "grid_shape": list(grid.shape), "voxel_size_mm": grid.voxel_size,
            "origin_mm": grid.origin.tolist(), "truth": bool(args.write_truth),
        })
    return names


def _verdict_text(verdict) -> str:
    if verdict is None:
        return "not assessed"
    from tomorecon.theory.critical import THRESHOLD_LABELS

    label = THRESHOLD_LABELS[verdict.criterion]
    limit = "no limit" if verdict.safe_k is None else f"{verdict.safe_k:.0f}"
    return f"{verdict.prediction} ({label} = {limit}, {verdict.method} thresholds)"


def _warn(verdict, certified_unique: bool = False, *, reconciled=None) -> None:
    """A seeding above the relevant threshold: one visible warning line on stderr.

    With ``reconciled`` (the evidence of a camera case, :func:`reconcile`), a
    warning the ground truth overrules says so, in the same line.
    """
    if verdict is not None and verdict.warning:
        note = ("; this instance was nevertheless certified unique (the thresholds hold with "
                "high probability and are conservative)") if certified_unique else ""
        if reconciled is not None and not reconciled.agree:
            note += f"; but {reconciled.summary}"
        print(f"warning: {verdict.warning}{note}", file=sys.stderr)
