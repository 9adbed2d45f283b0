"""Test support: an in-memory bus and a manual clock, so that a test builds a real Mav (its
receive path, pulls, skips, rejoins and rounds) and drives it in logical time, in milliseconds,
with no Zenoh and no process. The test plays the rest of the swarm on the Network.

    clock = ManualClock()
    net = Network(clock)
    mav = Mav(world, params, 0, net.bus(0), Recorder(path), clock=clock)
    net.join(1, 2, 3)                     # the others are present
    net.put(key, data, at=clock.monotonic() + 0.2)   # a peer's message, 0.2 s from now
"""

from geomav.testing.clock import ManualClock
from geomav.testing.memory import MemoryBus, MemoryQuery, Network, Question

__all__ = ["ManualClock", "MemoryBus", "MemoryQuery", "Network", "Question"]
