"""Watching a running swarm from outside it (`geomav watch`): an observer session on its routers that
serves its agents' telemetry over the Foxglove WebSocket protocol until every MAV has ended, a
duration passes, the routers are gone, or Ctrl-C."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack

import msgspec
import zenoh

from geomav.bus.io import telemetry
from geomav.bus.io.zenoh_bus import close_session
from geomav.errors import GeomavError, InputError
from geomav.runtime.live import Observer, Server, WatchReport, observer_config, open_observer
from geomav.worldgen import World, WorldError
from geomav.worldgen.model import decode_world

GONE_S = 3.0  # how long the observer may be without a router before the swarm counts as gone


class WatchOptions(msgspec.Struct, frozen=True, kw_only=True):
    """What to watch and how long."""

    connect: Sequence[str]  # the routers' endpoints
    zenoh_config: str | None = None  # a Zenoh config file for the observer's session
    run: str | None = None  # the run to watch (None: the one run that answers)
    wait: float = 10.0  # seconds to wait for a router and a run to answer
    duration: float | None = None  # stop after this many seconds (None: when every MAV has ended)
    live: tuple[str, int]  # (host, port) to serve on


class _Failed(GeomavError):
    """The watch could not start (no router, no run); one line."""


def _find(session: zenoh.Session, options: WatchOptions, end: float) -> tuple[str, World]:
    """The run that answers (the one asked for) and its world; InputError if several do."""
    found: dict[str, bytes] = {}
    while not found and time.monotonic() < end:
        found = telemetry.worlds(session, options.run, max(0.5, min(2.0, end - time.monotonic())))
    if not found:
        raise _Failed(f"no agent told a run{f' {options.run}' if options.run else ''} in {options.wait:g} s "
                      "(is the swarm flown with --telemetry or --live?)")
    if len(found) > 1:
        raise InputError(f"several runs answer ({', '.join(sorted(found))}): choose one with --run")
    (run_id, world_json), = found.items()
    try:
        return run_id, decode_world(world_json)
    except WorldError as exc:
        raise _Failed(f"run {run_id} served a bad world: {exc}") from None


def _follow(session: zenoh.Session, observer: Observer, n: int, duration: float | None) -> str:
    """Serve until every MAV has ended, the duration passes or the routers are gone for GONE_S; why it stopped."""
    stop_at = None if duration is None else time.monotonic() + duration
    alone_since = None  # since when the session has had no router
    while len(observer.ended) < n:
        if stop_at is not None and time.monotonic() >= stop_at:
            return f"--for {duration:g} s passed"
        alone_since = None if session.info.routers_zid() else alone_since or time.monotonic()
        if alone_since is not None and time.monotonic() - alone_since >= GONE_S:
            return f"the swarm's routers were gone for {GONE_S:g} s"
        time.sleep(0.1)
    return "every MAV ended"


def watch(options: WatchOptions, on_serving: Callable[[str, int, str], None] = lambda run, n, url: None) -> WatchReport:
    """Watch a run until it ends (see the module); what was shown and why it stopped. The report says
    "failed" (and why) if no router or no run answered, "interrupted" on Ctrl-C (KeyboardInterrupt);
    on_serving(run, its MAVs, url) once it serves. InputError for a bad endpoint or config, several
    runs answering, or a port taken."""
    config = observer_config(list(options.connect), options.zenoh_config)
    try:
        with ExitStack() as stack:  # closes the observer, the server, then the session
            end = time.monotonic() + options.wait  # for a router, then a run, to answer
            session, error = open_observer(config, threading.Event(), end)
            if session is None:
                where = ", ".join(options.connect)
                raise _Failed(f"no Zenoh router answered at {where} in {options.wait:g} s: {error}")
            stack.callback(close_session, session)
            run_id, world = _find(session, options, end)
            server = Server(world, *options.live)
            stack.callback(server.close)
            observer = Observer(session, run_id, world, server)
            stack.callback(observer.close)
            on_serving(run_id, world.n, server.url)
            try:
                stopped = _follow(session, observer, world.n, options.duration)
            except KeyboardInterrupt:
                stopped = "interrupted"
            return WatchReport(run_id, server.url, observer.samples, observer.bad, sorted(observer.ended), stopped)
    except _Failed as exc:
        return WatchReport(options.run, None, 0, 0, [], "failed", str(exc))
    except KeyboardInterrupt:
        return WatchReport(options.run, None, 0, 0, [], "interrupted")
