"""Figures: the loss sweep (and, beside it, every other picture geomav draws)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from agents.algorithms import NAMES  # noqa: E402

COLOURS = {1: "tab:blue", 2: "tab:orange", 3: "tab:green", 4: "tab:red"}


def sweep_figure(cells: Sequence, path: str | Path, title: str) -> None:
    """Success, agreement and messages per step against loss, one line per algorithm, 95 % intervals."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    panels = [
        ("mission success rate", "success", "success_low", "success_high"),
        ("agreement (fraction adopting the most common waypoint)", "agreement", "agreement_low", "agreement_high"),
        ("messages sent per step", "sent_per_step", "sent_low", "sent_high"),
    ]
    for ax, (label, mid, low, high) in zip(axes, panels):
        for alg in sorted({c.algorithm for c in cells}):
            rows = sorted((c for c in cells if c.algorithm == alg), key=lambda c: c.loss)
            x = [c.loss for c in rows]
            ax.plot(x, [getattr(c, mid) for c in rows], "o-", color=COLOURS[alg], label=f"{alg}: {NAMES[alg]}")
            ax.fill_between(x, [getattr(c, low) for c in rows], [getattr(c, high) for c in rows], color=COLOURS[alg], alpha=0.15)
        ax.set_xlabel("message loss rate on every link")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.05, 1.05)
    axes[1].set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
