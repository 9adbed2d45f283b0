"""An agent's receive path, the shell around core.receive: what arrives is judged (admission),
meets the link model (dropped, delayed, doubled), waits for its delivery time, and is offered to
the inbox; each transmission's fate is recorded.

The link model takes the distance between the sender's and this MAV's places at the message's
step, so a message of a step whose place this MAV does not know yet waits (early) until it does.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import TYPE_CHECKING

import msgspec

from geomav.bus.bus import Arrival, Asked, Replied
from geomav.bus.messages import Message, decode, decode_envelope, pulled_kind, round_of
from geomav.bus.records import DELIVERED, DROPPED, DUPLICATE, LATE, Fate, Recovered
from geomav.core.receive import Rejected, Rules, admit, passage

if TYPE_CHECKING:
    from geomav.runtime.mav import Mav

LIVE_GRACE_S = 0.05  # how long a streamed sample may wait to be seen live before it counts as recovered
# (due, order, what arrived, its message, the delay the link gave it, how it was recovered, when it
# arrives in the model: mission seconds, None if its sender stamped no time)
Due = tuple[float, int, Arrival | Replied, Message, float, Recovered | None, float | None]


class Receiving:
    def __init__(self, mav: Mav, rules: Rules) -> None:
        self.mav, self.rules = mav, rules
        self.pending: list[Due] = []  # delayed deliveries, soonest first
        self.early: dict[int, list[Arrival | Asked]] = {}  # events of steps whose place is not known yet
        self.placed: dict[int, float] = {}  # step -> when this MAV knew its place there, on the model's clock
        self._order = itertools.count()
        self._offsets_s = mav.recovery.copy_offsets_s(mav.params.deadline)  # when each copy of a message goes out

    def waits_for_place(self, step: int, event: Arrival | Asked) -> bool:
        """Keep an event of a step whose place this MAV does not know yet until it knows it."""
        mav = self.mav
        if step not in mav.places and mav.inbox.step <= step <= len(mav.world.steps):
            self.early.setdefault(step, []).append(event)
            return True
        return False

    def take_early(self, step: int) -> list[Arrival | Asked]:
        """The events that waited for step's place (known now: in the model, where the last phase ended)."""
        self.placed[step] = self.mav.model.model_s
        return self.early.pop(step, [])

    def drop_early_queries(self) -> None:
        """End the queries that wait for a place (a MAV reopening its session answers none of them)."""
        for events in self.early.values():
            for asked in [e for e in events if isinstance(e, Asked)]:
                events.remove(asked)
                asked.query.drop()

    def arrive(self, arrival: Arrival) -> None:
        """Bytes from the bus: judged, then dropped, delayed or doubled by the link model."""
        mav = self.mav
        verdict = admit(arrival.key, arrival.data, arrival.attachment, self.rules)
        if isinstance(verdict, Rejected):
            return mav.journal.received(arrival, verdict.fate, verdict.reason, verdict.msg, raw=verdict.raw)
        msg, envelope = verdict
        if self.waits_for_place(msg.step, arrival):
            return None
        went = mav.elapsed() if envelope.at is None else envelope.at  # a partition cuts what went during it
        passed, recovered = passage(msg, mav.me, mav.links, went, mav.distance(msg.pos, msg.step), self._offsets_s)
        if arrival.streamed and not mav.bus.seen_live(arrival.data):
            if mav.clock.time_ns() - arrival.time_ns < LIVE_GRACE_S * 1e9:  # the plain subscriber may not have run yet
                return mav.timers.later(LIVE_GRACE_S, lambda: self.arrive(arrival))
            recovered = recovered or Recovered("zenoh", 0, msg.sender)  # it came back from the sender's cache
        self.schedule(arrival, msg, passed.dropped, passed.delays_ms, recovered, envelope.at)

    def schedule(self, arrival: Arrival | Replied, msg: Message, dropped: str | None, delays_ms: tuple[float, ...],
                 recovered: Recovered | None, sent_at: float | None) -> None:
        """Record a drop now, or deliver each copy the link gives after its delay from now; when the
        model has it arrive (sent_at, the model's time on the sender's clock, plus the delay) is
        kept to measure the host's lag against. (Delivered at that time instead, on the receiver's
        clock, it could come sooner than it went plus its delay: the agents' clocks start apart.)"""
        mav = self.mav
        if dropped is not None:
            return mav.journal.received(arrival, DROPPED, dropped, msg, recovered=recovered)
        now = mav.clock.monotonic()
        for delay_ms in delays_ms:  # the model too holds a message until the place of its step is known
            arrives = None if sent_at is None else max(sent_at + delay_ms / 1000, self.placed.get(msg.step, 0.0))
            heapq.heappush(self.pending, (now + delay_ms / 1000, next(self._order), arrival, msg, delay_ms, recovered,
                                          arrives))

    def deliver_due(self, by: float) -> None:
        """Offer the inbox what is due, but not what is due after `by` (a round's deadline: what the
        model has come after it is late, however soon the host gets to it); what came from its origin
        is held for pulls (and a replaying liar's to replay)."""
        mav, clock = self.mav, self.mav.clock
        while self.pending and self.pending[0][0] <= min(clock.monotonic(), by):
            _, _, arrival, msg, delay_ms, recovered, arrives = heapq.heappop(self.pending)
            fate, reason = mav.inbox.offer(msg)
            lag_ms, model_late = self.timing(msg, arrives, fate)
            if fate == DELIVERED and arrives is not None:
                mav.model.counted(round_of(msg), arrives)
            if fate in (DELIVERED, DUPLICATE, LATE) and isinstance(arrival, Arrival):
                mav.pulls.hold(msgspec.structs.replace(msg, copy=0), decode_envelope(arrival.attachment).signature)
                if mav.strategy.replays and fate == DELIVERED:
                    mav.outbox.replays.append((arrival.key, arrival.data, arrival.attachment, msg))
            if recovered is not None and recovered.strategy == "pull":
                asked = mav.pulls.asked_at.get((msg.step, pulled_kind(msg), msg.sender), clock.monotonic())
                recovered = msgspec.structs.replace(recovered, after_ms=(clock.monotonic() - asked) * 1000)
            mav.journal.received(arrival, fate, reason, msg, delay_ms, time_ns=clock.time_ns(), recovered=recovered,
                                 lag_ms=lag_ms, model_late=model_late)

    def timing(self, msg: Message, arrives: float | None, fate: Fate) -> tuple[float | None, bool | None]:
        """How long after the model had msg arrive it is handed over (ms), and whether the model has
        it late too, or (late) would not have counted it either (None, None: unstamped)."""
        mav, elapsed = self.mav, self.mav.elapsed()
        if arrives is None or elapsed is None:
            return None, None
        moot = fate == LATE and not mav.inbox.would_count(msg)
        return (elapsed - arrives) * 1000, mav.model.late(round_of(msg), arrives) or moot

    def next_due(self) -> float:
        """When the next delivery is due (monotonic; inf: none)."""
        return self.pending[0][0] if self.pending else math.inf

    def too_late(self, why: str) -> None:
        """Record every delivery still pending as late: the mission is over."""
        for _, _, arrival, msg, delay_ms, recovered, arrives in sorted(self.pending, key=lambda due: due[:2]):
            lag_ms, model_late = self.timing(msg, arrives, LATE)
            self.mav.journal.received(arrival, LATE, why, msg, delay_ms, time_ns=self.mav.clock.time_ns(),
                                      recovered=recovered, lag_ms=lag_ms, model_late=model_late)
        self.pending.clear()

    def skipped(self, step: int) -> None:
        """What came early for a step this MAV skips is late now (its queries end)."""
        for event in self.take_early(step):
            if isinstance(event, Asked):
                self.mav.pulls.drop(event)
            else:
                self.mav.journal.received(event, LATE, f"step {step} skipped", decode(event.data),
                                          time_ns=self.mav.clock.time_ns())
