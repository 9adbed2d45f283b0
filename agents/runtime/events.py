"""An agent's timers: what it does later (a repeated copy, a pull attempt, a reply waiting out its
link's delay), run from the one loop that also reads the bus, so that nothing needs a thread or a
sleep of its own."""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable

from geomav.runtime.clock import Clock


class Timers:
    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self._heap: list[tuple[float, int, Callable[[], None]]] = []  # (due, order, action)
        self._order = itertools.count()

    def later(self, delay_s: float, action: Callable[[], None]) -> None:
        heapq.heappush(self._heap, (self.clock.monotonic() + delay_s, next(self._order), action))

    def run_due(self) -> None:
        while self._heap and self._heap[0][0] <= self.clock.monotonic():
            heapq.heappop(self._heap)[2]()

    def next_due(self) -> float:
        """When the next action is due (monotonic; inf: none)."""
        return self._heap[0][0] if self._heap else math.inf
