"""A MAV whose process was away: restarted after a crash (it resumes from its own recordings and
rejoins the swarm's clock and step), or frozen (it reopens its bus as it wakes). What such a MAV
does at a step whose rounds it missed is Mav.skip."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from geomav.bus import recording
from geomav.bus.records import Decision, LocationFix
from geomav.bus.topology import RETRY_MAX_S
from geomav.runtime.spawned import say
from geomav.worldgen.frame import to_local

if TYPE_CHECKING:
    from geomav.runtime.mav import Mav

REOPEN_AFTER_S = 1.0  # how long a woken MAV waits, its session closed, before it opens a new one


def resume(mav: Mav, paths: list[Path]) -> None:
    """What a restarted MAV knows: its own recordings (of its earlier incarnations, in order), the
    last place it fixed and the last step it decided, and the waypoint it adopted there (its
    process died, not the airframe). Nothing else: no messages, no sequence numbers (its new
    incarnation numbers them apart)."""
    origin = mav.clues.origin
    for path in paths:
        try:
            records = recording.read(path).records
        except recording.RecordingError:
            continue
        for raw in records:
            record = recording.decode(raw)
            if isinstance(record, LocationFix):
                mav.position = to_local(origin, (record.latitude, record.longitude))
            elif isinstance(record, Decision):
                mav.adopted = None if record.adopted is None else to_local(origin, record.adopted)
                mav.decided_before = record.step


def rejoin(mav: Mav, joined_ns: int) -> None:
    """A restarted MAV takes up the mission's clock where it is (the mission started at joined_ns,
    wall clock), and rejoins the swarm at the step it hears it at (a round on at the latest). A
    swarm it cannot find before the schedule is over (gone home, say) it does not rejoin: it skips
    what is left."""
    clock = mav.clock
    mav.ready_at = clock.monotonic() - (clock.time_ns() - joined_ns) / 1e9
    mav.synced(mav.elapsed() or 0.0)  # the model's MAV was away as long
    left = mav.ready_at + mav.schedule.closing_end() - clock.monotonic()
    if mav.wait(lambda: len(mav.bus.alive) > 1,
                clock.monotonic() + min(mav.params.startup_timeout, left)) == "complete":
        # the others' links to its new session come up on their next try, and Zenoh's routes with
        # them: what it sent meanwhile went astray (seen: its own points came back to it, and two
        # of four never got them), so it rejoins once they are up
        mav.wait(lambda: False, clock.monotonic() + 1.5 * RETRY_MAX_S)
        mav.first_step = max(mav.decided_before + 1, mav.bus.swarm_step())
        detail = f"rejoined {mav.elapsed():.3f} s into the mission, at step {mav.first_step}"
    else:
        mav.first_step = len(mav.world.steps) + 1
        detail = f"found no member {mav.elapsed():.3f} s into the mission: nothing to rejoin"
    mav.journal.milestone("ready", detail)
    mav.fix()
    say(agent=mav.me, event="ready")


def reconnect(mav: Mav) -> None:
    """A MAV woken from a freeze opens its bus anew (the watchdog closed the old one as it woke):
    the others closed its links when its lease ran out, and Zenoh 1.10 reconnects them by itself
    but loses a race in doing so (eclipse-zenoh/zenoh#1886), after which some routers never hear it
    again. What came in on the old bus is handled; the queries it was answering there end."""
    assert mav.reopen is not None
    clock = mav.clock
    mav.thawed.clear()
    mav.thaws += 1
    started = clock.monotonic()
    clock.sleep(REOPEN_AFTER_S)  # the others drop the old session's links first
    mav.pulls.end_queries()
    mav.receiving.drop_early_queries()
    old = mav.bus
    known = len(old.alive)
    old.close()
    mav.drain(old, handle=True)
    mav.bus = mav.journal.bus = mav.reopen()
    mav.bus.at_step(old.step)
    if mav.done_declared:
        mav.bus.declare_done()
    # what it sends before its routes are back is lost: wait (a round at most) to see the others again
    mav.wait(lambda: len(mav.bus.alive) >= known, clock.monotonic() + mav.params.deadline)
    took = clock.monotonic() - started
    mav.journal.milestone("reconnected", f"woke from a freeze: Zenoh session reopened in {took:.2f} s")
