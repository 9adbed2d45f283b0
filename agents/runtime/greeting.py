"""How a MAV knows the swarm's mesh is up before step 1: every member's liveliness token says it is
there, but a token's route is not yet a data route, and what a MAV sends before the others'
subscriptions reach it is lost (at n = 90, 43 rounds of step 1 ended at their deadline for it).
So each MAV greets once it sees every token, and starts once it has heard every member greet; one
that misses some greets again, naming them, and they greet again (see messages.Hello)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from geomav.bus import keys
from geomav.bus.bus import Arrival
from geomav.bus.messages import Hello, decode_hello, encode

if TYPE_CHECKING:
    from geomav.runtime.mav import Mav

AGAIN_S = 1.0  # how soon a MAV that misses members greets again, and a missed one answers at most


class Greeting:
    def __init__(self, mav: Mav) -> None:
        self.mav = mav
        self.heard: set[int] = set()
        self._greeted_at = -math.inf

    def missing(self) -> list[int]:
        mav = self.mav
        return sorted(set(range(mav.world.n)) - self.heard - {mav.me})

    def greet(self, missing: list[int] | None = None) -> None:
        mav = self.mav
        self._greeted_at = mav.clock.monotonic()
        mav.bus.publish(keys.hello(mav.params.run, mav.me), encode(Hello(run=mav.params.run, sender=mav.me,
                                                                         missing=missing or [])))

    def until_heard(self) -> None:
        """Greet, and again every AGAIN_S while some member is not heard."""
        if self.missing():
            self.greet(self.missing() if self._greeted_at > -math.inf else None)
            self.mav.timers.later(AGAIN_S, self.until_heard)

    def greeted(self, arrival: Arrival) -> None:
        """A greeting: its sender is heard; one that misses this MAV gets its greeting again (if it
        did not greet within AGAIN_S). Another run's, or garbage, is let go."""
        mav = self.mav
        hello = decode_hello(arrival.data)
        if hello is None or hello.run != mav.params.run or not 0 <= hello.sender < mav.world.n:
            return
        self.heard.add(hello.sender)
        if mav.me in hello.missing and mav.clock.monotonic() - self._greeted_at >= AGAIN_S:
            self.greet()
