"""geomav whatif: re-decide a recorded mission offline under another algorithm or link model."""

from __future__ import annotations

import argparse

import msgspec

from geomav.cli.args import (
    add_algorithm,
    add_faults,
    add_json,
    add_recovery,
    faults_from,
    mean_q,
    positive,
    threshold_of,
)
from geomav.cli.info import history_of
from geomav.core.recovery import NONE
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("whatif", help="re-decide a recording under another algorithm or link model",
                       description="Re-decide a recorded mission offline: the recorded messages through another "
                                   "link model, or another algorithm (re-flown from world and seed when the "
                                   "recording does not hold what it shares). Flags change the recorded algorithm, "
                                   "vote policy, quorum, link model (a --faults file replaces it), recovery strategy "
                                   "and deadline; the rest is as recorded.")
    p.add_argument("recording")
    add_algorithm(p, default=None)
    p.add_argument("--deadline", type=positive, default=None,
                   help="seconds a round lasts (logical time; default: as recorded)")
    add_faults(p)
    add_recovery(p)
    p.set_defaults(recovery=None)
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.sim.whatif import alternative, what_if

    history = history_of(args.recording, whole=True)
    world = history.world
    t, eps = threshold_of(args.threshold, world.m, mean_q(world))
    alg = alternative(history.params.algorithm, args.algorithm, world.m, args.indicator, t, args.vote,
                      args.quorum, args.adapt, eps)
    faults = faults_from(args, history.params.faults)
    recorded = history.params.recovery
    report = what_if(history, alg, faults, (args.deadline or history.params.deadline) * 1000,
                     args.recovery or (NONE if recorded.strategy == "zenoh" else recorded))
    if args.json:
        print(dumps(report))
        return 0
    print(f"what-if: algorithm {report.algorithm}, faults {msgspec.to_builtins(faults)}, recovery {report.recovery}")
    print(f"  ({report.source}: {report.note})")
    for s in report.steps:
        change = "" if s.correct == s.recorded_correct else f"  <- was {s.recorded_correct}"
        print(f"  step {s.step}: {s.correct}/{world.n} correct{change}")
    print(f"  reached: {report.reached}/{world.n} (recorded {report.recorded_reached}); "
          f"mission {'success' if report.success else 'failure'}")
    return 0
