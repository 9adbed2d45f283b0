"""The in-process engine: the agents' own decision code, one process, an in-memory bus, logical time.

Each step runs the process agent's two rounds for every MAV at once. The link model decides each
(message, receiver) with the same seed and message ids as in the process swarm (the same seq
numbering); in logical time a round lasts `deadline_ms`, and a message delayed that long or more is
late. Receivers that hold the same messages reach the same decision, so each distinct input is
decided once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec

from geomav.bus.links import PERFECT, Faults, LinkModel
from geomav.bus.messages import BusMessage, RefPoint, Vote
from geomav.core import rounds
from geomav.core.algorithms import Algorithm, Decision, queried, share
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.protocol import adoption_of, decision_of, estimate_of, share_fields
from geomav.core.recognition import Reply, on_course, sense_swarm
from geomav.worldgen import Clues, Vec, World
from geomav.worldgen.frame import to_geo


class StepOutcome(msgspec.Struct, frozen=True):
    step: int
    on_course: int  # MAVs on course when the step began
    correct: int  # MAVs whose adopted waypoint is the true one
    adopted: list[Vec | None]
    decisions: list[Decision | None]
    sent: int
    delivered: int


class Flight(msgspec.Struct, frozen=True):
    """One mission flown on the engine: per step what the swarm did, how many reached the end."""

    n: int
    steps: list[StepOutcome]
    reached: int
    success: bool


def _deliveries(links: LinkModel | None, messages: Sequence[BusMessage], receivers: int, step: int,
                deadline_ms: float, elapsed_s: float, positions: Sequence[Vec]) -> list[tuple[int, ...]]:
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
                su, sv = positions[msg.sender], positions[v]
                fate = links.fate(msg.sender, v, msg.seq, step, elapsed_s, math.dist(su, sv))
                if fate.dropped is not None or fate.delays_ms[0] >= deadline_ms:
                    continue
            held.append(i)
        out.append(tuple(held))
    return out


def share_messages(alg: Algorithm, replies: dict[int, list[Reply]], clues: Clues, step: int,
                   positions: Sequence[Vec], seqs: list[int], run: str) -> list[BusMessage]:
    """Every MAV's share messages, in sender order, numbered as the process agents number them
    (seqs, each MAV's last sequence number, is advanced)."""
    shares: list[BusMessage] = []
    for u in range(len(positions)):
        pos = to_geo(clues.origin, positions[u])
        for make, body in share_fields(share(alg, u, replies.get(u, []), clues.sigma), clues.origin):
            seqs[u] += 1
            shares.append(make(run=run, step=step, sender=u, seq=seqs[u], pos=pos, **body))
    return shares


class Rounds(msgspec.Struct, frozen=True):
    decisions: list[Decision | None]
    adopted: list[Vec | None]
    delivered: int


def play_rounds(clues: Clues, step: int, shares: Sequence[BusMessage], n: int, links: LinkModel | None,
                deadline_ms: float, positions: Sequence[Vec], seqs: list[int], run: str,
                sampler: Sampler = counter_triples) -> Rounds:
    """The share round on the given share messages (in sender order), then the vote round; seqs
    (each MAV's last sequence number) is advanced by the votes."""
    deadline_s = deadline_ms / 1000
    started = rounds.start_s(rounds.share_round(step), deadline_s)
    held = _deliveries(links, shares, n, step, deadline_ms, started, positions)
    decided: dict[tuple[int, ...], Decision | None] = {}
    decisions = []
    for v in range(n):
        if held[v] not in decided:  # messages are in (sender, index) order already
            points = [shares[i] for i in held[v] if isinstance(shares[i], RefPoint)]
            decided[held[v]] = decision_of(points, step, clues, sampler)
        decisions.append(decided[held[v]])
    votes: list[BusMessage] = []
    for u in range(n):
        seqs[u] += 1
        votes.append(Vote(run=run, step=step, sender=u, seq=seqs[u], pos=to_geo(clues.origin, positions[u]),
                          estimate=estimate_of(decisions[u], clues.origin)))
    started = rounds.start_s(rounds.vote_round(step), deadline_s)
    ballots = _deliveries(links, votes, n, step, deadline_ms, started, positions)
    adoptions: dict[tuple[int, ...], Vec | None] = {}
    adopted: list[Vec | None] = []
    for v in range(n):
        if ballots[v] not in adoptions:
            adoptions[ballots[v]] = adoption_of({votes[i].sender: votes[i] for i in ballots[v]}, clues).waypoint
        adopted.append(adoptions[ballots[v]])
    delivered = sum(len(h) for h in held) - len(shares) + sum(len(b) for b in ballots) - n  # less their own
    return Rounds(decisions, adopted, delivered)


def fly(world: World, alg: Algorithm, seed: int, faults: Faults = PERFECT, deadline_ms: float = 1000.0,
        run: str = "engine") -> Flight:
    """One mission of world under alg, on the perfect network unless faults say otherwise; InputError
    if alg does not fit the world."""
    alg, n, clues = alg.check(world.n, world.m), world.n, world.clues()
    links = None if faults.perfect else LinkModel(faults, seed)
    indicators = queried(alg, world.m)
    paths: list[list[Vec | None]] = [[] for _ in range(n)]
    positions: list[Vec] = [world.waypoints[0]] * n
    seqs = [0] * n
    outcomes = []
    for step in range(1, len(world.steps) + 1):
        found = [u for u in range(n) if on_course(world, paths[u])]
        replies = dict(zip(found, sense_swarm(world, seed, step, found, indicators)))
        shares = share_messages(alg, replies, clues, step, positions, seqs, run)
        played = play_rounds(clues, step, shares, n, links, deadline_ms, positions, seqs, run)
        decisions, adopted = played.decisions, played.adopted
        for v in range(n):
            paths[v].append(adopted[v])
            if adopted[v] is not None:
                positions[v] = adopted[v]
        correct = sum(world.is_waypoint(step, p) for p in adopted)
        outcomes.append(StepOutcome(step, len(found), correct, adopted, decisions, len(shares) + n, played.delivered))
    reached = sum(on_course(world, p) for p in paths)
    return Flight(n, outcomes, reached, reached > n / 2)
