"""geomav model: one step's error probability, by the paper's equations and by the exact model."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from geomav.cli.args import add_json, floats, mean_q, probability, threshold_of, threshold_spec, writable
from geomav.errors import InputError

if TYPE_CHECKING:
    from geomav.analysis.theory import ModelResult
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("model", help="the paper's error models and the exact ones",
                       description="Error probability of one step: the paper's Eq. 1-4 and the exact model of "
                                   "the implemented rules; or --figure 6.")
    p.add_argument("--figure", type=int, choices=(3, 6), default=None,
                   help="3: the paper's Figure 3 outcomes under a --reading; 6: redraw the paper's Figure 6")
    p.add_argument("--reading", choices=("points", "paper"), default="points",
                   help="Figure 3: count points on each circle (geomav's rule) or MAVs as the paper does")
    p.add_argument("-o", "--out", default="fig6.png", help="figure file (with --figure 6)")
    p.add_argument("--algorithm", type=int, choices=(1, 2, 3, 4), default=2)
    p.add_argument("--n", type=int, default=None, help="swarm size (default 10)")
    p.add_argument("--m", type=int, default=None, help="indicators (default 3)")
    p.add_argument("--p", type=floats, default=None,
                   help="error probability, or one per indicator (comma-separated; default 0.2)")
    p.add_argument("--q", type=float, default=None, help="reply probability (default 1)")
    p.add_argument("--world", default=None, metavar="FILE",
                   help="n, m, q (its mean) and each MAV's own p from a world file: the exact model over every "
                        "MAV's p, the paper's at their mean")
    p.add_argument("--t", "--threshold", dest="t", type=threshold_spec, default=None, metavar="T",
                   help="algorithm 4's t (default floor(m/2)), or chernoff:EPS: the largest t Eq. 5 keeps from "
                        "leaving out more than EPS of the MAVs")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    if args.figure == 3:
        return _figure3(args)
    if args.figure == 6 and args.json:
        raise InputError("--figure 6 draws a file; --json has nothing to print with it")
    if args.figure == 6:
        from geomav.present.paper_figures import figure6

        figure6(writable(args.out))
        print(f"wrote {args.out}")
        return 0
    result = _model(args)
    if args.json:
        print(dumps(result))
    else:
        paper = "n/a (heterogeneous p)" if result.paper is None else f"{result.paper:.6g}"
        at = " at the MAVs' mean p" if result.by_mav else ""
        print(f"algorithm {args.algorithm}, n={result.n}, m={result.m}, p={result.p}, q={result.q}, t={result.t}: "
              f"step error, paper{at} {paper}; exact (implemented rules) {result.exact:.6g}")
    return 0


def _model(args: argparse.Namespace) -> ModelResult:
    """One step's error by the flags, or by a world (--world) and its MAVs' own p."""
    from geomav.analysis.theory import model
    from geomav.worldgen import load_world

    by_mav = None
    if args.world is not None:
        given = [f"--{name}" for name in ("n", "m", "p", "q") if getattr(args, name) is not None]
        if given:
            raise InputError(f"{', '.join(given)} cannot be combined with --world")
        world = load_world(args.world)
        n, m, ps, q, by_mav = world.n, world.m, world.mean_p(), mean_q(world), world.p_by_mav
    else:
        n, m = (default if value is None else value for value, default in ((args.n, 10), (args.m, 3)))
        q = 1.0 if args.q is None else args.q
        p = args.p or (0.2,)
        ps = list(p) * m if len(p) == 1 else list(p)
    if len(ps) != m:
        raise InputError(f"--p gives {len(ps)} probabilities for --m {m} indicators")
    for value in ps + [q]:
        probability("p/q", value)
    if n < 1 or m < 1 or (isinstance(args.t, int) and args.t < 0):
        raise InputError("--n and --m must be at least 1, --t at least 0")
    t, eps = threshold_of(args.t, m, q)
    return model(args.algorithm, n, ps, q, t, eps, by_mav)


def _figure3(args: argparse.Namespace) -> int:
    from geomav.analysis.figure3 import figure3

    result = figure3(args.reading)
    if args.json:
        print(dumps(result))
        return 0
    unit = "points" if args.reading == "points" else "MAVs"
    for p in result.panels:
        tie = " (a tie, broken by the tie rules)" if p.tied else ""
        print(f"Figure 3 ({p.panel}), n={p.n}, {p.faulty} faulty: {p.for_s} {unit} for S, {p.for_s_prime} for S': "
              f"{p.outcome}{tie}")
    return 0
