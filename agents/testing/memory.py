"""An in-memory swarm for tests: buses (bus.Bus) on one Network that hear each other as Zenoh
peers would (every subscriber on geomav/**, queryables by key expression, liveliness tokens per
member and step), in logical time on a ManualClock.

Whatever the test scripts happens at a time it names (`at`); a bus that waits with nothing queued
moves the clock on to the next thing due, or to the end of its wait. Everything a bus publishes
or asks is kept (published, questions), so the test can see it and answer.
"""

from __future__ import annotations

import functools
import heapq
import itertools
from collections import deque
from collections.abc import Callable

from geomav.bus import keys
from geomav.bus.bus import MEMBERSHIP, STOP, Arrival, Asked, Event, Replied, majority_step
from geomav.testing.clock import ManualClock


def intersects(a: str, b: str) -> bool:
    """Whether two key expressions (chunks, * one chunk, ** any number) share a key."""
    def meet(x: list[str], y: list[str]) -> bool:
        if x and x[0] == "**":
            return meet(x[1:], y) or (bool(y) and meet(x, y[1:]))
        if y and y[0] == "**":
            return meet(x, y[1:]) or (bool(x) and meet(x[1:], y))
        if not x or not y:
            return not x and not y
        return (x[0] == y[0] or "*" in (x[0], y[0])) and meet(x[1:], y[1:])

    return meet(a.split("/"), b.split("/"))


class MemoryQuery:
    """A query as the bus that answers it sees it: its replies are kept, in order."""

    def __init__(self, on_reply: Callable[[str, bytes, bytes | None], None] | None = None) -> None:
        self.replies: list[tuple[str, bytes, bytes | None]] = []
        self.dropped = False
        self._on_reply = on_reply

    def reply(self, key: str, data: bytes, attachment: bytes | None) -> bool:
        if self.dropped:
            return False
        self.replies.append((key, data, attachment))
        if self._on_reply is not None:
            self._on_reply(key, data, attachment)
        return True

    def drop(self) -> None:
        self.dropped = True


class Question:
    """A pull a bus asked: its key, payload and tag, for the test to answer (see Network.answer)."""

    def __init__(self, bus: MemoryBus, key: str, payload: bytes, tag: object) -> None:
        self.bus, self.key, self.payload, self.tag = bus, key, payload, tag


class Network:
    def __init__(self, clock: ManualClock, run: str = "unit") -> None:
        self.clock, self.run = clock, run
        self.buses: dict[int, MemoryBus] = {}
        self.steps: dict[int, int] = {}  # member -> its latest token's step
        self.finished: set[int] = set()
        self.published: list[tuple[int, str, bytes, bytes | None]] = []  # (agent, key, data, attachment)
        self.questions: list[Question] = []
        self.told: list[tuple[int, str, bytes]] = []  # telemetry: (agent, kind, payload)
        self._due: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def bus(self, agent: int, telling: bool = False) -> MemoryBus:
        """A new bus for agent (its earlier one, if any, is gone): present from the start."""
        self.buses[agent] = bus = MemoryBus(self, agent, telling)
        self._token(agent, 0)
        return bus

    # -- what the test scripts -------------------------------------------------------------------
    def at(self, when: float | None, action: Callable[[], None]) -> None:
        """Do action at monotonic time when (None: now)."""
        if when is None or when <= self.clock.monotonic():
            action()
        else:
            heapq.heappush(self._due, (when, next(self._order), action))

    def join(self, *agents: int, step: int = 0, at: float | None = None) -> None:
        """The agents' tokens, at step: they are present (at: from then on)."""
        for u in agents:
            self.at(at, functools.partial(self._token, u, step))

    def leave(self, *agents: int, at: float | None = None) -> None:
        for u in agents:
            self.at(at, functools.partial(self._token, u, None))

    def finish(self, *agents: int) -> None:
        self.finished.update(agents)
        self._wake()

    def put(self, key: str, data: bytes, attachment: bytes | None = None, at: float | None = None,
            sender: int | None = None) -> None:
        """Publish on key (at: then), to every bus but the sender's."""
        def deliver() -> None:
            for u, bus in self.buses.items():
                if u != sender and not bus.closed:
                    bus.enqueue(Arrival(key, data, attachment, self.clock.time_ns()))
        self.at(at, deliver)

    def query(self, key: str, payload: bytes, at: float | None = None, attachment: bytes | None = None) -> MemoryQuery:
        """Ask every bus whose queryable is on key; the query keeps what they reply."""
        query = MemoryQuery()
        self.at(at, lambda: self._ask(key, payload, query, asker=None, attachment=attachment))
        return query

    def answer(self, question: Question, holder: int, data: bytes, attachment: bytes | None = None,
               at: float | None = None) -> None:
        """A reply from holder to a bus's question, with holder's reply key."""
        reply_key = question.key.replace("/held/*/", f"/held/{holder}/", 1)
        self.at(at, lambda: question.bus.enqueue(Replied(question.tag, reply_key, data, attachment,
                                                         self.clock.time_ns())))

    def stop(self, agent: int, at: float | None = None) -> None:
        self.at(at, lambda: self.buses[agent].enqueue(STOP))

    # -- what the buses do -----------------------------------------------------------------------
    def run_due(self) -> None:
        while self._due and self._due[0][0] <= self.clock.monotonic():
            heapq.heappop(self._due)[2]()

    def idle(self, timeout: float) -> None:
        """Time passes: to the next thing due, or by timeout."""
        until = self.clock.monotonic() + timeout
        if self._due:
            until = min(until, self._due[0][0])
        self.clock.advance(until - self.clock.monotonic())
        self.run_due()

    def _token(self, agent: int, step: int | None) -> None:
        if step is None:
            self.steps.pop(agent, None)
        else:
            self.steps[agent] = step
        self._wake()

    def _wake(self) -> None:
        for bus in self.buses.values():
            bus.enqueue(MEMBERSHIP)

    def _ask(self, key: str, payload: bytes, query: MemoryQuery, asker: int | None,
             attachment: bytes | None = None) -> None:
        for u, bus in self.buses.items():
            if u != asker and not bus.closed and intersects(key, keys.held(self.run, u)):
                bus.enqueue(Asked(query, key, payload, self.clock.time_ns(), attachment))


class MemoryBus:
    """One agent's bus on a Network (see bus.Bus)."""

    def __init__(self, network: Network, agent: int, telling: bool = False) -> None:
        self.network, self.agent, self._telling = network, agent, telling
        self.step = 0
        self.closed = False
        self._events: deque[Event] = deque()

    def enqueue(self, event: Event) -> None:
        if not self.closed:
            self._events.append(event)

    @property
    def telling(self) -> bool:
        return self._telling

    def tell(self, kind: str, payload: bytes, attachment: bytes) -> bool:
        if self._telling:
            self.network.told.append((self.agent, kind, payload))
        return self._telling

    def next_event(self, timeout: float) -> Event | None:
        self.network.run_due()
        if not self._events:
            self.network.idle(timeout)
        return self._events.popleft() if self._events else None

    def queued(self) -> list[Event]:
        events, self._events = list(self._events), deque()
        return events

    def stop(self) -> None:
        self.enqueue(STOP)

    def publish(self, key: str, data: bytes, attachment: bytes | None = None) -> None:
        self.network.published.append((self.agent, key, data, attachment))
        self.network.put(key, data, attachment, sender=self.agent)

    def ask(self, key: str, payload: bytes, timeout_s: float, tag: object, attachment: bytes | None = None) -> None:
        network = self.network
        question = Question(self, key, payload, tag)
        network.questions.append(question)
        query = MemoryQuery(lambda k, d, a: self.enqueue(Replied(tag, k, d, a, network.clock.time_ns())))
        network._ask(key, payload, query, asker=self.agent, attachment=attachment)

    def seen_live(self, data: bytes) -> bool:
        return True  # nothing here comes through Zenoh's recovery

    def at_step(self, step: int) -> None:
        self.step = step
        self.network._token(self.agent, step)

    def present(self, since: int = 0) -> frozenset[int]:
        return frozenset({u for u, step in self.network.steps.items() if step >= since} | {self.agent})

    def swarm_step(self) -> int:
        return majority_step(s for u, s in self.network.steps.items() if u != self.agent)

    @property
    def alive(self) -> frozenset[int]:
        return self.present()

    @property
    def done(self) -> frozenset[int]:
        return frozenset(self.network.finished)

    def declare_done(self) -> None:
        self.network.finish(self.agent)

    def shut(self) -> None:
        self.closed = True

    def close(self, timeout: float = 3.0) -> bool:
        self.closed = True
        return True
