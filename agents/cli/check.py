"""geomav check: the history checker's invariants over a recording (exit 1 on any violation)."""

from __future__ import annotations

import argparse

import msgspec

from geomav.analysis.engine import EngineCheck
from geomav.cli.args import add_json
from geomav.cli.info import history_of
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="check a recording's history against the swarm's invariants (exit 1 if one fails)",
                       description="Check the invariants a correct swarm's history keeps, whatever the network and "
                                   "the nemesis did: every message has an outcome at every live receiver, no "
                                   "decision used what it did not get, every live agent decided every step in time, "
                                   "every adopted waypoint was proposed, the nemesis struck as scheduled. Agreement "
                                   "is reported. `audit` re-runs the decisions; `check` judges the history.")
    p.add_argument("recording")
    p.add_argument("--engine", action="store_true",
                   help="fly the recorded mission again on the in-process engine and compare the decisions one by "
                        "one (exit 1 if one differs); a run the engine cannot model is said so, and not compared")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.check import check
    from geomav.sim.ground import against_engine

    history = history_of(args.recording, whole=True)
    report = check(history)
    if args.engine:
        engine = against_engine(history)
        report = msgspec.structs.replace(report, engine=engine, ok=report.ok and engine.ok)
    if args.json:
        print(dumps(report))
    else:
        for f in report.findings:
            where = " ".join(x for x in (f"agent {f.agent}" if f.agent is not None else "",
                                         f"step {f.step}" if f.step is not None else "") if x)
            print(f"{f.invariant}: {where + ': ' if where else ''}{f.what}")
        if report.engine is not None:
            print(_engine_line(report.engine))
        for note in report.not_checked:
            print(f"not checked: {note}")
        tallies = ", ".join(f"{name} {t.checked - t.violated}/{t.checked}" for name, t in report.invariants.items())
        agreed = [a for a in report.agreement.values() if a is not None]
        print(f"check: {'ok' if report.ok else 'VIOLATED'}: {tallies}; agreement among honest on-course agents "
              f"{min(agreed, default=1.0):.0%} at worst")
    return 0 if report.ok else 1


def _engine_line(engine: EngineCheck) -> str:
    if engine.not_modelled:
        return f"not checked: engine: the engine cannot fly this run alike: {engine.not_modelled}"
    shown = "; ".join(f"agent {d.agent} step {d.step}: recorded {d.recorded}, engine {d.engine}"
                      for d in engine.differences[:10])
    return f"engine: {engine.compared - len(engine.differences)}/{engine.compared} decisions as the engine took them" \
        + (f"; {shown}" if shown else "")
