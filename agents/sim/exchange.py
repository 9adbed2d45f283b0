"""One round's messages on the medium, in logical time: when each MAV holds each message, every
copy meeting the medium at its offset and the pulls going out at their attempts (what each asks,
of whom, and what it serves: core.recovery), as the process agents do on their clocks. The engine
(sim.engine) and the what-if play their rounds through it.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import msgspec

from geomav.bus.channel.reception import CAUSES, cause_of
from geomav.bus.links import query_id, reply_id, transmission_id
from geomav.bus.medium import Listener, Medium, Passage, Timed, Transmission, decide_all
from geomav.bus.messages import PULLED, Message, Request, encode, msg_id
from geomav.core.air import frame, round_start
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
        timed = self.medium if isinstance(self.medium, Timed) else None
        sent, offsets = [], []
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

    def _exchanges(self, sent: Sequence[tuple[int, int, tuple[int, ...], int]]) -> list[Passage]:
        """Pulls' queries or replies (sender, receiver, ident, size) on the medium, each alone, from
        its sender's place to its receiver's."""
        return decide_all(self.medium, [(Transmission(sender, self.step, ident, self.elapsed_s, self.places[sender],
                                                      size), self.listeners[receiver])
                                        for sender, receiver, ident, size in sent])

    def pulls(self, expected: Sequence[frozenset[int]]) -> tuple[int, int, int]:
        """The pulls, arrival advanced by their replies; (requests, replies, bytes of both). An
        attempt's queries are all decided at once, then their replies (what a query asks is set by
        what arrived before the attempt, and a reply arrives after it)."""
        messages, step, kind, deadline_ms = self.messages, self.step, self.kind, self.deadline_ms
        arrival, mine, index = self.arrival, self.mine, {msg_id(m): i for i, m in enumerate(messages)}
        pushed = [row[:] for row in arrival]
        requests = replies = bytes_sent = 0
        for attempt, at_s in enumerate(self.rules.recovery.attempt_offsets_s(deadline_ms / 1000)):
            at = at_s * 1000
            asked, count, size_sum = self._asked(attempt, at, expected)
            requests, bytes_sent = requests + count, bytes_sent + size_sum
            queries = self._exchanges([(w, r, query_id(s, step, PULLED[kind], attempt), size)
                                       for w, s, _, r, size in asked])
            served = []  # (requester, message, responder, when the query reached it)
            for (w, s, have, r, _), query in zip(asked, queries, strict=True):
                if query.dropped is None:
                    served += [(w, index[msg_id(m)], r, at + query.delays_ms[0]) for m in fresh(
                        (messages[i] for i in mine.get(s, []) if pushed[r][i] < deadline_ms), have)]  # once it has it
            answers = self._exchanges([(r, w, reply_id(messages[i].sender, messages[i].seq, attempt), self.sizes[i])
                                       for w, i, r, _ in served])
            replies, bytes_sent = replies + len(served), bytes_sent + sum(self.sizes[i] for _, i, _, _ in served)
            for (w, i, r, reached), reply in zip(served, answers, strict=True):
                if reply.dropped is None:
                    arrival[w][i] = min(arrival[w][i], max(reached, pushed[r][i]) + reply.delays_ms[0])
        return requests, replies, bytes_sent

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
