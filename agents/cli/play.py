"""geomav play: republish a recording's messages over Zenoh, like `ros2 bag play`."""

from __future__ import annotations

import argparse
import sys

from geomav.cli.args import add_json, add_zenoh, positive
from geomav.cli.info import history_of
from geomav.errors import EXIT_INTERRUPTED
from geomav.output import dumps

LISTEN = "tcp/127.0.0.1:7447"  # Zenoh's usual port, where a viewer looks first


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("play", help="republish a recording's messages over Zenoh",
                       description="Republish the recorded messages over Zenoh with their recorded spacing.")
    p.add_argument("recording")
    p.add_argument("--rate", type=positive, default=1.0, help="speed factor")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--kind", type=lambda t: set(t.split(",")), default=None, help="only these kinds (refpoint,abstain,vote)")
    p.add_argument("--key", default=None, help="only messages whose key matches this key expression")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {LISTEN}, Zenoh's usual port, unless --zenoh-config)")
    p.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber before starting")
    add_zenoh(p)
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.present.report import progress
    from geomav.runtime.play import PlayFailed, PlayReport, play, stream

    messages = stream(history_of(args.recording), args.kind, args.key)
    listen = args.listen or ([] if args.zenoh_config else [LISTEN])  # a config file is taken as it is
    where = ", ".join(listen or [f"the endpoints of {args.zenoh_config}"]) + "".join(f", connected to {c}" for c in args.connect)
    print(f"geomav play: {len(messages)} messages on {where}", file=sys.stderr)
    sent, code = [0], 0
    with progress(hidden=args.json) as bar:
        task = bar.add_task(f"replaying {len(messages)} messages at {args.rate:g}x", total=None if args.loop else len(messages))

        def on_sent(count: int) -> None:
            sent[0] = count
            bar.update(task, completed=count)

        try:
            play(messages, listen, args.connect, args.zenoh_config, args.rate, args.loop, args.wait_subscriber, on_sent)
            report = PlayReport(sent[0])
        except PlayFailed as exc:
            report, code = PlayReport(sent[0], str(exc)), 1
        except KeyboardInterrupt:
            report, code = PlayReport(sent[0], "interrupted"), EXIT_INTERRUPTED
    if args.json:
        print(dumps(report))
    else:
        print(f"republished {report.republished} messages" + (f"; stopped: {report.failure}" if report.failure else ""))
    return code
