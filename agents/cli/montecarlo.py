"""geomav montecarlo: thousands of missions on the in-process engine (the paper's Figure 7)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import msgspec

from geomav.cli.args import add_json, floats, ids, names, recoveries, writable
from geomav.cli.medium import add_channel, channel_from
from geomav.cli.where import add_where, cluster
from geomav.core.algorithms import VOTE_POLICIES
from geomav.errors import InputError
from geomav.output import dumps
from geomav.worldgen import LAYOUTS


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("montecarlo", help="mission success against swarm size on the in-process engine",
                       description="Fly thousands of missions in one process (the agents' own decision code) "
                                   "and redraw the paper's Figure 7.")
    p.add_argument("--figure", type=int, choices=(7,), default=None,
                   help="the paper's Figure 7: algorithms 1-4 with m = 1, 5, 7, 10, q = 1 (algorithm 4: the q where "
                        "about half the MAVs vote); sets --algorithms, --m, --p and --q")
    p.add_argument("--p-draw", choices=("literature", "authors"), default="literature",
                   help="Figure 7: p per mission from each indicator's literature range (missions succeed), or as "
                        "the authors' simulation: per step from 0, 0.05, ..., 0.5, per-step success as box plots")
    p.add_argument("--repetitions", type=int, default=100,
                   help="--p-draw authors: the model's repetitions of --iterations steps per swarm size")
    p.add_argument("--emulated", type=int, default=2,
                   help="--p-draw authors: how many of those repetitions the engine flies, a mission a step")
    p.add_argument("--algorithms", type=ids, default=(1, 2, 3, 4))
    p.add_argument("--n", type=ids, default=tuple(range(10, 100, 10)), help="comma-separated swarm sizes")
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--m", type=int, default=3)
    p.add_argument("--k", type=int, default=6)
    p.add_argument("--p", type=float, default=0.4, help="homogeneous error probability")
    p.add_argument("--q", type=float, default=1.0, help="reply probability")
    p.add_argument("--loss", type=floats, default=(0.0,), help="comma-separated loss rates")
    p.add_argument("--burst", type=float, default=None, help="mean loss-burst length (> 1: Gilbert-Elliott)")
    p.add_argument("--recovery", type=recoveries, default=None, metavar="S,...",
                   help="comma-separated recovery strategies (none, repeat:R, pull), each flown on every mission; "
                        "with more than one, or more than one loss rate at one n, the figure is against loss")
    p.add_argument("--liars", type=ids, default=(0,), metavar="L,...",
                   help="comma-separated numbers of colluding liars (agents 0..L-1), each flown on every mission")
    p.add_argument("--liar-strategy", default="fake-circle",
                   help="what they do: fake-circle, random, wrong-vote, stuff")
    p.add_argument("--defences", type=names, default=("caps",), metavar="D,...",
                   help="comma-separated defences of the honest MAVs: none, caps, quorum, caps+quorum (quorum 0.5)")
    p.add_argument("--decoys", default="coherent", help=f"decoy layout: {', '.join(LAYOUTS)}")
    p.add_argument("--vote", choices=VOTE_POLICIES, default="paper", help="who votes: paper, all or none")
    p.add_argument("--seed", type=int, default=1)
    add_where(p, os.cpu_count() or 1, "worker processes of the embedded Dask cluster (default: one per core, "
              f"{os.cpu_count() or 1} here; 1: no cluster, in this process)",
              "run the cells on a running Dask scheduler's workers instead (geomav of this version)")
    add_channel(p, sweep=True)
    p.add_argument("-o", "--out", default="fig7.png", help="figure file; .csv and .json beside it")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.present.channel_figure import channel_figure
    from geomav.present.paper_figures import figure7
    from geomav.present.plots import liars_figure, recovery_figure
    from geomav.present.report import progress
    from geomav.studies.cells import Store
    from geomav.studies.montecarlo import BLOCK, FIGURE7, MonteCarloReport, Setup, write
    from geomav.studies.montecarlo import run as fly_all

    if args.p_draw == "authors":
        return _authors(args)
    if (args.repetitions, args.emulated) != (100, 2):
        raise InputError("--repetitions and --emulated are --p-draw authors' (with --figure 7)")
    strategies = tuple(dict.fromkeys(r.label for r in args.recovery or ()))
    setup = Setup(tuple(args.algorithms), tuple(args.n), tuple(args.loss), args.iterations, args.m, args.k, args.p,
                  args.q, args.decoys, None, args.seed, vote=args.vote, recoveries=strategies or ("none",),
                  burst=args.burst, liars=tuple(args.liars), liar_strategy=args.liar_strategy, defences=args.defences,
                  channel=channel_from(args), sends=args.send_jitters or ())
    if args.figure == 7:
        setup = msgspec.structs.replace(setup, **FIGURE7)
    setup = setup.check()
    out = Path(args.out)
    for path in (out, out.with_suffix(".csv"), out.with_suffix(".json")):
        writable(path)
    blocks = len(args.n) * -(-args.iterations // BLOCK)
    store = Store(out.with_suffix(".cells"))
    started = time.monotonic()
    with progress(hidden=args.json) as bar:
        total = (len(setup.algorithms) * len(args.n) * len(args.loss) * len(setup.recoveries) * len(setup.liars)
                 * len(setup.defences) * args.iterations)
        task = bar.add_task(f"{total} missions", total=blocks)
        with cluster(args, store) as where:
            points = fly_all(setup, where, lambda done: bar.update(task, completed=done), store)
    report = MonteCarloReport(setup, time.monotonic() - started, points, blocks, store.reused)
    what = "p drawn per mission from literature ranges" if setup.drawn else f"m={args.m}, p={args.p}"
    own_q = [(a, setup.q_of(j)) for j, a in enumerate(setup.algorithms) if setup.q_of(j) != setup.q]
    qs = f" ({', '.join(f'algorithm {a}: q={q:.3f}' for a, q in own_q)})" if own_q else ""
    caption = (f"{what}, q={setup.q}{qs}, k={args.k}, {args.decoys} decoys, vote {args.vote}"
               + (f", loss bursts of {args.burst:g}" if args.burst else "")
               + ("" if setup.channel is None else f", on one shared {setup.channel.standard} channel")
               + f", {args.iterations} missions per point (95 % intervals)")
    if setup.channel is not None and (len(setup.sends) > 1 or len(setup.recoveries) > 1):
        channel_figure(points, out, f"engine, {caption}; dotted: the exact model at the delivery measured")
    elif len(setup.liars) > 1:
        liars_figure(points, out, f"engine, {caption}")
    elif len(setup.recoveries) > 1 or (len(args.loss) > 1 and len(args.n) == 1):
        recovery_figure(points, out, f"engine, {caption}")
    else:
        figure7(points, out, caption, panels=setup.ms is not None)
    written = write(report, out)
    if args.json:
        print(dumps(report))
        return 0
    missions = sum(pt.missions for pt in points)
    reused = f", {store.said(blocks)}" if store.reused else ""
    print(f"{missions} missions in {report.wall_s:.1f} s ({missions / report.wall_s:.0f}/s){reused}; wrote {out}, "
          f"{', '.join(map(str, written))}")
    return 0


AUTHORS_FIXED = {"algorithms": (1, 2, 3, 4), "m": 3, "k": 6, "p": 0.4, "q": 1.0, "loss": (0.0,), "burst": None,
                 "recovery": None, "liars": (0,), "defences": ("caps",), "decoys": "coherent", "vote": "paper"}


def _authors(args: argparse.Namespace) -> int:
    """--p-draw authors: the paper's Figure 7 as the authors' simulation made it (studies.authors)."""
    from geomav.present.paper_figures import figure7_authors
    from geomav.present.report import progress
    from geomav.studies.authors import MS, AuthorsReport, AuthorsSetup, run
    from geomav.studies.cells import Store

    if args.figure != 7:
        raise InputError("--p-draw authors draws the paper's Figure 7: give --figure 7")
    changed = [f"--{name.replace('_', '-')}" for name, value in AUTHORS_FIXED.items() if getattr(args, name) != value]
    if changed:
        raise InputError(f"--p-draw authors flies the authors' simulation as it was: {', '.join(changed)} "
                         "does not apply")
    setup = AuthorsSetup(tuple(args.n), args.repetitions, args.iterations, args.emulated, args.seed).check()
    out = Path(args.out)
    for path in (out, out.with_suffix(".json")):
        writable(path)
    store, cells = Store(out.with_suffix(".cells")), len(MS) * len(setup.ns) * setup.emulated
    started = time.monotonic()
    with progress(hidden=args.json) as bar:
        task = bar.add_task(f"{cells * setup.iterations} one-step missions", total=cells)
        with cluster(args, store) as where:
            points = run(setup, where, lambda done: bar.update(task, completed=done), store)
    report = AuthorsReport(setup, time.monotonic() - started, points, cells, store.reused)
    figure7_authors(points, out, f"black boxes: the paper's model (the authors' simulation), {setup.repetitions} "
                                 f"repetitions of {setup.iterations} steps, p drawn per step from 0, 0.05, ..., 0.5; "
                                 f"coloured: the emulation on the engine, {setup.emulated} of those repetitions, "
                                 f"a one-step mission a step (diamond: pooled, 95 % interval); dash-dot: the exact "
                                 f"model of the implemented rules")
    out.with_suffix(".json").write_bytes(msgspec.json.format(msgspec.json.encode(report)))
    if args.json:
        print(dumps(report))
        return 0
    reused = f", {store.said(cells)}" if store.reused else ""
    print(f"{len(points)} points, {sum(pt.steps for pt in points)} steps flown in {report.wall_s:.1f} s{reused}; "
          f"wrote {out}, {out.with_suffix('.json')}")
    return 0
