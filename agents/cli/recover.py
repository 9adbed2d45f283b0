"""geomav recover: rebuild a run from its parts folder after its spawner died before merging it."""

from __future__ import annotations

import argparse
import sys

import msgspec

from geomav.cli.args import add_json, writable
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("recover", help="rebuild a run from its parts after the spawner died (kill -9, OOM)",
                       description="Join the parts a swarm's spawner and agents recorded in .RUN.parts/ beside "
                                   "RUN.mcap into RUN.mcap, each as far as it goes, saying what was cut and what "
                                   "only the spawner would have recorded; print the run's result. The parts are kept.")
    p.add_argument("recording", metavar="RUN.mcap", help="the recording the run was flown to (swarm --out)")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.history import load
    from geomav.analysis.results import summarize
    from geomav.present.report import print_result
    from geomav.runtime.recover import recover

    out = writable(args.recording)
    warnings = recover(out)
    for warning in warnings:
        print(f"geomav recover: warning: {warning}", file=sys.stderr)
    result = msgspec.structs.replace(summarize(load(out)), warning="; ".join(warnings))
    if args.json:
        print(dumps(result))
    else:
        print_result(result)
    return 0
