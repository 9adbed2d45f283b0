"""How a MAV knows the swarm's mesh is up before step 1: every member's liveliness token says it is
there, but a token's route is not yet a data route: what a MAV sends before the others'
subscriptions reach it is lost (in 5-MAV runs, a first greeting mostly was). So each MAV greets
once it sees every token; one that misses some greets again, naming them, and they greet again
(see messages.Hello). Routes come up one way at a time: a MAV the others all hear may itself hear
them 20 s later (seen on a loaded 2-core host: it then skipped the steps the others had flown
without it). So a MAV that has heard every member says when (heard_ns), and the mission starts
once every member has: a while after the last of them (time for the host to handle the greetings,
and for a missed one to be sent again), on one clock, for every MAV alike."""

from __future__ import annotations

import math

from geomav.bus import keys
from geomav.bus.bus import Arrival, Bus
from geomav.bus.messages import Hello, decode_hello, encode
from geomav.core.timing import SHARE_OF_DEADLINE
from geomav.mission import RunParams
from geomav.runtime.clock import Clock
from geomav.runtime.dilation import reception_s
from geomav.runtime.events import Timers

LEAST_AGAIN_S = 0.2


def again_s(n: int, params: RunParams) -> float:
    """How soon a MAV that misses members greets again, and a missed one answers at most: once the
    host has had time to handle every greeting, n (n - 1) of them at what a reception costs on one
    core of the reference host (the same figure on every host of a run), in mission seconds; no
    more than --dilation auto gives the busiest round, which has as many messages. Sooner, at
    n = 300, every MAV greeted again before the first greetings were handled, and again, and the
    start drowned."""
    handled_s = n * (n - 1) * reception_s(1, bool(params.routers)) / params.dilation
    return max(LEAST_AGAIN_S, min(SHARE_OF_DEADLINE * params.deadline, handled_s))


def start_after_s(n: int, params: RunParams) -> float:
    """How long after the last member heard every member the mission starts: time for the greetings to be
    handled, and for a missed one to be sent again and handled."""
    return 2 * again_s(n, params)


class Greeting:
    """me and params: this MAV and its run (n MAVs); bus: what it greets on; timers: when it greets again."""

    def __init__(self, me: int, n: int, params: RunParams, clock: Clock, bus: Bus, timers: Timers) -> None:
        self.me, self.n, self.params, self.clock, self.bus, self.timers = me, n, params, clock, bus, timers
        self.firsts: dict[int, int] = {}  # member -> when its first greeting went (ns): those heard
        self.heard: dict[int, int] = {}  # member -> when it had heard every member (ns), this MAV's own too
        self._greeted_at = -math.inf

    def missing(self) -> list[int]:
        """The members this MAV has not heard."""
        return sorted(set(range(self.n)) - self.firsts.keys() - {self.me})

    def unsettled(self) -> list[int]:
        """The members not known to have heard every member (this MAV among them, until it has)."""
        return sorted(set(range(self.n)) - self.heard.keys())

    def start_ns(self) -> int:
        """When the mission starts: start_after_s after the last member had heard every member."""
        last = max(self.heard.values(), default=self.clock.time_ns())
        return last + round(start_after_s(self.n, self.params) * 1e9)

    def greet(self, again: bool = False) -> None:
        """Greet; again: naming the members it misses, and those it heard but does not know to have
        heard every member."""
        me = self.me
        self._greeted_at = self.clock.monotonic()
        first = self.firsts.setdefault(me, self.clock.time_ns())
        missing = self.missing() if again else []
        ask = sorted(set(self.unsettled()) - set(missing) - {me}) if again else []
        self.bus.publish(keys.hello(self.params.run, me), encode(Hello(
            run=self.params.run, sender=me, first_ns=first, missing=missing, heard_ns=self.heard.get(me), ask=ask)))

    def settled(self) -> bool:
        """Whether every member, this MAV too, has heard every member: the mission can start."""
        return not self.unsettled()

    def until_heard(self) -> None:
        """Greet (if this MAV has not yet), and again every again_s while it misses a member or does
        not know that every member heard every member."""
        self._settle()
        if self.me not in self.firsts or self.unsettled():
            self.greet(again=self.me in self.firsts)
        if self.unsettled():
            self.timers.later(again_s(self.n, self.params), self.until_heard)

    def _settle(self) -> bool:
        """Whether this MAV has just heard its last member: then it knows when (heard_ns)."""
        if self.me in self.heard or self.missing() or self.me not in self.firsts:
            return False
        self.heard[self.me] = self.clock.time_ns()
        return True

    def greeted(self, arrival: Arrival) -> None:
        """A greeting: its sender is heard (and, with heard_ns, known to have heard every member); one
        that misses or asks for this MAV gets its greeting again (if it did not greet within
        again_s); so does every member at once, when this MAV has just heard its last. Another
        run's, or garbage, is let go."""
        hello = decode_hello(arrival.data)
        if hello is None or hello.run != self.params.run or not 0 <= hello.sender < self.n:
            return
        self.firsts.setdefault(hello.sender, hello.first_ns)
        if hello.heard_ns is not None:
            self.heard.setdefault(hello.sender, hello.heard_ns)
        asked = self.me in hello.missing or self.me in hello.ask
        if self._settle():
            self.greet(again=True)
        elif asked and self.clock.monotonic() - self._greeted_at >= again_s(self.n, self.params):
            self.greet()
