"""A MAV whose process was away: restarted after a crash (it resumes from its own recordings and
rejoins the swarm's clock and step), or frozen (it reopens its bus as it wakes). What such a MAV
does at a step whose rounds it missed is Mav.skip."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

from geomav.bus.bus import Bus
from geomav.bus.io import recording
from geomav.bus.io.topology import RETRY_MAX_S
from geomav.bus.records import Decision, LocationFix
from geomav.mission import RunParams
from geomav.runtime.clock import Clock
from geomav.runtime.journal import Journal
from geomav.runtime.membership import Membership
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.pulls import Pulls
from geomav.worldgen import Vec
from geomav.worldgen.frame import to_local

REOPEN_AFTER_S = 1.0  # how long a woken MAV waits, its session closed, before it opens a new one
Wait = Callable[[Callable[[], bool], float], str]  # the agent's loop: handle events until done() or a deadline
Drain = Callable[[Bus, bool], None]  # empty a bus's events, handling them (True) or letting them go


class Away:
    """steps: the mission's; the rest, the rooms a MAV back from away sets going again."""

    def __init__(self, params: RunParams, steps: int, clock: Clock, time: MissionTime, membership: Membership,
                 pulls: Pulls, journal: Journal) -> None:
        self.params, self.steps, self.clock, self.time = params, steps, clock, time
        self.membership, self.pulls, self.journal = membership, pulls, journal
        self.thawed = threading.Event()  # set by the watchdog: the process was frozen, its session closed
        self.thaws = 0  # how many times it reconnected
        self.first_step = 1  # a restarted MAV: the first step it takes part in
        self.decided_before = 0  # and the last its earlier incarnations decided

    def resume(self, paths: list[Path], origin: tuple[float, float]) -> tuple[Vec | None, Vec | None]:
        """What a restarted MAV knows: its own recordings (of its earlier incarnations, in order), the
        last place it fixed and the last step it decided, and the waypoint it adopted there (its
        process died, not the airframe): (where it is, what it adopted; None: not known). Nothing
        else: no messages, no sequence numbers (its new incarnation numbers them apart)."""
        position = adopted = None
        for path in paths:
            try:
                records = recording.read(path).records
            except recording.RecordingError:
                continue
            for raw in records:
                record = recording.decode(raw)
                if isinstance(record, LocationFix):
                    position = to_local(origin, (record.latitude, record.longitude))
                elif isinstance(record, Decision):
                    adopted = None if record.adopted is None else to_local(origin, record.adopted)
                    self.decided_before = record.step
        return position, adopted

    def rejoin(self, joined_ns: int, wait: Wait) -> None:
        """A restarted MAV takes up the mission's clock where it is (the mission started at joined_ns,
        wall clock), and rejoins the swarm at the step it hears it at (a round on at the latest). A
        swarm it cannot find before the schedule is over (gone home, say) it does not rejoin: it skips
        what is left."""
        clock, time, membership = self.clock, self.time, self.membership
        ready_at = clock.monotonic() - (clock.time_ns() - joined_ns) / 1e9
        time.start(ready_at, clock.monotonic() - ready_at)  # the model's MAV was away as long
        left = time.at(time.schedule.closing_end()) - clock.monotonic()
        if wait(lambda: len(membership.alive) > 1,
                clock.monotonic() + min(self.params.startup_timeout, left)) == "complete":
            # the others' links to its new session come up on their next try, and Zenoh's routes with
            # them: what it sent meanwhile went astray (seen: its own points came back to it, and two
            # of four never got them), so it rejoins once they are up
            wait(lambda: False, clock.monotonic() + 1.5 * RETRY_MAX_S)
            self.first_step = max(self.decided_before + 1, membership.swarm_step())
            detail = f"rejoined {time.elapsed():.3f} s into the mission, at step {self.first_step}"
        else:
            self.first_step = self.steps + 1
            detail = f"found no member {time.elapsed():.3f} s into the mission: nothing to rejoin"
        self.journal.milestone("ready", detail)

    def woke(self) -> None:
        """The process woke from a freeze (the watchdog's thread): its bus closes now, before Zenoh's
        own reconnection can lose its race; the MAV's loop then opens a new one (see reconnect)."""
        self.membership.shut()
        self.thawed.set()

    def reconnect(self, wait: Wait, drain: Drain) -> None:
        """A MAV woken from a freeze opens its bus anew (the watchdog closed the old one as it woke):
        the others closed its links when its lease ran out, and Zenoh 1.10 reconnects them by itself
        but loses a race in doing so (eclipse-zenoh/zenoh#1886), after which some routers never hear it
        again. What came in on the old bus is handled; the queries it was answering there end."""
        clock, membership = self.clock, self.membership
        self.thawed.clear()
        self.thaws += 1
        started = clock.monotonic()
        clock.sleep(REOPEN_AFTER_S)  # the others drop the old session's links first
        self.pulls.end_queries()
        known = len(membership.alive)
        drain(membership.reopen(), True)
        # what it sends before its routes are back is lost: wait (a round at most) to see the others again
        wait(lambda: len(membership.alive) >= known, clock.monotonic() + self.params.deadline)
        took = clock.monotonic() - started
        self.journal.milestone("reconnected", f"woke from a freeze: Zenoh session reopened in {took:.2f} s")
