"""The in-process engine: the agents' own decision code, one process, an in-memory bus, logical time.

Each step runs the process agent's flight and two rounds for every MAV at once. The link model
decides each (message, receiver) with the same seed, message ids and positions as in the process
swarm (the same seq numbering, the senders' places); in logical time a round lasts `deadline_ms`,
and a message delayed that long or more is late. Receivers that hold the same messages reach the
same decision, so each distinct input is decided once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec

from geomav.bus.links import PERFECT, Faults, LinkModel
from geomav.bus.messages import Abstain, BusMessage, RefPoint, Vote
from geomav.core.algorithms import Algorithm, Decision, points_per_mav, queried, share, voter
from geomav.core.flight import SPEED_M_S, TIME_SCALE, search_area, start_of
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.protocol import estimate_of, own_decision, settle, share_fields
from geomav.core.recognition import TRUE_AREA, Reply, sense
from geomav.core.rounds import Schedule, schedule
from geomav.worldgen import Clues, Vec, World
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


def share_messages(alg: Algorithm, replies: dict[int, list[Reply]], clues: Clues, step: int,
                   places: Sequence[Vec], seqs: list[int], run: str) -> list[BusMessage]:
    """Every MAV's share messages, in sender order, numbered as the process agents number them
    (seqs, each MAV's last sequence number, is advanced)."""
    shares: list[BusMessage] = []
    for u in range(len(places)):
        pos = to_geo(clues.origin, places[u])
        shared = share(alg, u, replies.get(u, []), clues.sigma)
        for make, body in share_fields(shared, clues.origin, voter(alg, u, bool(shared.points))):
            seqs[u] += 1
            shares.append(make(run=run, step=step, sender=u, seq=seqs[u], pos=pos, **body))
    return shares


class Rounds(msgspec.Struct, frozen=True):
    decisions: list[Decision | None]
    adopted: list[Vec | None]
    voters: int
    delivered: int


def _announced(shares: Sequence[BusMessage], held: tuple[int, ...], n: int, per_mav: int) -> tuple[int, int]:
    """(points, votes) a receiver holding held expects: as announced, or per_mav points and a vote
    for each sender none of whose share it holds."""
    heard: dict[int, RefPoint | Abstain] = {}
    for i in held:
        heard.setdefault(shares[i].sender, shares[i])
    points = sum(0 if isinstance(m, Abstain) else m.count for m in heard.values()) + per_mav * (n - len(heard))
    return points, sum(m.voter for m in heard.values()) + n - len(heard)


def play_rounds(clues: Clues, alg: Algorithm, m: int, step: int, shares: Sequence[BusMessage], n: int,
                links: LinkModel | None, sched: Schedule, places: Sequence[Vec], seqs: list[int], run: str,
                sampler: Sampler = counter_triples) -> Rounds:
    """The share round on the given share messages (in sender order), then the vote round; seqs
    (each MAV's last sequence number) is advanced by the votes."""
    deadline_ms = sched.deadline_s * 1000
    held = _deliveries(links, shares, n, step, deadline_ms, sched.share_start(step), places)
    per_mav = points_per_mav(alg, m)
    decided: dict[tuple[int, ...], tuple[Decision | None, int]] = {}
    decisions = []
    for v in range(n):
        if held[v] not in decided:  # messages are in (sender, index) order already
            points = [shares[i] for i in held[v] if isinstance(shares[i], RefPoint)]
            expected_points, expected_votes = _announced(shares, held[v], n, per_mav)
            decided[held[v]] = own_decision(points, step, clues, alg, expected_points, sampler)[0], expected_votes
        decisions.append(decided[held[v]][0])
    voting = sorted({msg.sender for msg in shares if msg.voter}) if alg.vote != "none" else []
    votes: list[BusMessage] = []
    for u in voting:
        seqs[u] += 1
        votes.append(Vote(run=run, step=step, sender=u, seq=seqs[u], pos=to_geo(clues.origin, places[u]),
                          estimate=estimate_of(decisions[u], clues.origin)))
    ballots = _deliveries(links, votes, n, step, deadline_ms, sched.vote_start(step), places)
    adoptions: dict[tuple[tuple[int, ...], tuple[int, ...]], Vec | None] = {}
    adopted: list[Vec | None] = []
    for v in range(n):
        key = (held[v], ballots[v])
        if key not in adoptions:
            own, expected_votes = decided[held[v]]
            held_votes = {votes[i].sender: votes[i] for i in ballots[v]}
            adoptions[key] = settle(own, held_votes, clues, alg, expected_votes).adoption.waypoint
        adopted.append(adoptions[key])
    own_votes = sum(v in voting for v in range(n))
    delivered = sum(len(h) for h in held) - len(shares) + sum(len(b) for b in ballots) - own_votes  # less their own
    return Rounds(decisions, adopted, len(voting), delivered)


def fly(world: World, alg: Algorithm, seed: int, faults: Faults = PERFECT, deadline_ms: float = 1000.0,
        run: str = "engine", speed: float = SPEED_M_S, time_scale: float = TIME_SCALE) -> Flight:
    """One mission of world under alg, on the perfect network unless faults say otherwise; InputError
    if alg does not fit the world."""
    alg, n, clues = alg.check(world.n, world.m), world.n, world.clues()
    links = None if faults.perfect else LinkModel(faults, seed)
    sched = schedule(clues, deadline_ms / 1000, speed, time_scale)
    indicators = queried(alg, world.m)
    here: list[Vec] = [world.waypoints[0]] * n
    adopted: list[Vec | None] = [None] * n
    seqs = [0] * n
    outcomes = []
    for step in range(1, len(world.steps) + 1):
        areas = [search_area(start_of(here[u], adopted[u]), clues, step) for u in range(n)]
        sensed = sense(world, seed, step, range(n), areas, indicators)
        here = [survey.place for survey, _ in sensed]
        shares = share_messages(alg, {u: replies for u, (_, replies) in enumerate(sensed)}, clues, step, here, seqs, run)
        played = play_rounds(clues, alg, world.m, step, shares, n, links, sched, here, seqs, run)
        adopted = played.adopted
        outcomes.append(StepOutcome(
            step, sum(survey.found == TRUE_AREA for survey, _ in sensed), sum(world.is_waypoint(step, p) for p in adopted),
            adopted, played.decisions, here, played.voters, len(shares) + played.voters, played.delivered,
        ))
    final = [start_of(here[u], adopted[u]) for u in range(n)]
    reached = sum(world.is_waypoint(len(world.steps), p) for p in final)
    return Flight(n, outcomes, final, reached, reached > n / 2)
