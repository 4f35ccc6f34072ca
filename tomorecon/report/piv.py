"""Writing a PIV result: the vector field (NPZ, CSV, VTK), a picture and a report.

Layout of ``OUT/``::

    field.npz        positions_mm (N, 3), velocity_mm_s (N, 3), true_velocity_mm_s (N, 3),
                     displacement_voxels (N, 3), peak_ratio (N,), replaced (N,)
    field.csv        x_mm, y_mm, z_mm, u, v, w (mm/s), u_true, v_true, w_true, peak_ratio,
                     replaced
    field.vtp        the vectors for ParaView (point data 'velocity', '|velocity|' and
                     'true_velocity', mm/s)
    field.vti        the same on its structured grid, with 'vorticity' (1/s), 'Q' (1/s^2),
                     'divergence', 'speed', 'peak_ratio', 'replaced': ParaView's filters
                     (gradient, contour) work on it
    field.png        arrow glyphs coloured by speed (PyVista, off-screen)
    report.md, report.json   RMS and bias errors against the true flow, Q, ghosts
    sweep.csv, sweep.md, sweep.png   with a seeding sweep
    manifest.json    the set's files with their sha256, written last

The folder is one set (:class:`tomorecon.io.output_set.OutputSet`): written
whole into a hidden folder beside ``OUT`` and renamed into place, or not at all.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tomorecon.core.errors import TomoreconError
from tomorecon.io.output_set import OutputSet
from tomorecon.io.writers import save_npz
from tomorecon.pipeline.piv_case import piv_failures
from tomorecon.theory.evidence import Q_DEFINITION


def _write_field_vti(result, path: Path) -> None:
    """The field on its window-centre grid (vtkImageData): ParaView's gradient filters work
    on it, and it carries tomorecon's vorticity and Q-criterion beside the velocity."""
    from tomorecon.io.vtk import export_field_vtk
    from tomorecon.piv.derived import derived_fields

    shape = result.field.shape
    pos = result.positions.reshape(*shape, 3)
    vel = result.velocity.reshape(*shape, 3)
    spacing = [float(pos[1, 0, 0, 0] - pos[0, 0, 0, 0]) if shape[0] > 1 else 1.0,
               float(pos[0, 1, 0, 1] - pos[0, 0, 0, 1]) if shape[1] > 1 else 1.0,
               float(pos[0, 0, 1, 2] - pos[0, 0, 0, 2]) if shape[2] > 1 else 1.0]
    d = derived_fields(vel, spacing)
    export_field_vtk(path, origin_mm=pos[0, 0, 0], spacing_mm=spacing,
                     point_data={"velocity": vel, "true_velocity":
                                 result.true_velocity.reshape(*shape, 3),
                                 "vorticity": d.vorticity, "Q": d.q,
                                 "divergence": d.divergence,
                                 "speed": np.linalg.norm(vel, axis=-1),
                                 "peak_ratio": result.field.peak_ratio,
                                 "replaced": result.field.replaced.astype(np.uint8)})


def write_piv(result, out_dir: str | Path, *, sweep_rows: list[dict] | None = None,
              sweep_title: str = "", overwrite: bool = False) -> dict:
    """Write a PIV result (and a seeding sweep) as one output set.

    Parameters
    ----------
    result : PIVCaseResult
    out_dir : str or Path
        Absent, empty or an earlier ``piv`` output; anything else with ``overwrite``.
    sweep_rows : list of dict, optional
        The rows of :func:`tomorecon.pipeline.piv_case.seeding_sweep`, written as
        ``sweep.csv``, ``sweep.md`` and ``sweep.png``.
    sweep_title : str
        The sweep's title.
    overwrite : bool
        Replace a folder that is not an earlier ``piv`` output.

    Returns
    -------
    dict
        Final paths by key (``npz``, ``csv``, ``vtp``, ``vti``, ``png``, ``json``,
        ``report``, with a sweep ``sweep_csv``, ``sweep_md``, ``sweep_png``),
        ``manifest``, and with a sweep ``table`` (its Markdown rows).

    Raises
    ------
    TomoreconError
        ``out_dir`` refused, or a reconstruction of ``result`` or of a sweep
        row did not succeed (its vectors mean nothing; nothing is written).
    """
    failures = piv_failures(result, sweep_rows)
    if failures:
        raise TomoreconError(f"result: a reconstruction did not succeed ({failures[0]}); "
                             f"nothing written")
    with OutputSet(out_dir, "piv", overwrite=overwrite) as out:
        files = _write_field(result, out.dir)
        table = None
        if sweep_rows is not None:
            sweep = _write_sweep(sweep_rows, out.dir, sweep_title)
            table = sweep.pop("table")
            files.update({f"sweep_{k}": p for k, p in sweep.items()})
        out.manifest.update({"case": result.case.name,
                             "method": result.reconstructions[0].result.method,
                             "sweep_ppp": None if sweep_rows is None
                             else [r["ppp"] for r in sweep_rows]})
    done: dict = {k: out.final(p) for k, p in files.items()}
    done["manifest"] = out.final()
    if table is not None:
        done["table"] = table
    return done


def _write_field(result, out: Path) -> dict:
    f = result.field
    disp = f.displacement.reshape(-1, 3)
    pr = np.asarray(f.peak_ratio).reshape(-1)
    rep = np.asarray(f.replaced).reshape(-1)
    save_npz(out / "field.npz", positions_mm=result.positions, velocity_mm_s=result.velocity,
             true_velocity_mm_s=result.true_velocity, displacement_voxels=disp,
             peak_ratio=pr, replaced=rep)
    lines = ["x_mm,y_mm,z_mm,u_mm_s,v_mm_s,w_mm_s,u_true,v_true,w_true,peak_ratio,replaced"]
    for p, v, t, r, x in zip(result.positions, result.velocity, result.true_velocity, pr, rep,
                             strict=True):
        lines.append(",".join(f"{a:.6g}" for a in (*p, *v, *t, r)) + f",{int(x)}")
    (out / "field.csv").write_text("\n".join(lines) + "\n")
    files = {"npz": out / "field.npz", "csv": out / "field.csv"}
    try:
        from tomorecon.io.vtk import export_vectors_vtk
        from tomorecon.viz.scene import render_vectors

        export_vectors_vtk(result.positions, result.velocity, out / "field.vtp",
                           point_data={"true_velocity": result.true_velocity})
        files["vtp"] = out / "field.vtp"
        _write_field_vti(result, out / "field.vti")
        files["vti"] = out / "field.vti"
        render_vectors(result.positions, result.velocity, path=out / "field.png",
                       region=result.experiment.grid,
                       title=f"{result.case.name}: measured velocity")
        files["png"] = out / "field.png"
    except ImportError:  # pragma: no cover - pyvista is a core dependency
        pass
    info = result.to_dict()
    (out / "report.json").write_text(json.dumps(info, indent=2) + "\n")
    files["json"] = out / "report.json"
    e = info["errors"]
    md = [
        f"# PIV of {info['case']} ({info['method']})", "",
        f"{info['particles']} particles (ppp {np.mean(info['ppp']):.4f}); reconstruction Q "
        f"{info['quality'][0]:.3f} and {info['quality'][1]:.3f}; {info['n_ghosts']} ghosts and "
        f"{info['n_missed']} missed particles in frame 0.", "",
        f"{Q_DEFINITION}.", "",
        f"Verdict: {info['verdict']['summary']}.", "",
        f"{info['n_vectors']} vectors from windows of {info['window']} voxels, overlap "
        f"{info['overlap']:g}, {info['passes']} passes; {info['outliers_replaced']} outliers "
        f"replaced.", "",
        "| error | value |", "|---|---|",
        f"| RMS | {e['rms_mm_s']:.4g} mm/s ({e['rms_voxels']:.3f} voxels per time step) |",
        f"| RMS per component | {', '.join(f'{x:.4g}' for x in e['rms_component_mm_s'])} mm/s |",
        f"| bias | {', '.join(f'{x:.4g}' for x in e['bias_mm_s'])} mm/s |",
        f"| relative RMS | {e['relative_rms']:.3f} of the largest true speed "
        f"({e['max_true_speed_mm_s']:.4g} mm/s) |",
        "",
    ]
    if info["seeding"] and info["seeding"]["warning"]:
        agree = info["verdict"]["agree"]
        md += [f"> warning (Monte Carlo): {info['seeding']['warning']}"
               + ("" if agree else "; the ground truth overrules it (see the verdict)"), ""]
    if "png" in files:
        md += ["![measured velocity](field.png)", ""]
    (out / "report.md").write_text("\n".join(md))
    files["report"] = out / "report.md"
    return files


def _write_sweep(rows: list[dict], out: Path, title: str) -> dict:
    keys = ["ppp", "particles", "quality", "ghost_fraction", "rms_voxels", "relative_rms",
            "prediction", "safe_k"]
    lines = [",".join(keys)] + [",".join(str(r[k]) for k in keys) for r in rows]
    (out / "sweep.csv").write_text("\n".join(lines) + "\n")
    md = [f"# {title}", "", "| ppp | particles | Q | ghost fraction | RMS error (voxels) | "
          "Monte-Carlo verdict | verdict (one voice) |", "|---|---|---|---|---|---|---|"]
    md += [f"| {r['ppp']:.3f} | {r['particles']} | {r['quality']:.3f} | "
           f"{r['ghost_fraction']:.3f} | {r['rms_voxels']:.3f} | {r['prediction']} | "
           f"{r.get('verdict', '')} |" for r in rows]
    md += ["", f"{Q_DEFINITION}. The ghost fraction is of the detected peaks."]
    (out / "sweep.md").write_text("\n".join(md) + "\n")
    from tomorecon.viz.figures import plot_seeding_sweep

    plot_seeding_sweep(rows, out / "sweep.png", title=title)
    return {"csv": out / "sweep.csv", "md": out / "sweep.md", "png": out / "sweep.png",
            "table": "\n".join(md[2:])}
