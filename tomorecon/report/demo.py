"""The demo report: ``report.md`` beside its PNG figures, and a self-contained ``report.html``.

The HTML embeds every picture as a base64 data URI, so the one file opens
anywhere. A small script marks ``<body data-images-loaded="N">`` once every
image has decoded, which the browser test reads back.

:func:`write_demo` writes the figures, the report and ``manifest.json`` as one
set (:class:`tomorecon.io.output_set.OutputSet`): whole, or not at all.
"""

from __future__ import annotations

import base64
import html
import time
from collections.abc import Callable
from pathlib import Path

from tomorecon.io.output_set import OutputSet
from tomorecon.theory.evidence import (
    Q_DEFINITION,
    certificate_finding,
    exact_finding,
    reconcile,
    threshold_finding,
)


def write_demo(result, out_dir: str | Path, *, overwrite: bool = False,
               say: Callable[[str], None] = print, started: float | None = None) -> dict:
    """The figures (``figures/*.png``), ``report.md``, ``report.html`` and the manifest.

    Parameters
    ----------
    result : DemoResult
    out_dir : str or Path
        Absent, empty or an earlier ``demo`` output (replaced whole); anything
        else with ``overwrite``.
    overwrite : bool
        Replace a folder that is not an earlier ``demo`` output.
    say : callable
        Where notes go (a skipped 3D scene).
    started : float, optional
        ``time.perf_counter()`` at the start of the run: the report then states
        the time up to its writing in ``result.seconds``.

    Returns
    -------
    dict
        Final paths: ``markdown``, ``html``, ``manifest``.
    """
    with OutputSet(out_dir, "demo", overwrite=overwrite) as out:
        figs = make_figures(result, out.dir, say)
        if started is not None:
            result.seconds = time.perf_counter() - started
        files = write_report(result, out.dir, figs)
        out.manifest["figures"] = sorted(figs)
    done = {k: out.final(p) for k, p in files.items()}
    done["manifest"] = out.final()
    return done


def _table(header: list[str], rows: list[list[str]]) -> tuple[str, str]:
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    th = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>"
                  for r in rows)
    return "\n".join(md), f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


def _fmt(x, digits: int = 4) -> str:
    if x is None:
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    return str(x)


_CSS = """
body { font-family: system-ui, sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
h1 { border-bottom: 2px solid #446; } h2 { margin-top: 1.6em; color: #335; }
table { border-collapse: collapse; margin: 0.8em 0; font-size: 0.92em; }
th, td { border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }
th { background: #eef; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.4em 0; }
.advice { background: #f4f8ee; border-left: 4px solid #7a5; padding: 0.6em 1em; }
.warning { background: #fdf1e6; border-left: 4px solid #d83; padding: 0.6em 1em; }
"""

_SCRIPT = """
<script>
window.addEventListener('load', function () {
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) {
    if (imgs[i].complete && imgs[i].naturalWidth > 0) { ok++; }
  }
  document.body.setAttribute('data-images-loaded', String(ok));
  document.body.setAttribute('data-images-total', String(imgs.length));
});
</script>
"""


def write_report(result, out_dir: str | Path, figures: dict[str, tuple[str, Path]]) -> dict:
    """Write ``report.md`` and ``report.html`` for a :class:`DemoResult`.

    Writes into ``out_dir`` as it is; :func:`write_demo` gives it the hidden
    folder of an output set.

    Parameters
    ----------
    result : DemoResult
    out_dir : path
    figures : dict
        ``key -> (caption, png path)``, in the order they appear.
    """
    from tomorecon import __version__

    out = Path(out_dir)
    exp = result.experiment
    case = result.case
    md: list[str] = []
    body: list[str] = []

    def heading(text: str, level: int = 2) -> None:
        md.append("#" * level + " " + text)
        md.append("")
        body.append(f"<h{level}>{html.escape(text)}</h{level}>")

    def para(text: str, cls: str | None = None) -> None:
        md.append(("> " if cls else "") + text)
        md.append("")
        attr = f' class="{cls}"' if cls else ""
        body.append(f"<p{attr}>{html.escape(text)}</p>")

    def table(header, rows) -> None:
        m, h = _table(header, rows)
        md.extend([m, ""])
        body.append(h)

    def figure(key: str) -> None:
        if key not in figures:
            return
        caption, path = figures[key]
        rel = Path(path).relative_to(out)
        md.extend([f"![{caption}]({rel.as_posix()})", "", f"*{caption}*", ""])
        data = base64.b64encode(Path(path).read_bytes()).decode("ascii")
        body.append(f'<figure><img alt="{html.escape(caption)}" '
                    f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}'
                    f"</figcaption></figure>")

    heading("tomorecon demo report", 1)
    para(f"tomorecon {__version__}; the whole run took {result.seconds:.1f} s. A 4-camera "
         f"TomoPIV experiment reconstructed from its images, then the paper's cube with 4 "
         f"cameras on both sides of its critical sparsities.")

    heading("1. The experiment")
    g = exp.grid
    table(["quantity", "value"], [
        ["cameras", f"{len(exp.rig)} in a cross at {case.rig.tilt:g}°, "
                    f"{case.rig.image_size[0]} x {case.rig.image_size[1]} px"],
        ["volume", f"{g.shape[0]} x {g.shape[1]} x {g.shape[2]} voxels of {g.voxel_size:g} mm"],
        ["particles", f"{exp.particles[0].n} (ppp {exp.ppp[0]:.4f}, source density "
                      f"{exp.source_density[0]:.3f}, d_tau {case.imaging.diameter_px:g} px)"],
        ["noise", f"background {case.imaging.background:g}, read {case.imaging.read_noise:g}, "
                  f"shot noise {'on' if case.imaging.shot_noise else 'off'}, "
                  f"{case.imaging.bit_depth} bits"],
        ["flow", f"{case.flow.kind} over {case.flow.dt * 1e3:g} ms"],
    ])
    figure("images")
    figure("scene_rig")
    figure("scene_particles")

    heading("2. Reconstruction from the camera images")
    smart = result.camera["smart"]
    info = smart.to_dict()
    if info.get("nnz") is not None:  # the full weight matrix was built, then reduced
        para(f"Weight matrix {info['n_rays']:,} pixels x {info['n_cells']:,} voxels with "
             f"{info['nnz']:,} nonzeros, built in {info['weight_seconds']:.2f} s; pixels at "
             f"or below {info['zero_threshold']:g} counts above background are zero "
             f"measurements, which shrink the system to {info['m_red']:,} x "
             f"{info['n_red']:,}.")
    else:  # the reduced system straight from the images
        para(f"Pixels at or below {info['zero_threshold']:g} counts above background are "
             f"zero measurements: they prove empty every voxel whose footprint reaches them, "
             f"so the system of {info['n_rays']:,} pixels x {info['n_cells']:,} voxels "
             f"shrinks to {info['m_red']:,} x {info['n_red']:,} before any matrix is built, "
             f"and only its {info['nnz_reduced']:,} weights are computed "
             f"({info['weight_seconds']:.2f} s).")
    rows = []
    for method, rec in result.camera.items():
        d = rec.to_dict()
        pf = d["particles_found"]
        rows.append([method, d["status"], _fmt(d["quality"]), str(pf["n_matched"]),
                     str(d["n_ghosts"]), str(d["n_missed"]),
                     _fmt(pf["rms_position_error_mm"] * 1e3, 3),
                     f"{d['solve_seconds']:.2f}"])
    table(["method", "status", "Q", "particles found", "ghosts", "missed",
           "position error (µm rms)", "seconds"], rows)
    para(f"{Q_DEFINITION}. Ghosts are peaks above a fifth of a typical particle's peak with "
         f"no particle within 2 voxels; missed particles have no such peak.")
    figure("scene_volume")
    if "ipr" in result.camera:
        ip = result.camera["ipr"].to_dict()
        para(f"Iterative Particle Reconstruction (IPR; Wieneke 2013) works on the particles "
             f"themselves: 2D peaks of the residual images are triangulated into candidates, "
             f"each is shaken to the position and intensity that best explain the images, and "
             f"the weak ones (ghosts) are removed, over {ip['n_iter']} outer iterations; no "
             f"weight matrix and no voxels until its particles are drawn for Q.")
        figure("scene_ipr")
    depth = smart.depth()
    sn = depth["snr"]
    if sn["n_outside"]:
        para(f"Without ground truth, an experimentalist checks the depth profile: the mean "
             f"reconstructed intensity per plane. Inside the "
             f"{'declared light sheet' if sn['slab'] == 'declared' else 'detected slab'} "
             f"(z {sn['z0_mm']:.3g} to {sn['z1_mm']:.3g} mm) it is {sn['inside']:.3g}, "
             f"outside {sn['outside']:.3g}: SNR {sn['snr']:.3g}. Intensity outside the "
             f"lit slab can only be ghosts and noise.")
    else:
        para("Without ground truth, an experimentalist checks the depth profile: the mean "
             "reconstructed intensity per plane. This volume is lit through its whole "
             "depth, so no plane lies outside the slab and there is no SNR to read; a case "
             "with a thinner light sheet ([illumination]) shows one.")
    figure("depth")
    verdict = smart.verdict()
    para(f"Verdict: {verdict.summary}. The rough ghost estimate of the TomoPIV literature "
         f"is {smart.ghost_estimate:.2g} ghosts per particle.",
         "advice" if verdict.believed is None or verdict.believed.favourable else "warning")

    heading(f"3. The paper's cube with 4 cameras, d = {result.lattice_d}")
    crit = result.lattice_thresholds
    from tomorecon.theory.critical import THRESHOLD_LABELS, THRESHOLD_NAMES, THRESHOLD_SOURCES

    table(["criterion", "k", "k / d²", "ppp", "definition"],
          [[THRESHOLD_LABELS[n], _fmt(crit[n].k), _fmt(crit[n].relative), _fmt(crit[n].ppp),
            THRESHOLD_SOURCES[n]] for n in THRESHOLD_NAMES])
    for label, k in zip(("below", "above"), result.lattice_k, strict=True):
        reps = {m: r for (lab, m), r in result.lattice.items() if lab == label}
        lp = reps.get("lp")
        findings = []
        if lp is not None:
            findings.append(exact_finding(bool(lp.exact), float(lp.max_error)))
            if lp.verdict is not None:
                findings.append(certificate_finding(lp.verdict))
            if lp.seeding is not None:
                findings.append(threshold_finding(lp.seeding))
        verdict = reconcile(findings)
        para(f"k = {k} particles ({label} the threshold), LP: {verdict.summary}.",
             "advice" if verdict.believed is None or verdict.believed.favourable
             else "warning")
        table(["method", "status", "exact", "Q", "ghost cells", "missed", "seconds"],
              [[m, r.result.status.value, _fmt(r.exact), _fmt(r.quality), str(r.n_ghosts),
                str(r.n_missed), f"{r.result.seconds:.3f}"] for m, r in reps.items()])
    figure("comparison")
    figure("thresholds")
    figure("reduced")

    heading("4. Seeding advice for the cube (guarantees)")
    para(result.advice_plain.message + " (evidence: guarantee)", "advice")
    para(result.advice_perturbed.message + " (evidence: guarantee)", "advice")

    lad = result.ladder
    if lad is not None:
        from tomorecon.pipeline.seeding_ladder import describe_answer
        from tomorecon.report.advice import ladder_rows, verdict_text

        heading("5. Seeding measured on this rig")
        para(f"The experiment's rig, volume, imaging and method, seeded at "
             f"{len(lad.points)} densities with {lad.spec.trials} independent seedings each, "
             f"reconstructed and scored against the truth (what tomorecon advise --case "
             f"does, here as a quick ladder).")
        header, trows = ladder_rows(lad)
        table(header, trows)
        para(describe_answer(lad), "advice")
        para(verdict_text(lad))
        figure("ladder")

    md_text = "\n".join(md).rstrip() + "\n"
    (out / "report.md").write_text(md_text)
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>tomorecon demo report</title><style>{_CSS}</style></head><body>"
            + "\n".join(body) + _SCRIPT + "</body></html>\n")
    (out / "report.html").write_text(page)
    return {"markdown": out / "report.md", "html": out / "report.html"}


def make_figures(result, out: Path, say: Callable[[str], None] = print) -> dict:
    """Every picture of the demo report, as PNG files under ``out/figures``.

    Draws what :func:`tomorecon.pipeline.run_demo` computed; computes nothing.
    A machine without an OpenGL fallback skips the 3D scenes and says so (and
    leaves no partial picture of a skipped scene). Writes into ``out`` as it
    is; :func:`write_demo` gives it the hidden folder of an output set.
    """
    from tomorecon.viz import figures as F

    out = Path(out)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    figs: dict[str, tuple[str, Path]] = {}
    exp = result.experiment
    F.plot_camera_images(exp.images[0], figdir / "camera_images.png")
    figs["images"] = ("The four camera images of frame 0 (counts)", figdir / "camera_images.png")
    try:
        from tomorecon.viz import scene

        smart = result.camera["smart"]
        m = smart.match
        truth = exp.particles[0].positions
        det = smart.detected
        scene.render_particles(
            truth, detected=det[m.detected_matched], ghosts=m.ghost_positions,
            missed=truth[~m.true_matched], path=figdir / "scene_particles.png",
            region=exp.grid.region_mesh(), window_size=(900, 650), title="SMART vs truth")
        figs["scene_particles"] = ("The volume and its particles: true, found by SMART "
                                   "(matched), ghosts (red) and missed (orange)",
                                   figdir / "scene_particles.png")
        if "ipr" in result.camera:  # the particles IPR reconstructs, against the truth
            ip = result.camera["ipr"]
            mi = ip.match
            scene.render_particles(
                truth, detected=ip.detected[mi.detected_matched], ghosts=mi.ghost_positions,
                missed=truth[~mi.true_matched], path=figdir / "scene_ipr.png",
                region=exp.grid.region_mesh(), window_size=(900, 650), title="IPR vs truth")
            figs["scene_ipr"] = ("The particles of Iterative Particle Reconstruction against "
                                 "the truth: found (matched), ghosts (red) and missed (orange)",
                                 figdir / "scene_ipr.png")
        # two views side by side: the whole rig, and a zoom on the volume and its particles
        scene.render_particles(truth, path=figdir / "scene_rig.png", rig=exp.rig,
                               region=exp.grid.region_mesh(), window_size=(1300, 600),
                               title="the rig")
        figs["scene_rig"] = ("The four cameras' viewing frustums converging on the volume "
                             "(left) and a zoom on the volume with its particles (right)",
                             figdir / "scene_rig.png")
        g = exp.grid
        scene.render_volume(smart.volume, origin=g.origin, voxel_size=g.voxel_size,
                            path=figdir / "scene_volume.png", window_size=(900, 650),
                            title="SMART reconstruction")
        figs["scene_volume"] = ("The SMART reconstruction, volume rendering",
                                figdir / "scene_volume.png")
    except Exception as exc:  # a machine without an OpenGL fallback: report, don't fail
        say(f"note: 3D scenes skipped ({type(exc).__name__}: {exc})")
        kept = {p for _, p in figs.values()}
        for name in ("scene_particles.png", "scene_ipr.png", "scene_rig.png",
                     "scene_volume.png"):
            if figdir / name not in kept:  # a scene that failed half-way
                (figdir / name).unlink(missing_ok=True)
    smart = result.camera["smart"]
    F.plot_depth_profile(smart.depth(), figdir / "depth_profile.png",
                         title="SMART reconstruction: mean intensity across the depth")
    figs["depth"] = ("Depth profile of the SMART reconstruction: mean intensity per z plane, "
                     "the lit slab shaded", figdir / "depth_profile.png")
    if result.ladder is not None:
        from tomorecon.viz.advice_figures import plot_seeding_ladder

        plot_seeding_ladder(result.ladder, result.ladder_rows, figdir / "ladder.png")
        figs["ladder"] = ("The rig's measured seeding curve: every measure against ppp, the "
                          "requirements (dashed), the answer (green) and the Monte-Carlo "
                          "thresholds (grey)", figdir / "ladder.png")
    F.plot_comparison(result.comparison, figdir / "comparison.png",
                      title=f"cube4 d={result.lattice_d}: methods on identical instances")
    figs["comparison"] = ("Exact recovery, Q and ghost cells per method on the cube",
                          figdir / "comparison.png")
    F.plot_critical_curves(result.threshold_curves, figdir / "thresholds.png")
    figs["thresholds"] = ("Critical sparsities of the cube against d (closed form)",
                          figdir / "thresholds.png")
    F.plot_reduced_sizes(result.reduced_model, result.reduced_ks, figdir / "reduced_sizes.png",
                         mc=result.reduced_mc,
                         title=f"cube4 d={result.lattice_d}: expected reduced sizes "
                               f"(lines) and Monte Carlo (points)")
    figs["reduced"] = ("Expected reduced sizes and their ratio, with Monte Carlo",
                       figdir / "reduced_sizes.png")
    return figs
