"""geomav play: republish a recording's messages over Zenoh, like `ros2 bag play`; or serve its view
over the Foxglove WebSocket protocol (--foxglove), as `swarm --live` serves a run that flies."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from geomav.cli.args import add_json, add_live, add_zenoh, live_from, positive, seconds, step_range
from geomav.cli.info import history_of
from geomav.errors import EXIT_INTERRUPTED, InputError
from geomav.output import dumps

LISTEN = "tcp/127.0.0.1:7447"  # Zenoh's usual port, where a viewer looks first


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("play", help="republish a recording's messages over Zenoh, or serve it to Foxglove",
                       description="Republish the recorded messages over Zenoh with their recorded spacing; with "
                                   "--foxglove, serve the run's view to the Foxglove app as swarm --live does.")
    p.add_argument("recording")
    p.add_argument("--rate", type=positive, default=1.0, help="speed factor")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.add_argument("--kind", type=lambda t: set(t.split(",")), default=None,
                   help="only these kinds (refpoint,abstain,vote)")
    p.add_argument("--key", default=None, help="only messages whose key matches this key expression")
    p.add_argument("--steps", type=step_range, default=None, metavar="A:B",
                   help="only the messages of these steps (A:B, A:, :B or A)")
    p.add_argument("--start-offset", type=seconds, default=0.0, metavar="S",
                   help="start S seconds after the recording's first record (as geomav info times it)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (default {LISTEN}, Zenoh's usual port, unless --zenoh-config)")
    p.add_argument("--wait-subscriber", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber (a Foxglove client, with --foxglove) before starting")
    p.add_argument("--foxglove", action="store_true",
                   help="serve the run's view over the Foxglove WebSocket protocol instead (positions, world, "
                        "decisions, rounds, votes, fates), following the app's play, pause, speed and seek")
    add_live(p)
    add_zenoh(p)
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.runtime.play import play, serve, stream

    live = live_from(args, args.foxglove, "--foxglove")
    if live is not None:
        if (args.kind is not None or args.key is not None or args.steps is not None or args.start_offset
                or args.listen or args.connect or args.zenoh_config):
            raise InputError("--foxglove serves the whole view, not Zenoh (the app seeks in it): drop --kind, --key, "
                             "--steps, --start-offset, --listen, --connect and --zenoh-config")
        history = history_of(args.recording)
        return _report(args, lambda on_sent: serve(history, live, args.rate, args.loop, args.wait_subscriber, on_sent,
                                                   lambda url: print(f"geomav play: {history.path} on {url}",
                                                                     file=sys.stderr)), None)
    messages = stream(history_of(args.recording), args.kind, args.key, args.steps, args.start_offset)
    listen = args.listen or ([] if args.zenoh_config else [LISTEN])  # a config file is taken as it is
    where = (", ".join(listen or [f"the endpoints of {args.zenoh_config}"])
             + "".join(f", connected to {c}" for c in args.connect))
    print(f"geomav play: {len(messages)} messages on {where}", file=sys.stderr)
    return _report(args, lambda on_sent: play(messages, listen, args.connect, args.zenoh_config, args.rate, args.loop,
                                               args.wait_subscriber, on_sent), len(messages))


def _report(args: argparse.Namespace, playing: Callable[[Callable[[int], None]], int], total: int | None) -> int:
    """Play (on_sent told each count), and report what went out whatever happened."""
    from geomav.present.report import progress
    from geomav.runtime.play import PlayFailed, PlayReport

    sent, code = [0], 0
    with progress(hidden=args.json) as bar:
        task = bar.add_task(f"replaying at {args.rate:g}x", total=None if args.loop else total)

        def on_sent(count: int) -> None:
            sent[0] = count
            bar.update(task, completed=count)

        try:
            playing(on_sent)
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
