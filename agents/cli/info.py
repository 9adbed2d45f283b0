"""geomav info: what a recording holds."""

from __future__ import annotations

import argparse
import sys

from geomav.cli.args import add_json
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a recording",
                       description="Run parameters, world, messages and per-step outcome of a recording.")
    p.add_argument("recording")
    add_json(p)
    p.set_defaults(verb=run)


def history_of(path: str):
    """The recording read back, its damage (if any) said on stderr."""
    from geomav.analysis.history import load

    history = load(path)
    if history.warning:
        print(f"geomav: warning: {history.warning}", file=sys.stderr)
    return history


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.results import info
    from geomav.present.report import print_info

    history = history_of(args.recording)
    if args.json:
        print(dumps(info(history)))
    else:
        print_info(history)
    return 0
