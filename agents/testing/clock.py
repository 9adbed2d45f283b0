"""A clock that moves only when told: an agent's waits on a MemoryBus move it to the next thing due."""

from __future__ import annotations

EPOCH_NS = 1_800_000_000 * 10**9  # the wall clock at monotonic 0, in ns


class ManualClock:
    def __init__(self, start_s: float = 1000.0) -> None:
        self.now = start_s

    def monotonic(self) -> float:
        return self.now

    def time_ns(self) -> int:
        return EPOCH_NS + round(self.now * 1e9)

    def sleep(self, seconds: float) -> None:
        self.advance(seconds)

    @staticmethod
    def wall_s(seconds: float) -> float:
        return seconds

    def advance(self, seconds: float) -> None:
        self.now += max(0.0, seconds)
