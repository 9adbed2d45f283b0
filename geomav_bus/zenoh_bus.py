"""One agent's live Zenoh bus: publish, receive into a queue, track who is present and who is done.

Callbacks run on Zenoh's threads; they only enqueue, so the agent's loop reads one event stream and
every wait on it has a deadline.
"""

from __future__ import annotations

import queue
import threading
import time

import zenoh

from geomav.bus import keys


class Arrival:
    """Bytes that arrived on key at time_ns."""

    __slots__ = ("key", "data", "time_ns")

    def __init__(self, key: str, data: bytes, time_ns: int) -> None:
        self.key, self.data, self.time_ns = key, data, time_ns


MEMBERSHIP = "membership"  # the event enqueued when the alive or done set changes


class ZenohBus:
    def __init__(self, config: zenoh.Config, run: str, agent: int) -> None:
        self.run, self.agent = run, agent
        self.events: queue.Queue[Arrival | str] = queue.Queue()
        self._lock = threading.Lock()
        self._alive: set[int] = set()
        self._done: set[int] = set()
        self.session = zenoh.open(config)
        self._subscriber = self.session.declare_subscriber(keys.ALL, self._on_sample, allowed_origin=zenoh.Locality.REMOTE)
        live = self.session.liveliness()
        self._alive_sub = live.declare_subscriber(keys.alive(run), self._tracker(self._alive), history=True)
        self._done_sub = live.declare_subscriber(keys.done(run), self._tracker(self._done), history=True)
        self._tokens = [live.declare_token(keys.alive(run, agent))]

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.events.put(Arrival(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def _tracker(self, members: set[int]):
        def on_token(sample: zenoh.Sample) -> None:
            try:
                sender = keys.sender_of(str(sample.key_expr))
            except ValueError:
                return
            with self._lock:
                if sample.kind == zenoh.SampleKind.PUT:
                    members.add(sender)
                else:
                    members.discard(sender)
            self.events.put(MEMBERSHIP)
        return on_token

    @property
    def alive(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._alive | {self.agent})

    @property
    def done(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._done)

    def publish(self, key: str, data: bytes) -> None:
        self.session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def declare_done(self) -> None:
        self._tokens.append(self.session.liveliness().declare_token(keys.done(self.run, self.agent)))
        with self._lock:
            self._done.add(self.agent)

    def close(self, timeout: float = 3.0) -> bool:
        return close_session(self.session, timeout)


def close_session(session: zenoh.Session, timeout: float = 3.0) -> bool:
    """Close a session in the background and wait at most timeout: close() can stall under load."""
    def close() -> None:
        try:
            session.close()
        except Exception:  # a session torn down under load may already be closing
            pass
    worker = threading.Thread(target=close, daemon=True)
    worker.start()
    worker.join(timeout)
    return not worker.is_alive()
