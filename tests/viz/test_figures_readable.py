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
