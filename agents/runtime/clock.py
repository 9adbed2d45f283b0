"""The clocks an agent reads: a protocol, so that a test can drive an agent's rounds and deadlines
in logical time (geomav.testing.ManualClock) instead of waiting them out, and a run can go slower
than the wall clock (--dilation) so that its host keeps up with its model."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def monotonic(self) -> float:
        """Seconds on the clock deadlines are measured on (the mission's)."""

    def time_ns(self) -> int:
        """The mission's wall clock, in ns: what records are stamped with."""

    def sleep(self, seconds: float) -> None: ...

    def wall_s(self, seconds: float) -> float:
        """How many of the host's seconds `seconds` on this clock take: what a wait on the bus is given."""


class SystemClock:
    """The host's clocks."""

    monotonic = staticmethod(time.monotonic)
    time_ns = staticmethod(time.time_ns)
    sleep = staticmethod(time.sleep)

    @staticmethod
    def wall_s(seconds: float) -> float:
        return seconds


SYSTEM = SystemClock()


class DilatedClock:
    """The host's clocks run `factor` times slower (time dilation): a mission second takes factor
    of the host's. The wall clock reads epoch_ns, then goes on slower, so that every process of a
    run (given the same epoch) stamps its records on one clock of modelled time."""

    def __init__(self, factor: float, epoch_ns: int) -> None:
        self.factor, self.epoch_ns = factor, epoch_ns
        self._origin = time.monotonic()

    def monotonic(self) -> float:
        return self._origin + (time.monotonic() - self._origin) / self.factor

    def time_ns(self) -> int:
        return self.epoch_ns + round((time.time_ns() - self.epoch_ns) / self.factor)

    def sleep(self, seconds: float) -> None:
        time.sleep(seconds * self.factor)

    def wall_s(self, seconds: float) -> float:
        return seconds * self.factor


SPLIT_EPOCH_NS = 1_767_225_600 * 10**9  # 2026-01-01T00:00Z: the epoch of a run split across hosts, the same on each
# without their agreeing on one (a whole run's is when its spawner starts; a split run's modelled wall
# clock reads the earlier the more it is dilated)


def clock_of(dilation: float, epoch_ns: int) -> Clock:
    """The clock a run at this dilation goes by (the host's own at 1)."""
    return SYSTEM if dilation == 1 else DilatedClock(dilation, epoch_ns)
