"""Matplotlib figures. Every function imports matplotlib when called, never at import."""

from __future__ import annotations

import os
import secrets
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from tomorecon.core.errors import TomoreconError
from tomorecon.theory.critical import THRESHOLD_NAMES, CriticalSparsities


def save_figure(fig, path: str | Path, dpi: int) -> Path:
    """Save a figure completely or not at all: under a temporary name, then renamed.

    The format follows the suffix; a crash or an interrupt while saving leaves
    ``path`` as it was and no temporary file behind.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp{path.suffix}")
    try:
        fig.savefig(tmp, dpi=dpi, metadata={"Software": None} if path.suffix.lower() == ".png"
                    else None)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# markers of the paper's figures: triangle-left tilde k_delta, square k_crit,
# circle k_opt, triangle-right k_1/delta; k_2/l dashed as in Figure 8
_MATH_LABELS = {
    "k_delta": r"$k_\delta$",
    "tilde_k_delta": r"$\tilde k_\delta$",
    "k_crit": r"$k_{crit}$",
    "k_opt": r"$k_{opt}$",
    "k_inv_delta": r"$k_{1/\delta}$",
    "k_two_over_l": r"$k_{2/\ell}$ (empirical border)",
}
_STYLE = {
    "k_delta": {"marker": "v", "linestyle": ":"},
    "tilde_k_delta": {"marker": "<", "linestyle": "-"},
    "k_crit": {"marker": "s", "linestyle": "-"},
    "k_opt": {"marker": "o", "linestyle": "-"},
    "k_inv_delta": {"marker": ">", "linestyle": "-"},
    "k_two_over_l": {"marker": "", "linestyle": "--"},
}


def plot_critical_curves(results: Sequence[CriticalSparsities], path: str | Path | None = None,
                         *, dpi: int = 120):
    """Relative critical sparsities ``k / d^(D-1)`` against d, one curve per criterion.

    As in Figures 5 and 6 of Petra, Schnörr and Schröder (2013).
    Absent values leave gaps.

    Parameters
    ----------
    results : sequence of CriticalSparsities
        One per d, all of the same geometry family.
    path : str or Path, optional
        Where to save the PNG.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    if not results:
        raise TomoreconError("results must hold at least one CriticalSparsities")
    g = results[0].geometry
    ds = [c.geometry["d"] for c in results]
    fig = Figure(figsize=(7.0, 4.6), layout="constrained")
    ax = fig.add_subplot()
    for name in THRESHOLD_NAMES:
        ys = [float("nan") if c[name].relative is None else c[name].relative for c in results]
        ax.plot(ds, ys, label=_MATH_LABELS[name], **_STYLE[name])
    ax.set_xlabel("d")
    ax.set_ylabel(f"relative sparsity $k / d^{{{g['dim'] - 1}}}$")
    ax.set_title(f"Critical sparsities, {g['name']} with {g['n_cameras']} cameras "
                 f"({results[0].method})")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


_CURVES = ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta")


def _theory(spec, ds):
    """Relative critical sparsities k/d^(D-1) for each d (NaN where absent)."""
    from tomorecon.geometry.lattice import build_geometry
    from tomorecon.theory.critical import critical_sparsities

    out = {name: [] for name in _CURVES}
    for d in ds:
        c = critical_sparsities(build_geometry(spec.name, d, n_cameras=spec.n_cameras))
        for name in _CURVES:
            out[name].append(float("nan") if c[name].relative is None else c[name].relative)
    return out


def plot_phase(spec, rows, path=None, *, dpi: int = 110):
    """Figures of a phase-transition store (the paper's Figures 4, 10 and 9).

    Panels: the empirical probability of uniqueness in the orthant and in the
    box as heat maps over (d, rho) with the theory curves drawn over them; the
    probability of exact recovery of the first method (if any); the mean
    m_red/n_red with its contour lines at the criteria's levels; and the
    probabilities against k at the largest d, with the thresholds marked.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from tomorecon.metrics.phase import summarize
    from tomorecon.theory.critical import THRESHOLD_LABELS, critical_sparsities, threshold_levels

    methods = list(spec.methods)
    summary = summarize(rows, methods)
    ds = sorted({d for d, _ in summary})
    rhos = sorted({r for _, r in summary})
    D = spec.dim()

    def grid(field: str) -> np.ndarray:
        g = np.full((len(rhos), len(ds)), np.nan)
        for (d, r), e in summary.items():
            g[rhos.index(r), ds.index(d)] = e.get(field, np.nan)
        return g

    theory = _theory(spec, ds)
    panels = [("p_unique", "P(unique), x >= 0"), ("p_unique_box", "P(unique), x in [0,1]^n")]
    if methods:
        panels.append((f"p_exact_{methods[0]}", f"P(exact recovery), {methods[0]}"))
    n_panels = len(panels) + 2
    fig = Figure(figsize=(4.2 * n_panels, 4.0), layout="constrained")
    axes = fig.subplots(1, n_panels)
    kind = "perturbed" if spec.perturbed else "plain"
    fig.suptitle(f"{spec.name} ({kind}), {spec.trials} trials per point, seed {spec.seed}")
    extent_x = (ds[0] - 0.5, ds[-1] + 0.5) if len(ds) > 1 else (ds[0] - 0.5, ds[0] + 0.5)
    dr = (rhos[1] - rhos[0]) / 2 if len(rhos) > 1 else 0.5
    extent = (*extent_x, rhos[0] - dr, rhos[-1] + dr)
    for ax, (field, title) in zip(axes, panels, strict=False):
        im = ax.imshow(grid(field), origin="lower", aspect="auto", extent=extent,
                       vmin=0, vmax=1, cmap="viridis", interpolation="nearest")
        for name, style in zip(_CURVES, ("<-", "s-", "o-", ">-"), strict=True):
            ax.plot(ds, theory[name], style, color="white", mfc="none", lw=1.2,
                    label=THRESHOLD_LABELS[name])
        ax.set_ylim(extent[2], extent[3])
        ax.set_title(title)
        ax.set_xlabel("d")
        ax.set_ylabel(f"rho = k / d^{D - 1}")
        fig.colorbar(im, ax=ax, shrink=0.8)
    axes[0].legend(loc="upper right", fontsize="x-small", facecolor="0.3", labelcolor="white")
    # mean reduced-size ratio with contour lines at the criteria's levels
    ax = axes[len(panels)]
    ratio = grid("ratio")
    im = ax.imshow(ratio, origin="lower", aspect="auto", extent=extent, cmap="magma",
                   interpolation="nearest")
    l = spec.n_cameras or {"hexagon3": 3, "hexagon3-layers": 3, "cube4": 4}.get(spec.name, 4)  # noqa: E741
    levels = sorted(set(threshold_levels(l).values()))
    if len(ds) > 1 and len(rhos) > 1 and np.isfinite(ratio).all():
        cs = ax.contour(ds, rhos, ratio, levels=levels, colors="white", linewidths=1)
        ax.clabel(cs, fmt="%.2f", fontsize="x-small")
    ax.set_title("mean m_red / n_red")
    ax.set_xlabel("d")
    ax.set_ylabel(f"rho = k / d^{D - 1}")
    fig.colorbar(im, ax=ax, shrink=0.8)
    # probabilities against k at the largest d
    ax = axes[-1]
    d_max = ds[-1]
    ks = [summary[(d_max, r)]["k"] for r in rhos if (d_max, r) in summary]
    for field, label in [(f, t) for f, t in panels]:
        ys = [summary[(d_max, r)].get(field, np.nan) for r in rhos if (d_max, r) in summary]
        ax.plot(ks, ys, "o-", label=label)
    ys = [summary[(d_max, r)]["p_full_rank"] for r in rhos if (d_max, r) in summary]
    ax.plot(ks, ys, "--", label="P(overdetermined, full rank)")
    from tomorecon.geometry.lattice import build_geometry

    crit = critical_sparsities(build_geometry(spec.name, d_max, n_cameras=spec.n_cameras))
    for name in _CURVES:
        if crit[name].k is not None and ks and ks[0] <= crit[name].k <= ks[-1] * 1.2:
            ax.axvline(crit[name].k, color="0.4", lw=0.8, ls=":")
            ax.text(crit[name].k, 1.02, THRESHOLD_LABELS[name], rotation=90, fontsize="x-small",
                    va="bottom", ha="center")
    ax.set_ylim(-0.02, 1.1)
    ax.set_xlabel("k (particles)")
    ax.set_ylabel("empirical probability")
    ax.set_title(f"d = {d_max}")
    ax.legend(fontsize="x-small", loc="lower left")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


#: A method's points are joined by lines only from this many seedings on: a line
#: through two points suggests a trend nobody measured.
MIN_POINTS_FOR_LINES = 3


def plot_comparison(rows, path=None, *, title: str = "", dpi: int = 110):
    """Exact-recovery rate, Q and ghost cells against the seeding, one curve per method.

    A method measured at fewer than :data:`MIN_POINTS_FOR_LINES` seedings is
    drawn as markers only, without lines between them.
    """
    from matplotlib.figure import Figure

    methods = list(dict.fromkeys(r.method for r in rows))
    fig = Figure(figsize=(12, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    for m in methods:
        rs = [r for r in rows if r.method == m]
        ks = [r.particles for r in rs]
        style = {"marker": "o", "label": m,
                 "linestyle": "-" if len(set(ks)) >= MIN_POINTS_FOR_LINES else "none"}
        axes[0].plot(ks, [r.exact_rate for r in rs], **style)
        axes[1].plot(ks, [r.quality for r in rs], **style)
        axes[2].plot(ks, [r.ghosts for r in rs], **style)
    labels = ("exact recovery rate", "quality Q (correlation with truth)", "ghost cells")
    for ax, label in zip(axes, labels, strict=True):
        ax.set_xlabel("particles k")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize="small")
    fig.suptitle(title)
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_camera_images(rendered, path=None, *, dpi: int = 110):
    """The camera images of a rig side by side (grey, each with its name and ppp)."""
    from matplotlib.figure import Figure

    n = len(rendered)
    fig = Figure(figsize=(3.2 * n, 3.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, n))
    for ax, r in zip(axes, rendered, strict=True):
        im = ax.imshow(r.image, cmap="gray", interpolation="nearest")
        ax.set_title(f"{r.camera_name}: ppp {r.ppp:.3f}")
        ax.set_xlabel("u (px)")
        ax.set_ylabel("v (px)")
        fig.colorbar(im, ax=ax, shrink=0.75, label="counts")
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_reduced_sizes(model, ks, path=None, *, mc=None, title: str = "", dpi: int = 110):
    """Expected reduced sizes N_R, N_C and their ratio against k, with Monte-Carlo points.

    ``model`` is an :class:`~tomorecon.theory.ExpectedDims`; ``mc`` an optional
    :class:`~tomorecon.theory.MonteCarloDims` drawn as points with error bars.
    The ratio panel marks the levels of the critical sparsities as dotted
    lines named in its legend (criteria sharing a level share a line), so that
    no two labels collide however close the levels are.
    """
    from matplotlib.figure import Figure

    from tomorecon.theory.critical import THRESHOLD_LABELS, threshold_levels

    ks = np.asarray(ks, float)
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    ax1.plot(ks, model.n_r(ks), label="N_R = E[m_red]")
    ax1.plot(ks, model.n_c(ks), label="N_C = E[n_red]")
    ax2.plot(ks, model.ratio(ks), color="k", label="N_R / N_C")
    if mc is not None:
        ax1.errorbar(mc.k, mc.m_red_mean, yerr=mc.m_red_sem, fmt="o", ms=3,
                     label="m_red, Monte Carlo")
        ax1.errorbar(mc.k, mc.n_red_mean, yerr=mc.n_red_sem, fmt="s", ms=3,
                     label="n_red, Monte Carlo")
    by_level: dict[float, list[str]] = {}
    for name, level in threshold_levels(model.n_cameras).items():
        by_level.setdefault(round(float(level), 12), []).append(THRESHOLD_LABELS[name])
    for i, (level, names) in enumerate(sorted(by_level.items(), reverse=True)):
        ax2.axhline(level, ls=":", lw=1.2, color=f"C{i + 2}",
                    label=f"{', '.join(names)} level ({level:.3g})")
    ax2.axhline(model.n_rays / model.n_cells, ls="--", lw=0.8, color="0.6", label="m / n")
    for ax in (ax1, ax2):
        ax.set_xscale("log")
        ax.set_xlabel("particles k")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small")
    ax1.set_ylabel("reduced size")
    ax2.set_ylabel("m_red / n_red")
    fig.suptitle(title)
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_seeding_sweep(rows, path=None, *, title: str = "", dpi: int = 110):
    """Velocity error, ghost fraction and Q against the seeding, with the safe seeding marked."""
    from matplotlib.figure import Figure

    ppp = [r["ppp"] for r in rows]
    fig = Figure(figsize=(11, 3.6), layout="constrained")
    a1, a2, a3 = fig.subplots(1, 3)
    a1.plot(ppp, [r["rms_voxels"] for r in rows], "o-")
    a1.set_ylabel("RMS velocity error (voxels per step)")
    a2.plot(ppp, [r["ghost_fraction"] for r in rows], "o-", color="C3")
    a2.set_ylabel("ghost fraction of detected peaks")
    a3.plot(ppp, [r["quality"] for r in rows], "o-", color="C2")
    a3.axhline(0.75, ls=":", color="0.5")
    a3.set_ylabel("quality Q (correlation with truth)")
    for ax in (a1, a2, a3):
        ax.set_xlabel("seeding (particles per pixel)")
        ax.grid(True, alpha=0.3)
    safe = [r for r in rows if r.get("safe_k")]
    if safe:
        # the Monte-Carlo safe seeding in ppp: safe_k scaled like the seeding itself
        r0 = safe[0]
        safe_ppp = r0["safe_k"] / r0["particles"] * r0["ppp"]
        for ax in (a1, a2, a3):
            ax.axvline(safe_ppp, ls="--", color="0.4")
        a1.text(safe_ppp, a1.get_ylim()[1], " k_crit (MC)", va="top", fontsize="x-small")
    fig.suptitle(title)
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_depth_profile(summary: dict, path=None, *, title: str = "", dpi: int = 110):
    """Mean intensity per z plane of a reconstruction, with the slab and its SNR.

    ``summary`` is :func:`tomorecon.metrics.depth_summary`'s dict. The slab
    (declared light sheet, or the one detected at the profile's half level) is
    shaded; the mean inside and outside it, whose ratio is the SNR, are drawn
    as dashed lines. The check experimentalists make without ground truth:
    intensity outside the lit slab is ghosts and noise.
    """
    from matplotlib.figure import Figure

    z = np.asarray(summary["depth_profile"]["z_mm"], float)
    p = np.asarray(summary["depth_profile"]["mean"], float)
    s = summary["snr"]
    fig = Figure(figsize=(5.4, 3.6), layout="constrained")
    ax = fig.subplots()
    ax.plot(z, p, "o-", ms=3, color="C0", label="mean intensity per plane")
    where = "declared light sheet" if s.get("slab") == "declared" else "detected slab"
    ax.axvspan(s["z0_mm"], s["z1_mm"], color="C2", alpha=0.15, lw=0, label=where)
    if s.get("n_outside"):
        ax.axhline(s["inside"], ls="--", color="C2", lw=1, label=f"inside: {s['inside']:.3g}")
        ax.axhline(s["outside"], ls="--", color="C3", lw=1,
                   label=f"outside: {s['outside']:.3g}")
        snr = s.get("snr")
        note = (f"SNR = inside / outside = {snr:.3g}" if snr is not None and np.isfinite(snr)
                else "SNR: no intensity outside the slab")
    else:
        note = "the slab spans every plane: no SNR"
    ax.set_xlabel("depth z (mm)")
    ax.set_ylabel("mean reconstructed intensity")
    ax.set_title(title or note, fontsize="medium")
    if title:
        ax.text(0.02, 0.97, note, transform=ax.transAxes, va="top", fontsize="small")
    ax.legend(fontsize="small", loc="lower center", frameon=False)
    ax.grid(True, alpha=0.3)
    if path is not None:
        save_figure(fig, path, dpi)
    return fig


def plot_depth_profiles(summaries: dict, path=None, *, title: str = "", dpi: int = 110):
    """Several depth profiles on one axis, each normalised to its mean inside the slab.

    ``summaries`` maps a label (``"0.05 ppp"``) to a
    :func:`tomorecon.metrics.depth_summary` dict. Normalised, the profiles
    share their level inside the slab, and what lies outside it (ghosts and
    noise) compares at a glance; each label carries its SNR.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 3.8), layout="constrained")
    ax = fig.subplots()
    slab = None
    for i, (label, s) in enumerate(summaries.items()):
        z = np.asarray(s["depth_profile"]["z_mm"], float)
        p = np.asarray(s["depth_profile"]["mean"], float)
        sn = s["snr"]
        inside = sn["inside"] or 1.0
        snr = sn.get("snr")
        text = f"{label}: SNR {snr:.3g}" if snr is not None and np.isfinite(snr) else label
        ax.plot(z, p / inside, "o-", ms=3, color=f"C{i}", label=text)
        slab = (sn["z0_mm"], sn["z1_mm"])
    if slab is not None:
        ax.axvspan(*slab, color="0.5", alpha=0.12, lw=0, label="lit slab")
    ax.set_xlabel("depth z (mm)")
    ax.set_ylabel("mean intensity / mean inside the slab")
    ax.set_title(title, fontsize="medium")
    ax.legend(fontsize="small", frameon=False)
    ax.grid(True, alpha=0.3)
    if path is not None:
        save_figure(fig, path, dpi)
    return fig
