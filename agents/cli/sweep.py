"""geomav sweep: mission success against message loss, on real process swarms."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from geomav.bus.channel.settings import CHANNEL_ALONE
from geomav.bus.links import PERFECT, Faults, Link
from geomav.cli.args import (
    add_dilation,
    add_json,
    add_layers,
    add_world,
    floats,
    ids,
    names,
    positive,
    probability,
    recoveries,
    world_from,
    writable,
    writable_dir,
)
from geomav.cli.medium import add_channel, channel_from
from geomav.cli.where import add_where, cluster
from geomav.core.algorithms import VOTE_POLICIES, algorithm
from geomav.core.recovery import NONE
from geomav.errors import InputError
from geomav.mission import RunParams
from geomav.output import dumps
from geomav.studies.liars import check as check_liars
from geomav.worldgen import World, default_indicators, generate

if TYPE_CHECKING:
    from geomav.studies.sweep import Cell


def policies(text: str) -> tuple[str, ...]:
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    if not names or any(x not in VOTE_POLICIES for x in names):
        raise argparse.ArgumentTypeError(f"expected comma-separated vote policies ({', '.join(VOTE_POLICIES)}), "
                                         f"got {text!r}")
    return names


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="mission success against message loss, real process swarms",
                       description="Fly real process swarms for every (algorithm, loss) cell; CSV, JSON and a plot.")
    p.add_argument("--algorithms", type=ids, default=(1, 2, 3, 4), help="comma-separated algorithms")
    p.add_argument("--loss", type=floats, default=(0.0, 0.1, 0.2, 0.3, 0.4, 0.5), help="comma-separated loss rates")
    p.add_argument("--votes", type=policies, default=("paper",),
                   help="comma-separated vote policies: paper, all, none")
    p.add_argument("--recovery", type=recoveries, default=None, metavar="S,...",
                   help="comma-separated recovery strategies: none, repeat:R, pull (default none)")
    p.add_argument("--burst", type=float, default=None, help="mean loss-burst length (> 1: Gilbert-Elliott)")
    p.add_argument("--liars", type=ids, default=(0,), metavar="L,...",
                   help="comma-separated numbers of colluding liars (agents 0..L-1); with several, the figure is "
                        "against them")
    p.add_argument("--liar-strategy", default="fake-circle", help="what they do (see swarm --liar)")
    p.add_argument("--defences", type=names, default=("caps",), metavar="D,...",
                   help="comma-separated defences of the honest MAVs: none, caps, quorum, caps+quorum (quorum 0.5)")
    add_layers(p, several=True)
    add_channel(p)
    p.add_argument("--runs", type=int, default=5, help="runs per cell (seeds seed..seed+runs-1)")
    add_world(p, defaults=False)
    p.add_argument("--deadline", type=positive, default=1.0, help="seconds a round waits at most")
    add_where(p, 1, "swarms flown at once on this host, each by a worker of an embedded Dask cluster (default 1: "
                    "one at a time, in this process, as a swarm takes the whole host)",
              "fly the runs on a running Dask scheduler's workers instead (geomav of this version), one swarm at a "
              "time on each worker started with --resources swarm=1")
    p.add_argument("-o", "--out", default="recordings/sweep", help="output folder")
    add_dilation(p)
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.present.report import progress
    from geomav.studies.cells import Store
    from geomav.studies.sweep import SWARM, SweepReport, SweepSettings, sweep, write

    for loss in args.loss:
        probability("loss", loss)
    if args.runs < 1:
        raise InputError("--runs must be at least 1")
    strategies = list({r.label: r for r in args.recovery or ()}.values()) or [NONE]
    variants = [(t, r) for t in args.transport for r in strategies]
    if len(variants) > 1 and len(args.votes) > 1:
        raise InputError("sweep several --votes or several --recovery strategies and transports, not both at once")
    if args.burst is not None:
        Faults(Link(loss=0.1, burst=args.burst)).check()
    channel = channel_from(args)
    if channel is not None and any(args.loss):
        raise InputError(f"{CHANNEL_ALONE}: sweep it with --loss 0")
    for transport, rec in variants:  # each variant with the layer, judged before anything starts
        RunParams("check", 1, algorithm(2), PERFECT, recovery=rec, loss_layer=args.loss_layer,
                  transport=transport, channel=channel).check(generate(1, 3, 2, default_indicators(1)))
    first = world_from(args)  # checks the world flags once, before anything starts
    check_liars(args.liars, args.liar_strategy, args.defences, first.n)
    algorithms = [algorithm(number, vote=vote).check(first.n, first.m)
                  for number in args.algorithms for vote in args.votes]

    def world_of(seed: int) -> World:
        return world_from(argparse.Namespace(**{**vars(args), "seed": seed}))

    out = writable_dir(args.out)
    for name in ("sweep.csv", "sweep.json", "sweep.png"):  # none of them where stdout goes
        writable(out / name)
    settings = SweepSettings(algorithms=tuple(algorithms), losses=tuple(args.loss), runs=args.runs, seed=args.seed,
                             deadline=args.deadline, jobs=1 if args.cluster else args.jobs,  # swarms on one host
                             variants=tuple(variants), burst=args.burst, loss_layer=args.loss_layer,
                             liars=tuple(args.liars), liar_strategy=args.liar_strategy, defences=tuple(args.defences),
                             dilation=args.dilation, channel=channel)
    total, store = len(settings.tasks()), Store(out / "cells")
    with progress(hidden=args.json) as bar:
        task = bar.add_task(f"sweep: {total} swarms of {first.n}", total=total)
        with cluster(args, store, SWARM) as where:
            rows = sweep(settings, world_of, out, where, store, lambda done: bar.update(task, completed=done))
    summary = write(rows, out)
    _figure(args, summary, first, several_variants=len(variants) > 1, path=out / "sweep.png")
    failed = [r for r in rows if r.failed]
    files = [str(out / name) for name in ("sweep.csv", "sweep.json", "sweep.png")]
    if args.json:
        print(dumps(SweepReport(summary, failed, files, total, store.reused)))
        return 1 if failed else 0
    for c in summary:
        print(f"algorithm {c.algorithm} vote {c.vote} {c.transport} recovery {c.recovery} liars {c.liars} {c.defence} "
              f"loss {c.loss:.2f}: success {c.success:.2f} [{c.success_low:.2f}, {c.success_high:.2f}]  "
              f"agreement {c.agreement:.2f}  sent/step {c.sent_per_step:.1f}  pulls/step {c.requests_per_step:.1f}  "
              f"bytes/step {c.bytes_per_step:.0f}  rounds s/step {c.rounds_s_per_step:.2f}"
              + (f"  DEGRADED by the host in {c.degraded} of {c.runs} runs" if c.degraded else ""))
    reused = f"{store.said(total, 'runs')}; " if store.reused else ""
    print(f"{reused}wrote {', '.join(files)}; {len(failed)} run(s) failed")
    return 1 if failed else 0


def _figure(args: argparse.Namespace, summary: list[Cell], first: World, several_variants: bool, path: Path) -> None:
    """The sweep's figure: against liars, against recovery strategies and transports, or against loss."""
    from geomav.present.plots import liars_figure, recovery_figure, sweep_figure

    layer = "" if args.loss_layer == "app" else ", loss on the links below Zenoh"
    caption = (f"{first.n} MAV processes{layer}, m={first.m}, k={first.k}, {first.layout} decoys"
               + (f", loss bursts of {args.burst:g}" if args.burst else "")
               + f", {args.runs} runs per point (95 % intervals)"
               + ("; red ×: a run the host degraded" if any(c.degraded for c in summary) else ""))
    if len(args.liars) > 1:
        liars_figure(summary, path, caption, low="success_low", high="success_high")
    elif several_variants:
        recovery_figure(summary, path, caption, low="success_low", high="success_high")
    else:
        sweep_figure(summary, path, caption)
