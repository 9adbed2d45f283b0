"""Serving a run's view over the Foxglove WebSocket protocol: live, from its agents' telemetry on
the bus (the spawner's observer, or `geomav watch`), or from a recording at any rate, with seeking.

The server latches: a client that subscribes to a topic gets its last message at once, so one that
connects late sees the world and every MAV where it is. Nothing the server or a client does reaches
the agents: an observer only subscribes (and `geomav watch` asks for the world).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import foxglove
import msgspec
import zenoh
from foxglove.websocket import (
    Capability,
    ChannelView,
    Client,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
)

from geomav.bus.io import telemetry
from geomav.bus.io.security import Secret, secured, tls_settings
from geomav.bus.io.topology import zenoh_reason
from geomav.bus.io.zenoh_bus import close_session
from geomav.bus.records import Lifecycle
from geomav.errors import InputError
from geomav.output import Output
from geomav.present.live import Told, View, channels
from geomav.worldgen import World

_encode = msgspec.json.Encoder().encode
SETTLE_S = 0.5  # a client's subscriptions are all in once it has made none for this long
LINGER_S = 0.5  # what a server that stops gives its clients to receive what it sent last
ENDED = ("finished", "interrupted", "failed")  # the lifecycle events an agent ends with


class Server:
    """A Foxglove WebSocket server with a channel for each topic of a run's view (JSON, with its JSON
    Schema). InputError if it cannot listen where asked."""

    def __init__(self, world: World, host: str, port: int, time_range: tuple[int, int] | None = None,
                 on_control: Callable[[PlaybackControlRequest], PlaybackState | None] | None = None) -> None:
        self.context = foxglove.Context()
        self._lock = threading.Lock()
        self._last: dict[str, tuple[bytes, int]] = {}  # topic -> its last message and time, for late subscribers
        self.channels = {topic: foxglove.Channel(topic,
                                                 schema=foxglove.Schema(name=name, encoding="jsonschema", data=data),
                                                 message_encoding="json", context=self.context)
                         for topic, (name, data) in channels(world).items()}
        by_id = {channel.id(): topic for topic, channel in self.channels.items()}
        self.host = host
        self._subscribed_at: float | None = None  # when a client last subscribed to something (set by the SDK's thread)
        server = self

        class Listener(ServerListener):
            def on_subscribe(self, client: Client, channel: ChannelView) -> None:
                threading.Thread(target=server._latched, args=(by_id.get(channel.id),), daemon=True).start()

            def on_playback_control_request(self, request: PlaybackControlRequest) -> PlaybackState | None:
                return None if on_control is None else on_control(request)

        try:
            self.ws = foxglove.start_server(name="geomav", host=host, port=port, context=self.context,
                                            capabilities=[Capability.Time], server_listener=Listener(),
                                            playback_time_range=time_range)
        except Exception as exc:  # the SDK raises its own error types
            raise InputError(f"cannot serve Foxglove on {host}:{port}: {str(exc).splitlines()[0]}") from None

    def wait_subscribed(self, timeout: float) -> bool:
        """Whether a client subscribed within timeout, then (bounded) went SETTLE_S without subscribing to
        more: the app subscribes channel by channel, as they are advertised one by one."""
        end = time.monotonic() + timeout
        while self._subscribed_at is None or time.monotonic() - self._subscribed_at < SETTLE_S:
            if time.monotonic() >= end:
                return self._subscribed_at is not None
            time.sleep(0.05)
        return True

    @property
    def port(self) -> int:
        return self.ws.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _latched(self, topic: str | None) -> None:
        self._subscribed_at = time.monotonic()
        time.sleep(0.05)  # the subscription is in place once the callback has returned
        with self._lock:
            if topic in self._last:
                data, t = self._last[topic]
                self.channels[topic].log(data, log_time=t)

    def show(self, items: list[tuple[str, msgspec.Struct]], time_ns: int) -> None:
        with self._lock:
            for topic, message in items:
                data = _encode(message)
                self._last[topic] = (data, time_ns)
                self.channels[topic].log(data, log_time=time_ns)

    def forget(self) -> None:
        """Latch nothing from before (a seek)."""
        with self._lock:
            self._last.clear()

    def close(self) -> None:
        """Stop, once the clients have had LINGER_S to get what is queued for them (stopped at once,
        the last messages of a playback were lost)."""
        if self._subscribed_at is not None:
            time.sleep(LINGER_S)
        self.ws.stop()


class Observer:
    """Shows a run's telemetry, as it comes on a session, through a server."""

    def __init__(self, session: zenoh.Session, run: str, world: World, server: Server) -> None:
        self.view, self.server = View(world), server
        self.samples = self.bad = 0
        self.ended: set[int] = set()  # agents that told they ended: finished, interrupted or failed
        self._lock = threading.Lock()
        server.show(self.view.start(), time.time_ns())
        self._sub = session.declare_subscriber(telemetry.key(run), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        attachment = None if sample.attachment is None else sample.attachment.to_bytes()
        try:
            agent, kind, record, t = telemetry.decode(str(sample.key_expr), sample.payload.to_bytes(), attachment)
            if agent >= self.view.world.n:
                raise telemetry.BadSample(f"no MAV {agent} in this run")
        except telemetry.BadSample:
            with self._lock:
                self.bad += 1
            return
        with self._lock:
            self.samples += 1
            if isinstance(record, Lifecycle) and record.event in ENDED:
                self.ended.add(agent)
            items = self.view.feed(agent, kind, record)
        self.server.show(items, t)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except zenoh.ZError:  # its session is closing
            pass


def observer_config(connect: list[str], config_file: str | None = None, login: Secret | None = None,
                    ca: bytes | None = None) -> zenoh.Config:
    """A client session on the given routers (the first that answers; the next if it goes), multicast
    scouting off; a user's config file is taken as it is, the endpoints added. login: the observer's
    key and certificate in a secure run, and ca the run's CA certificate."""
    try:
        config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config.from_json5(msgspec.json.encode({
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}).decode())
        config.insert_json5("mode", '"client"')  # a user's file too: an observer serves no one
        config.insert_json5("connect/endpoints", msgspec.json.encode(connect).decode())
        if login is not None and ca is not None:
            secured(config, {"transport/link/tls": tls_settings(login.key, login.certificate, ca)})
    except Exception as exc:  # zenoh raises its own error types for files and endpoints
        raise InputError(f"bad Zenoh endpoint or config: {zenoh_reason(exc)}") from None
    return config


def open_observer(config: zenoh.Config, stop: threading.Event,
                  until: float | None = None) -> tuple[zenoh.Session | None, str | None]:
    """A session on config, tried every 0.1 s until it opens (a swarm's processes may be starting),
    stop is set or the monotonic clock passes until: (the session or None, the last error)."""
    error = None
    while not stop.is_set() and (until is None or time.monotonic() < until):
        try:
            return zenoh.open(config), None
        except zenoh.ZError as exc:
            error = zenoh_reason(exc)
            stop.wait(0.1)
    return None, error


class Watching:
    """A run's observer on config, opened in the background as soon as a router answers, closed
    with what it served."""

    def __init__(self, run: str, world: World, config: zenoh.Config, server: Server) -> None:
        self.run, self.world, self.server = run, world, server
        self.session: zenoh.Session | None = None
        self.observer: Observer | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._opener = threading.Thread(target=self._open, args=(config,), daemon=True)
        self._opener.start()

    def _open(self, config: zenoh.Config) -> None:
        session, self.error = open_observer(config, self._stop)
        with self._lock:
            if session is not None and self._stop.is_set():  # it opened as the watch was closed
                close_session(session)
            elif session is not None:
                self.session, self.observer = session, Observer(session, self.run, self.world, self.server)

    def connected(self, timeout: float) -> bool:
        self._opener.join(timeout)
        return self.observer is not None

    def close(self) -> tuple[int, int]:
        """Stop observing and serving; (samples shown, bad samples)."""
        self._stop.set()
        self._opener.join(5.0)
        with self._lock:
            session, observer = self.session, self.observer
        served = (0, 0) if observer is None else (observer.samples, observer.bad)
        if observer is not None:
            observer.close()
        if session is not None:
            close_session(session)
        self.server.close()
        return served


class WatchReport(Output, frozen=True, tag="watch"):
    """What `geomav watch --json` prints: the run watched, the telemetry samples shown and the bad
    ones (not telemetry) left out, the agents that told they ended, and why the watch stopped."""

    run: str | None
    url: str | None
    samples: int
    bad: int
    ended: list[int]
    stopped: str
    failure: str | None = None


class Player:
    """Plays a recording's samples through a server at a rate, looping if asked, and follows the
    client's play, pause, speed and seek (Foxglove's playback control)."""

    def __init__(self, world: World, samples: list[Told], rate: float, loop: bool) -> None:
        self.world, self.samples, self.loop = world, samples, loop
        self.start_ns, self.end_ns = samples[0][0], samples[-1][0]
        self.speed, self.playing = rate, True
        self.index = 0
        self.view = View(world)
        self.shown = 0
        self._lock = threading.Condition()
        self._anchor = (time.monotonic(), self.start_ns)  # (wall, recorded time) the clock runs from
        self.server: Server | None = None

    def now_ns(self) -> int:
        wall, at = self._anchor
        return at + int((time.monotonic() - wall) * 1e9 * self.speed) if self.playing else at

    def _state(self, status: PlaybackStatus | None = None, did_seek: bool = False,
               request_id: str | None = None) -> PlaybackState:
        status = status or (PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused)
        return PlaybackState(status, min(self.now_ns(), self.end_ns), self.speed, did_seek, request_id)

    def control(self, request: PlaybackControlRequest) -> PlaybackState:
        with self._lock:
            at = self.now_ns()
            self.playing = request.playback_command == PlaybackCommand.Play
            self.speed = request.playback_speed if request.playback_speed > 0 else self.speed
            seek = request.seek_time
            if seek is not None:
                self._seek(min(max(seek, self.start_ns), self.end_ns))
            else:
                self._anchor = (time.monotonic(), at)
            self._lock.notify_all()
            return self._state(did_seek=seek is not None, request_id=request.request_id)

    def _seek(self, to_ns: int) -> None:
        """Replay the samples before to_ns into a fresh view, unseen, and show where things stand."""
        self.view, self.index = View(self.world), 0
        while self.index < len(self.samples) and self.samples[self.index][0] < to_ns:
            _, agent, kind, record = self.samples[self.index]
            self.view.feed(agent, kind, record)
            self.index += 1
        self._anchor = (time.monotonic(), to_ns)
        if self.server is not None:
            self.server.forget()
            self.server.show(self.view.now(), to_ns)

    def attach(self, server: Server) -> None:
        """Serve through server, from the start: the world, at once."""
        with self._lock:
            self.server = server
            self._seek(self.start_ns)

    def play(self, stop: threading.Event, on_shown: Callable[[int], None] = lambda count: None) -> int:
        """Until the end (forever when looping) or stop; the samples shown (on_shown told each count).
        What the client asked while playback waited for it (a pause, a speed, a seek) holds."""
        server = self.server
        assert server is not None, "attach a server first"
        with self._lock:
            self._anchor = (time.monotonic(), self._anchor[1])  # the wait for a client did not count
        while not stop.is_set():
            with self._lock:
                if self.index >= len(self.samples):
                    if not self.loop:
                        server.ws.broadcast_playback_state(self._state(PlaybackStatus.Ended))
                        return self.shown
                    self._seek(self.start_ns)
                    server.ws.broadcast_playback_state(self._state(did_seek=True))
                t, agent, kind, record = self.samples[self.index]
                wait = (t - self.now_ns()) / 1e9 / self.speed if self.playing else 0.1
                if wait > 0:
                    self._lock.wait(min(wait, 0.1))
                    continue
                server.show(self.view.feed(agent, kind, record), t)
                server.ws.broadcast_time(t)
                self.index += 1
                self.shown += 1
            on_shown(self.shown)
        return self.shown
