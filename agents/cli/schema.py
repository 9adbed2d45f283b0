"""geomav schema: the JSON Schema of what a verb prints with --json."""

from __future__ import annotations

import argparse
import json

import msgspec

from geomav.bus.records import JSON_SCHEMA_DRAFT
from geomav.errors import InputError
from geomav.output import OUTPUT_VERSION, Error


def kinds() -> dict[str, type]:
    """Every --json kind and its Struct."""
    from geomav.analysis.audit import AuditReport
    from geomav.analysis.check import CheckReport
    from geomav.analysis.figure3 import Figure3
    from geomav.analysis.results import Info, RunResult
    from geomav.analysis.theory import ModelResult
    from geomav.cli.filter import FilterReport
    from geomav.cli.report import Report
    from geomav.runtime.live import WatchReport
    from geomav.runtime.play import PlayReport
    from geomav.sim.probe import ChannelReport
    from geomav.sim.whatif import WhatIf
    from geomav.studies.authors import AuthorsReport
    from geomav.studies.montecarlo import MonteCarloReport
    from geomav.studies.sweep import SweepReport

    types = (RunResult, Info, AuditReport, CheckReport, WhatIf, PlayReport, WatchReport, SweepReport, MonteCarloReport,
             AuthorsReport, ModelResult, Figure3, ChannelReport, Report, FilterReport, Error)
    return {str(t.__struct_config__.tag): t for t in types}  # each tag is a kind's name


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("schema", help="the JSON Schema of a verb's --json output",
                       description=f"The JSON Schema of every --json object (version {OUTPUT_VERSION}), "
                                   "generated from the Structs the verbs print; without a kind, the kinds.")
    p.add_argument("kind", nargs="?", help="run (swarm), info, filter, audit, check, report, whatif, play, watch, "
                                          "sweep, montecarlo, figure7-authors, model, figure3, channel or error")
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    known = kinds()
    if args.kind is None:
        for name, t in known.items():
            print(f"{name}: {' '.join((t.__doc__ or '').split(chr(10) * 2)[0].split())}")
        return 0
    if args.kind not in known:
        raise InputError(f"no --json kind {args.kind!r} (choose from {', '.join(known)})")
    print(json.dumps({"$schema": JSON_SCHEMA_DRAFT, **msgspec.json.schema(known[args.kind])}, indent=1))
    return 0
