"""The in-process engine: the agents' own decision code, one process, messages in memory, logical time.

Each step runs the process agent's flight and two rounds for every MAV at once (sim.exchange). The
medium decides each (message, receiver) with the same seed, message ids and positions as in the
process swarm (the same seq numbering, the senders' places); in logical time a round lasts
`deadline_ms`, and a message delayed that long or more is late. The recovery strategy's copies and
pulls go out at the same fractions of the round as the agents send them (see core.recovery).
Receivers that hold the same messages reach the same decision, so each distinct input is decided once.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Sequence

import msgspec

from geomav.bus.channel.settings import Channel
from geomav.bus.channel.wifi import run_medium
from geomav.bus.links import PERFECT, Faults
from geomav.bus.messages import SHARE, VOTE, Abstain, Estimate, Message, RefPoint, Vote
from geomav.bus.nemesis import liars, plan
from geomav.core.algorithms import Algorithm, OwnDecision, cap, points_per_mav, queried, share, voter
from geomav.core.flight import SPEED_M_S, TIME_SCALE, search_area, start_of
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
from geomav.core.recovery import NONE, Recovery, in_logical_time
from geomav.core.rounds import schedule
from geomav.core.subsets import adapted
from geomav.errors import InputError
from geomav.sim.exchange import Exchange, RoundSettings, by_sender, exchange
from geomav.worldgen import Circle, Vec, World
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
    airtime_s: float = 0.0  # on a shared channel: the airtime of the messages' frames, copies included
    lost: tuple[int, ...] = ()  # on a shared channel: (frame, receiver) pairs lost by cause (CAUSES[1:])
    share_delivery: float = 1.0  # of the (share message, other MAV) pairs, those held by the share deadline


class Flight(msgspec.Struct, frozen=True):
    """One mission flown on the engine: per step what the swarm did, where each MAV ended, and how
    many reached the destination."""

    n: int
    steps: list[StepOutcome]
    final: list[Vec]
    reached: int
    success: bool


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
        recovery: Recovery = NONE, channel: Channel | None = None) -> Flight:
    """One mission of world under alg, on the perfect network unless faults say otherwise, with the
    recovery strategy and the faults' liars; InputError if alg does not fit the world, or the faults
    strike processes (the engine has none: fly those with the swarm). channel: on that shared 802.11
    channel instead of the link model. reached and success count the honest MAVs: more than half of
    them reached the destination."""
    alg, n, clues, recovery = alg.check(world.n, world.m), world.n, world.clues(), in_logical_time(recovery)
    medium = None if channel is None and faults.perfect else run_medium(faults, seed, recovery.copies, channel)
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
            (played.shares.airtime_us + played.votes.airtime_us) / 1e6,
            tuple(a + b for a, b in itertools.zip_longest(played.shares.lost, played.votes.lost, fillvalue=0)),
            held_share(shares, played.shares.held),
        ))
    final = [start_of(here[u], adopted[u]) for u in range(n)]
    honest = [u for u in range(n) if u not in rules.liars]
    reached = sum(world.is_waypoint(len(world.steps), final[u]) for u in honest)
    return Flight(n, outcomes, final, reached, reached > len(honest) / 2)


def held_share(messages: Sequence[Message], held: Sequence[tuple[int, ...]]) -> float:
    """Of the (message, MAV other than its sender) pairs, the share held (1: none to hold)."""
    pairs = len(messages) * (len(held) - 1)
    got = sum(messages[i].sender != v for v, h in enumerate(held) for i in h)
    return got / pairs if pairs else 1.0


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
