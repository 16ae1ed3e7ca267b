"""Fig. 4 and Fig. 5 of the paper's reproduction (:func:`eyetohand.analysis.paper.reproduce`,
``eyetohand paper``): the hybrid PSO's fitness against generation and the check points' errors.
Drawn on figures of their own (:func:`~eyetohand.plotting.agg_figure`, outside pyplot): the
service reproduces the paper in a worker thread."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from . import agg_figure, png

#: resolution of the paper's figures
DPI = 120


#: a fitness curve whose whole change is below this fraction of its value is drawn as its change
#: from the final value (absolute ticks would need 8 decimals to tell its points apart)
SMALL_CHANGE = 1e-3


def fitness_figure(rep: Any):
    """Fig. 4 as a matplotlib ``Figure``: best fitness of eq. (16) against generation.

    When the run barely moves the fitness (the paper's data: the linear start is already at the
    optimum to 5e-7), the curve is drawn as its change from the final value, in a power of ten
    named on the axis, so that the ticks read 0, 1, 2 rather than 0.10583347..; a curve that does
    not move at all is said to be flat.
    """
    from matplotlib.ticker import ScalarFormatter
    m = rep.method("hybrid_pso")
    hist = np.array([m.info["fitness_start"]] + list(m.history), dtype=float)
    opt = rep.method("lsq").info["fitness"] if any(k.key == "lsq" for k in rep.methods) else None
    final = float(hist[-1])
    span = float(hist.max() - hist.min())
    u = rep.check.units
    note = ""
    fig = agg_figure(figsize=(6.4, 4.2))
    ax = fig.add_subplot()
    gens = np.arange(len(hist))
    label = "hybrid PSO, best of the population"
    if span == 0.0:                         # nothing to show but the level
        ax.plot(gens, hist, lw=1.5, label=label)
        ax.set_ylabel(f"best fitness, eq. (16) [{u}]")
        note = f"\nthe curve is flat: fitness {final:.10g} {u} in every generation"
        ax.set_yticks([final], [f"{final:.10g}"])
        if opt is not None:
            ax.axhline(opt, ls="--", lw=1, color="0.4", label="least-squares optimum of eq. (16)")
    elif span >= SMALL_CHANGE * abs(final):
        ax.plot(gens, hist, lw=1.5, label=label)
        if opt is not None:
            ax.axhline(opt, ls="--", lw=1, color="0.4", label="least-squares optimum of eq. (16)")
        ax.set_ylabel(f"best fitness, eq. (16) [{u}]")
    else:                                   # the change, in units of a power of ten
        e = int(math.floor(math.log10(span)))
        k = 10.0 ** e
        ax.plot(gens, (hist - final) / k, lw=1.5, label=label)
        if opt is not None:
            ax.axhline((opt - final) / k, ls="--", lw=1, color="0.4", label="least-squares optimum of eq. (16)")
        ax.set_ylabel(f"best fitness - {final:.10g} [1e{e} {u}]", fontsize=9)
        note = f"\nfitness {hist[0]:.10g} -> {final:.10g} {u}, a change of {span:.2g} {u}"
    fmt = ScalarFormatter(useOffset=False)
    fmt.set_scientific(False)
    if span != 0.0:
        ax.yaxis.set_major_formatter(fmt)
    ax.legend(fontsize=8, loc="upper right")
    ax.set_xlabel("generation (0: initial population, best = linear solution)")
    ax.set_title(f"Fig. 4 reproduced: hybrid PSO, preset {rep.preset}, seed {rep.seed}{note}",
                 fontsize=10 if note else None)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def figure_fitness(rep: Any) -> bytes:
    """Fig. 4 (PNG bytes; :func:`fitness_figure`)."""
    return png(fitness_figure(rep), dpi=DPI)


#: how the computed methods are told apart when their lines coincide (the paper's data: linear,
#: hybrid PSO and least squares agree to 1e-4 mm): marker, its size, line style, drawn order
_COMPUTED_STYLES = [("o", 8, "-"), ("^", 6, "--"), ("x", 7, ":"), ("D", 4, "-."), ("v", 6, (0, (5, 1, 1, 1)))]


def errors_figure(rep: Any):
    """Fig. 5 as a matplotlib ``Figure``: 2-norm error of each check point for every method.

    The legend sits below the axes (it covered the peaks of Table 2's curve), and the computed
    methods, whose lines coincide, differ in marker, marker size and line style, the markers
    hollow so that those beneath show through.
    """
    fig = agg_figure(figsize=(8.0, 5.6))
    ax = fig.add_subplot()
    x = np.arange(len(rep.check))
    k = 0
    for m in rep.methods:
        if m.source == "computed":
            marker, size, ls = _COMPUTED_STYLES[k % len(_COMPUTED_STYLES)]
            k += 1
            ax.plot(x, m.norm, marker=marker, ms=size, ls=ls, lw=1.2, mfc="none", mew=1.2, label=m.label)
        else:
            ax.plot(x, m.norm, "--s", ms=4, lw=1.2, label=m.label)
    ax.set_xticks(x, list(rep.check.ids))
    ax.set_xlabel("check point (Table 2 ordinal)")
    ax.set_ylabel(f"2-norm of the error [{rep.check.units}]")
    ax.set_title("Fig. 5 reproduced: check-point errors")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2, frameon=False)
    fig.tight_layout()
    return fig


def figure_errors(rep: Any) -> bytes:
    """Fig. 5 (PNG bytes; :func:`errors_figure`)."""
    return png(errors_figure(rep), dpi=DPI)


__all__ = ["SMALL_CHANGE", "errors_figure", "figure_errors", "figure_fitness", "fitness_figure"]
