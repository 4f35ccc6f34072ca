"""The matplotlib figures read at a glance (issue 16, point 6): no colliding labels, no
lines through two points."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tomorecon.geometry import cube4
from tomorecon.pipeline.compare import ComparisonRow
from tomorecon.theory import expected_dims
from tomorecon.theory.critical import THRESHOLD_LABELS, threshold_levels
from tomorecon.viz.figures import plot_comparison, plot_reduced_sizes


def rows(method: str, ks) -> list[ComparisonRow]:
    return [ComparisonRow(method, k, 2, 1.0 / (1 + i), 1.0 - 0.05 * i, 10.0 * i, 0.0, 0.01)
            for i, k in enumerate(ks)]


def drawn_labels(fig):
    """The labels a figure places (texts in the axes, legend entries, axis labels, titles),
    each with its window extent in pixels once drawn (tick labels are matplotlib's affair)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)
    texts = [fig._suptitle] if fig._suptitle is not None else []
    for ax in fig.axes:
        texts += [*ax.texts, ax.title, ax.xaxis.label, ax.yaxis.label]
        if ax.get_legend() is not None:
            texts += ax.get_legend().get_texts()
    return [(t.get_text(), t.get_window_extent(renderer)) for t in dict.fromkeys(texts)
            if t.get_visible() and t.get_text().strip()]


@pytest.mark.parametrize(("ks", "joined"), [((170, 920), False), ((170, 500, 920), True)])
def test_comparison_joins_points_by_lines_only_from_three_seedings(ks, joined):
    fig = plot_comparison(rows("lp", ks) + rows("mart", (200, 900)))
    for ax in fig.axes:
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        assert lines["lp"].get_linestyle() == ("-" if joined else "None")
        assert lines["mart"].get_linestyle() == "None"  # two seedings: markers only
        assert all(ln.get_marker() == "o" for ln in lines.values())


def test_reduced_sizes_threshold_labels_do_not_overlap():
    model = expected_dims(cube4(20))
    fig = plot_reduced_sizes(model, np.geomspace(5, 20000, 50), title="cube4 d=20")
    texts = drawn_labels(fig)
    # every criterion is named once, and the two closest levels (k_opt 0.5, k_1/delta 0.40)
    # are both there
    joined = " ".join(t for t, _ in texts)
    for name in threshold_levels(model.n_cameras):
        assert THRESHOLD_LABELS[name] in joined
    for (ta, a), (tb, b) in itertools.combinations(texts, 2):
        assert not a.overlaps(b), f"{ta!r} overlaps {tb!r}"


def _ladder_result():
    """A synthetic ladder: Q falls and ghosts rise with ppp, with rig thresholds."""
    from pathlib import Path

    from tomorecon.io.cases import load_case
    from tomorecon.metrics.ladder import first_crossing, ladder_points, parse_requirements
    from tomorecon.pipeline.seeding_ladder import LadderResult, LadderSpec

    case = load_case(Path(__file__).resolve().parents[2] / "data_synth" / "tiny.toml")
    reqs = parse_requirements("Q>=0.75,ghosts<=0.2")
    rows = []
    for i, p in enumerate((0.01, 0.02, 0.04, 0.08, 0.16)):
        for t in range(3):
            rows.append({"ppp": p, "trial": t, "seconds": 0.1, "measures": {
                "quality": 0.9 - 0.1 * i + 0.01 * t, "ghosts": 0.05 * 2**i + 0.01 * t,
                "missed": 0.02 * i, "position_error": 0.5, "particles": 100 * 2**i,
                "snr": None}})
    pts = ladder_points(rows, reqs)
    thr = {"pixels_per_camera": 1600, "thresholds": {
        "tilde_k_delta": {"label": "~k_δ", "k": 48.0, "ppp": 0.03},
        "k_crit": {"label": "k_crit", "k": 96.0, "ppp": 0.06},
        "k_opt": {"label": "k_opt", "k": 112.0, "ppp": 0.07},
        "k_inv_delta": {"label": "k_1/δ", "k": 400.0, "ppp": 0.25}}}
    res = LadderResult(LadderSpec(case, "smart", trials=3), reqs, pts,
                       first_crossing(pts, reqs),
                       (first_crossing(pts, reqs, "pessimistic"),
                        first_crossing(pts, reqs, "optimistic")),
                       tuple(p.ppp for p in pts), (), thr)
    return res, rows


def test_seeding_ladder_figure_marks_answer_thresholds_and_no_lines_between_means():
    from tomorecon.viz.advice_figures import plot_seeding_ladder

    res, rows = _ladder_result()
    assert 0.02 < res.answer < 0.08
    fig = plot_seeding_ladder(res, rows)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert len(axes) == 4  # Q, ghosts, missed, position error (no SNR measured)
    for ax in axes:
        xs = {round(float(ln.get_xdata()[0]), 6) for ln in ax.get_lines()
              if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]}
        # the answer and each threshold inside the plotted range are vertical lines there
        assert round(res.answer, 6) in xs
        for ppp in (0.03, 0.06, 0.07):
            assert ppp in xs
        lo, hi = ax.get_xlim()
        assert lo < 0.01 and hi > 0.16
    # the means are markers only; a line joins points only where it is a monotone fit
    for ax in axes:
        for coll in ax.containers:
            assert coll.lines[0].get_linestyle() == "None"
    texts = drawn_labels(fig)
    for (ta, a), (tb, b) in itertools.combinations(texts, 2):
        assert not a.overlaps(b), f"{ta!r} overlaps {tb!r}"


def test_depth_profile_figures_shade_the_slab():
    from tomorecon.metrics.depth import depth_summary
    from tomorecon.viz.figures import plot_depth_profile, plot_depth_profiles

    vol = np.zeros((4, 4, 20))
    vol[:, :, 6:14] = 1.0
    vol[:, :, :6] = 0.1
    s = depth_summary(vol, (np.zeros(3), 0.1), slab=(0.6, 1.4))
    fig = plot_depth_profile(s)
    (ax,) = fig.axes
    spans = [p for p in ax.patches]
    assert spans, "the slab is shaded"
    x0, x1 = spans[0].get_x(), spans[0].get_x() + spans[0].get_width()
    assert (x0, x1) == pytest.approx((0.6, 1.4))
    assert "SNR" in ax.get_title()
    fig2 = plot_depth_profiles({"a": s, "b": s})
    labels = [t.get_text() for t in fig2.axes[0].get_legend().get_texts()]
    assert labels[0].startswith("a: SNR") and "lit slab" in labels
    for (ta, a), (tb, b) in itertools.combinations(drawn_labels(fig), 2):
        assert not a.overlaps(b), f"{ta!r} overlaps {tb!r}"


def test_uniqueness_point_figure_marks_guarantee_and_measurement():
    from tomorecon.geometry import cube4
    from tomorecon.pipeline.uniqueness_point import UniquenessPoint
    from tomorecon.theory import critical_sparsities, seeding_advice
    from tomorecon.viz.advice_figures import plot_uniqueness_points

    crit = critical_sparsities(cube4(10))
    g = {"name": "cube4", "d": 10, "n_cameras": 4, "n_cells": 1000}
    measured = []
    for perturbed in (False, True):
        adv = seeding_advice(crit, perturbed=perturbed)
        rows = ((40, 12, 12), (80, 12, 11), (160, 12, 6), (320, 12, 0))
        measured.append((adv, UniquenessPoint(g, perturbed, 160.0, (80, 320), 0.95, rows,
                                              (40, 320), 12, 0, 1.0)))
    fig = plot_uniqueness_points(measured)
    assert len(fig.axes) == 2
    for ax, (adv, pt) in zip(fig.axes, measured, strict=True):
        vertical = {round(float(ln.get_xdata()[0]), 6) for ln in ax.get_lines()
                    if len(ln.get_xdata()) == 2 and ln.get_xdata()[0] == ln.get_xdata()[1]}
        assert round(pt.k50, 6) in vertical and round(adv.k, 6) in vertical
        assert all(c.lines[0].get_linestyle() == "None" for c in ax.containers)
    for (ta, a), (tb, b) in itertools.combinations(drawn_labels(fig), 2):
        assert not a.overlaps(b), f"{ta!r} overlaps {tb!r}"
