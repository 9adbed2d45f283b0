"""geomav watch: serve a running swarm's view to Foxglove, from outside it: an observer of its telemetry."""

from __future__ import annotations

import argparse
import signal
import sys

from geomav.cli.args import add_json, add_live, add_zenoh, live_from, positive
from geomav.errors import EXIT_INTERRUPTED
from geomav.output import dumps

CONNECT = "tcp/127.0.0.1:7447"  # Zenoh's usual port: where `swarm --listen tcp/127.0.0.1:7447` puts its first process


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("watch", help="serve a running swarm's live view to Foxglove, from outside it",
                       description="Connect to a running swarm's Zenoh routers as an observer (a client session "
                                   "that only subscribes) and serve its agents' telemetry over the Foxglove "
                                   "WebSocket protocol until every MAV has ended, --for passes, or Ctrl-C. "
                                   "The swarm must be flown with --telemetry (or --live).")
    p.add_argument("--run", default=None, help="the run to watch (default: the one run that answers)")
    add_zenoh(p)
    p.add_argument("--wait", type=positive, default=10.0, metavar="S",
                   help="seconds to wait for a router and a run to answer (default 10)")
    p.add_argument("--for", dest="duration", type=positive, default=None, metavar="S",
                   help="stop after this many seconds (default: when every MAV has ended)")
    add_live(p)
    add_json(p)
    p.set_defaults(verb=run)


def _stop(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from geomav.runtime.watch import WatchOptions, watch

    live = live_from(args, True, "watch")
    assert live is not None  # serving, live_from always gives an address
    options = WatchOptions(connect=args.connect or ([] if args.zenoh_config else [CONNECT]),
                           zenoh_config=args.zenoh_config, run=args.run, wait=args.wait, duration=args.duration,
                           live=live)
    signal.signal(signal.SIGTERM, _stop)  # stops the watch as Ctrl-C does

    def serving(run_id: str, n: int, url: str) -> None:
        print(f"geomav watch: run {run_id} ({n} MAVs) on {url}; Ctrl-C to stop", file=sys.stderr, flush=True)

    report = watch(options, serving)
    if args.json:
        print(dumps(report))
    else:
        print(f"watched run {report.run or '-'}: {report.samples} samples shown, {report.bad} bad; "
              f"{len(report.ended)} MAVs ended; stopped: {report.failure or report.stopped}")
    return EXIT_INTERRUPTED if report.stopped == "interrupted" else 1 if report.stopped == "failed" else 0
