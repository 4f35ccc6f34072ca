"""``tomorecon piv``: velocity fields from a synthetic case's reconstructed volume pair.

Exit status 3 (:data:`RUN_FAILED`): the run went through but a reconstruction
did not succeed (its solver status is not optimal, converged or completed,
e.g. an infeasible LP on noisy images), in the main run or at any seeding of
``--sweep-ppp``. The field of such volumes means nothing, so nothing is
written (an earlier output in ``OUT`` stays as it was); one line on stderr
says which frame and why, and ``--json`` still prints the report, with
``"ok": false``, on stdout.
"""

from __future__ import annotations

import argparse
import sys

from tomorecon.cli._common import (
    UsageError,
    add_memory_argument,
    dump_json,
    format_table,
    fraction,
    load_rig_option,
    memory_limit,
    parse_list,
    pos_int,
)
from tomorecon.cli.piv_volumes_cmd import VOLUMES_ONLY, add_volume_arguments, run_piv_volumes
from tomorecon.core.memory import parse_memory
from tomorecon.theory.evidence import Q_SHORT


def add_piv_command(sub: argparse._SubParsersAction, **common) -> None:
    p = sub.add_parser(
        "piv", **common,
        help="volumetric PIV: of a synthetic case (reconstruct, correlate, score) or between "
             "frame pairs of stored volumes",
        description=(
            "Render the image pair of a case, reconstruct both volumes, correlate them by "
            "multi-pass 3D cross-correlation with window deformation, and write the vector field "
            "(NPZ, CSV, VTK .vtp), a picture (PyVista glyphs) and a report of RMS and bias "
            "errors against the true flow. --sweep-ppp repeats it at several seedings. OUT is "
            "written whole with manifest.json, or not at all; it may be new, empty or an "
            "earlier piv output, which is replaced whole. Exit status 3: a reconstruction "
            "did not succeed (e.g. an infeasible LP on noisy images); nothing is written. "
            "Stored form (--volumes OUT.zarr from 'tomorecon reconstruct --images'): correlate "
            "frame pairs of the store and write VECTORS.zarr (velocity in mm/s, vorticity, "
            "Q-criterion on the window-centre grid), a .vti per pair for ParaView and, with "
            "--figures, a vector slice and a Q-criterion iso-surface per pair."
        ),
    )
    p.add_argument("--case", default=None, metavar="CASE.toml",
                   help="a synthetic case (or --volumes: stored volumes)")
    p.add_argument("--method", choices=("smart", "mart", "lp", "l1", "ipr"), default=None,
                   help="reconstruction method (default: the case's); ipr reconstructs "
                        "particles and correlates them drawn as volumes")
    p.add_argument("-o", "--out", required=True, metavar="OUT",
                   help="output folder (--case) or vector store VECTORS.zarr (--volumes)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace OUT whole even if it is not an earlier piv output")
    p.add_argument("--window", type=pos_int, default=None, metavar="W",
                   help="interrogation window, voxels (default 16 or what fits)")
    p.add_argument("--overlap", type=fraction, default=0.5, metavar="F", help="window overlap")
    p.add_argument("--passes", type=pos_int, default=3, metavar="P", help="correlation passes")
    p.add_argument("--sweep-ppp", default=None, metavar="LIST",
                   help="also run at these seedings (e.g. 0.02,0.05,0.08) and write sweep.*")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--piv-memory", default=None, metavar="SIZE",
                   help="memory the correlation's batches and the deformation may take at "
                        "once: 1G, 512M, 2GiB (powers of 1024), 1GB (powers of 1000) or "
                        "bytes (default 1G); it bounds memory, not the result")
    p.add_argument("--projector", choices=("stored", "onthefly", "auto", "full"),
                   default="auto",
                   help="the reconstructions' projector, as for tomorecon reconstruct --case "
                        "(default auto: the reduced matrix stored when it fits)")
    p.add_argument("--threads", type=pos_int, default=None, metavar="N",
                   help="threads of the compiled kernels and the correlation (default: every "
                        "core)")
    p.add_argument("--rig", default=None, metavar="RIG.toml",
                   help="reconstruct both frames with this rig (from 'tomorecon calibrate' or "
                        "'tomorecon selfcal') instead of the case's")
    add_volume_arguments(p)
    add_memory_argument(p)
    p.set_defaults(func=run_piv_cmd)


#: Exit status of a run whose reconstruction did not succeed.
RUN_FAILED = 3


def run_piv_cmd(args: argparse.Namespace) -> int:
    if args.volumes is not None:
        if args.case is not None:
            raise UsageError("argument --case: not with --volumes (give one or the other)")
        return run_piv_volumes(args)
    if args.case is None:
        raise UsageError("argument --case: required (or --volumes OUT.zarr)")
    for dest, option in VOLUMES_ONLY:
        if getattr(args, dest) is not None:
            raise UsageError(f"argument {option}: only with --volumes (stored volumes)")
    from tomorecon.io.cases import load_case
    from tomorecon.io.output_set import check_target
    from tomorecon.pipeline.piv_case import piv_failures, run_piv_case, seeding_sweep
    from tomorecon.report.piv import write_piv

    budget = None  # checked before the long run, like --sweep-ppp
    if args.piv_memory is not None:
        budget = parse_memory(args.piv_memory, "--piv-memory")
    ppps = None
    if args.sweep_ppp:  # checked before the long run, not after it
        ppps = parse_list("--sweep-ppp", args.sweep_ppp, float)
        if any(not p > 0 for p in ppps):
            raise UsageError("argument --sweep-ppp: seedings must be positive")
    if args.threads is not None:
        from tomorecon.core.threads import available_cores

        if args.threads > available_cores():
            raise UsageError(f"argument --threads: at most {available_cores()} cores are "
                             f"available to this process, got {args.threads}")
    check_target(args.out, "piv", overwrite=args.overwrite, option="argument -o/--out",
                 overwrite_option="--overwrite")
    case = load_case(args.case)
    kw = {"window": args.window, "overlap": args.overlap, "passes": args.passes,
          "max_memory": memory_limit(args), "projector": args.projector,
          "threads": args.threads}
    if budget is not None:
        kw["memory_budget"] = budget
    if args.rig is not None:
        kw["rig"] = load_rig_option(args.rig)
    res = run_piv_case(case, args.method, **kw)
    info = res.to_dict()
    if info["seeding"] and info["seeding"]["warning"]:
        print(f"warning: {info['seeding']['warning']}", file=sys.stderr)
    sweep_rows = None
    if ppps and res.ok:  # a failed main run is reported at once, not after the sweep
        sweep_rows = seeding_sweep(case, ppps, args.method, **kw)
        info["sweep"] = sweep_rows
    failures = piv_failures(res, sweep_rows)
    if failures:
        if args.json:
            print(dump_json(info))
        more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
        print(f"tomorecon: piv failed: a reconstruction did not succeed: {failures[0]}{more}; "
              f"nothing written to {args.out}", file=sys.stderr)
        return RUN_FAILED
    files = write_piv(res, args.out, sweep_rows=sweep_rows,
                      sweep_title=f"{case.name}: error and ghosts against seeding",
                      overwrite=args.overwrite)
    if args.json:
        print(dump_json(info))
        return 0
    e = info["errors"]
    rows = [
        ("case", f"{case.name}, {info['particles']} particles, method {info['method']}"),
        ("reconstruction", f"Q {info['quality'][0]:.3f} / {info['quality'][1]:.3f} "
                           f"({Q_SHORT}), {info['n_ghosts']} ghosts, {info['n_missed']} missed "
                           f"(frame 0)"),
        ("verdict", info["verdict"]["summary"]),
        ("vectors", f"{info['n_vectors']} (windows {info['window']}, overlap "
                    f"{info['overlap']:g}, {info['passes']} passes, "
                    f"{info['outliers_replaced']} replaced)"),
        ("RMS error", f"{e['rms_mm_s']:.4g} mm/s = {e['rms_voxels']:.3f} voxels per step "
                      f"({e['relative_rms']:.3f} of the largest speed)"),
        ("bias", ", ".join(f"{x:.3g}" for x in e["bias_mm_s"]) + " mm/s"),
        ("seconds", f"{info['seconds']:.1f} (correlation {info['piv_seconds']:.2f})"),
        ("wrote", f"{args.out}: " + ", ".join(p.name for k, p in files.items()
                                               if k != "table")),
    ]
    print(format_table(rows))
    if sweep_rows is not None:
        print()
        print(files["table"])
    return 0
