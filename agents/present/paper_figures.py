"""The paper's Figures 6 and 7 redrawn: Figure 6's panels as the authors' summary.m draws them,
Figure 7 from the engine's missions (`figure7`) or as the authors simulated it (`figure7_authors`)."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes

from geomav.core.algorithms import NAMES, default_threshold
from geomav.present.plots import COLOURS, plt

# (m, n): the caption's (a)-(c), and (d) as summary.m and equations.m draw it (the caption's
# "m = 3, n = 5" for (d) repeats (a), a typo)
FIGURE6_PANELS = ((3, 5), (3, 7), (5, 5), (5, 7))
AXES_7 = (0.88, 1.01)  # the published Figure 7's success-rate axis


def figure6(path: str | Path) -> None:
    """Error probability against p: the paper's equations (solid) and the exact models of the
    implemented rules (dashed), algorithm 4's at the q where half the MAVs vote (the paper's
    v = round(n/2) voters)."""
    from geomav.analysis.theory import exact_error, paper_error, voting_q

    ps = [i / 100 for i in range(0, 51)]
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2), sharey=True)
    for letter, ax, (m, n) in zip("abcd", axes, FIGURE6_PANELS, strict=True):
        for alg in (1, 2, 3, 4):
            q = voting_q(m, default_threshold(m)) if alg == 4 else 1.0
            ax.plot(ps, [paper_error(alg, n, m, p) for p in ps], "-", color=COLOURS[alg], label=f"{alg}: {NAMES[alg]}")
            ax.plot(ps, [exact_error(alg, n, [p] * m, q) for p in ps], "--", color=COLOURS[alg])
        typo = " (as summary.m; the caption's is a typo)" if letter == "d" else ""
        ax.set_title(f"({letter}) m = {m}, n = {n}{typo}", fontsize=10)
        ax.set_xlabel("indicator error probability p")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("error probability of a step")
    axes[0].legend(fontsize=8, title="solid: paper, dashed: exact (4: about half vote)", title_fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure7(points: Sequence, path: str | Path, title: str, panels: bool = False) -> None:
    """Mission success against swarm size: emulation (95 % intervals), exact and paper models; one
    panel per algorithm (the paper's layout, each with its own m) or all on one."""
    algs = sorted({pt.algorithm for pt in points})
    if panels:
        fig, row = plt.subplots(1, len(algs), figsize=(4.6 * len(algs), 4.6), sharey=True)
        axes = list(row)
    else:
        fig, one = plt.subplots(figsize=(9, 5.5))
        axes = [one] * len(algs)
    losses = sorted({pt.loss for pt in points})
    styles = ["-", "--", ":"]
    for letter, ax, alg in zip("abcd", axes, algs, strict=False):  # fewer algorithms than letters, often
        for j, loss in enumerate(losses):
            rows = sorted((pt for pt in points if pt.algorithm == alg and pt.loss == loss), key=lambda pt: pt.n)
            x = [pt.n + (0 if panels else (alg - 2.5) * 0.6) for pt in rows]
            y = [pt.success for pt in rows]
            err = [[max(0.0, pt.success - pt.low) for pt in rows], [max(0.0, pt.high - pt.success) for pt in rows]]
            label = f"{alg}: {NAMES[alg]}" + (f", loss {loss:g}" if loss else "")
            ax.errorbar(x, y, yerr=err, fmt="o" + styles[j % 3], color=COLOURS[alg], ms=4, capsize=2, label=label,
                        alpha=1.0 if loss == 0 else 0.6)
            if loss == 0 and rows and rows[0].paper_success is not None:
                ns = [pt.n for pt in rows]
                ax.plot(ns, [pt.paper_success for pt in rows], color=COLOURS[alg], lw=1, alpha=0.5, ls=(0, (1, 2)))
                if all(pt.exact_success is not None for pt in rows):
                    ax.plot(ns, [pt.exact_success for pt in rows], color=COLOURS[alg], lw=0.8, alpha=0.6, ls="-.")
        if panels:
            ax.set_title(f"({letter}) Algorithm {alg}, m = {rows[0].m}", fontsize=10)
    for ax in axes[:len(algs) if panels else 1]:
        ax.set_xlabel("swarm size n")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("mission success rate")
    axes[0].legend(fontsize=7, ncol=1 if panels else 2, title_fontsize=7,
                   title="points: emulation; thin dotted: paper's model; thin dash-dot: exact model")
    (fig.suptitle if panels else axes[0].set_title)(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure7_authors(points: Sequence, path: str | Path, title: str) -> None:
    """The published layout: four panels of box plots of per-step success rates against n, the
    paper's model (black boxes) and, beside each, the emulation (its algorithm's colour: boxes of
    its repetitions when it has five, else one dot a repetition; a diamond, its pooled success
    with the 95 % interval), and the exact model (dash-dot). A panel's axis is the published one
    unless a rate falls below it."""
    fig, grid = plt.subplots(2, 2, figsize=(12, 9.5))
    for letter, ax, alg in zip("abcd", grid.flat, (1, 2, 3, 4), strict=True):
        rows = sorted((pt for pt in points if pt.algorithm == alg), key=lambda pt: pt.n)
        x = np.arange(len(rows), dtype=float)
        ax.boxplot([pt.model_rates for pt in rows], positions=x - 0.18, widths=0.3, manage_ticks=False,
                   medianprops={"color": "tab:orange"}, flierprops={"markersize": 4})
        _emulation(ax, rows, x + 0.18, COLOURS[alg])
        ax.plot(x, [pt.exact for pt in rows], color=COLOURS[alg], lw=0.8, ls="-.", alpha=0.7)
        ax.set_xticks(x, [f"n={pt.n}" for pt in rows], rotation=15)
        lowest = min([AXES_7[0], *(pt.model.low for pt in rows), *(pt.exact for pt in rows),
                      *(r for pt in rows for r in pt.emulation_rates), *(pt.low for pt in rows if pt.steps)])
        ax.set_ylim(lowest - 0.005 if lowest < AXES_7[0] else AXES_7[0], AXES_7[1])
        ax.set_ylabel("Success Rate")
        ax.grid(alpha=0.5)
        extra = f", q = {rows[0].q:.3f}, t = {rows[0].t}" if rows and rows[0].t is not None else ""
        ax.set_title(f"({letter}) Algorithm {alg}, m={rows[0].m if rows else '?'}{extra}", fontsize=11)
    fig.suptitle(textwrap.fill(title, 140), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _emulation(ax: Axes, rows: Sequence, x: np.ndarray, colour: str) -> None:
    flown = [(at, pt) for at, pt in zip(x, rows, strict=True) if pt.steps]
    if not flown:
        return
    if len(flown[0][1].emulation_rates) >= 5:
        ax.boxplot([pt.emulation_rates for _, pt in flown], positions=[at for at, _ in flown], widths=0.3,
                   manage_ticks=False, boxprops={"color": colour}, whiskerprops={"color": colour},
                   capprops={"color": colour}, medianprops={"color": colour}, flierprops={"markersize": 4})
    else:
        for at, pt in flown:
            ax.plot([at] * len(pt.emulation_rates), pt.emulation_rates, ".", color=colour, ms=5)
    ax.errorbar([at for at, _ in flown], [pt.success for _, pt in flown],
                yerr=[[pt.success - pt.low for _, pt in flown], [pt.high - pt.success for _, pt in flown]],
                fmt="D", color=colour, mfc="white", ms=5, capsize=3, lw=1.2)
