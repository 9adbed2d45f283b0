"""The tables a person reads: a run's result, a recording's contents.

Nothing is cut: piped or redirected, tables are printed at their full width as plain text; in a
terminal narrower than a table, cells wrap, headers wrap only between words, and a terminal too
narrow even for that gets the table at the width it needs.
"""

from __future__ import annotations

import sys

import msgspec
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from geomav.analysis.history import History
from geomav.analysis.results import RunResult, info, summarize

UNLIMITED = 100_000  # columns of a console that is not a terminal: wider than any table


def default_console() -> Console:
    console = Console()
    return console if console.is_terminal else Console(width=UNLIMITED)


def new_table(title: str, columns: tuple[str, ...], left: tuple[str, ...] = ()) -> Table:
    out = Table(title=title)
    for col in columns:
        out.add_column(col, justify="left" if col in left else "right", overflow="fold",
                       min_width=max(len(word) for word in col.split()))
    return out


def show(console: Console, t: Table) -> None:
    need = sum((col.min_width or 1) + 3 for col in t.columns) + 1  # the cells, their padding and borders
    console.print(t, width=max(need, console.width), crop=False)


def print_result(result: RunResult, console: Console | None = None) -> None:
    console = console or default_console()
    columns = ("step", "true waypoint", "adopted", "correct", "agree", "sent", "recv", "deliv", "drop", "late", "dup",
               "recov", "pulls", "bytes", "rounds s")
    title = (f"run {result.run}: algorithm {result.algorithm}, n={result.n}, m={result.m}, k={result.k}, "
             f"{result.layout} decoys, seed {result.seed}")
    steps = new_table(title, columns, left=("true waypoint", "adopted"))
    for s in result.steps:
        adopted = ", ".join(f"{c.agents}×{c.label}" for c in s.choices) or "-"
        ok = "[green]✓[/]" if s.correct > result.n / 2 else "[red]✗[/]"
        steps.add_row(str(s.step), f"{s.true_lat:.5f},{s.true_lon:.5f}", adopted, f"{s.correct}/{result.n} {ok}",
                      f"{s.agreement:.0%}", str(s.sent), str(s.received), str(s.delivered), str(s.dropped),
                      str(s.late), str(s.duplicates), str(s.recovered), str(s.requests), str(s.bytes_sent),
                      "-" if s.rounds_s is None else f"{s.rounds_s:.2f}")
    show(console, steps)
    verdict = "[green]success[/]" if result.success else "[red]failure[/]"
    wall = f" in {result.wall_s:.1f} s" if result.wall_s is not None else ""
    console.print(f"mission {verdict}: {result.reached}/{result.n} agents reached the destination{wall}; "
                  f"recording {result.recording} ({result.messages} records)")
    if not result.faults.perfect or result.faults.nemesis:
        console.print(f"faults: {msgspec.to_builtins(result.faults)}; recovery: {result.recovery}")
    struck = [f"{what} {agents}" for what, agents in (("killed", result.killed), ("paused", result.paused),
                                                     ("restarted", result.restarted)) if agents]
    struck += [f"liars {dict(sorted(result.liars.items()))}"] if result.liars else []
    if struck or result.refused:
        console.print(f"nemesis: {'; '.join(struck) or 'none'}; {result.survivors} survivors; "
                      f"{result.refused} messages refused")
    for e in result.failed:
        console.print(f"[red]agent {e.agent} failed[/] (incarnation {e.incarnation}, exit code {e.code}): "
                      f"{e.last_words}")
    if result.loss_layer == "transport":
        console.print(f"loss below Zenoh ({result.transport}): {result.datagrams_dropped} of {result.datagrams} "
                      f"{'datagrams' if result.transport == 'udp' else 'IP packets'} dropped"
                      + (f"; {result.missed} samples missed for good" if result.recovery == "zenoh" else ""))
    if result.channel is not None:
        lost = ", ".join(f"{count} {cause}" for cause, count in sorted(result.lost_by.items())) or "nothing"
        console.print(f"channel: 802.11{result.channel.standard[5:]} at {result.channel.rate_mbps:g} Mb/s, send "
                      f"jitter {result.channel.send_jitter_ms:g} ms; lost {lost}")
    if result.fidelity is not None:
        console.print(("fidelity: " if result.fidelity.verdict != "degraded" else "[red]fidelity:[/] ")
                      + result.fidelity.line())
    if result.warning:
        console.print(f"[yellow]warning:[/] {result.warning}")


def part_of(history: History) -> str:
    """What an unmerged file of a run's parts folder is, and what to do with it."""
    part = history.part
    whose = ("the spawner's part" if part.get("kind") == "spawner" else
             f"agent {part.get('agents')}'s part" + (f", incarnation {part['incarnation']}"
                                                      if part.get("incarnation", "0") != "0" else ""))
    return (f"{whose} of run {history.params.run}, not merged: geomav recover {part.get('recording') or 'RUN.mcap'} "
            "joins its parts folder into the run")


def print_info(history: History, console: Console | None = None) -> None:
    """geomav info: the run's parameters, world, message counts, then the result table."""
    console = console or default_console()
    world = history.world
    console.print(f"[bold]{history.path}[/]")
    for key, value in msgspec.to_builtins(history.params).items():
        console.print(f"  {key}: {value}")
    console.print(f"  outcome: {history.outcome}; records version {history.records_version}")
    if history.topology:
        console.print(f"  topology: {history.topology}")
    if history.part:
        console.print(f"  part: {part_of(history)}")
    elif history.agents is not None:
        console.print(f"  agents: {len(history.agents)} of {world.n}, a part of the run (geomav merge joins the parts)")
    if history.filtered:
        said = history.filtered
        cut = ", ".join(f"{k} {v}" for k, v in said.items() if k not in ("source", "kept"))
        console.print(f"  an excerpt (geomav filter {cut}): {said.get('kept', '?')} records of "
                      f"{said.get('source', '?')}")
    if history.recovered:
        console.print(f"  recovered: agents cut short: {history.recovered.get('cut') or 'none'}; unknown: "
                      f"{history.recovered.get('unknown') or 'nothing'}")
    for key, value in history.provenance.items():
        console.print(f"  made with {key}: {value or '-'}")
    own = "" if world.p_by_mav is None else ", each MAV its own p: the mean here"
    ps = world.mean_p()
    console.print(f"  world: seed {world.seed}, {world.n} MAVs, {world.k} waypoints, {world.m} indicators "
                  f"({', '.join(f'{i.name} p={p:.3g} q={i.q:g}' for i, p in zip(world.indicators, ps, strict=True))}"
                  f"{own}), sigma {world.sigma:g} m")
    kinds: dict[str, int] = {}
    for _, s in history.sent:
        kinds[type(s.message).__name__] = kinds.get(type(s.message).__name__, 0) + 1
    fates: dict[str, int] = {}
    for _, r in history.received:
        fates[r.fate] = fates.get(r.fate, 0) + 1
    topics = new_table("channels", ("topic", "schema", "records", "first s", "last s"), left=("topic", "schema"))
    for c in info(history).channels:
        topics.add_row(c.topic, c.schema, str(c.records), f"{c.first_s:.3f}", f"{c.last_s:.3f}")
    show(console, topics)
    console.print(f"sent by kind: {kinds}; received by fate: {fates}")
    print_result(summarize(history), console)


def progress(hidden: bool = False) -> Progress:
    """A progress bar for a person at a terminal: none when stdout is piped, redirected or JSON."""
    return Progress(transient=True, disable=hidden or not sys.stdout.isatty())
