"""Measured seeding advice as text and files: the table, the verdict, the output set.

``advise --case`` prints :func:`ladder_text`; with ``-o DIR`` it also writes
``advice.md``, ``ladder.csv``, ``ladder.png``, ``advice.json`` and
``manifest.json`` as one set (:class:`tomorecon.io.output_set.OutputSet`).
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

from tomorecon.pipeline.seeding_ladder import (
    CONFIDENCE,
    LABELS,
    LadderResult,
    describe_answer,
)
from tomorecon.theory.evidence import Q_DEFINITION, Finding, reconcile

#: The output set's kind: its manifest's format is ``tomorecon.advise``.
KIND = "advise"
_ORDER = ("quality", "ghosts", "missed", "position_error", "piv_error", "snr")


def _cell(p, k: str) -> str:
    if k not in p.mean:
        return "—"
    h = p.half.get(k, math.nan)
    return f"{p.mean[k]:.3g}" + ("" if not math.isfinite(h) else f" ± {h:.2g}")


def ladder_rows(result: LadderResult) -> tuple[list[str], list[list[str]]]:
    """The per-ppp table: header and rows (means ± 95 % half-widths)."""
    keys = [k for k in _ORDER if any(k in p.mean for p in result.points)]
    refined = set(result.refined)
    header = ["ppp", "particles", "seedings", *(LABELS[k] for k in keys), "fit meets"]
    rows = []
    for p in result.points:
        mark = {True: "yes", False: "no", None: "—"}[p.meets]
        rows.append([f"{p.ppp:g}" + (" *" if p.ppp in refined else ""), f"{p.particles:,.0f}",
                     str(p.n), *(_cell(p, k) for k in keys), mark])
    return header, rows


def threshold_findings(result: LadderResult) -> list[Finding]:
    """The measured answer and the Monte-Carlo k_crit as findings about the answer's ppp."""
    out = []
    a = result.answer
    if math.isfinite(a) and a > 0:
        out.append(Finding("measured simulation", f"the requirements hold up to {a:.3g} ppp",
                           True))
    thr = (result.thresholds or {}).get("thresholds", {})
    kc = thr.get("k_crit", {})
    if kc.get("ppp") is not None and math.isfinite(a) and a > 0:
        ok = a <= kc["ppp"]
        out.append(Finding("Monte Carlo",
                           f"unique recovery is expected up to k_crit = {kc['k']:.0f} "
                           f"particles ({kc['ppp']:.3g} ppp), "
                           + ("which covers the measured limit" if ok else
                              "below the measured limit"), ok))
    return out


def verdict_text(result: LadderResult) -> str:
    """How the measurement and the rig's thresholds relate, in one voice."""
    a = result.answer
    thr = (result.thresholds or {}).get("thresholds", {})
    kc = thr.get("k_crit", {})
    if kc.get("ppp") is None:
        if result.thresholds is None:
            return ("The rig's Monte-Carlo thresholds were not computed (--no-thresholds); "
                    "the measurement stands alone.")
        if result.thresholds.get("note"):
            return (f"No Monte-Carlo thresholds: {result.thresholds['note']}; the "
                    f"measurement stands alone.")
        return "The Monte-Carlo k_crit is absent for this rig; the measurement stands alone."
    if not (math.isfinite(a) and a > 0):
        return (f"The rig's Monte-Carlo k_crit is {kc['ppp']:.3g} ppp ({kc['k']:.0f} particles): "
                f"it counts only whether exact, noise-free data can be unique. Believe the "
                f"measurement, which includes noise, blur, the zero threshold and the method.")
    if a <= kc["ppp"]:
        return (f"The measured limit, {a:.3g} ppp, is below the rig's Monte-Carlo k_crit = "
                f"{kc['ppp']:.3g} ppp: below k_crit the exact-data system is expected to be "
                f"unique, yet noise, blur, the zero threshold and the method "
                f"({result.spec.method}) degrade the reconstruction sooner. Believe the "
                f"measurement: it reconstructs this rig's images and scores them against "
                f"the truth; k_crit is an upper bound for an ideal instrument.")
    return (f"The measured limit, {a:.3g} ppp, is above the rig's Monte-Carlo k_crit = "
            f"{kc['ppp']:.3g} ppp: beyond k_crit the exact-data system is no longer expected "
            f"to be unique, yet the requirements, which tolerate some ghosts, still hold. "
            f"Believe the measurement for the requirements you set; stay below k_crit if you "
            f"need the reconstruction to be unique, not just good enough.")


def threshold_lines(result: LadderResult) -> list[str]:
    thr = (result.thresholds or {}).get("thresholds", {})
    out = []
    for name in ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta"):
        t = thr.get(name)
        if not t:
            continue
        if t.get("k") is None:
            out.append(f"  {t['label']}: absent ({t.get('reason') or 'never reached'})")
        else:
            out.append(f"  {t['label']} = {t['k']:.0f} particles = {t['ppp']:.3g} ppp")
    return out


def ladder_text(result: LadderResult, format_grid) -> str:
    """What ``advise --case`` prints: the table, the answer, the thresholds, the verdict."""
    header, rows = ladder_rows(result)
    spec = result.spec
    lines = [f"{spec.case.name}: seeding ladder, {spec.trials} independent seedings per ppp, "
             f"method {spec.method}, seed {spec.seed} (measured simulation)", "",
             format_grid(header, rows), "",
             f"Means ± {CONFIDENCE:.0%} t-interval over the seedings; * marks ppp added by "
             f"refinement; 'fit meets' reads the measures' monotone fits in ppp, from "
             f"which the answer is interpolated. {Q_DEFINITION}. Ghosts are "
             f"reconstruction peaks above a fifth of a typical particle's peak with no "
             f"particle within 2 voxels, per lit particle; missed is the fraction of lit "
             f"particles with no peak; position error is the RMS distance of matched "
             f"peaks, voxels.",
             "", describe_answer(result)]
    tl = threshold_lines(result)
    if tl:
        lines += ["", "Monte-Carlo critical sparsities of this rig (ppp as the case counts "
                      "pixels):", *tl]
    lines += ["", verdict_text(result)]
    return "\n".join(lines)


def write_advice(result: LadderResult, rows: list[dict], out_dir: str | Path, text: str, *,
                 overwrite: bool = False, option: str = "argument -o/--out") -> dict:
    """``advice.md``, ``ladder.csv``, ``ladder.png``, ``advice.json`` and the manifest."""
    from tomorecon.io.output_set import OutputSet
    from tomorecon.viz.advice_figures import plot_seeding_ladder

    with OutputSet(out_dir, KIND, overwrite=overwrite, option=option,
                   overwrite_option="--overwrite") as out:
        d = out.dir
        keys = ["ppp", "trial", "particles", "quality", "ghosts", "missed", "position_error",
                "piv_error", "snr", "n_ghosts", "n_split", "n_missed", "status", "seconds"]
        with open(d / "ladder.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys)
            for r in sorted(rows, key=lambda r: (r["ppp"], r["trial"])):
                m = r["measures"]
                w.writerow([r["ppp"], r["trial"], *(m.get(k, "") if m.get(k) is not None
                                                    else "" for k in keys[2:-1]),
                            f"{r['seconds']:.3f}"])
        plot_seeding_ladder(result, rows, d / "ladder.png")
        (d / "advice.md").write_text(
            f"# Seeding advice for {result.spec.case.name}\n\n```\n{text}\n```\n\n"
            f"![each measure against ppp](ladder.png)\n")
        info = result.to_dict()
        info["verdict"] = verdict_text(result)
        info["one_voice"] = reconcile(threshold_findings(result)).to_dict()
        (d / "advice.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
        out.manifest.update({"case": result.spec.case.name, "method": result.spec.method,
                             "requirements": [str(r) for r in result.requirements]})
    return {"figure": out.final(Path("ladder.png")), "folder": out.target}
