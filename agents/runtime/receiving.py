"""An agent's receive path, the shell around core.receive: what arrives is judged and decoded once
(admission), meets the medium (dropped, delayed, doubled), waits for its delivery time, and is
offered to the inbox; each transmission's fate is recorded.

The medium takes the distance between the sender's and this MAV's places at the message's step,
so a message of a step whose place this MAV does not know yet waits (early) until it does. On a
shared channel (air) every frame of a round this MAV hears, its own too, is held until the round
is known far enough to decide it (see geomav.core.air).
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Callable

from msgspec.structs import replace

from geomav.bus.bus import Arrival, Bus, Replied
from geomav.bus.medium import Listener, Medium, Passage, decide
from geomav.bus.messages import Message, encode, round_of
from geomav.bus.records import DELIVERED, DROPPED, DUPLICATE, LATE, ON_AIR, Fate, Recovered
from geomav.core.air import Group, Rounds
from geomav.core.inbox import Inbox
from geomav.core.receive import Incoming, Rejected, Rules, admit, admit_reply, repeated, sent, served_back
from geomav.core.recovery import Ask
from geomav.runtime.events import Timers
from geomav.runtime.journal import Journal
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.whereabouts import Whereabouts

LIVE_GRACE_S = 0.05  # how long a streamed sample may wait to be seen live before it counts as recovered
HANDED_OVER = (DELIVERED, DUPLICATE, LATE)  # the fates of a message that reached this MAV's inbox


class Receiving:
    """rules: what is admitted; offsets_s: when each copy of a message goes out (repeat); steps: the
    mission's; handed: what else becomes of a message from its origin once it is handed over
    (delivered, duplicate or late): held for pulls, kept for a replay (None: nothing); air: the
    rounds on a shared channel, which then decides every message's fate (None: the medium alone)."""

    def __init__(self, rules: Rules, inbox: Inbox, medium: Medium, time: MissionTime, where: Whereabouts,
                 journal: Journal, timers: Timers, bus: Bus, steps: int, offsets_s: list[float],
                 handed: Callable[[Incoming, Fate], None] | None, air: Rounds[Incoming] | None = None) -> None:
        self.rules, self.inbox, self.medium, self.time, self.where = rules, inbox, medium, time, where
        self.journal, self.timers, self.bus, self.steps, self.handed = journal, timers, bus, steps, handed
        self.offsets_s, self.air = offsets_s, air
        self.pending: list[Incoming] = []  # deliveries on their way, soonest first
        self.early: dict[int, list[Incoming]] = {}  # arrivals of steps whose place is not known yet
        self.heard_late = 0  # frames the air had heard too late, as last recorded
        self.placed: dict[int, float] = {}  # step -> when this MAV knew its place there, on the model's clock
        self.by = -math.inf  # the bound deliver_due was last given: what comes due by it meanwhile goes at once
        self._listeners: dict[int, Listener] = {}  # this MAV where it is at each step it knows its place of
        self._order = itertools.count(1)

    def waits_for_place(self, step: int) -> bool:
        """Whether what comes for step waits: a step to come whose place this MAV does not know yet."""
        return not self.where.knows(step) and self.inbox.step <= step <= self.steps

    def arrive(self, arrival: Arrival) -> None:
        """Bytes from the bus: judged and decoded, then on to the medium (once the step's place is known)."""
        got = admit(arrival, self.rules)
        if isinstance(got, Rejected):
            return self.journal.rejected(arrival, got)
        if self.waits_for_place(got.msg.step):
            self.early.setdefault(got.msg.step, []).append(got)
            return None
        self._meet(got)

    def replied(self, replied: Replied) -> None:
        """A reply to a pull (its tag the Ask): judged, then on to the medium from its holder."""
        assert isinstance(replied.tag, Ask)
        got = admit_reply(replied, replied.tag, self.rules)
        if isinstance(got, Rejected):
            return self.journal.rejected(replied, got)
        incoming, holder = got
        transmission = served_back(incoming, holder, self.time.elapsed(), self.where.local(incoming.envelope.pos))
        passage = decide(self.medium, transmission, self._listener(incoming.msg.step))
        self.schedule(incoming, Passage(passage.dropped, passage.delays_ms[:1]))  # a reply comes once

    def _listener(self, step: int) -> Listener:
        """This MAV as the medium hears it at step: where it is then (where it is now, if it does not
        know yet)."""
        listener = self._listeners.get(step)
        if listener is None:
            listener = Listener(self.rules.me, self.where.at(step))
            if self.where.knows(step):
                self._listeners[step] = listener
        return listener

    def place_known(self, step: int) -> None:
        """This MAV knows its place of step now (in the model, where its last phase ended): what
        waited for it goes on."""
        self.placed[step] = self.time.model.model_s
        for incoming in self.early.pop(step, []):
            self._meet(incoming)

    def _meet(self, incoming: Incoming) -> None:
        """An admitted message meets the medium, as sent at its stamp (a partition cuts what went
        during it) or, unstamped, now; on a shared channel it is held in its round on the air."""
        msg, came = incoming.msg, incoming.came
        if isinstance(came, Arrival) and came.streamed and not self.bus.seen_live(came.data):
            if self.time.clock.time_ns() - came.time_ns < LIVE_GRACE_S * 1e9:  # the plain subscriber may not have run
                return self.timers.later(LIVE_GRACE_S, lambda: self._meet(incoming))
            incoming.recovered = incoming.recovered or Recovered("zenoh", 0, msg.sender)  # from the sender's cache
        if self.air is not None:
            self.air.heard(msg, len(came.data), self.where.local(msg.pos), incoming)
            return self.decide_due()
        went = self.time.elapsed() if incoming.envelope.at is None else incoming.envelope.at
        transmission = sent(incoming, went, self.where.local(msg.pos))
        self.schedule(incoming, decide(self.medium, transmission, self._listener(msg.step)))

    def opened(self, group: Group, expected: frozenset[int], deadline: float) -> None:
        """This MAV entered a round, awaiting frames of expected until its deadline (monotonic)."""
        if self.air is not None:
            self.air.opened(group, expected, self.time.model.now(deadline - self.time.at(0.0)))

    def own(self, msg: Message) -> None:
        """This MAV sent msg: on a shared channel, its frames are on the air with the others'."""
        if self.air is not None:
            self.air.heard(msg, len(encode(msg)), self.where.local(msg.pos), None)

    def decide_due(self) -> None:
        """Schedule what the air can decide now; a frame it heard too late is recorded (the host's lag)."""
        assert self.air is not None
        for incoming, passage in self.air.decide(self.time.model_now(), self.bus.alive, self._listener):
            self.schedule(incoming, passage)
        if self.air.too_late > self.heard_late:
            self.journal.missed(ON_AIR, self.air.too_late - self.heard_late, self.time.clock.time_ns())
            self.heard_late = self.air.too_late

    def schedule(self, incoming: Incoming, passage: Passage) -> None:
        """Record a drop now, or deliver each copy the medium gives after its delay from now; when the
        model has it arrive (its stamp, the model's time on the sender's clock, plus the delay) is
        kept to measure the host's lag against. (Delivered at that time instead, on the receiver's
        clock, it could come sooner than it went plus its delay: the agents' clocks start apart.) A
        repeat's further copy says how it came."""
        msg, delays_ms = incoming.msg, passage.delays_ms
        if msg.copy and incoming.recovered is None:
            incoming.recovered = repeated(msg, self.offsets_s, delays_ms)
        if passage.dropped is not None:
            return self.journal.received(incoming, DROPPED, passage.dropped)
        now, sent_at = self.time.clock.monotonic(), incoming.envelope.at
        for copy, delay_ms in enumerate(delays_ms):  # the model too holds a message until its step's place is known
            delivery = incoming if copy == 0 else incoming.again()
            delivery.delay_ms, delivery.due, delivery.order = delay_ms, now + delay_ms / 1000, next(self._order)
            delivery.arrives = (None if sent_at is None
                                else max(sent_at + delay_ms / 1000, self.placed.get(msg.step, 0.0)))
            if delivery.due <= min(now, self.by) and not self.pending:  # due now, in the wait it came in, as
                self._deliver(delivery)  # deliver_due would deliver it next
            else:
                heapq.heappush(self.pending, delivery)

    def deliver_due(self, by: float) -> None:
        """Offer the inbox what is due, but not what is due after `by` (a round's deadline: what the
        model has come after it is late, however soon the host gets to it)."""
        if self.air is not None:
            self.decide_due()
        pending, clock = self.pending, self.time.clock
        self.by = by
        while pending and pending[0].due <= min(clock.monotonic(), by):
            self._deliver(heapq.heappop(pending))

    def _deliver(self, incoming: Incoming) -> None:
        msg, clock = incoming.msg, self.time.clock
        fate, reason = self.inbox.offer(msg)
        lag_ms, model_late = self.timing(incoming, fate)
        if fate == DELIVERED and incoming.arrives is not None:
            self.time.model.counted(round_of(msg), incoming.arrives)
        if self.handed is not None and fate in HANDED_OVER and incoming.from_origin:
            self.handed(incoming, fate)
        if incoming.since is not None and incoming.recovered is not None:  # a pull's: timed from its first ask
            incoming.recovered = replace(incoming.recovered, after_ms=(clock.monotonic() - incoming.since) * 1000)
        self.journal.received(incoming, fate, reason, incoming.delay_ms, clock.time_ns(), lag_ms, model_late)

    def timing(self, incoming: Incoming, fate: Fate) -> tuple[float | None, bool | None]:
        """How long after the model had it arrive it is handed over (ms), and whether the model has
        it late too, or (late) would not have counted it either (None, None: unstamped)."""
        elapsed, arrives = self.time.elapsed(), incoming.arrives
        if arrives is None or elapsed is None:
            return None, None
        moot = fate == LATE and not self.inbox.would_count(incoming.msg)
        return (elapsed - arrives) * 1000, self.time.model.late(round_of(incoming.msg), arrives) or moot

    def next_due(self) -> float:
        """When the next delivery is due, or a held arrival can be decided (monotonic; inf: none)."""
        due = self.pending[0].due if self.pending else math.inf
        if self.air is not None:
            wake = self.air.wake_s()
            due = due if math.isinf(wake) else min(due, self.time.when(wake))
        return due

    def too_late(self, why: str) -> None:
        """Record every delivery still pending as late: the mission is over."""
        now = self.time.clock.time_ns()
        held = [] if self.air is None else self.air.forget(self.steps)
        for incoming in sorted(self.pending) + held:
            lag_ms, model_late = self.timing(incoming, LATE)
            self.journal.received(incoming, LATE, why, incoming.delay_ms, now, lag_ms, model_late)
        self.pending.clear()

    def let_go(self, event: Arrival | Replied, why: str) -> None:
        """What came but will not be handled (the mission is over; the bus is drained): judged as any
        arrival is, and recorded late, so that nothing that reached this MAV is absent from its record."""
        if isinstance(event, Arrival):
            got: Incoming | Rejected | tuple[Incoming, int] = admit(event, self.rules)
        else:
            assert isinstance(event.tag, Ask)
            got = admit_reply(event, event.tag, self.rules)
        if isinstance(got, Rejected):
            return self.journal.rejected(event, got)
        incoming = got if isinstance(got, Incoming) else got[0]
        self.journal.received(incoming, LATE, why, time_ns=self.time.clock.time_ns())

    def skipped(self, step: int) -> None:
        """What came early for a step this MAV skips is late now."""
        self.placed[step] = self.time.model.model_s
        held = [] if self.air is None else self.air.forget(step)
        for incoming in self.early.pop(step, []) + held:
            self.journal.received(incoming, LATE, f"step {step} skipped", time_ns=self.time.clock.time_ns())
