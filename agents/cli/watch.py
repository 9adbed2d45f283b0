"""geomav watch: serve a running swarm's view to Foxglove, from outside it: an observer of its telemetry."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from geomav.cli.args import add_json, add_live, add_zenoh, live_from, positive
from geomav.errors import EXIT_INTERRUPTED, InputError
from geomav.output import dumps

CONNECT = "tcp/127.0.0.1:7447"  # Zenoh's usual port: where `swarm --listen tcp/127.0.0.1:7447` puts its first process
GONE_S = 3.0  # how long the observer may be without a router before the swarm counts as gone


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
    from geomav.bus import telemetry
    from geomav.bus.zenoh_bus import close_session
    from geomav.runtime.live import Observer, Server, WatchReport, observer_config, open_observer
    from geomav.worldgen import WorldError
    from geomav.worldgen.model import decode_world

    live = live_from(args, True, "watch")
    connect = args.connect or ([] if args.zenoh_config else [CONNECT])
    config = observer_config(connect, args.zenoh_config)
    signal.signal(signal.SIGTERM, _stop)
    session = observer = server = None
    report = WatchReport(args.run, None, 0, 0, [], "failed")
    code = 1
    try:
        end = time.monotonic() + args.wait
        session, error = open_observer(config, threading.Event(), end)
        if session is None:
            raise _Failed(f"no Zenoh router answered at {', '.join(connect)} in {args.wait:g} s: {error}")
        found: dict[str, bytes] = {}
        while not found and time.monotonic() < end:
            found = telemetry.worlds(session, args.run, max(0.5, min(2.0, end - time.monotonic())))
        if not found:
            raise _Failed(f"no agent told a run{f' {args.run}' if args.run else ''} in {args.wait:g} s "
                          "(is the swarm flown with --telemetry or --live?)")
        if len(found) > 1:
            raise InputError(f"several runs answer ({', '.join(sorted(found))}): choose one with --run")
        (run_id, world_json), = found.items()
        try:
            world = decode_world(world_json)
        except WorldError as exc:
            raise _Failed(f"run {run_id} served a bad world: {exc}") from None
        server = Server(world, *live)
        observer = Observer(session, run_id, world, server)
        report = WatchReport(run_id, server.url, 0, 0, [], "")
        print(f"geomav watch: run {run_id} ({world.n} MAVs) on {server.url}; Ctrl-C to stop", file=sys.stderr, flush=True)
        stop_at = None if args.duration is None else time.monotonic() + args.duration
        stopped = "every MAV ended"
        alone_since = None  # since when the session has had no router
        try:
            while len(observer.ended) < world.n:
                if stop_at is not None and time.monotonic() >= stop_at:
                    stopped = f"--for {args.duration:g} s passed"
                    break
                alone_since = None if session.info.routers_zid() else alone_since or time.monotonic()
                if alone_since is not None and time.monotonic() - alone_since >= GONE_S:
                    stopped = f"the swarm's routers were gone for {GONE_S:g} s"
                    break
                time.sleep(0.1)
            code = 0
        except KeyboardInterrupt:
            stopped, code = "interrupted", EXIT_INTERRUPTED
        report = WatchReport(run_id, server.url, observer.samples, observer.bad, sorted(observer.ended), stopped)
    except _Failed as exc:
        report = WatchReport(args.run, None, 0, 0, [], "failed", str(exc))
    except KeyboardInterrupt:
        report, code = WatchReport(args.run, None, 0, 0, [], "interrupted"), EXIT_INTERRUPTED
    finally:
        if observer is not None:
            observer.close()
        if server is not None:
            server.close()
        if session is not None:
            close_session(session)
    if args.json:
        print(dumps(report))
    else:
        print(f"watched run {report.run or '-'}: {report.samples} samples shown, {report.bad} bad; "
              f"{len(report.ended)} MAVs ended; stopped: {report.failure or report.stopped}")
    return code


class _Failed(Exception):
    """The watch could not start (no router, no run); one line."""
