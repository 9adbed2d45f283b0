"""geomav info: what a recording holds."""

from __future__ import annotations

import argparse
import sys

from geomav.cli.args import add_json
from geomav.errors import InputError
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="summarise a recording",
                       description="Run parameters, world, messages and per-step outcome of a recording.")
    p.add_argument("recording")
    add_json(p)
    p.set_defaults(verb=run)


def history_of(path: str, whole: bool = False):
    """The recording read back, its damage (if any) said on stderr; whole: an InputError if it holds
    a part of a run (its decisions used what other hosts' parts hold)."""
    from geomav.analysis.history import load
    from geomav.mission import format_ids

    history = load(path)
    if history.warning:
        print(f"geomav: warning: {history.warning}", file=sys.stderr)
    if whole and history.part:
        from geomav.present.report import part_of

        raise InputError(f"{path} is {part_of(history)}")
    if whole and history.agents is not None:
        raise InputError(f"{path} holds agents {format_ids(history.agents)} of {history.world.n}, a part of run "
                         f"{history.params.run}: join it with the others' parts (geomav merge) and give the whole run")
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
