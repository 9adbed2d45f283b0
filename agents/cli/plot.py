"""geomav plot: a map of one run."""

from __future__ import annotations

import argparse

from geomav.cli.args import writable
from geomav.cli.info import history_of


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="draw a recording as a map", description="A map of one run.")
    p.add_argument("recording")
    p.add_argument("-o", "--out", default="run.png")
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.results import summarize
    from geomav.present.plots import run_map

    history = history_of(args.recording)
    run_map(history, summarize(history), writable(args.out))
    print(f"wrote {args.out}")
    return 0
