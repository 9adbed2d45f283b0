"""The agent's link to the swarm: the one bus every room talks through (a bus.Bus itself), and who
is there: the live members at a step, who is done. A MAV woken from a freeze opens a new bus; the
rooms keep this one, which carries on through the new bus, its step and done state declared again."""

from __future__ import annotations

from collections.abc import Callable

from geomav.bus.bus import Bus, Event


class Membership:
    """bus: the first; reopen: a new one, for a MAV woken from a freeze (None: it cannot reopen)."""

    def __init__(self, bus: Bus, reopen: Callable[[], Bus] | None = None) -> None:
        self.bus, self._reopen = bus, reopen
        self.declared_done = False

    @property
    def can_reopen(self) -> bool:
        return self._reopen is not None

    def reopen(self) -> Bus:
        """Close the bus and carry on through a new one, at the same step, done if this MAV said so;
        the old bus, whose events are still to be drained."""
        assert self._reopen is not None
        old = self.bus
        old.close()
        self.bus = self._reopen()
        self.bus.at_step(old.step)
        if self.declared_done:
            self.bus.declare_done()
        return old

    # -- who is there ------------------------------------------------------------------------------
    def members(self, step: int) -> frozenset[int]:
        """The live members a round of step waits for: those at the step or the one before (see
        ZenohBus.present)."""
        return self.bus.present(step - 1)

    def present(self, since: int = 0) -> frozenset[int]:
        return self.bus.present(since)

    @property
    def alive(self) -> frozenset[int]:
        return self.bus.alive

    @property
    def done(self) -> frozenset[int]:
        return self.bus.done

    def swarm_step(self) -> int:
        return self.bus.swarm_step()

    def declare_done(self) -> None:
        self.declared_done = True
        self.bus.declare_done()

    # -- the bus, carried through --------------------------------------------------------------------
    @property
    def agent(self) -> int:
        return self.bus.agent

    @property
    def step(self) -> int:
        return self.bus.step

    def at_step(self, step: int) -> None:
        self.bus.at_step(step)

    @property
    def telling(self) -> bool:
        return self.bus.telling

    def tell(self, kind: str, payload: bytes, attachment: bytes) -> bool:
        return self.bus.tell(kind, payload, attachment)

    def next_event(self, timeout: float) -> Event | None:
        return self.bus.next_event(timeout)

    def queued(self) -> list[Event]:
        return self.bus.queued()

    def stop(self) -> None:
        self.bus.stop()

    def publish(self, key: str, data: bytes, attachment: bytes | None = None) -> None:
        self.bus.publish(key, data, attachment)

    def ask(self, key: str, payload: bytes, timeout_s: float, tag: object, attachment: bytes | None = None) -> None:
        self.bus.ask(key, payload, timeout_s, tag, attachment)

    def seen_live(self, data: bytes) -> bool:
        return self.bus.seen_live(data)

    def shut(self) -> None:
        self.bus.shut()

    def close(self, timeout: float = 3.0) -> bool:
        return self.bus.close(timeout)
