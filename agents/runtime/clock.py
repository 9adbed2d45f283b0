"""The clocks an agent reads: a protocol, so that a test can drive an agent's rounds and deadlines
in logical time (geomav.testing.ManualClock) instead of waiting them out."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def monotonic(self) -> float:
        """Seconds on the clock deadlines are measured on."""

    def time_ns(self) -> int:
        """The wall clock, in ns: what records are stamped with."""

    def sleep(self, seconds: float) -> None: ...


class SystemClock:
    """The host's clocks."""

    monotonic = staticmethod(time.monotonic)
    time_ns = staticmethod(time.time_ns)
    sleep = staticmethod(time.sleep)


SYSTEM = SystemClock()
