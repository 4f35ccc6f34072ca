"""The paper's Figures 4, 5, 8, 9 and 10 and the measured transitions, from summary rows.

Every function takes the rows of a summary CSV (``tomorecon reproduce``, see
:mod:`tomorecon.report.paper`), as dicts, and draws; matplotlib is imported when
called. The theory curves are the paper's formulas (:mod:`tomorecon.theory`),
marked as in its figures: triangle-left tilde k_delta, square k_crit, circle
k_opt, triangle-right k_1/delta, dashed k_2/l.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import numpy as np

from tomorecon.core.errors import TomoreconError

CURVES = ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta")
LABELS = {"k_delta": r"$k_\delta$", "tilde_k_delta": r"$\tilde k_\delta$",
          "k_crit": r"$k_{crit}$", "k_opt": r"$k_{opt}$", "k_inv_delta": r"$k_{1/\delta}$",
          "k_two_over_l": r"$k_{2/\ell}$"}
MARKERS = {"k_delta": "v", "tilde_k_delta": "<", "k_crit": "s", "k_opt": "o",
           "k_inv_delta": ">", "k_two_over_l": ""}
MATRIX_COLOURS = {"plain": "#33415c", "perturbed": "#e07a1f"}
THEORY_COLOURS = {"k_delta": "0.65", "tilde_k_delta": "0.45", "k_crit": "tab:green",
                  "k_opt": "tab:purple", "k_inv_delta": "tab:red", "k_two_over_l": "tab:brown"}
#: Figure 9's caption quotes these as k_1/delta; its formula gives other values.
CAPTION_K_INV_DELTA = {30: 2136, 40: 3128}


@lru_cache(maxsize=512)
def theory(name: str, d: int, n_cameras: int | None = None) -> dict:
    """The critical sparsities (particles, None where absent) of a lattice geometry."""
    from tomorecon.geometry.lattice import build_geometry
    from tomorecon.theory.critical import THRESHOLD_NAMES, critical_sparsities

    c = critical_sparsities(build_geometry(name, d, n_cameras=n_cameras if name == "square"
                                           else None))
    return {n: c[n].k for n in THRESHOLD_NAMES}


def _scale(name: str, d: int) -> float:
    return float(d ** 2 if name in ("cube4", "hexagon3-layers") else d)


def _rel(name: str, ds: Sequence[int], key: str, n_cameras: int | None = None) -> list[float]:
    out = []
    for d in ds:
        k = theory(name, int(d), n_cameras)[key]
        out.append(float("nan") if k is None else k / _scale(name, int(d)))
    return out


def _select(rows: Sequence[dict], **match) -> list[dict]:
    return [r for r in rows if all(r.get(k) == v for k, v in match.items())]


def _heat(ax, rows: Sequence[dict], field: str, *, cmap: str = "viridis", vmin=0.0, vmax=1.0):
    """Heat map of ``field`` over (d, rho), each d a column with its own rho edges."""
    ds = sorted({r["d"] for r in rows})
    if not ds:
        raise TomoreconError("no rows to draw")
    gaps = np.diff(ds) if len(ds) > 1 else np.array([2.0])
    im = None
    for i, d in enumerate(ds):
        rs = sorted((r for r in rows if r["d"] == d and r.get(field) is not None),
                    key=lambda r: r["rho"])
        if not rs:
            continue
        rho = np.array([r["rho"] for r in rs], dtype=float)
        mid = (rho[1:] + rho[:-1]) / 2 if rho.size > 1 else np.array([])
        first = rho[0] - (mid[0] - rho[0] if mid.size else 0.05)
        last = rho[-1] + (rho[-1] - mid[-1] if mid.size else 0.05)
        y_edges = np.concatenate([[first], mid, [last]])
        left = gaps[max(i - 1, 0)] / 2
        right = gaps[min(i, gaps.size - 1)] / 2
        x_edges = np.array([d - left, d + right])
        values = np.array([[r[field]] for r in rs], dtype=float)
        im = ax.pcolormesh(x_edges, y_edges, values, cmap=cmap, vmin=vmin, vmax=vmax,
                           shading="flat")
    ax.set_xlim(ds[0] - gaps[0] / 2, ds[-1] + gaps[-1] / 2)
    return im, ds


def _curves(ax, name: str, ds: Sequence[int], n_cameras: int | None = None,
            keys: Sequence[str] = CURVES, colour: str = "white", legend: bool = True):
    for key in keys:
        ys = _rel(name, ds, key, n_cameras)
        style = "--" if key == "k_two_over_l" else "-"
        ax.plot(ds, ys, style, marker=MARKERS[key], color=colour, mfc="none", lw=1.3, ms=5,
                label=LABELS[key])
    if legend:
        ax.legend(loc="upper right", fontsize="x-small", facecolor="0.35", labelcolor="white",
                  framealpha=0.8)


def _finish(fig, path, dpi):
    if path is not None:
        from tomorecon.viz.figures import save_figure

        save_figure(fig, path, dpi)
    return fig


def _phase_panels(rows, panels, name, title, path, note, dpi, n_cameras=None,
                  keys=CURVES, ncols=2):
    from matplotlib.figure import Figure

    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(5.2 * ncols, 4.2 * nrows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    D = 3 if name == "cube4" else 2
    for ax, (matrix, field, label) in zip(axes, panels, strict=False):
        rs = _select(rows, matrix=matrix)
        im, ds = _heat(ax, rs, field)
        _curves(ax, name, ds, n_cameras, keys, legend=ax is axes[0])
        rho = [r["rho"] for r in rs]
        ax.set_ylim(min(rho) * 0.9, max(rho) * 1.05)
        ax.set_title(f"{label}, {matrix} matrix", fontsize="medium")
        ax.set_xlabel("d")
        ax.set_ylabel(r"$\rho = k / d^2$" if D == 3 else r"$\rho = k / d$")
        fig.colorbar(im, ax=ax, shrink=0.85, label="empirical probability")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    trials = sorted({r["trials"] for r in rows})
    fig.suptitle(f"{title}\n{trials[0]}" + (f"-{trials[-1]}" if len(trials) > 1 else "")
                 + f" trials per point; {note}", fontsize="medium")
    return _finish(fig, path, dpi)


def plot_fig4(rows, path: str | Path | None = None, *, note: str = "", dpi: int = 110):
    """Figure 4: hexagon with 3 cameras, full rank and uniqueness in [0,1]^n over (d, k/d)."""
    panels = [("plain", "p_full_rank", "P(overdetermined, full rank)"),
              ("perturbed", "p_full_rank", "P(overdetermined, full rank)"),
              ("plain", "p_unique_box", r"P(unique in $[0,1]^n$)"),
              ("perturbed", "p_unique_box", r"P(unique in $[0,1]^n$)")]
    return _phase_panels(rows, panels, "hexagon3", "Figure 4: hexagon, 3 cameras", path, note,
                         dpi)


def plot_fig8(rows, path: str | Path | None = None, *, note: str = "", dpi: int = 110):
    """Figure 8: square with 6 cameras, uniqueness in [0,1]^n over (d, k/d), with k_2/l."""
    panels = [("plain", "p_unique_box", r"P(unique in $[0,1]^n$)"),
              ("perturbed", "p_unique_box", r"P(unique in $[0,1]^n$)")]
    return _phase_panels(rows, panels, "square", "Figure 8: square, 6 cameras", path, note,
                         dpi, n_cameras=6, keys=(*CURVES, "k_two_over_l"))


def plot_fig10(rows, path: str | Path | None = None, *, note: str = "", dpi: int = 110):
    """Figure 10: cube, uniqueness in [0,1]^n (plain, perturbed) and full rank (plain)."""
    panels = [("plain", "p_unique_box", r"P(unique in $[0,1]^n$)"),
              ("perturbed", "p_unique_box", r"P(unique in $[0,1]^n$)"),
              ("plain", "p_full_rank", "P(overdetermined, full rank)")]
    keys = ("k_delta", *CURVES)
    return _phase_panels(rows, panels, "cube4", "Figure 10: cube, 4 cameras", path, note, dpi,
                         keys=keys, ncols=3)


def _pooled(rows: Sequence[dict]) -> list[dict]:
    """Rows of one matrix and d pooled per k (a coarse and a fine sweep may share a k), with
    each rate's Wilson interval recomputed from the pooled counts; sorted by k."""
    from tomorecon.metrics.phase import wilson_interval

    by_k: dict[int, dict] = {}
    for r in rows:
        e = by_k.setdefault(r["k"], {"k": r["k"]})
        for field in ("unique", "unique_box", "full_rank"):
            if r.get(field) is None:
                continue
            s, n = e.get(field, (0, 0))
            e[field] = (s + r[field], n + r["trials"])
    out = []
    for k in sorted(by_k):
        e, row = by_k[k], {"k": k}
        for field in ("unique", "unique_box", "full_rank"):
            if field in e:
                s, n = e[field]
                lo, hi = wilson_interval(s, n)
                row.update({f"p_{field}": s / n, f"p_{field}_low": lo, f"p_{field}_high": hi})
            else:
                row.update({f"p_{field}": None, f"p_{field}_low": None, f"p_{field}_high": None})
        out.append(row)
    return out


def plot_fig9(rows, path: str | Path | None = None, *, note: str = "", dpi: int = 110):
    """Figure 9: cube at each d, probabilities against k, plain against perturbed.

    Solid: unique in the orthant; dash-dot: unique in [0,1]^n; dashed:
    overdetermined with full column rank. Bars are 95 % Wilson intervals.
    """
    from matplotlib.figure import Figure

    ds = sorted({r["d"] for r in rows})
    fig = Figure(figsize=(6.4 * len(ds), 4.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(ds)))
    fields = (("p_unique", "-", "unique, x >= 0"), ("p_unique_box", "-.", r"unique in $[0,1]^n$"),
              ("p_full_rank", "--", "overdetermined, full rank"))
    for ax, d in zip(axes, ds, strict=True):
        for matrix, marker in (("plain", "s"), ("perturbed", "o")):
            rs = _pooled(_select(rows, matrix=matrix, d=d))
            ks = np.array([r["k"] for r in rs], dtype=float)
            for field, ls, label in fields:
                p = np.array([np.nan if r[field] is None else r[field] for r in rs], dtype=float)
                lo = np.array([np.nan if r[f"{field}_low"] is None else r[f"{field}_low"]
                               for r in rs], dtype=float)
                hi = np.array([np.nan if r[f"{field}_high"] is None else r[f"{field}_high"]
                               for r in rs], dtype=float)
                # the CSV's 6 digits can put p a hair outside its interval
                yerr = [np.clip(p - lo, 0, None), np.clip(hi - p, 0, None)]
                ax.errorbar(ks, p, yerr=yerr, ls=ls, marker=marker, ms=4,
                            color=MATRIX_COLOURS[matrix], mfc="none", lw=1.2, capsize=2,
                            elinewidth=0.7, label=f"{matrix}: {label}")
        t = theory("cube4", d)
        for key in ("k_delta", "tilde_k_delta", "k_crit", "k_opt", "k_inv_delta"):
            if t[key] is not None:
                ax.axvline(t[key], color="0.45", lw=0.8, ls=":")
                ax.text(t[key], 1.03, f"{LABELS[key]} {t[key]:.0f}", rotation=90,
                        fontsize="x-small", ha="center", va="bottom")
        if d in CAPTION_K_INV_DELTA:
            k = CAPTION_K_INV_DELTA[d]
            ax.axvline(k, color="tab:red", lw=0.8, ls=(0, (2, 3)))
            ax.text(k, 0.5, f"caption's $k_{{1/\\delta}}$ {k}", rotation=90, color="tab:red",
                    fontsize="x-small", ha="right", va="center")
        ax.set_ylim(-0.03, 1.32)
        ax.set_xlabel("k (particles)")
        ax.set_ylabel("empirical probability")
        ax.set_title(f"d = {d}", fontsize="medium", pad=4)
        ax.grid(True, alpha=0.25)
    axes[0].legend(fontsize="x-small", loc="lower left", ncol=1)
    trials = sorted({r["trials"] for r in rows})
    fig.suptitle(f"Figure 9: cube, 4 cameras, plain against perturbed; {trials[0]}-{trials[-1]} "
                 f"trials per point, bars 95 % Wilson intervals; {note}", fontsize="medium")
    return _finish(fig, path, dpi)


def plot_fig5(rows, path: str | Path | None = None, *, note: str = "",
              wide_ds: Sequence[int] = (), dpi: int = 110):
    """Figure 5: mean m_red/n_red (hexagon) with contour lines at the criteria's levels and
    the analytic curves; right, the curves of the hexagon against the square (3 cameras)."""
    from matplotlib.figure import Figure

    from tomorecon.theory.critical import threshold_levels

    ds = sorted({r["d"] for r in rows})
    fig = Figure(figsize=(12.5, 4.8), layout="constrained")
    ax, ax2 = fig.subplots(1, 2)
    # each d its own column of actual k/d (k is a whole number of particles)
    cells = [{"d": r["d"], "rho": r["k_over_d"], "ratio": r["ratio"]} for r in rows]
    im, _ = _heat(ax, cells, "ratio", cmap="magma", vmin=None, vmax=None)
    fig.colorbar(im, ax=ax, shrink=0.85, label=r"mean $m_{red}/n_{red}$")
    # contours on a regular grid: every column interpolated to common k/d values
    lo = max(min(r["k_over_d"] for r in rows if r["d"] == d) for d in ds)
    hi = min(max(r["k_over_d"] for r in rows if r["d"] == d) for d in ds)
    levels = threshold_levels(3)
    if len(ds) > 1 and hi > lo:
        rels = np.linspace(lo, hi, 100)
        grid = np.empty((rels.size, len(ds)))
        for j, d in enumerate(ds):
            col = sorted((r["k_over_d"], r["ratio"]) for r in rows if r["d"] == d)
            grid[:, j] = np.interp(rels, [c[0] for c in col], [c[1] for c in col])
        lv = sorted({levels[k] for k in ("k_delta", "k_crit", "k_opt", "k_inv_delta")})
        cs = ax.contour(ds, rels, grid, levels=lv, colors="0.85", linewidths=1.2,
                        linestyles="dotted")
        ax.clabel(cs, fmt="%.2f", fontsize="x-small")
    keys = ("tilde_k_delta", "k_delta", "k_crit", "k_inv_delta", "k_opt")
    _curves(ax, "hexagon3", ds, keys=keys, colour="cyan", legend=True)
    ax.set_xlabel("d")
    ax.set_ylabel("k / d")
    ax.set_title("hexagon: empirical mean (dotted contours at the levels) and analytic curves",
                 fontsize="small")
    wide = list(wide_ds) or ds
    for name, colour, ls in (("hexagon3", "0.55", "-"), ("square", "tab:blue", "--")):
        for key in ("tilde_k_delta", "k_crit", "k_opt", "k_inv_delta"):
            ys = _rel(name, wide, key, 3 if name == "square" else None)
            ax2.plot(wide, ys, ls, marker=MARKERS[key], color=colour, mfc="none", ms=4,
                     label=f"{'hexagon' if name == 'hexagon3' else 'square'} {LABELS[key]}")
    ax2.set_xlabel("d")
    ax2.set_ylabel("k / d")
    ax2.set_title("analytic curves: hexagon (grey) against square, 3 cameras", fontsize="small")
    ax2.legend(fontsize="x-small", ncol=2)
    ax2.grid(True, alpha=0.25)
    fig.suptitle(f"Figure 5; {rows[0]['trials']} Monte-Carlo trials per point; {note}",
                 fontsize="medium")
    return _finish(fig, path, dpi)


def _transition_axes(ax, rows, name, n_cameras, keys):
    ds_all = sorted({r["d"] for r in rows})
    dense = list(range(min(ds_all), max(ds_all) + 1, max(1, (max(ds_all) - min(ds_all)) // 20
                                                       or 1)))
    if dense[-1] != max(ds_all):
        dense.append(max(ds_all))
    for key in keys:
        ys = _rel(name, dense, key, n_cameras)
        ax.plot(dense, ys, "--" if key == "k_two_over_l" else "-", marker=MARKERS[key],
                markevery=max(1, len(dense) // 6), color=THEORY_COLOURS[key], mfc="none",
                lw=1.0, ms=4, label=LABELS[key])
    for matrix, marker in (("plain", "s"), ("perturbed", "o")):
        rs = sorted(_select(rows, matrix=matrix), key=lambda r: r["d"])
        rs = [r for r in rs if r["k50"] is not None]
        if not rs:
            continue
        d = np.array([r["d"] for r in rs], dtype=float)
        s = np.array([_scale(name, int(x)) for x in d])
        k = np.array([r["k50"] for r in rs], dtype=float)
        lo = np.array([r["k_low"] if r["k_low"] is not None else np.nan for r in rs]) / s
        hi = np.array([r["k_high"] if r["k_high"] is not None else np.nan for r in rs]) / s
        y = k / s
        yerr = [np.clip(np.nan_to_num(y - lo), 0, None), np.clip(np.nan_to_num(hi - y), 0, None)]
        ax.errorbar(d, y, yerr=yerr, marker=marker,
                    color=MATRIX_COLOURS[matrix], lw=1.8, capsize=3,
                    label=f"measured 50 % point, {matrix}")
    # the criteria can run far above the transition at small d (k_1/delta of the cube):
    # the measured points set the scale
    tops = [r["k_high"] if r["k_high"] is not None else r["k50"] for r in rows
            if r["k50"] is not None]
    if tops:
        ax.set_ylim(0, 1.6 * max(t / _scale(name, int(r["d"])) for t, r in
                                 zip(tops, [r for r in rows if r["k50"] is not None],
                                     strict=True)))
    ax.set_xlabel("d")
    ax.grid(True, alpha=0.25)


def plot_transitions_cube(rows, points, path: str | Path | None = None, *, note: str = "",
                          dpi: int = 110):
    """The cube's measured 50 % points of certified uniqueness over d, on the theory curves."""
    from matplotlib.figure import Figure

    rows = _select(rows, geometry="cube4")
    if not rows:
        raise TomoreconError("no cube rows in the transitions summary")
    fig = Figure(figsize=(7.2, 5.0), layout="constrained")
    ax = fig.subplots()
    _transition_axes(ax, rows, "cube4", None, ("k_delta", *CURVES))
    ax.set_ylabel(r"$\rho = k / d^2$")
    ax.legend(fontsize="x-small", loc="upper left", ncol=2)
    fig.suptitle("Cube, 4 cameras: where half of random seedings are certified unique\n"
                 f"(bars: interval of the crossing from 95 % Wilson intervals); {note}",
                 fontsize="small")
    return _finish(fig, path, dpi)


def plot_transitions_square(rows, points, path: str | Path | None = None, *, note: str = "",
                            dpi: int = 110):
    """The square's measured 50 % points, one panel per camera count (3 to 8)."""
    from matplotlib.figure import Figure

    rows = _select(rows, geometry="square")
    cams = sorted({r["n_cameras"] for r in rows})
    if not cams:
        raise TomoreconError("no square rows in the transitions summary")
    ncols = min(3, len(cams))
    nrows = math.ceil(len(cams) / ncols)
    fig = Figure(figsize=(4.6 * ncols, 3.9 * nrows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    for ax, n_cams in zip(axes, cams, strict=False):
        _transition_axes(ax, _select(rows, n_cameras=n_cams), "square", n_cams,
                         (*CURVES, "k_two_over_l"))
        ax.set_title(f"{n_cams} cameras", fontsize="medium")
        ax.set_ylabel(r"$\rho = k / d$")
    for ax in axes[len(cams):]:
        ax.set_visible(False)
    axes[0].legend(fontsize="xx-small", loc="upper right")
    fig.suptitle("Square, 3 to 8 cameras: measured 50 % points of certified uniqueness over "
                 f"the theory curves; {note}", fontsize="small")
    return _finish(fig, path, dpi)
