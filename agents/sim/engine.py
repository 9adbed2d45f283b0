"""The in-process engine: the agents' own decision code, one process, an in-memory bus, logical time.

Each step runs the process agent's flight and two rounds for every MAV at once. The link model
decides each (message, receiver) with the same seed, message ids and positions as in the process
swarm (the same seq numbering, the senders' places); in logical time a round lasts `deadline_ms`,
and a message delayed that long or more is late. Receivers that hold the same messages reach the
same decision, so each distinct input is decided once.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import msgspec

from geomav.bus.links import PERFECT, Faults, LinkModel
from geomav.bus.messages import BusMessage, RefPoint, Vote
from geomav.core.algorithms import Algorithm, Decision, points_per_mav, queried, share, voter
from geomav.core.flight import SPEED_M_S, TIME_SCALE, search_area, start_of
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.protocol import Settled, announced_by, estimate_of, expectations, own_decision, settle, share_fields
from geomav.core.recognition import TRUE_AREA, Reply, Survey, sense
from geomav.core.rounds import Schedule, schedule
from geomav.core.subsets import adapted
from geomav.worldgen import Circle, Clues, Vec, World
from geomav.worldgen.frame import to_geo


class StepOutcome(msgspec.Struct, frozen=True):
    step: int
    on_course: int  # MAVs that searched the true area
    correct: int  # MAVs whose adopted waypoint is the true one
    adopted: list[Vec | None]
    decisions: list[Decision | None]
    places: list[Vec]  # where each MAV queried, shared and voted
    voters: int
    sent: int
    delivered: int


class Flight(msgspec.Struct, frozen=True):
    """One mission flown on the engine: per step what the swarm did, where each MAV ended, and how
    many reached the destination."""

    n: int
    steps: list[StepOutcome]
    final: list[Vec]
    reached: int
    success: bool


def _deliveries(links: LinkModel | None, messages: Sequence[BusMessage], receivers: int, step: int,
                deadline_ms: float, elapsed_s: float, places: Sequence[Vec]) -> list[tuple[int, ...]]:
    """Per receiver, the indices (in sender order) of the messages it holds by the round's
    deadline, its own always; on the perfect network everyone holds the same tuple."""
    if links is None:
        everything = tuple(range(len(messages)))
        return [everything] * receivers
    out = []
    for v in range(receivers):
        held = []
        for i, msg in enumerate(messages):
            if msg.sender != v:
                fate = links.fate(msg.sender, v, msg.seq, step, elapsed_s, math.dist(places[msg.sender], places[v]))
                if fate.dropped is not None or fate.delays_ms[0] >= deadline_ms:
                    continue
            held.append(i)
        out.append(tuple(held))
    return out


def share_messages(views: Sequence[Algorithm], replies: dict[int, list[Reply]], clues: Clues, step: int,
                   places: Sequence[Vec], seqs: list[int], run: str) -> list[BusMessage]:
    """Every MAV's share messages under its view of the algorithm, in sender order, numbered as the
    process agents number them (seqs, each MAV's last sequence number, is advanced)."""
    shares: list[BusMessage] = []
    for u, view in enumerate(views):
        pos = to_geo(clues.origin, places[u])
        shared = share(view, u, replies.get(u, []), clues.sigma)
        for make, body in share_fields(shared, clues.origin, voter(view, u, bool(shared.points))):
            seqs[u] += 1
            shares.append(make(run=run, step=step, sender=u, seq=seqs[u], pos=pos, **body))
    return shares


class Rounds(msgspec.Struct, frozen=True):
    decisions: list[Decision | None]
    adopted: list[Vec | None]
    circles: list[Circle | None]  # the circle of each adopted waypoint
    held: list[tuple[int, ...]]  # per receiver, the share messages it held (indices)
    voters: int
    delivered: int


def play_rounds(clues: Clues, views: Sequence[Algorithm], m: int, step: int, shares: Sequence[BusMessage],
                links: LinkModel | None, sched: Schedule, places: Sequence[Vec], seqs: list[int], run: str,
                sampler: Sampler = counter_triples) -> Rounds:
    """The share round on the given share messages (in sender order), then the vote round, each MAV
    under its view of the algorithm (the same vote policy and quorum); seqs (each MAV's last sequence
    number) is advanced by the votes."""
    n, alg = len(views), views[0]
    deadline_ms = sched.deadline_s * 1000
    held = _deliveries(links, shares, n, step, deadline_ms, sched.share_start(step), places)
    decided: dict[tuple[tuple[int, ...], int], tuple[Decision | None, int]] = {}
    decisions, inputs = [], []
    for v in range(n):
        key = (held[v], points_per_mav(views[v], m))
        if key not in decided:  # messages are in (sender, index) order already
            points = [shares[i] for i in held[v] if isinstance(shares[i], RefPoint)]
            expected_points, voters = expectations(announced_by(shares[i] for i in held[v]), range(n), key[1])
            decided[key] = own_decision(points, step, clues, alg, expected_points, sampler)[0], len(voters)
        decisions.append(decided[key][0])
        inputs.append(key)
    voting = sorted({msg.sender for msg in shares if msg.voter}) if alg.vote != "none" else []
    votes: list[BusMessage] = []
    for u in voting:
        seqs[u] += 1
        votes.append(Vote(run=run, step=step, sender=u, seq=seqs[u], pos=to_geo(clues.origin, places[u]),
                          estimate=estimate_of(decisions[u], clues.origin)))
    ballots = _deliveries(links, votes, n, step, deadline_ms, sched.vote_start(step), places)
    adoptions: dict[tuple, Settled] = {}
    settled = []
    for v in range(n):
        key = (inputs[v], ballots[v])
        if key not in adoptions:
            own, expected_votes = decided[inputs[v]]
            held_votes = {votes[i].sender: votes[i] for i in ballots[v]}
            adoptions[key] = settle(own, held_votes, clues, alg, expected_votes)
        settled.append(adoptions[key])
    own_votes = sum(v in voting for v in range(n))
    delivered = sum(len(h) for h in held) - len(shares) + sum(len(b) for b in ballots) - own_votes  # less their own
    return Rounds(decisions, [s.adoption.waypoint for s in settled], [s.circle for s in settled], held, len(voting),
                  delivered)


def _sense(world: World, seed: int, step: int, areas: Sequence[Vec], views: Sequence[Algorithm]) -> list[tuple[Survey, list[Reply]]]:
    """Every MAV's survey and replies, MAVs that query the same indicators in one vectorised call."""
    groups: dict[tuple[int, ...], list[int]] = defaultdict(list)
    for u, view in enumerate(views):
        groups[tuple(queried(view, world.m))].append(u)
    found: dict[int, tuple[Survey, list[Reply]]] = {}
    for indicators, mavs in groups.items():
        found.update(zip(mavs, sense(world, seed, step, mavs, [areas[u] for u in mavs], indicators)))
    return [found[u] for u in range(len(views))]


def fly(world: World, alg: Algorithm, seed: int, faults: Faults = PERFECT, deadline_ms: float = 1000.0,
        run: str = "engine", speed: float = SPEED_M_S, time_scale: float = TIME_SCALE) -> Flight:
    """One mission of world under alg, on the perfect network unless faults say otherwise; InputError
    if alg does not fit the world."""
    alg, n, clues = alg.check(world.n, world.m), world.n, world.clues()
    links = None if faults.perfect else LinkModel(faults, seed)
    sched = schedule(clues, deadline_ms / 1000, speed, time_scale)
    views = [alg] * n
    here: list[Vec] = [world.waypoints[0]] * n
    adopted: list[Vec | None] = [None] * n
    seqs = [0] * n
    outcomes = []
    for step in range(1, len(world.steps) + 1):
        areas = [search_area(start_of(here[u], adopted[u]), clues, step) for u in range(n)]
        sensed = _sense(world, seed, step, areas, views)
        here = [survey.place for survey, _ in sensed]
        shares = share_messages(views, {u: replies for u, (_, replies) in enumerate(sensed)}, clues, step, here, seqs, run)
        played = play_rounds(clues, views, world.m, step, shares, links, sched, here, seqs, run)
        adopted = played.adopted
        if alg.adapt is not None:
            views = [adapted(views[v], alg, [shares[i] for i in played.held[v] if isinstance(shares[i], RefPoint)],
                             played.circles[v], clues, n, world.m) for v in range(n)]
        outcomes.append(StepOutcome(
            step, sum(survey.kind == TRUE_AREA for survey, _ in sensed), sum(world.is_waypoint(step, p) for p in adopted),
            adopted, played.decisions, here, played.voters, len(shares) + played.voters, played.delivered,
        ))
    final = [start_of(here[u], adopted[u]) for u in range(n)]
    reached = sum(world.is_waypoint(len(world.steps), p) for p in final)
    return Flight(n, outcomes, final, reached, reached > n / 2)
