"""The study on one shared channel as a figure: mission success against swarm size, one line per
algorithm and send jitter (the exact model at the measured delivery dotted beside it), what reaches
the other MAVs by the share deadline, and what it costs on the air; a column per recovery strategy."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402

from geomav.present.plots import COLOURS  # noqa: E402

STYLES = ("o-", "s--", "^-.", "D:", "v-", "x--")
ROWS = (("success", "mission success"), ("share_delivery", "share messages held by the deadline"),
        ("airtime_ms", "airtime a step (ms)"))


def channel_figure(points: Sequence, path: str | Path, title: str) -> None:
    """Points of a montecarlo study on the channel (algorithm, n, recovery, send, success, low,
    high, share_delivery, airtime_s_per_step, channel_exact)."""
    recoveries = list(dict.fromkeys(p.recovery for p in points))
    fig, axes = plt.subplots(len(ROWS), len(recoveries), figsize=(5.0 * len(recoveries), 10.5), squeeze=False,
                             sharex=True)
    for c, strategy in enumerate(recoveries):
        column = [p for p in points if p.recovery == strategy]
        for r, (field, label) in enumerate(ROWS):
            ax = axes[r][c]
            _lines(ax, column, field)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if field != "airtime_ms":
                ax.set_ylim(-0.03, 1.03)
        axes[0][c].set_title(f"recovery {strategy}", fontsize=10)
        axes[-1][c].set_xlabel("MAVs (n)")
    axes[0][0].legend(fontsize=7, title="algorithm, send jitter (ms)", title_fontsize=7)
    fig.suptitle(textwrap.fill(title, 65 * len(recoveries)), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _lines(ax: Axes, points: Sequence, field: str) -> None:
    """One line of field against n per algorithm and send setting; success with its interval and
    the exact model at the measured delivery (dotted)."""
    sends = list(dict.fromkeys(p.send for p in points))
    for alg in sorted({p.algorithm for p in points}):
        for s, send in enumerate(sends):
            pts = sorted((p for p in points if p.algorithm == alg and p.send == send), key=lambda p: p.n)
            x, colour = [p.n for p in pts], COLOURS.get(alg, "tab:gray")
            y = [p.airtime_s_per_step * 1e3 if field == "airtime_ms" else getattr(p, field) for p in pts]
            ax.plot(x, y, STYLES[s % len(STYLES)], color=colour, ms=3.5, label=f"{alg}, {send or 'default'}")
            if field == "success":
                ax.fill_between(x, [p.low for p in pts], [p.high for p in pts], color=colour, alpha=0.07)
                model = [(p.n, p.channel_exact) for p in pts if p.channel_exact is not None]
                if model:
                    ax.plot(*zip(*model, strict=True), ":", color=colour, lw=1, alpha=0.8)
