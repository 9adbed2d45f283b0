"""The result table a person reads at the end of a run."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from agents.results import RunResult


def print_result(result: RunResult, console: Console | None = None) -> None:
    console = console or Console()
    table = Table(title=f"run {result.run}: algorithm {result.algorithm}, n={result.n}, m={result.m}, k={result.k}, "
                        f"{result.layout} decoys, seed {result.seed}")
    columns = ("step", "true waypoint", "adopted", "correct", "agree", "sent", "recv", "deliv", "drop", "late", "dup")
    for col in columns:
        table.add_column(col, justify="left" if col in ("true waypoint", "adopted") else "right", no_wrap=True)
    for s in result.steps:
        adopted = ", ".join(f"{c.agents}×{c.label}" for c in s.choices) or "-"
        ok = "[green]✓[/]" if s.correct > result.n / 2 else "[red]✗[/]"
        table.add_row(str(s.step), f"{s.true_lat:.5f},{s.true_lon:.5f}", adopted, f"{s.correct}/{result.n} {ok}",
                      f"{s.agreement:.0%}", str(s.sent), str(s.received), str(s.delivered), str(s.dropped),
                      str(s.late), str(s.duplicates))
    console.print(table)
    verdict = "[green]success[/]" if result.success else "[red]failure[/]"
    wall = f" in {result.wall_s:.1f} s" if result.wall_s is not None else ""
    console.print(f"mission {verdict}: {result.reached}/{result.n} agents reached the destination{wall}; "
                  f"recording {result.recording} ({result.messages} records)")
    if result.faults and result.faults != {"link": {}, "overrides": [], "partitions": [], "range": None}:
        console.print(f"faults: {result.faults}")
    if result.warning:
        console.print(f"[yellow]warning:[/] {result.warning}")


def print_info(result: RunResult, history, console: Console | None = None) -> None:
    """geomav info: the run's parameters, world, message counts, then the result table."""
    console = console or Console()
    world = history.world
    console.print(f"[bold]{history.path}[/]")
    for key, value in sorted(history.params.items()):
        console.print(f"  {key}: {value}")
    console.print(f"  world: seed {world.seed}, {world.n} MAVs, {world.k} waypoints, {world.m} indicators "
                  f"({', '.join(f'{i.name} p={i.p:g} q={i.q:g}' for i in world.indicators)}), sigma {world.sigma:g} m")
    kinds: dict[str, int] = {}
    for _, s in history.sent:
        kinds[type(s.message).__name__] = kinds.get(type(s.message).__name__, 0) + 1
    fates: dict[str, int] = {}
    for _, r in history.received:
        fates[r.fate] = fates.get(r.fate, 0) + 1
    topics = Table(title="topics")
    topics.add_column("topic")
    topics.add_column("records", justify="right")
    for topic, count in sorted(history.topics.items()):
        topics.add_row(topic, str(count))
    console.print(topics)
    console.print(f"sent by kind: {kinds}; received by fate: {fates}")
    print_result(result, console)
