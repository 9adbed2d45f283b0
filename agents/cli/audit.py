"""geomav audit (alias replay): re-run every recorded decision on the messages it used."""

from __future__ import annotations

import argparse
import time

import msgspec

from geomav.cli.args import add_json
from geomav.cli.info import history_of
from geomav.output import dumps


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("audit", aliases=["replay"], help="audit a recording's decisions (exit 1 if any differs)",
                       description="Re-run every recorded decision on the messages it used, with the agents' own "
                                   "functions; exit 1 if any does not reproduce. `replay` is another name for it.")
    p.add_argument("recording")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.audit import audit

    history = history_of(args.recording, whole=True)
    started = time.monotonic()
    report = msgspec.structs.replace(audit(history), wall_s=time.monotonic() - started)
    if args.json:
        print(dumps(report))
    else:
        for f in report.findings:
            print(f"agent {f.agent} step {f.step}: {f.what} not reproduced: recorded {f.recorded}, "
                  f"recomputed {f.recomputed}")
        print(f"audit: {report.reproduced}/{report.decisions} decisions reproduced (same inliers and tie flag, "
              f"positions within {report.tolerance_m * 1000:g} mm) in {report.wall_s:.2f} s"
              + ("" if report.ok else f"; {len(report.findings)} finding(s)"))
    return 0 if report.ok else 1
