"""geomav model: one step's error probability, by the paper's equations and by the exact model."""

from __future__ import annotations

import argparse

from geomav.cli.args import add_json, floats, probability, writable
from geomav.errors import InputError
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
    p.add_argument("--n", type=int, default=10)
    p.add_argument("--m", type=int, default=3)
    p.add_argument("--p", type=floats, default=(0.2,), help="error probability, or one per indicator (comma-separated)")
    p.add_argument("--q", type=float, default=1.0, help="reply probability")
    p.add_argument("--t", "--threshold", dest="t", type=int, default=None, help="algorithm 4's t (default floor(m/2))")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.theory import model

    if args.figure == 3:
        return _figure3(args)
    if args.figure == 6 and args.json:
        raise InputError("--figure 6 draws a file; --json has nothing to print with it")
    if args.figure == 6:
        from geomav.present.plots import figure6

        figure6(writable(args.out))
        print(f"wrote {args.out}")
        return 0
    ps = list(args.p) * args.m if len(args.p) == 1 else list(args.p)
    if len(ps) != args.m:
        raise InputError(f"--p gives {len(ps)} probabilities for --m {args.m} indicators")
    for value in ps + [args.q]:
        probability("p/q", value)
    if args.n < 1 or args.m < 1 or (args.t is not None and args.t < 0):
        raise InputError("--n and --m must be at least 1, --t at least 0")
    result = model(args.algorithm, args.n, ps, args.q, args.t)
    if args.json:
        print(dumps(result))
    else:
        paper = "n/a (heterogeneous p)" if result.paper is None else f"{result.paper:.6g}"
        print(f"algorithm {args.algorithm}, n={args.n}, m={args.m}, p={result.p}, q={args.q}, t={result.t}: "
              f"step error, paper {paper}; exact (implemented rules) {result.exact:.6g}")
    return 0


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
