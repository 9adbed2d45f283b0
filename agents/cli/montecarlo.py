"""geomav montecarlo: thousands of missions on the in-process engine (the paper's Figure 7)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import msgspec

from geomav.cli.args import add_json, floats, ids, names, recoveries, writable
from geomav.core.algorithms import VOTE_POLICIES
from geomav.errors import InputError
from geomav.output import dumps
from geomav.worldgen import LAYOUTS


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("montecarlo", help="mission success against swarm size on the in-process engine",
                       description="Fly thousands of missions in one process (the agents' own decision code) "
                                   "and redraw the paper's Figure 7.")
    p.add_argument("--figure", type=int, choices=(7,), default=None,
                   help="the paper's Figure 7: algorithms 1-4 with m = 1, 5, 7, 10, p drawn from literature ranges, "
                        "q = 1 (sets --algorithms, --m, --p and --q)")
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
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                   help=f"processes flying missions at once (default: one per core, {os.cpu_count() or 1} here)")
    p.add_argument("-o", "--out", default="fig7.png", help="figure file; .csv and .json beside it")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.present.plots import figure7, liars_figure, recovery_figure
    from geomav.present.report import progress
    from geomav.studies.montecarlo import BLOCK, FIGURE7, MonteCarloReport, Setup, write
    from geomav.studies.montecarlo import run as fly_all

    if args.jobs < 1:
        raise InputError("--jobs must be >= 1")
    strategies = tuple(dict.fromkeys(r.label for r in args.recovery or ()))
    setup = Setup(tuple(args.algorithms), tuple(args.n), tuple(args.loss), args.iterations, args.m, args.k, args.p,
                  args.q, args.decoys, None, args.seed, vote=args.vote, recoveries=strategies or ("none",),
                  burst=args.burst, liars=tuple(args.liars), liar_strategy=args.liar_strategy, defences=args.defences)
    if args.figure == 7:
        setup = msgspec.structs.replace(setup, **FIGURE7)
    setup = setup.check()
    out = Path(args.out)
    for path in (out, out.with_suffix(".csv"), out.with_suffix(".json")):
        writable(path)
    blocks = len(args.n) * -(-args.iterations // BLOCK)
    started = time.monotonic()
    with progress(hidden=args.json) as bar:
        total = (len(setup.algorithms) * len(args.n) * len(args.loss) * len(setup.recoveries) * len(setup.liars)
                 * len(setup.defences) * args.iterations)
        task = bar.add_task(f"{total} missions", total=blocks)
        points = fly_all(setup, args.jobs, lambda done: bar.update(task, completed=done))
    report = MonteCarloReport(setup, time.monotonic() - started, points)
    what = "p drawn per mission from literature ranges" if setup.drawn else f"m={args.m}, p={args.p}"
    caption = (f"{what}, q={setup.q}, k={args.k}, {args.decoys} decoys, vote {args.vote}"
               + (f", loss bursts of {args.burst:g}" if args.burst else "")
               + f", {args.iterations} missions per point (95 % intervals)")
    if len(setup.liars) > 1:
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
    print(f"{missions} missions in {report.wall_s:.1f} s ({missions / report.wall_s:.0f}/s); wrote {out}, "
          f"{', '.join(map(str, written))}")
    return 0
