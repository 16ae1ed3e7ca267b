"""The figures as a reader meets them: legends that cover no data, ticks that can be read, a label
drawn once.  Asserted on the matplotlib objects (display extents, tick texts), not on pixels."""

from __future__ import annotations

import dataclasses
import re

import cv2
import numpy as np
import pytest

import eyetohand as eh
from eyetohand.analysis.paper import reproduce
from eyetohand.plotting.paper import errors_figure, fitness_figure


@pytest.fixture(scope="module")
def rep():
    return reproduce(seed=0, preset="paper")


def _extent(fig, artist):
    fig.canvas.draw()
    return artist.get_window_extent(fig.canvas.get_renderer())


def _points_in(fig, ax, bbox):
    """Display points of every line of ``ax`` that fall inside ``bbox``."""
    inside = []
    for line in ax.get_lines():
        xy = ax.transData.transform(np.column_stack(line.get_data()))
        hit = (xy[:, 0] >= bbox.x0) & (xy[:, 0] <= bbox.x1) & (xy[:, 1] >= bbox.y0) & (xy[:, 1] <= bbox.y1)
        inside += [(line.get_label(), tuple(p)) for p in xy[hit]]
    return inside


def test_fig5_legend_outside_the_data(rep):
    fig = errors_figure(rep)
    ax = fig.axes[0]
    leg = ax.get_legend()
    box = _extent(fig, leg)
    assert not box.overlaps(ax.get_window_extent()), "the legend sits on the axes"
    assert _points_in(fig, ax, box) == []
    # the peaks of Table 2 (points 3 and 5) are plotted and visible
    t2 = next(m for m in rep.methods if m.key.startswith("paper_table2"))
    assert t2.norm[3] > 0.5 and t2.norm[5] > 0.4 and ax.get_ylim()[1] > t2.norm.max()


def test_fig5_coinciding_lines_are_told_apart(rep):
    fig = errors_figure(rep)
    lines = {ln.get_label(): ln for ln in fig.axes[0].get_lines()}
    computed = [m for m in rep.methods if m.source == "computed"]
    same = [m for m in computed if np.max(np.abs(m.norm - computed[0].norm)) < 1e-3]
    assert len(same) >= 3                                    # linear, hybrid PSO, least squares
    styles = [(lines[m.label].get_marker(), lines[m.label].get_linestyle()) for m in same]
    assert len({s[0] for s in styles}) == len(same) and len({s[1] for s in styles}) == len(same)
    assert all(lines[m.label].get_markerfacecolor() == "none" for m in same)   # hollow: the ones under show
    assert len({lines[m.label].get_markersize() for m in same}) == len(same)


def _tick_texts(fig, axis):
    fig.canvas.draw()
    return [t.get_text().replace("\u2212", "-") for t in axis.get_ticklabels() if t.get_text()]


def test_fig4_ticks_show_the_change(rep):
    fig = fitness_figure(rep)
    ax = fig.axes[0]
    ticks = _tick_texts(fig, ax.yaxis)
    assert ticks and all(re.fullmatch(r"-?\d+(\.\d)?", t) for t in ticks), ticks
    assert ax.yaxis.get_offset_text().get_text() == ""
    assert re.search(r"\[1e-\d+ mm\]", ax.get_ylabel())
    m = rep.method("hybrid_pso")
    assert f"{m.info['fitness_start']:.10g} -> {m.history[-1]:.10g} mm" in ax.get_title()
    assert _points_in(fig, ax, _extent(fig, ax.get_legend())) == []


def test_fig4_flat_curve_says_so(rep):
    m = rep.method("hybrid_pso")
    flat = dataclasses.replace(m, history=[m.info["fitness_start"]] * len(m.history))
    flat_rep = dataclasses.replace(rep, methods=[flat if k.key == "hybrid_pso" else k for k in rep.methods])
    fig = fitness_figure(flat_rep)
    ax = fig.axes[0]
    assert "the curve is flat" in ax.get_title()
    assert _tick_texts(fig, ax.yaxis) == [f"{m.info['fitness_start']:.10g}"]


def test_fig4_large_change_keeps_absolute_axis(rep):
    m = rep.method("hybrid_pso")
    big = dataclasses.replace(m, info={**m.info, "fitness_start": 0.5})
    fig = fitness_figure(dataclasses.replace(rep, methods=[big if k.key == "hybrid_pso" else k for k in rep.methods]))
    ax = fig.axes[0]
    assert ax.get_ylabel() == "best fitness, eq. (16) [mm]"
    assert all(len(t.split(".")[-1]) <= 2 for t in _tick_texts(fig, ax.yaxis))


def test_predicted_error_legend_covers_no_contour_label():
    import matplotlib.pyplot as plt
    from eyetohand.plotting.report import predicted_error_figure
    # a parametric model (the default is now a residual-corrected homography, whose 32 effective
    # parameters on 16 pairs leave no noise estimate and so no contours)
    cal = eh.calibrate(eh.datasets.paper().calibration, model="homography")
    fig, stats = predicted_error_figure(cal)
    try:
        ax = fig.axes[0]
        assert ax.get_legend() is None and len(fig.legends) == 1
        box = _extent(fig, fig.legends[0])
        labels = [t for t in ax.texts if t.get_text()]                 # the contour labels
        assert len(labels) >= 3
        r = fig.canvas.get_renderer()
        assert not any(box.overlaps(t.get_window_extent(r)) for t in labels)
        assert not box.overlaps(ax.get_window_extent(r))
        assert not box.overlaps(ax.xaxis.label.get_window_extent(r))
        assert [t.get_text() for t in fig.legends[0].get_texts()] == ["calibration pixels",
                                                                      "convex hull (calibrated area)"]
    finally:
        plt.close(fig)


def test_overlay_label_drawn_once_in_register():
    from eyetohand.imaging.detect import detect_target, draw_detection, label_box
    from eyetohand.simulate.render import render_target
    img, _ = render_target(shape=(480, 640), center=(300.0, 200.0), radius=9.0, seed=1)
    det = detect_target(img)
    drawn = draw_detection(img, det, label="shot.png")
    text = f"shot.png: ok  u={det.u:.2f} v={det.v:.2f} r={det.radius:.1f}"
    x0, y0, x1, y1 = label_box(text, 1)
    band = drawn[: y1 + 6]
    base = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)[: y1 + 6]
    changed = np.argwhere(np.any(band != base, axis=2))
    # everything the label changed lies in its box ...
    assert changed[:, 1].min() >= x0 and changed[:, 1].max() <= x1 and changed[:, 0].max() <= y1
    # ... the text is drawn once (green on black), as wide as the font says, and nothing else
    green = np.argwhere((band[..., 1] > 100) & (band[..., 2] < 80))
    (w, _), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    assert abs((green[:, 1].max() - green[:, 1].min()) - w) <= 6
    inside = band[y0:y1 + 1, x0:x1 + 1]
    grey = (np.abs(inside.astype(int) - inside.mean(axis=2, keepdims=True)) < 8).all(axis=2) & (inside[..., 0] > 40)
    assert not grey.any(), "a grey (outline or second copy) stroke inside the label"
