"""One round's messages on the medium, in logical time: when each MAV holds each message, every
copy meeting the medium at its offset and the pulls going out at their attempts (what each asks,
of whom, and what it serves: core.recovery), as the process agents do on their clocks. The engine
(sim.engine) and the what-if play their rounds through it.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence
from typing import cast

import msgspec
import numpy as np

from geomav.bus.channel.reception import CAUSES, cause_of
from geomav.bus.channel.wifi import Air
from geomav.bus.links import query_id, reply_id, transmission_id
from geomav.bus.medium import Listener, Medium, Passage, Timed, Transmission, decide_all
from geomav.bus.messages import PULLED, Message, Request, encode, msg_id
from geomav.core.air import Channel, frame, pull_frame, reply_frame_id, round_start
from geomav.core.algorithms import Algorithm
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.liars import Strategy
from geomav.core.recovery import NONE, Recovery, fresh, responders, wanted
from geomav.core.rounds import Schedule
from geomav.worldgen import Clues, Vec
from geomav.worldgen.frame import to_geo


class Exchange(msgspec.Struct, frozen=True):
    """One round on the medium, in logical time, counted as the process agents record it."""

    held: list[tuple[int, ...]]  # per receiver, the messages (indices) it holds by the deadline, its own always
    sent: int  # transmissions of messages, copies included
    requests: int  # pulls asked
    replies: int
    bytes_sent: int  # copies, queries and replies too
    recovered: int  # (message, receiver) pairs held only through a copy or a reply
    end_ms: float  # when the round was over for the last receiver (the deadline if someone still missed something)
    airtime_us: float = 0.0  # on a shared channel: the messages' frames' airtime, copies included
    lost: tuple[int, ...] = ()  # on a shared channel: (frame, receiver) pairs lost, by cause (CAUSES[1:])


class RoundSettings(msgspec.Struct, frozen=True, kw_only=True):
    """What every round of one mission is played under, the engine's or a what-if's."""

    clues: Clues  # what decisions read; its origin places the requests
    m: int
    medium: Medium | None  # None: the perfect network
    sched: Schedule  # the deadline, and when each round starts
    recovery: Recovery = NONE
    run: str = "engine"  # the run id the messages carry
    sampler: Sampler = counter_triples
    liars: dict[int, Strategy] = {}
    configured: Algorithm | None = None  # the algorithm whose caps every receiver keeps (None: the first view)


class _Round:
    """One round's messages (kind share or vote, in sender order) on the medium, in logical time: when
    each receiver holds each message (ms into the round; inf: never) by any copy (arrival) and by the
    first send alone (first), each copy meeting the medium at its offset; then the pulls (what
    core.recovery has each MAV ask, of whom, and serve) and holdings."""

    def __init__(self, rules: RoundSettings, medium: Medium, kind: str, messages: Sequence[Message], step: int,
                 places: Sequence[Vec], copies: Sequence[float], sizes: Sequence[int]) -> None:
        self.rules, self.medium, self.kind = rules, medium, kind
        self.messages, self.step, self.places, self.sizes = messages, step, places, sizes
        self.deadline_ms = rules.sched.deadline_s * 1000
        self.elapsed_s = round_start(rules.sched, step, kind)
        self.mine = by_sender(messages)
        self.listeners = [Listener(v, place) for v, place in enumerate(places)]
        self.timed = cast(Channel, medium) if isinstance(medium, Timed) else None  # a shared channel
        self.arrival = [[math.inf] * len(messages) for _ in places]
        self.first = [[math.inf] * len(messages) for _ in places]
        sent, offsets = self._transmissions(copies)
        fates = medium.fates(sent, self.listeners)
        self.airtime_us, self.lost = _on_air(medium, sent, fates)
        for t, transmission in enumerate(sent):
            i, c = divmod(t, len(copies))
            for v, fate in enumerate(fates[t]):
                if v == transmission.sender:
                    self.arrival[v][i] = self.first[v][i] = 0.0
                elif fate.dropped is None:
                    at = offsets[t] * 1000 + fate.delays_ms[0]
                    self.arrival[v][i] = min(self.arrival[v][i], at)
                    if c == 0:
                        self.first[v][i] = at

    def _transmissions(self, copies: Sequence[float]) -> tuple[list[Transmission], list[float]]:
        """Every copy of every message as it meets the medium, and when (seconds into the round) each
        goes: at its copy's offset, and on a shared channel (Timed) as core.air puts it on the air (its
        send jitter later again), at that instant; the link model meets them all at the round's start."""
        timed, sent, offsets = self.timed, [], []
        for i, msg in enumerate(self.messages):
            place = self.places[msg.sender]
            for c, copy_s in enumerate(copies):
                if timed is None:
                    sent.append(Transmission(msg.sender, self.step, transmission_id(msg.seq, c), self.elapsed_s, place,
                                             self.sizes[i], (msg.seq, c, 0)))
                else:
                    sent.append(frame(timed, self.rules.sched, copies, msgspec.structs.replace(msg, copy=c),
                                      self.sizes[i], place))
                offsets.append(copy_s if timed is None else (sent[-1].at or 0.0) - self.elapsed_s)
        return sent, offsets

    def pulls(self, expected: Sequence[frozenset[int]]) -> tuple[int, int, int]:
        """The pulls, arrival advanced by their replies; (requests, replies, bytes of both). An
        attempt's queries are all decided at once, then their replies (what a query asks is set by
        what arrived before the attempt, and a reply goes after its query reached its holder)."""
        messages, deadline_ms, arrival = self.messages, self.deadline_ms, self.arrival
        mine, index = self.mine, {msg_id(m): i for i, m in enumerate(messages)}
        pushed = [row[:] for row in arrival]
        requests = replies = bytes_sent = 0
        for attempt, at_s in enumerate(self.rules.recovery.attempt_offsets_s(deadline_ms / 1000)):
            asked, count, size_sum = self._asked(attempt, at_s * 1000, expected)
            requests, bytes_sent = requests + count, bytes_sent + size_sum
            served = []  # (requester, message, responder, when its query reached the responder: ms into the round)
            for (w, s, have, r, _), reached in zip(asked, self._queries(asked, attempt, at_s), strict=True):
                if reached < math.inf:
                    served += [(w, index[msg_id(m)], r, reached) for m in fresh(
                        (messages[i] for i in mine.get(s, []) if pushed[r][i] < deadline_ms), have)]  # once it has it
            replies, bytes_sent = replies + len(served), bytes_sent + sum(self.sizes[i] for _, i, _, _ in served)
            for (w, i, _, _), came in zip(served, self._replies(served, attempt, pushed), strict=True):
                arrival[w][i] = min(arrival[w][i], came)
        return requests, replies, bytes_sent

    def _queries(self, asked: Sequence[tuple[int, int, list, int, int]], attempt: int, at_s: float) -> list[float]:
        """When each (requester, origin, have, responder, size) query of an attempt at_s into the
        round reaches its responder (ms into the round; inf: lost). On the link each meets the link
        alone; on a shared channel a query is one broadcast, which every query of the attempt
        contends with."""
        step, kind, timed = self.step, PULLED[self.kind], self.timed
        if timed is None:
            return [at_s * 1000 + p.delays_ms[0] if p.dropped is None else math.inf for p in decide_all(
                self.medium, [(Transmission(w, step, query_id(s, step, kind, attempt), self.elapsed_s, self.places[w],
                                            size), self.listeners[r]) for w, s, _, r, size in asked])]
        frames: dict[tuple[int, int], int] = {}
        for w, s, _, _, size in asked:
            frames.setdefault((w, s), size)
        air = self._on_the_air(timed, [pull_frame(timed, w, step, query_id(s, step, kind, attempt),
                                                  self.elapsed_s + at_s, size, self.places[w])
                                       for (w, s), size in frames.items()])
        order = {ws: f for f, ws in enumerate(frames)}
        return [self._came(air, order[(w, s)], r) for w, s, _, r, _ in asked]

    def _replies(self, served: Sequence[tuple[int, int, int, float]], attempt: int,
                 pushed: Sequence[Sequence[float]]) -> list[float]:
        """When each (requester, message, responder, reached) reply reaches its requester (ms into
        the round; inf: lost), sent once the responder has both the query and the message. On a
        shared channel the replies of an attempt contend with each other; one due past the deadline
        is of no use, and is not sent."""
        step, timed, messages = self.step, self.timed, self.messages
        handed = [max(reached, pushed[r][i]) for _, i, r, reached in served]
        if timed is None:
            return [h + p.delays_ms[0] if p.dropped is None else math.inf for h, p in zip(handed, decide_all(
                self.medium, [(Transmission(r, step, reply_id(messages[i].sender, messages[i].seq, attempt),
                                            self.elapsed_s, self.places[r], self.sizes[i]), self.listeners[w])
                              for w, i, r, _ in served]), strict=True)]
        due = [k for k, h in enumerate(handed) if h < self.deadline_ms]
        frames = []
        for k in due:
            w, i, r, _ = served[k]
            m = messages[i]
            frames.append(pull_frame(timed, r, step, reply_frame_id(m.sender, m.seq, attempt, m.incarnation, w),
                                     self.elapsed_s + handed[k] / 1000, self.sizes[i], self.places[r]))
        air, came = self._on_the_air(timed, frames), [math.inf] * len(served)
        for f, k in enumerate(due):
            came[k] = self._came(air, f, served[k][0])
        return came

    def _on_the_air(self, channel: Channel, frames: list[Transmission]) -> Air | None:
        """A phase of pulls' frames on the shared channel (on their own: the round's messages are off
        the air by its first attempt), the airtime of those that went on the air (a frame its queue
        dropped has none) counted with the round's."""
        if not frames:
            return None
        air = channel.air(frames, self.listeners)
        self.airtime_us += math.fsum(air.airtime_us[~np.isnan(air.start_s)])
        return air

    def _came(self, air: Air | None, f: int, listener: int) -> float:
        """When frame f reached the listener (ms into the round; inf: lost)."""
        at = math.nan if air is None else float(air.delivered_s[f, listener])
        return math.inf if math.isnan(at) else (at - self.elapsed_s) * 1000

    def _asked(self, attempt: int, at: float, expected: Sequence[frozenset[int]]
               ) -> tuple[list[tuple[int, int, list, int, int]], int, int]:
        """What an attempt at `at` (ms into the round) asks: per (requester, origin) what it holds of
        the origin's, each query to each responder with its size; the requests, and their bytes."""
        messages, arrival, mine, n = self.messages, self.arrival, self.mine, len(self.places)
        asked, count, size_sum = [], 0, 0
        for w in range(n):
            def whole(s: int, w: int = w) -> bool:
                return bool(mine.get(s)) and all(arrival[w][i] <= at for i in mine[s])
            for s in wanted(expected[w], w, whole):
                have = [msg_id(messages[i]) for i in mine.get(s, []) if arrival[w][i] <= at]
                request = Request(run=self.rules.run, step=self.step, requester=w, origin=s, kind=self.kind,
                                  attempt=attempt, have=have, pos=to_geo(self.rules.clues.origin, self.places[w]))
                size = len(encode(request))
                count, size_sum = count + 1, size_sum + size
                asked += [(w, s, have, r, size) for r in responders(attempt, s, w, n)]
        return asked, count, size_sum

    def holdings(self, expected: Sequence[frozenset[int]]) -> tuple[list[tuple[int, ...]], int, float]:
        """Per receiver the messages it holds by the deadline; the (message, receiver) pairs held only
        through a copy or a reply; when the round was over for the last receiver."""
        held, recovered, end_ms, arrival, first = [], 0, 0.0, self.arrival, self.first
        for w in range(len(self.places)):
            held.append(tuple(i for i in range(len(self.messages)) if arrival[w][i] < self.deadline_ms))
            recovered += sum(first[w][i] > arrival[w][i] for i in held[-1])
            others = expected[w] - {w}
            waited = [i for s in others for i in self.mine.get(s, [])]
            complete = all(self.mine.get(s) for s in others) and all(arrival[w][i] < self.deadline_ms for i in waited)
            end_ms = max(end_ms, max((arrival[w][i] for i in waited), default=0.0) if complete else self.deadline_ms)
        return held, recovered, end_ms


def exchange(rules: RoundSettings, kind: str, messages: Sequence[Message], step: int, places: Sequence[Vec],
             expected: Sequence[frozenset[int]]) -> Exchange:
    """Deliver one round's messages (kind share or vote, in sender order, from places) as the process
    agents do under recovery: every copy meets the link at its offset; pulls go out at their attempts
    for what each receiver expected (expected[v]: the senders whose share, or vote, v waits for) and
    misses then, and a responder serves what it gets from the origin by push, as soon as it has it."""
    deadline_ms = rules.sched.deadline_s * 1000
    copies = rules.recovery.copy_offsets_s(deadline_ms / 1000)
    sizes = [len(encode(msg)) for msg in messages]
    sent, bytes_sent = len(messages) * len(copies), sum(sizes) * len(copies)
    if rules.medium is None:
        return Exchange([tuple(range(len(messages)))] * len(places), sent, 0, 0, bytes_sent, 0, 0.0)
    played = _Round(rules, rules.medium, kind, messages, step, places, copies, sizes)
    requests, replies, pulled_bytes = played.pulls(expected)
    held, recovered, end_ms = played.holdings(expected)
    return Exchange(held, sent, requests, replies, bytes_sent + pulled_bytes, recovered, end_ms, played.airtime_us,
                    played.lost)


def _on_air(medium: Medium, sent: Sequence[Transmission], fates: Sequence[Sequence[Passage]]
            ) -> tuple[float, tuple[int, ...]]:
    """On a shared channel (Timed), the frames' airtime and their (frame, receiver) pairs lost by
    cause; else nothing."""
    if not isinstance(medium, Timed):
        return 0.0, ()
    index = {cause: i for i, cause in enumerate(CAUSES[1:])}
    lost = [0] * len(index)
    for row in fates:
        for passage in row:
            if passage.dropped is not None:
                lost[index[cause_of(passage.dropped)]] += 1
    return math.fsum(medium.airtime_us(t.size) for t in sent), tuple(lost)


def by_sender(messages: Sequence[Message]) -> dict[int, list[int]]:
    """Each sender's messages (indices)."""
    mine: dict[int, list[int]] = defaultdict(list)
    for i, msg in enumerate(messages):
        mine[msg.sender].append(i)
    return mine
