"""geomav merge: join the parts of a run flown across hosts (`swarm --ids`) into one recording."""

from __future__ import annotations

import argparse
import sys

from geomav.cli.args import add_json, writable
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("merge", help="join the recordings of a run's parts, one per host, into the whole run",
                       description="Join the parts of one run, each host's recording of its agents (swarm --ids), "
                                   "into one recording that audits and checks as a whole run; print its result.")
    p.add_argument("parts", nargs="+", metavar="PART.mcap")
    p.add_argument("-o", "--out", required=True, help="the joined recording")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.history import load
    from geomav.analysis.results import summarize
    from geomav.present.report import print_result
    from geomav.runtime.parts import join

    out = writable(args.out)
    warnings = join(args.parts, out)
    for warning in warnings:
        print(f"geomav merge: warning: {warning}", file=sys.stderr)
    result = summarize(load(out))
    if args.json:
        print(dumps(result))
    else:
        print_result(result)
    return 0
