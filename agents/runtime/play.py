"""Republishing a recording on the bus, like `ros2 bag play`: the sent messages, in order, with
their recorded spacing scaled by a rate, optionally looped and filtered by kind or key; or serving
its view to Foxglove the same way."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from geomav.analysis.history import History
from geomav.bus.io.topology import session_config
from geomav.bus.io.zenoh_bus import close_session
from geomav.bus.messages import encode, kind_of
from geomav.errors import GeomavError, InputError
from geomav.output import Output
from geomav.present.live import told
from geomav.runtime.live import Player, Server


def stream(history: History, kinds: set[str] | None = None, key: str | None = None,
           steps: tuple[int, int | None] | None = None, start_offset_s: float = 0.0) -> list[tuple[int, str, bytes]]:
    """(send time ns, key, payload) of every recorded sent message that passes the filters (its
    kind, key and step; logged start_offset_s or more after the recording's first record), in
    order; InputError for a key that is no key expression, steps past the mission, or when no
    message passes."""
    try:
        pattern = None if key is None else zenoh.KeyExpr(key)
    except zenoh.ZError:
        raise InputError(f"--key {key!r} is not a Zenoh key expression") from None
    last = len(history.world.steps)
    if steps is not None and steps[0] > last:
        raise InputError(f"--steps {steps[0]}: past the mission, whose steps are 1 to {last}")
    lo, hi = steps or (1, None)
    start = min((c.first_ns for c in history.channels.values()), default=0) + round(start_offset_s * 1e9)
    out = []
    for t, s in sorted(history.sent, key=lambda x: x[0]):
        if kinds is not None and kind_of(s.message) not in kinds:
            continue
        if pattern is not None and not pattern.intersects(zenoh.KeyExpr(s.key)):
            continue
        if t < start or not lo <= s.message.step <= (hi or last):
            continue
        out.append((t, s.key, encode(s.message)))
    if not out:
        raise InputError("no recorded message passes the filters")
    return out


def wait_for_subscriber(session: zenoh.Session, key: str, timeout: float) -> bool:
    """Whether a subscriber matching key appeared within timeout seconds."""
    publisher = session.declare_publisher(key)
    try:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            # zenoh's stub says matching_status is a bool; at run time it is a MatchingStatus
            if publisher.matching_status.matching:  # type: ignore[attr-defined]
                return True
            time.sleep(0.02)
        return False
    finally:
        publisher.undeclare()


def republish(session: zenoh.Session, messages: list[tuple[int, str, bytes]], rate: float, loop: bool,
              stop: threading.Event, on_sent: Callable[[int], None] = lambda count: None) -> int:
    """Publish with the recorded spacing / rate; until stop is set, forever when loop. Returns the count."""
    count = 0
    if not messages:
        return 0
    while not stop.is_set():
        t0, start = messages[0][0], time.monotonic()
        for t, key, data in messages:
            due = start + (t - t0) / 1e9 / rate
            if stop.wait(max(0.0, due - time.monotonic())):
                return count
            session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
            count += 1
            on_sent(count)
        if not loop:
            break
    return count


class PlayReport(Output, frozen=True, tag="play"):
    """What `geomav play --json` prints: how many messages went out, and why it stopped early, if it did."""

    republished: int
    failure: str | None = None


class PlayFailed(GeomavError):
    """The republishing could not take place (no session, no subscriber); one line."""


def play(messages: list[tuple[int, str, bytes]], listen: list[str], connect: list[str], zenoh_config: str | None,
         rate: float, loop: bool, wait_subscriber_s: float, on_sent: Callable[[int], None] = lambda count: None) -> int:
    """Republish messages on a session of its own (closed, bounded, whatever happens); the count."""
    try:
        session = zenoh.open(session_config(listen, connect, zenoh_config))
    except zenoh.ZError as exc:
        raise PlayFailed(f"cannot open the Zenoh session: {str(exc).splitlines()[0]}") from None
    stop = threading.Event()
    try:
        if wait_subscriber_s > 0 and not wait_for_subscriber(session, messages[0][1], wait_subscriber_s):
            raise PlayFailed(f"no subscriber appeared within {wait_subscriber_s:g} s")
        return republish(session, messages, rate, loop, stop, on_sent)
    finally:
        stop.set()
        close_session(session)


def serve(history: History, live: tuple[str, int], rate: float, loop: bool, wait_subscriber_s: float,
          on_sent: Callable[[int], None] = lambda count: None,
          on_serving: Callable[[str], None] = lambda url: None) -> int:
    """Serve a recording's view over the Foxglove WebSocket protocol on live (host, port), as its
    agents told it, with the recorded spacing / rate (the client may seek, pause and change the
    speed); the samples shown. InputError for a recording with nothing to show."""
    samples = told(history)
    if not samples:
        raise InputError(f"{history.path} holds nothing a live view shows (no fixes, decisions or lifecycle)")
    player = Player(history.world, samples, rate, loop)
    server = Server(history.world, *live, time_range=(player.start_ns, player.end_ns), on_control=player.control)
    stop = threading.Event()
    try:
        player.attach(server)
        on_serving(server.url)
        if wait_subscriber_s > 0 and not server.wait_subscribed(wait_subscriber_s):
            raise PlayFailed(f"no Foxglove client subscribed within {wait_subscriber_s:g} s")
        return player.play(stop, on_sent)
    finally:
        stop.set()
        server.close()
