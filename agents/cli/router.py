"""geomav router: a Zenoh router for the hosts of a run flown across them to connect to."""

from __future__ import annotations

import argparse
import signal
import time

from geomav.cli.args import add_zenoh, positive
from geomav.errors import InputError

DEFAULT_PORT = 7447  # Zenoh's own


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router that the hosts of a split swarm connect to",
                       description="Run a Zenoh router session (multicast scouting off) until Ctrl-C or SIGTERM; "
                                   "each host's swarm --ids ... --connect ENDPOINT joins the others through it.")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default tcp/127.0.0.1:{DEFAULT_PORT}), "
                        f"e.g. tcp/0.0.0.0:{DEFAULT_PORT} for every interface")
    add_zenoh(p)
    p.add_argument("--for", dest="duration", type=positive, default=None, metavar="SECONDS",
                   help="stop after this many seconds (default: until stopped)")
    p.set_defaults(verb=run)


def _stop(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    import zenoh

    from geomav.bus.io.topology import endpoint, session_config, zenoh_reason
    from geomav.bus.io.zenoh_bus import close_session

    listen = args.listen or [endpoint(DEFAULT_PORT)]
    config = session_config(listen, args.connect, args.zenoh_config, wait_for_links=False, role="hub")
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise InputError(f"cannot open the router on {', '.join(listen)}: {zenoh_reason(exc)}") from None
    signal.signal(signal.SIGTERM, _stop)
    print(f"geomav router: listening on {', '.join(listen)}" +
          (f", connected to {', '.join(args.connect)}" if args.connect else "") + "; Ctrl-C to stop", flush=True)
    end = None if args.duration is None else time.monotonic() + args.duration
    try:
        while end is None or time.monotonic() < end:
            time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))
    except KeyboardInterrupt:
        pass
    finally:
        close_session(session)
    print("geomav router: stopped", flush=True)
    return 0
