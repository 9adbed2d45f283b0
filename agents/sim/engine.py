"""The in-process engine: the agents' own decision code, one process, messages in memory, logical time.

Each step runs the process agent's flight and two rounds for every MAV at once. The link model
decides each (message, receiver) with the same seed, message ids and positions as in the process
swarm (the same seq numbering, the senders' places); in logical time a round lasts `deadline_ms`,
and a message delayed that long or more is late. The recovery strategy's copies and pulls go out
at the same fractions of the round as the agents send them (see core.recovery). Receivers that hold
the same messages reach the same decision, so each distinct input is decided once.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import msgspec

from geomav.bus.links import PERFECT, Faults, query_id, reply_id, transmission_id
from geomav.bus.medium import Listener, Medium, Passage, Transmission, decide, medium_of
from geomav.bus.messages import PULLED, SHARE, VOTE, Abstain, Estimate, Message, RefPoint, Request, Vote, encode, msg_id
from geomav.bus.nemesis import liars, plan
from geomav.core.algorithms import Algorithm, OwnDecision, cap, points_per_mav, queried, share, voter
from geomav.core.flight import SPEED_M_S, TIME_SCALE, search_area, start_of
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.liars import Strategy, strategy
from geomav.core.protocol import (
    Settled,
    announced_by,
    estimate_of,
    expectations,
    own_decision,
    refusal,
    settle,
    share_fields,
)
from geomav.core.recognition import TRUE_AREA, Reply, Survey, sense
from geomav.core.recovery import NONE, Recovery, fresh, in_logical_time, responders, wanted
from geomav.core.rounds import Schedule, schedule
from geomav.core.subsets import adapted
from geomav.errors import InputError
from geomav.worldgen import Circle, Clues, Vec, World
from geomav.worldgen.frame import to_geo


class StepOutcome(msgspec.Struct, frozen=True):
    step: int
    on_course: int  # MAVs that searched the true area
    correct: int  # MAVs whose adopted waypoint is the true one
    adopted: list[Vec | None]
    decisions: list[OwnDecision | None]
    places: list[Vec]  # where each MAV queried, shared and voted
    voters: int
    sent: int  # transmissions of messages, copies included
    delivered: int
    recovered: int = 0  # (message, receiver) pairs held only through a copy or a pull
    requests: int = 0  # pulls asked
    replies: int = 0  # messages sent back to pulls
    bytes_sent: int = 0  # messages, copies, queries and replies
    rounds_s: float = 0.0  # logical seconds from the share round's start to the end of the vote round


class Flight(msgspec.Struct, frozen=True):
    """One mission flown on the engine: per step what the swarm did, where each MAV ended, and how
    many reached the destination."""

    n: int
    steps: list[StepOutcome]
    final: list[Vec]
    reached: int
    success: bool


class Exchange(msgspec.Struct, frozen=True):
    """One round on the medium, in logical time, counted as the process agents record it."""

    held: list[tuple[int, ...]]  # per receiver, the messages (indices) it holds by the deadline, its own always
    sent: int  # transmissions of messages, copies included
    requests: int  # pulls asked
    replies: int
    bytes_sent: int  # copies, queries and replies too
    recovered: int  # (message, receiver) pairs held only through a copy or a reply
    end_ms: float  # when the round was over for the last receiver (the deadline if someone still missed something)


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
        self.elapsed_s = rules.sched.share_start(step) if kind == SHARE else rules.sched.vote_start(step)
        self.mine = by_sender(messages)
        self.listeners = [Listener(v, place) for v, place in enumerate(places)]
        self.arrival = [[math.inf] * len(messages) for _ in places]
        self.first = [[math.inf] * len(messages) for _ in places]
        sent = [Transmission(msg.sender, step, transmission_id(msg.seq, c), self.elapsed_s, places[msg.sender],
                             sizes[i], (msg.seq, c, 0)) for i, msg in enumerate(messages) for c in range(len(copies))]
        fates = medium.fates(sent, self.listeners)
        for t, transmission in enumerate(sent):
            i, c = divmod(t, len(copies))
            for v, fate in enumerate(fates[t]):
                if v == transmission.sender:
                    self.arrival[v][i] = self.first[v][i] = 0.0
                elif fate.dropped is None:
                    at = copies[c] * 1000 + fate.delays_ms[0]
                    self.arrival[v][i] = min(self.arrival[v][i], at)
                    if c == 0:
                        self.first[v][i] = at

    def _exchange(self, sender: int, receiver: int, ident: tuple[int, ...], size: int) -> Passage:
        """A pull's query or reply on the medium, from sender's place to receiver's."""
        return decide(self.medium, Transmission(sender, self.step, ident, self.elapsed_s, self.places[sender], size),
                      self.listeners[receiver])

    def pulls(self, expected: Sequence[frozenset[int]]) -> tuple[int, int, int]:
        """The pulls, arrival advanced by their replies; (requests, replies, bytes of both)."""
        messages, step, n, kind, deadline_ms = self.messages, self.step, len(self.places), self.kind, self.deadline_ms
        arrival, mine, index = self.arrival, self.mine, {msg_id(m): i for i, m in enumerate(messages)}
        pushed = [row[:] for row in arrival]
        requests = replies = bytes_sent = 0
        for attempt, at_s in enumerate(self.rules.recovery.attempt_offsets_s(deadline_ms / 1000)):
            at = at_s * 1000
            for w in range(n):
                def whole(s: int, w: int = w, at: float = at) -> bool:
                    return bool(mine.get(s)) and all(arrival[w][i] <= at for i in mine[s])
                for s in wanted(expected[w], w, whole):
                    theirs = mine.get(s, [])
                    have = [msg_id(messages[i]) for i in theirs if arrival[w][i] <= at]
                    request = Request(run=self.rules.run, step=step, requester=w, origin=s, kind=kind, attempt=attempt,
                                      have=have, pos=to_geo(self.rules.clues.origin, self.places[w]))
                    size = len(encode(request))
                    requests, bytes_sent = requests + 1, bytes_sent + size
                    for r in responders(attempt, s, w, n):
                        query = self._exchange(w, r, query_id(s, step, PULLED[kind], attempt), size)
                        if query.dropped is not None:
                            continue
                        reached = at + query.delays_ms[0]
                        for m in fresh((messages[i] for i in theirs if pushed[r][i] < deadline_ms), have):
                            i = index[msg_id(m)]  # r serves it once it holds it
                            bytes_sent, replies = bytes_sent + self.sizes[i], replies + 1
                            reply = self._exchange(r, w, reply_id(s, m.seq, attempt), self.sizes[i])
                            if reply.dropped is None:
                                arrival[w][i] = min(arrival[w][i], max(reached, pushed[r][i]) + reply.delays_ms[0])
        return requests, replies, bytes_sent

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
    return Exchange(held, sent, requests, replies, bytes_sent + pulled_bytes, recovered, end_ms)


def share_messages(rules: RoundSettings, views: Sequence[Algorithm], replies: dict[int, list[Reply]], step: int,
                   places: Sequence[Vec], seqs: list[int]) -> list[RefPoint | Abstain]:
    """Every MAV's share messages under its view of the algorithm (a liar's lie), in sender order,
    numbered as the process agents number them (seqs, each MAV's last sequence number, is advanced)."""
    clues, shares = rules.clues, []
    for u, view in enumerate(views):
        pos = to_geo(clues.origin, places[u])
        shared = share(view, u, replies.get(u, []), clues.sigma)
        votes = voter(view, u, bool(shared.points))
        lie = rules.liars.get(u)
        if lie is not None:
            shared = lie.share(step, shared, points_per_mav(view, rules.m), places[u])
            votes = lie.says_votes(view, votes)
        for make, body in share_fields(shared, clues.origin, votes):
            seqs[u] += 1
            shares.append(make(run=rules.run, step=step, sender=u, seq=seqs[u], pos=pos, **body))
    return shares


ENGINE_LIES = ("fake-circle", "random", "wrong-vote", "stuff")  # replay and mimic act on the bus itself


def by_sender(messages: Sequence[Message]) -> dict[int, list[int]]:
    """Each sender's messages (indices)."""
    mine: dict[int, list[int]] = defaultdict(list)
    for i, msg in enumerate(messages):
        mine[msg.sender].append(i)
    return mine


def distinct(rows: Sequence[tuple[int, ...]]) -> tuple[list[tuple[int, ...]], list[int]]:
    """The distinct rows, and for each row the index of its value among them: what receivers hold is
    worked out once per distinct holding (on a perfect network every receiver holds the same one,
    the same object, so no row is compared element by element)."""
    kinds: list[tuple[int, ...]] = []
    index: dict[tuple[int, ...], int] = {}
    by_id: dict[int, int] = {}
    of = []
    for row in rows:
        j = by_id.get(id(row))
        if j is None:
            j = by_id[id(row)] = index.setdefault(row, len(kinds))
            if j == len(kinds):
                kinds.append(row)
        of.append(j)
    return kinds, of


def delivered(messages: Sequence[Message], kinds: Sequence[tuple[int, ...]], of: Sequence[int]) -> int:
    """The (message, receiver) pairs held, less each receiver's own messages; receiver v holds kinds[of[v]]."""
    own = by_sender(messages)
    sets = [frozenset(k) for k in kinds]
    return sum(len(kinds[j]) - sum(i in sets[j] for i in own.get(v, ())) for v, j in enumerate(of))


def capped(messages: Sequence[Message], held: Sequence[int], cap: int | None) -> tuple[int, ...]:
    """What a receiver takes of the messages it holds (indices, in sender order) under the caps, as
    the agents' inbox takes them (see protocol.refusal): a sender's first share, points of index
    below the cap, its first vote."""
    if cap is None:
        return tuple(held)
    points: dict[int, dict[int, RefPoint]] = defaultdict(dict)
    abstained, voted, out = set(), set(), []
    for i in held:
        msg = messages[i]
        if refusal(msg, points[msg.sender], msg.sender in abstained, msg.sender in voted, cap):
            continue
        out.append(i)
        if isinstance(msg, RefPoint):
            points[msg.sender][msg.index] = msg
        elif isinstance(msg, Vote):
            voted.add(msg.sender)
        else:
            abstained.add(msg.sender)
    return tuple(out)


class Rounds(msgspec.Struct, frozen=True):
    decisions: list[OwnDecision | None]
    adopted: list[Vec | None]
    circles: list[Circle | None]  # the circle of each adopted waypoint
    held: list[tuple[int, ...]]  # per receiver, the share messages it held (indices)
    voters: int
    delivered: int
    shares: Exchange
    votes: Exchange


def play_rounds(rules: RoundSettings, views: Sequence[Algorithm], step: int, shares: Sequence[RefPoint | Abstain],
                places: Sequence[Vec], seqs: list[int]) -> Rounds:
    """The share round on the given share messages (in sender order), then the vote round, each MAV
    under its view of the algorithm (the same vote policy and quorum), the liars voting their lies,
    every receiver under the caps of the algorithm as configured; seqs (each MAV's last sequence
    number) is advanced by the votes."""
    n, alg, clues, m = len(views), views[0], rules.clues, rules.m
    limit = cap(rules.configured or alg, m)
    shared = exchange(rules, SHARE, shares, step, places, [frozenset(range(n))] * n)
    kinds, of = distinct(shared.held)
    taken = [capped(shares, h, limit) for h in kinds]
    held = [taken[j] for j in of]
    decided: dict[tuple[int, int], tuple[OwnDecision | None, frozenset[int]]] = {}  # by (holding, points per MAV)
    decisions, inputs = [], []
    for v in range(n):
        key = (of[v], points_per_mav(views[v], m))
        if key not in decided:  # messages are in (sender, index) order already
            points = [msg for i in held[v] if isinstance(msg := shares[i], RefPoint)]
            expected_points, voters = expectations(announced_by((shares[i] for i in held[v]), limit), range(n), key[1])
            decided[key] = own_decision(points, step, clues, alg, expected_points, rules.sampler)[0], voters
        decisions.append(decided[key][0])
        inputs.append(key)
    voting = sorted({msg.sender for msg in shares if msg.voter}) if alg.vote != "none" else []
    votes: list[Vote] = []
    estimates: dict[int, Estimate | None] = {}  # by decision (the same object for every MAV that made it)
    for u in voting:
        lie = rules.liars.get(u)
        if lie is not None:  # a lie, made afresh
            estimate = estimate_of(lie.vote(step, decisions[u], places[u]), clues.origin)
        elif id(decisions[u]) not in estimates:
            estimate = estimates[id(decisions[u])] = estimate_of(decisions[u], clues.origin)
        else:
            estimate = estimates[id(decisions[u])]
        for _ in range(1 if lie is None else lie.votes_per_round):
            seqs[u] += 1
            votes.append(Vote(run=rules.run, step=step, sender=u, seq=seqs[u], pos=to_geo(clues.origin, places[u]),
                              estimate=estimate))
    awaited = [decided[inputs[v]][1] if alg.vote != "none" else frozenset() for v in range(n)]
    balloted = exchange(rules, VOTE, votes, step, places, awaited)
    ballot_kinds, ballot_of = distinct(balloted.held)
    ballot_taken = [capped(votes, b, limit) for b in ballot_kinds]
    ballots = [ballot_taken[j] for j in ballot_of]
    adoptions: dict[tuple, Settled] = {}
    settled = []
    for v in range(n):
        both = (inputs[v], ballot_of[v])
        if both not in adoptions:
            own, voters = decided[inputs[v]]
            held_votes = {votes[i].sender: votes[i] for i in ballots[v]}
            adoptions[both] = settle(own, held_votes, clues, alg, len(voters))
        settled.append(adoptions[both])
    return Rounds(decisions, [s.adoption.waypoint for s in settled], [s.circle for s in settled], held, len(voting),
                  delivered(shares, taken, of) + delivered(votes, ballot_taken, ballot_of), shared, balloted)


def _sense(world: World, seed: int, step: int, areas: Sequence[Vec],
           views: Sequence[Algorithm]) -> list[tuple[Survey, list[Reply]]]:
    """Every MAV's survey and replies, MAVs that query the same indicators in one vectorised call."""
    groups: dict[tuple[int, ...], list[int]] = defaultdict(list)
    for u, view in enumerate(views):
        groups[tuple(queried(view, world.m))].append(u)
    found: dict[int, tuple[Survey, list[Reply]]] = {}
    for indicators, mavs in groups.items():
        found.update(zip(mavs, sense(world, seed, step, mavs, [areas[u] for u in mavs], indicators), strict=True))
    return [found[u] for u in range(len(views))]


def fly(world: World, alg: Algorithm, seed: int, faults: Faults = PERFECT, deadline_ms: float = 1000.0,
        run: str = "engine", speed: float = SPEED_M_S, time_scale: float = TIME_SCALE,
        recovery: Recovery = NONE) -> Flight:
    """One mission of world under alg, on the perfect network unless faults say otherwise, with the
    recovery strategy and the faults' liars; InputError if alg does not fit the world, or the faults
    strike processes (the engine has none: fly those with the swarm). reached and success count
    the honest MAVs: more than half of them reached the destination."""
    alg, n, clues, recovery = alg.check(world.n, world.m), world.n, world.clues(), in_logical_time(recovery)
    medium = None if faults.perfect else medium_of(faults, seed, recovery.copies)
    rules = RoundSettings(clues=clues, m=world.m, medium=medium,
                          sched=schedule(clues, deadline_ms / 1000, speed, time_scale),
                          recovery=recovery, run=run, liars=engine_lies(faults, n, seed, world), configured=alg)
    views = [alg] * n
    here: list[Vec] = [world.waypoints[0]] * n
    adopted: list[Vec | None] = [None] * n
    seqs = [0] * n
    outcomes = []
    for step in range(1, len(world.steps) + 1):
        areas = [search_area(start_of(here[u], adopted[u]), clues, step) for u in range(n)]
        sensed = _sense(world, seed, step, areas, views)
        here = [survey.place for survey, _ in sensed]
        shares = share_messages(rules, views, {u: replies for u, (_, replies) in enumerate(sensed)}, step, here, seqs)
        played = play_rounds(rules, views, step, shares, here, seqs)
        adopted = played.adopted
        if alg.adapt is not None:
            views = [adapted(views[v], alg, [msg for i in played.held[v] if isinstance(msg := shares[i], RefPoint)],
                             played.circles[v], clues, n, world.m) for v in range(n)]
        outcomes.append(StepOutcome(
            step, sum(survey.kind == TRUE_AREA for survey, _ in sensed),
            sum(world.is_waypoint(step, p) for p in adopted), adopted, played.decisions, here, played.voters,
            played.shares.sent + played.votes.sent, played.delivered, played.shares.recovered + played.votes.recovered,
            played.shares.requests + played.votes.requests, played.shares.replies + played.votes.replies,
            played.shares.bytes_sent + played.votes.bytes_sent,
            (played.shares.end_ms + (played.votes.end_ms if alg.vote != "none" else 0.0)) / 1000,
        ))
    final = [start_of(here[u], adopted[u]) for u in range(n)]
    honest = [u for u in range(n) if u not in rules.liars]
    reached = sum(world.is_waypoint(len(world.steps), final[u]) for u in honest)
    return Flight(n, outcomes, final, reached, reached > len(honest) / 2)


def engine_lies(faults: Faults, n: int, seed: int, world: World) -> dict[int, Strategy]:
    """The liars of the faults' nemesis (agent: strategy), as the engine models them; InputError for
    what it cannot."""
    struck = sorted({s.action for s in plan(faults.nemesis, n, seed)} - {"liar"})
    if struck:
        raise InputError(f"the engine has no processes to {', '.join(struck)}: fly process faults with the swarm")
    names = liars(faults.nemesis, n, seed)
    bus = sorted(set(names.values()) - set(ENGINE_LIES))
    if bus:
        raise InputError(f"liars that {' and '.join(bus)} act on the bus itself: fly them with the swarm")
    return {u: strategy(name, world, seed, u) for u, name in names.items()}
