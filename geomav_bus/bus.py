"""What an agent needs of its bus, and the events a bus hands it.

The agent depends on the `Bus` protocol, not on Zenoh: `ZenohBus` carries a real swarm, and the
test support's `MemoryBus` (geomav.testing) lets a test build an agent and drive it with no Zenoh
and no process. A bus turns what arrives into events on one stream, which the agent's loop reads
with a deadline, so every wait is bounded.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol


class Arrival:
    """Bytes that arrived on key at time_ns, with their attachment (streamed: through Zenoh's
    advanced subscriber, see ZenohBus)."""

    __slots__ = ("key", "data", "attachment", "time_ns", "streamed")

    def __init__(self, key: str, data: bytes, attachment: bytes | None, time_ns: int, streamed: bool = False) -> None:
        self.key, self.data, self.attachment, self.time_ns, self.streamed = key, data, attachment, time_ns, streamed


class Query(Protocol):
    """A requester's open query, as the agent answers it."""

    def reply(self, key: str, data: bytes, attachment: bytes | None) -> bool:
        """Send one reply; False if the query is over for its requester (nothing more reaches it)."""

    def drop(self) -> None:
        """End the query: its requester is told it is complete."""


class Asked:
    """A pull's query that reached this agent's queryable at time_ns, with its attachment: reply to
    it, then drop it."""

    __slots__ = ("query", "key", "data", "time_ns", "attachment")

    def __init__(self, query: Query, key: str, data: bytes, time_ns: int, attachment: bytes | None = None) -> None:
        self.query, self.key, self.data, self.time_ns, self.attachment = query, key, data, time_ns, attachment


class Replied:
    """A reply to this agent's pull `tag`: bytes from key (the holder's), with its attachment, at time_ns."""

    __slots__ = ("tag", "key", "data", "attachment", "time_ns")

    def __init__(self, tag: object, key: str, data: bytes, attachment: bytes | None, time_ns: int) -> None:
        self.tag, self.key, self.data, self.attachment, self.time_ns = tag, key, data, attachment, time_ns


class Miss:
    """Samples Zenoh's recovery reports lost for good."""

    __slots__ = ("source", "count", "time_ns")

    def __init__(self, source: str, count: int, time_ns: int) -> None:
        self.source, self.count, self.time_ns = source, count, time_ns


def majority_step(latest: Iterable[int]) -> int:
    """The step more than half of the other members have reached, from each one's latest (0: none
    known): one member, or a minority, cannot make the others think the swarm is ahead."""
    steps = sorted(latest, reverse=True)
    return steps[len(steps) // 2] if steps else 0


MEMBERSHIP = "membership"  # a membership the agent asked for, or the done set, changed
STOP = "stop"  # the agent's process was told to stop: its flight ends
Event = Arrival | Asked | Replied | Miss | str


class Bus(Protocol):
    """One agent's view of the swarm: what it publishes and asks, what arrives, who is present
    (a liveliness token per member and step) and who is done."""

    @property
    def agent(self) -> int: ...

    @property
    def step(self) -> int:
        """The last step the agent said it reached."""

    @property
    def telling(self) -> bool:
        """Whether the agent tells telemetry on this bus."""

    def tell(self, kind: str, payload: bytes, attachment: bytes) -> bool:
        """Whether a telemetry sample went out."""

    def next_event(self, timeout: float) -> Event | None:
        """The next event, waiting at most timeout seconds (None: none came)."""

    def queued(self) -> list[Event]:
        """The events still waiting, taken off the stream."""

    def stop(self) -> None:
        """Put STOP on the stream, from another thread: the agent's wait ends its flight."""

    def publish(self, key: str, data: bytes, attachment: bytes | None = None) -> None: ...

    def ask(self, key: str, payload: bytes, timeout_s: float, tag: object, attachment: bytes | None = None) -> None:
        """Query every holder on key but this agent (attachment beside the payload); each reply
        becomes a Replied event with tag."""

    def seen_live(self, data: bytes) -> bool:
        """Whether streamed bytes arrived live, not through Zenoh's recovery."""

    def at_step(self, step: int) -> None:
        """Say the agent reached step."""

    def present(self, since: int = 0) -> frozenset[int]:
        """The members whose latest step is since or later, this agent included."""

    def swarm_step(self) -> int:
        """The step more than half of the other members have reached (0: none known)."""

    @property
    def alive(self) -> frozenset[int]: ...

    @property
    def done(self) -> frozenset[int]: ...

    def declare_done(self) -> None: ...

    def shut(self) -> None:
        """Close the bus from another thread (the watchdog, as the process wakes from a freeze)."""

    def close(self, timeout: float = 3.0) -> bool:
        """Close the bus within timeout; whether it closed in time."""
