"""Figures: the loss sweep, recovery and liar studies, and a run's map (the paper's own: paper_figures)."""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from geomav.core.algorithms import NAMES, VOTE_POLICIES  # noqa: E402
from geomav.core.recognition import TRUE_AREA  # noqa: E402

if TYPE_CHECKING:
    from geomav.analysis.history import History

COLOURS: dict[int | str, str] = {1: "tab:blue", 2: "tab:orange", 3: "tab:green", 4: "tab:red"}


def _mark_degraded(ax: Axes, x: Sequence[float], y: Sequence[float], rows: Sequence) -> None:
    """A red cross on every point whose cell holds a run the host degraded (see analysis.fidelity)."""
    marked = [(a, b) for a, b, r in zip(x, y, rows, strict=True) if getattr(r, "degraded", 0)]
    if marked:
        ax.plot(*zip(*marked, strict=True), "x", color="red", ms=9, mew=2, zorder=5)


def sweep_figure(cells: Sequence, path: str | Path, title: str) -> None:
    """Success, agreement and messages per step against loss, one line per algorithm, 95 % intervals."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    panels = [
        ("mission success rate", "success", "success_low", "success_high"),
        ("agreement (fraction adopting the most common waypoint)", "agreement", "agreement_low", "agreement_high"),
        ("messages sent per step", "sent_per_step", "sent_low", "sent_high"),
    ]
    votes = sorted({c.vote for c in cells}, key=VOTE_POLICIES.index)
    for ax, (label, mid, low, high) in zip(axes, panels, strict=True):
        for alg in sorted({c.algorithm for c in cells}):
            for j, vote in enumerate(votes):
                rows = sorted((c for c in cells if c.algorithm == alg and c.vote == vote), key=lambda c: c.loss)
                x = [c.loss + (alg - 2.5 + j / 4) * 0.004 for c in rows]  # dodged, so equal lines stay visible
                name = f"{alg}: {NAMES[alg]}" + (f", vote {vote}" if len(votes) > 1 else "")
                ax.plot(x, [getattr(c, mid) for c in rows], "o" + ("-", "--", ":")[j], color=COLOURS[alg], label=name)
                _mark_degraded(ax, x, [getattr(c, mid) for c in rows], rows)
                ax.fill_between(x, [getattr(c, low) for c in rows], [getattr(c, high) for c in rows],
                                color=COLOURS[alg], alpha=0.15 / len(votes))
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


STYLES = ["o:", "s--", "^-", "D-.", "v--", "P:"]  # one per variant (recovery strategy, or transport and strategy)
Field = str | Callable[[Any], float]  # a row's attribute, or a function of the row


def recovery_figure(rows: Sequence, path: str | Path, title: str, low: str = "low", high: str = "high") -> None:
    """Mission success against loss per algorithm, one line per recovery strategy (95 % intervals),
    and beside it what each strategy costs per step: messages, bytes, seconds of rounds. Rows carry
    algorithm, loss, recovery (and transport, where several are compared), success (and the low,
    high fields named), sent_per_step, requests_per_step, replies_per_step, bytes_per_step and
    rounds_s_per_step; of several swarm sizes the largest is drawn."""
    if any(hasattr(r, "n") for r in rows):
        largest = max(r.n for r in rows)
        rows = [r for r in rows if r.n == largest]
        title = f"n = {largest}, {title}"
    lines = _Lines(rows)
    below_zenoh = any(getattr(r, "datagrams_per_step", 0) for r in rows)  # loss below Zenoh: what went over the links
    columns = max(3 + below_zenoh, len(lines.algs))
    fig, axes = plt.subplots(2, columns, figsize=(4.4 * columns, 8.4), squeeze=False)
    _success_panels(lines, list(axes[0]), low, high)
    _cost_panels(lines, list(axes[1]), below_zenoh)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


class _Lines:
    """A recovery figure's lines: one per algorithm and variant (its recovery strategy, or its
    transport and strategy where several transports are compared)."""

    def __init__(self, rows: Sequence) -> None:
        self.rows = rows
        self.algs = sorted({r.algorithm for r in rows}, key=str)
        self.several = len({getattr(r, "transport", "") for r in rows}) > 1
        self.legend = "transport, recovery" if self.several else "recovery"
        self.variants = list(dict.fromkeys(self.variant(r) for r in rows))

    def variant(self, r: Any) -> str:
        return f"{r.transport}, {r.recovery}" if self.several else r.recovery

    def draw(self, ax: Axes, alg: int | str, variant: str, field: Field, lo: str | None = None, hi: str | None = None,
             label: str | None = None) -> None:
        """One line of field against loss, its interval between the attributes lo and hi if given."""
        pts = sorted((r for r in self.rows if r.algorithm == alg and self.variant(r) == variant), key=lambda r: r.loss)
        x = [r.loss for r in pts]
        style = STYLES[self.variants.index(variant) % len(STYLES)]
        colour = COLOURS.get(alg, "tab:gray")
        y = [field(r) if callable(field) else getattr(r, field) for r in pts]
        ax.plot(x, y, style, color=colour, ms=3.5, label=label)
        _mark_degraded(ax, x, y, pts)
        if lo is not None:
            assert hi is not None  # an interval is given by both its attributes
            ax.fill_between(x, [getattr(r, lo) for r in pts], [getattr(r, hi) for r in pts], color=colour, alpha=0.08)

    def every(self, ax: Axes, field: Field, labelled: bool = False) -> None:
        """A line of field for every algorithm and variant."""
        for alg in self.algs:
            for variant in self.variants:
                self.draw(ax, alg, variant, field, label=f"{alg}, {variant}" if labelled else None)


def _loss_axis(ax: Axes) -> None:
    ax.set_xlabel("loss rate on every link")
    ax.grid(alpha=0.3)


def _success_panels(lines: _Lines, row: list[Axes], low: str, high: str) -> None:
    """The top row: success per algorithm, then (process swarms) what reached whom; the rest blank."""
    for ax, alg in zip(row, lines.algs, strict=False):  # the row may be longer: blanks
        for variant in lines.variants:
            lines.draw(ax, alg, variant, "success", low, high, label=variant)
        ax.set_title(f"algorithm {alg}: {NAMES.get(alg, alg)}", fontsize=10)
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel("mission success rate")
        ax.legend(fontsize=8, title=lines.legend, title_fontsize=8)
        _loss_axis(ax)
    spare = row[len(lines.algs):]
    if spare and any(getattr(r, "delivered_per_step", 0) for r in lines.rows):  # process swarms: what reached whom
        ax = spare.pop(0)
        lines.every(ax, "delivered_per_step")
        ax.set_title("deliveries per step ((message, receiver) pairs)", fontsize=10)
        _loss_axis(ax)
    for ax in spare:
        ax.axis("off")


def _cost_panels(lines: _Lines, row: list[Axes], below_zenoh: bool) -> None:
    """The bottom row: what each variant costs per step (and, below Zenoh, the datagrams); the rest blank."""
    costs: list[tuple[str, Field]] = [("transmissions per step (messages, copies, queries, replies)",
              lambda r: r.sent_per_step + r.requests_per_step + r.replies_per_step),
             ("bytes sent per step (messages, copies, queries, replies)", "bytes_per_step"),
             ("seconds of share and vote rounds per step", "rounds_s_per_step")]
    if below_zenoh:
        costs.append(("datagrams or IP packets per step (Zenoh's too)", "datagrams_per_step"))
    for ax, (label, field) in zip(row, costs, strict=False):  # the row may be longer: blanks
        lines.every(ax, field, labelled=True)
        ax.set_title(label, fontsize=10)
        _loss_axis(ax)
    row[0].legend(fontsize=7, ncol=2, title="algorithm, " + lines.legend, title_fontsize=7)
    for ax in row[len(costs):]:
        ax.axis("off")


def liars_figure(rows: Sequence, path: str | Path, title: str, low: str = "low", high: str = "high") -> None:
    """Mission success (honest MAVs) against the number of colluding liars, one panel per swarm size,
    one colour per algorithm, one line style per defence (95 % intervals). Rows carry algorithm,
    liars, defence, success and the low, high fields named (and n, where several sizes are drawn)."""
    sizes = sorted({getattr(r, "n", 0) for r in rows})
    defences = list(dict.fromkeys(r.defence for r in rows))
    fig, axes = plt.subplots(1, len(sizes), figsize=(5.6 * len(sizes), 4.6), squeeze=False)
    for ax, n in zip(axes[0], sizes, strict=True):
        for alg in sorted({r.algorithm for r in rows}, key=str):
            for j, defence in enumerate(defences):
                pts = sorted((r for r in rows
                              if getattr(r, "n", 0) == n and r.algorithm == alg and r.defence == defence),
                             key=lambda r: r.liars)
                x = [r.liars for r in pts]
                colour = COLOURS.get(alg, "tab:gray")
                ax.plot(x, [r.success for r in pts], STYLES[j % len(STYLES)], color=colour, ms=3.5,
                        label=f"{alg}: {NAMES.get(alg, alg)}, {defence}")
                _mark_degraded(ax, x, [r.success for r in pts], pts)
                ax.fill_between(x, [getattr(r, low) for r in pts], [getattr(r, high) for r in pts], color=colour,
                                alpha=0.08)
        ax.set_title(f"n = {n}" if n else "", fontsize=10)
        ax.set_xlabel("colluding liars (fake circle)")
        ax.set_ylabel("mission success rate (honest MAVs)")
        ax.set_ylim(-0.03, 1.03)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7, title="algorithm, defence", title_fontsize=7)
    fig.suptitle(textwrap.fill(title, 60 * len(sizes)), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _on_course(history: History) -> Callable[[int, int], bool]:
    """(agent, step) -> whether the agent flew to the true search area at step (the step after the
    last: whether it adopted the destination), as its decision recorded it. Where no decision did (the
    MAVs did not fly, or the agent did not decide the step), a MAV that adopted one wrong waypoint is
    taken to have searched nothing ever after."""
    correct, last = history.correct(), len(history.world.steps)
    areas = {(d.agent, d.step): d.area for _, d in history.decisions} if history.has.flights else {}

    def on_course(agent: int, step: int) -> bool:
        if step > last:
            return agent in correct.get(last, ())
        if (agent, step) in areas:
            return areas[(agent, step)] == TRUE_AREA
        return all(agent in correct.get(j, ()) for j in range(1, step))

    return on_course


def _xy(points: Iterable[tuple[float, float]]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The points' x and y coordinates, as scatter and plot take them."""
    xs, ys = zip(*points, strict=True)
    return xs, ys


def run_map(history, result, path: str | Path) -> None:
    """A map of one run: true and decoy circles, the true path, every agent's flight coloured by
    whether it was on course, and per step how the swarm voted."""
    import math

    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle as Disc

    from geomav.worldgen.frame import to_local

    world = history.world
    fig, ax = plt.subplots(figsize=(10, 8))
    for step in world.steps:
        ax.add_patch(Disc(step.circle.centre, step.circle.radius, fill=False, color="tab:blue", lw=1.2))
        if step.decoy_circle is not None:
            ax.add_patch(Disc(step.decoy_circle.centre, step.decoy_circle.radius, fill=False, color="tab:red", lw=1,
                              ls="--"))
        ax.scatter(*_xy(p.position for p in step.places), s=8, color="tab:blue", zorder=3)
        ax.scatter(*_xy(q for p in step.places for q in p.decoys), s=10, marker="x", color="tab:red", lw=0.8, zorder=3)
    ax.plot(*_xy(world.waypoints), "-", color="black", lw=2.5, alpha=0.35, zorder=2)
    for i, p in enumerate(world.waypoints):
        ax.annotate(f"p{i}", p, textcoords="offset points", xytext=(6, 6), fontsize=9, weight="bold")
    correct_by_step = {s.step: s for s in result.steps}
    on_course = _on_course(history)
    for agent, fixes in sorted(history.fixes.items()):
        jitter = 2.5 * math.cos(agent * 2.4), 2.5 * math.sin(agent * 2.4)
        decided = sorted((d.step, t) for t, d in history.decisions if d.agent == agent)
        track = [(t, to_local(world.origin, (f.latitude, f.longitude))) for t, f in fixes]
        for (_, (x0, y0)), (t1, (x1, y1)) in zip(track, track[1:], strict=False):  # legs: pairs of fixes
            step = next((s for s, t in decided if t1 <= t), len(world.steps) + 1)  # the step this leg flies
            ax.plot([x0 + jitter[0], x1 + jitter[0]], [y0 + jitter[1], y1 + jitter[1]], "-", lw=1.2, alpha=0.85,
                    color="tab:green" if on_course(agent, step) else "tab:orange", zorder=4)
    for step in world.steps:
        s = correct_by_step.get(step.index)
        if s is not None:
            votes = ", ".join(f"{c.agents} {c.label}" for c in s.choices)
            ax.annotate(f"step {step.index}: {votes}", step.circle.centre, ha="center", fontsize=8,
                        bbox={"boxstyle": "round", "fc": "white", "alpha": 0.8})
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.grid(alpha=0.2)
    legend = [
        Line2D([], [], color="tab:blue", label="circle S_i and its places"),
        Line2D([], [], color="tab:red", ls="--", marker="x", label="decoy circle S'_i and decoys"),
        Line2D([], [], color="black", alpha=0.35, lw=2.5, label="true path p_0 ... p_k-1"),
        Line2D([], [], color="tab:green", label="an agent's legs to the true search area"),
        Line2D([], [], color="tab:orange", label="... to a wrong one (after a wrong or no waypoint)"),
    ]
    ax.legend(handles=legend, fontsize=8, loc="upper left")
    verdict = "success" if result.success else "failure"
    ax.set_title(f"run {result.run}: algorithm {result.algorithm} ({NAMES.get(result.algorithm, '?')}), n={world.n}, "
                 f"{world.layout} decoys; {result.reached}/{world.n} reached, {verdict}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
