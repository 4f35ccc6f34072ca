"""``tomorecon piv --volumes OUT.zarr``: vector fields between frame pairs of a volume store.

The command-line side of :func:`tomorecon.pipeline.piv_series.piv_pairs`: the
pairs from ``--pairs``, the time between frames from ``--dt`` or the store, the
vector store (:func:`tomorecon.io.volume_store.write_vector_store`), a ``.vti``
per pair for ParaView (velocity, vorticity, Q-criterion on the window-centre
grid) and, with ``--figures``, a vector slice with vorticity contours and a
Q-criterion iso-surface per pair.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tomorecon.cli._common import UsageError, dump_json, format_table, memory_limit
from tomorecon.core.errors import TomoreconError

#: Options of the synthetic form only (``--case``): dest and how the user names them.
CASE_ONLY = (("method", "--method"), ("sweep_ppp", "--sweep-ppp"), ("rig", "--rig"))
#: Options of the stored form only.
VOLUMES_ONLY = (("pairs", "--pairs"), ("dt", "--dt"), ("vti", "--vti"),
                ("figures", "--figures"))


def add_volume_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "stored volumes (--volumes)",
        "PIV between frame pairs of a volume store written by 'tomorecon reconstruct "
        "--images': the field in VECTORS.zarr (velocity in mm/s, vorticity, Q-criterion; "
        "xarray.open_zarr opens it), a .vti per pair for ParaView, and figures.")
    g.add_argument("--volumes", default=None, metavar="OUT.zarr",
                   help="a volume store of 'tomorecon reconstruct --images'")
    g.add_argument("--pairs", default=None, metavar="consecutive|A,B",
                   help="frame pairs: every frame with the next (consecutive, the default), or "
                        "A,B (several separated by ';')")
    g.add_argument("--dt", default=None, metavar="TIME",
                   help="time between consecutive frames, e.g. 1ms (default: the store's, from "
                        "'reconstruct --dt')")
    g.add_argument("--vti", default=None, metavar="DIR",
                   help="the .vti files' folder (default: VECTORS.zarr's name with -vti)")
    g.add_argument("--figures", default=None, metavar="DIR",
                   help="write a vector slice with vorticity contours and a Q-criterion "
                        "iso-surface per pair to DIR")


def run_piv_volumes(args: argparse.Namespace) -> int:
    from tomorecon.io.units import parse_quantity_text
    from tomorecon.io.volume_store import VolumeStore, check_vector_target, write_vector_store
    from tomorecon.io.vtk import export_field_vtk
    from tomorecon.pipeline.piv_case import default_window
    from tomorecon.pipeline.piv_series import parse_pairs, piv_pairs

    for dest, option in CASE_ONLY:
        if getattr(args, dest) is not None:
            raise UsageError(f"argument {option}: only with --case (a synthetic case)")
    if args.projector != "auto":
        raise UsageError("argument --projector: only with --case (the volumes are stored)")
    budget = None
    if args.piv_memory is not None:
        from tomorecon.core.memory import parse_memory

        budget = parse_memory(args.piv_memory, "--piv-memory")
    try:
        store = VolumeStore.open(args.volumes)
    except TomoreconError as exc:
        raise UsageError(f"argument --volumes: {str(exc).removeprefix('path: ')}") from None
    pairs = parse_pairs(sorted(store.done_frames()) if args.pairs is None else store.frames,
                        args.pairs, "argument --pairs")
    dt = store.dt
    if args.dt is not None:
        dt = parse_quantity_text("argument --dt", args.dt, "time")
    if dt is None:
        raise UsageError("argument --dt: required (the store has no time between frames; give "
                         "it here, e.g. --dt 1ms, or to 'reconstruct --dt')")
    if not dt > 0:
        raise UsageError(f"argument --dt: must be > 0, got {args.dt}")
    out = Path(args.out)
    check_vector_target(out, overwrite=args.overwrite, option="argument -o/--out")  # before PIV
    window = args.window or default_window(store.shape)
    fields = piv_pairs(store, pairs, origin_mm=store.origin_mm, voxel_mm=store.voxel_mm, dt=dt,
                       window=window, overlap=args.overlap, passes=args.passes,
                       threads=args.threads, max_memory=memory_limit(args),
                       memory_budget=budget)
    f0 = fields[0]
    stack = {
        "velocity": np.stack([f.velocity for f in fields]),
        "vorticity": np.stack([f.derived.vorticity for f in fields]),
        "q_criterion": np.stack([f.derived.q for f in fields]),
        "divergence": np.stack([f.derived.divergence for f in fields]),
        "speed": np.stack([np.linalg.norm(f.velocity, axis=-1) for f in fields]),
        "peak_ratio": np.stack([f.field.peak_ratio for f in fields]),
        "replaced": np.stack([f.field.replaced for f in fields]),
    }
    units = {"velocity": "mm/s", "vorticity": "1/s", "q_criterion": "1/s^2",
             "divergence": "1/s", "speed": "mm/s", "peak_ratio": "1", "replaced": "1"}
    attrs = {"volumes": str(Path(args.volumes)), "dt_s": dt, "window_voxels": window,
             "overlap": args.overlap, "passes": args.passes,
             "pairs": [s.summary() for s in fields], "run": store.run}
    write_vector_store(out, pairs=pairs, x=f0.x, y=f0.y, z=f0.z, fields=stack, units=units,
                       attrs=attrs, overwrite=args.overwrite, option="argument -o/--out",
                       components={"velocity": ("u", "v", "w"),
                                   "vorticity": ("omega_x", "omega_y", "omega_z")})
    vti_dir = Path(args.vti) if args.vti is not None else out.with_name(out.stem + "-vti")
    vti_dir.mkdir(parents=True, exist_ok=True)
    origin = [float(f0.x[0]), float(f0.y[0]), float(f0.z[0])]
    for f in fields:
        a, b = f.frames
        export_field_vtk(vti_dir / f"pair_{a:05d}_{b:05d}.vti", origin_mm=origin,
                         spacing_mm=[s if s > 0 else 1.0 for s in f.spacing],
                         point_data={"velocity": f.velocity, "vorticity": f.derived.vorticity,
                                     "Q": f.derived.q, "divergence": f.derived.divergence,
                                     "speed": np.linalg.norm(f.velocity, axis=-1),
                                     "peak_ratio": f.field.peak_ratio,
                                     "replaced": f.field.replaced.astype(np.uint8)},
                         field_data={"frames": [a, b], "dt_s": f.dt})
    figures = []
    if args.figures is not None:
        figures = _figures(fields, Path(args.figures))
    info = {"vectors": str(out), "vti": str(vti_dir), "figures": [str(p) for p in figures],
            "dt_s": dt, "window": window, "pairs": [s.summary() for s in fields]}
    if args.json:
        print(dump_json(info))
        return 0
    s0 = info["pairs"][0]
    rows = [("volumes", f"{args.volumes}: {len(store.done_frames())} frames, "
                        f"{' x '.join(map(str, store.shape))} voxels of {store.voxel_mm:g} mm"),
            ("pairs", ", ".join(f"{a}-{b}" for a, b in pairs[:6])
             + (f" and {len(pairs) - 6} more" if len(pairs) > 6 else "")),
            ("grid", f"{' x '.join(map(str, s0['grid_shape']))} vectors per pair, spacing "
                     f"{', '.join(f'{v:g}' for v in s0['spacing_mm'])} mm (windows of "
                     f"{window} voxels, overlap {args.overlap:g}, {args.passes} passes)"),
            ("first pair", f"max speed {s0['max_speed_mm_s']:.4g} mm/s, max |vorticity| "
                           f"{s0['max_vorticity_1_s']:.4g} 1/s, max Q {s0['max_q_1_s2']:.4g} "
                           f"1/s^2, {s0['replaced']} vectors replaced"),
            ("wrote", f"{out} (xarray.open_zarr), {len(fields)} .vti in {vti_dir}"
             + (f", {len(figures)} figures in {args.figures}" if figures else ""))]
    print(format_table(rows))
    return 0


def _figures(fields, folder: Path) -> list[Path]:
    from tomorecon.viz.piv_figures import vector_slice_figure
    from tomorecon.viz.scene import q_isosurface_png

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for f in fields:
        a, b = f.frames
        out.append(vector_slice_figure(f.x, f.y, f.z, f.velocity, f.derived.vorticity,
                                       folder / f"slice_{a:05d}_{b:05d}.png",
                                       title=f"frames {a}-{b}: velocity and vorticity"))
        # an iso-surface needs a volume of vectors: at least two along every axis
        if min(f.x.size, f.y.size, f.z.size) >= 2 and np.any(f.derived.q > 0):
            out.append(q_isosurface_png(f.x, f.y, f.z, f.derived.q,
                                        folder / f"q_{a:05d}_{b:05d}.png", velocity=f.velocity))
    return out

