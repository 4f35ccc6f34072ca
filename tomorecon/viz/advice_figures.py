"""The figure of measured seeding advice: each measure against ppp, with the rig's thresholds."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tomorecon.metrics.ladder import fitted
from tomorecon.viz.figures import _MATH_LABELS, save_figure

#: Thresholds drawn on the ladder figure, and their line styles.
_DRAWN = {"tilde_k_delta": (0, (1, 1)), "k_crit": (0, (4, 2)), "k_opt": (0, (6, 2, 1, 2)),
          "k_inv_delta": (0, (2, 3))}
_TITLES = {
    "quality": "quality Q (1 = the true volume)",
    "ghosts": "ghost peaks per particle",
    "missed": "fraction of particles missed",
    "position_error": "position error of found particles (voxels)",
    "piv_error": "PIV displacement error (voxels)",
    "snr": "slab SNR (inside / outside the sheet)",
}


def plot_seeding_ladder(result, rows, path: str | Path | None = None, *, dpi: int = 110):
    """Every measure of a seeding ladder against ppp, one panel each.

    Each panel shows every seeding (small dots), the mean over the seedings
    with its 95 % interval (error bars, no lines between them), for each
    required measure the monotone fit in ppp the answer is read from (a
    line), the requirement on that measure (a
    dashed line), the answer and its interval (a green band), and the rig's
    Monte-Carlo critical sparsities converted to ppp (grey vertical lines,
    named in the legend so that their labels never collide).

    Parameters
    ----------
    result : LadderResult
        From :func:`tomorecon.pipeline.seeding_ladder.run_ladder`.
    rows : list of dict
        The store's rows (the individual seedings).
    """
    from matplotlib.figure import Figure

    points = result.points
    used = {p.ppp for p in points}
    measures = [m for m in ("quality", "ghosts", "missed", "position_error", "piv_error",
                            "snr") if any(m in p.mean for p in points)]
    n = len(measures)
    cols = min(n, 3)
    nrows = math.ceil(n / cols)
    fig = Figure(figsize=(4.3 * cols, 3.4 * nrows + 0.9), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, cols)).ravel()
    ppp = np.array([p.ppp for p in points])
    lo_x, hi_x = ppp.min() / 1.4, ppp.max() * 1.4
    thr = (result.thresholds or {}).get("thresholds", {})
    handles = {}
    req_of = {r.measure: r for r in result.requirements}
    for ax, m in zip(axes, measures, strict=False):
        xs = [(r["ppp"], r["measures"].get(m)) for r in rows if r["ppp"] in used]
        xs = [(p, v) for p, v in xs if v is not None and math.isfinite(v)]
        if xs:
            ax.plot(*zip(*xs, strict=True), ".", color="0.6", ms=4, zorder=2,
                    label="one seeding")
        have = [p for p in points if m in p.mean]
        mean = np.array([p.mean[m] for p in have])
        half = np.array([p.half.get(m, np.nan) for p in have])
        h = ax.errorbar([p.ppp for p in have], mean, yerr=np.nan_to_num(half), fmt="o",
                        color="C0", ms=5, capsize=3, zorder=3,
                        label="mean of the seedings, 95 % interval")
        handles.setdefault("mean", h)
        if m in req_of:  # the monotone fit the answer is read from
            fit = fitted(points, req_of[m])
            ok = np.isfinite(fit)
            hf, = ax.plot(ppp[ok], fit[ok], "-", color="C0", lw=1.2, alpha=0.8, zorder=2,
                          label="monotone fit in ppp (the answer reads it)")
            handles.setdefault("fit", hf)
        if m in req_of:
            r = req_of[m]
            hr = ax.axhline(r.value, ls="--", color="C3", lw=1.2,
                            label="requirement")
            handles.setdefault("req", hr)
            ax.text(0.02, r.value, f" {r}", transform=ax.get_yaxis_transform(), color="C3",
                    va="bottom", fontsize="small")
        a, (ilo, ihi) = result.answer, result.interval
        if math.isfinite(a) and a > 0:
            lo = max(ilo, lo_x) if ilo > 0 else lo_x
            hi = min(ihi, hi_x) if math.isfinite(ihi) else hi_x
            hb = ax.axvspan(lo, hi, color="C2", alpha=0.15, lw=0,
                            label="answer's 95 % interval")
            ha = ax.axvline(a, color="C2", lw=2, label=f"answer: {a:.3g} ppp")
            handles.setdefault("band", hb)
            handles.setdefault("answer", ha)
        for name, style in _DRAWN.items():
            t = thr.get(name)
            if not t or t.get("ppp") is None or not (lo_x <= t["ppp"] <= hi_x * 2):
                continue
            ht = ax.axvline(t["ppp"], color="0.35", lw=1, ls=style,
                            label=f"{_MATH_LABELS[name]} (Monte Carlo) = {t['ppp']:.3g} ppp")
            handles.setdefault(name, ht)
        ax.set_xscale("log")
        ax.set_xlim(lo_x, hi_x * (2 if any(
            t and t.get("ppp") and hi_x < t["ppp"] <= 2 * hi_x for t in thr.values()) else 1))
        ax.set_xlabel("seeding (particles per pixel)")
        ax.set_title(_TITLES[m], fontsize="medium")
        ax.grid(True, which="both", alpha=0.25)
    for ax in axes[n:]:
        ax.set_visible(False)
    order = ["mean", "fit", "req", "answer", "band", *_DRAWN]
    hs = [handles[k] for k in order if k in handles]
    fig.legend(hs, [h.get_label() for h in hs], loc="outside lower center",
               ncol=min(len(hs), 4), fontsize="small", frameon=False)
    req = ", ".join(str(r) for r in result.requirements)
    fig.suptitle(f"{result.spec.case.name}: measured seeding limit for {req} "
                 f"({result.spec.method}, {result.spec.trials} seedings per ppp)")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_uniqueness_points(measured, path: str | Path | None = None, *, dpi: int = 110):
    """Certified uniqueness against k for each matrix, with the guarantee and the 50 % point.

    ``measured`` is a list of ``(guarantee, point)`` pairs: a
    :class:`~tomorecon.theory.advice.SeedingAdvice` and the
    :class:`~tomorecon.pipeline.uniqueness_point.UniquenessPoint` of the same
    matrix (what ``advise --measure`` computes). Each panel shows the fraction
    of instances certified unique at every evaluated k with its Wilson interval
    (markers, no lines between them), the monotone fit the 50 % point is read
    from, the measured point and its interval (green), and the guarantee
    (grey, dashed).
    """
    from matplotlib.figure import Figure

    from tomorecon.metrics.phase import monotone_fit, wilson_interval
    from tomorecon.theory.critical import THRESHOLD_LABELS

    fig = Figure(figsize=(5.6 * len(measured), 4.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(measured)))
    for ax, (adv, pt) in zip(axes, measured, strict=True):
        rows = sorted(pt.rows)
        k = np.array([r[0] for r in rows], float)
        n = np.array([r[1] for r in rows], float)
        s = np.array([r[2] for r in rows], float)
        rate = s / n
        lo, hi = np.array([wilson_interval(int(si), int(ni), pt.confidence)
                           for ni, si in zip(n, s, strict=True)]).T
        ax.errorbar(k, rate, yerr=[rate - lo, hi - rate], fmt="o", ms=4, capsize=3,
                    color="C0", label=f"certified unique, {pt.confidence:.0%} Wilson interval")
        ax.plot(k, monotone_fit(rate, n, increasing=False), "-", color="C0", lw=1, alpha=0.7,
                label="monotone fit")
        ax.axhline(0.5, color="0.6", lw=0.8)
        if pt.k50 is not None:
            a, b = pt.k_interval
            ax.axvspan(a if a is not None else k.min(), b if b is not None else k.max(),
                       color="C2", alpha=0.15, lw=0, label="interval of the 50 % point")
            ax.axvline(pt.k50, color="C2", lw=2, label=f"measured 50 % point: {pt.k50:.0f}")
        if adv.k is not None:
            ax.axvline(adv.k, color="0.35", ls="--", lw=1.2,
                       label=f"guarantee {THRESHOLD_LABELS[adv.criterion]} = {adv.k:.0f}")
        ax.set_xscale("log")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("particles k")
        ax.set_ylabel("fraction certified unique")
        kind = "perturbed" if pt.perturbed else "plain"
        ax.set_title(f"{kind} matrix ({pt.n_instances} instances)", fontsize="medium")
        ax.grid(True, which="both", alpha=0.25)
        # below the axes: the points fill the panel's corners
        ax.legend(fontsize="small", loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2,
                  frameon=False)
    g = measured[0][1].geometry
    fig.suptitle(f"{g['name']} d={g['d']}: where random seedings stop being certified unique")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig
