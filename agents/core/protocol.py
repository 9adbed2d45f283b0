"""The pure steps of a round, shared by the process agent, the in-process engine and the audit:
what a MAV publishes, what it decides from what it received, what it adopts from the votes.

Quorum F (off by default): a MAV's own decision needs a circle of more than F times the points it
expects this step (each live member's share as announced, or as many as the algorithm shares per
MAV where none of it arrived); without it the MAV decides nothing and votes undecided. Its adoption
needs more than F times the votes it expects (the live members whose share said they vote, or is
not in); without it the MAV keeps its own decision. It also keeps its own decision when no decided
vote reached it (a non-voter whose voters' votes were all lost), and under the vote policy none.

Points travel as GPS coordinates, so decisions are made on points converted back from the
messages, exactly as a receiver sees them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import msgspec

from geomav.bus.messages import Abstain, Estimate, Message, RefPoint, Vote
from geomav.core.algorithms import Algorithm, OwnDecision, Share, decide
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.voting import Adoption, adopt
from geomav.worldgen import Circle, Clues, Vec
from geomav.worldgen.frame import to_geo, to_local

POINTS, VOTES = "points", "votes"  # the two quorums; also where an adoption came from (own: its decision)
OWN = "own"


def share_fields(shared: Share, origin: tuple[float, float], voter: bool) -> list[tuple[type, dict[str, object]]]:
    """The messages (type and body) that publish a MAV's share: its points, or one abstain."""
    if not shared.points:
        return [(Abstain, {"reason": shared.reason, "voter": voter})]
    out: list[tuple[type, dict[str, object]]] = []
    for index, reply in enumerate(shared.points):
        lat, lon = to_geo(origin, reply.point)
        out.append((RefPoint, {"lat": lat, "lon": lon, "indicator": reply.indicator, "index": index,
                               "count": len(shared.points), "voter": voter}))
    return out


def decision_of(points: Sequence[RefPoint], step: int, clues: Clues,
                sampler: Sampler = counter_triples) -> OwnDecision | None:
    """A MAV's own decision from the points it holds, ordered by (sender, index)."""
    return decide([to_local(clues.origin, (p.lat, p.lon)) for p in points], clues.v[step], clues.sigma, sampler)


def announced_by(shares: Iterable[RefPoint | Abstain], cap: int | None = None) -> dict[int, tuple[int, bool]]:
    """What each sender's share of a step announced: (points, whether it votes); no more than the
    cap, where the caps are on."""
    out: dict[int, tuple[int, bool]] = {}
    for m in shares:
        count = 0 if isinstance(m, Abstain) else m.count if cap is None else min(m.count, cap)
        out.setdefault(m.sender, (count, m.voter))
    return out


def refusal(msg: Message, points: Mapping[int, RefPoint], abstained: bool, voted: bool, cap: int) -> str:
    """Why a receiver refuses msg under the per-sender caps, given what it holds of msg's sender at
    msg's step (its points by index, an abstain, a vote); "" if it does not. A sender shares one
    share, at most cap points (its indices 0..cap-1, each once), and casts one vote a step: a liar
    stuffing a round with points or votes counts as one honest MAV at most."""
    if isinstance(msg, Vote):
        return f"a second vote from sender {msg.sender} at step {msg.step}" if voted else ""
    if abstained or (isinstance(msg, Abstain) and points):
        return f"sender {msg.sender} already shared at step {msg.step}"
    if isinstance(msg, RefPoint):
        if msg.index >= cap:
            return f"point {msg.index}: at most {cap} point(s) per sender and step"
        if msg.index in points:
            return f"a second point {msg.index} from sender {msg.sender} at step {msg.step}"
    return ""


def expectations(announced: Mapping[int, tuple[int, bool]], members: Iterable[int],
                 per_mav: int) -> tuple[int, frozenset[int]]:
    """The points a MAV expects this step, and the members whose vote it expects: each member's share
    as announced, or per_mav points and a vote where none of it arrived."""
    points, voters = 0, set()
    for s in members:
        count, votes = announced.get(s, (per_mav, True))
        points += count
        if votes:
            voters.add(s)
    return points, frozenset(voters)


def quorate(support: int, expected: int, quorum: float | None) -> bool:
    return quorum is None or support > quorum * expected


def own_decision(points: Sequence[RefPoint], step: int, clues: Clues, alg: Algorithm, expected_points: int,
                 sampler: Sampler = counter_triples) -> tuple[OwnDecision | None, bool]:
    """The MAV's own decision, None without a point quorum; and whether it lacked one."""
    decision = decision_of(points, step, clues, sampler)
    if decision is not None and not quorate(decision.support, expected_points, alg.quorum):
        return None, True
    return decision, False


class Settled(msgspec.Struct, frozen=True):
    """What a MAV adopts, and from where: the votes, or its own decision (OWN); the circle of the
    adopted waypoint; whether the vote quorum was missing."""

    adoption: Adoption
    source: str
    circle: Circle | None = None
    lacked_votes: bool = False


def settle(own: OwnDecision | None, votes: Mapping[int, Vote], clues: Clues, alg: Algorithm,
           expected_votes: int) -> Settled:
    """The waypoint a MAV adopts from its own decision and the votes it holds (see the module doc)."""
    mine = Adoption(None if own is None else own.waypoint, 0, 0)
    circle = None if own is None else own.circle
    if alg.vote == "none":
        return Settled(mine, OWN, circle)
    adoption = adoption_of(votes, clues)
    if adoption.waypoint is None and own is not None:
        return Settled(msgspec.structs.replace(mine, votes=adoption.votes), OWN, circle)
    if adoption.waypoint is None:
        return Settled(adoption, VOTES)
    if not quorate(adoption.support, expected_votes, alg.quorum):
        return Settled(msgspec.structs.replace(mine, votes=adoption.votes), OWN, circle, lacked_votes=True)
    assert adoption.sender is not None  # an adopted waypoint is a sender's vote
    estimate = votes[adoption.sender].estimate
    assert estimate is not None  # an adopted vote is a decided one
    centre = to_local(clues.origin, (estimate.centre_lat, estimate.centre_lon))
    return Settled(adoption, VOTES, Circle(centre, estimate.radius))


def estimate_of(decision: OwnDecision | None, origin: tuple[float, float]) -> Estimate | None:
    if decision is None:
        return None
    lat, lon = to_geo(origin, decision.waypoint)
    clat, clon = to_geo(origin, decision.circle.centre)
    return Estimate(lat, lon, clat, clon, decision.circle.radius, decision.support)


def vote_waypoint(vote: Vote, origin: tuple[float, float]) -> Vec | None:
    return None if vote.estimate is None else to_local(origin, (vote.estimate.lat, vote.estimate.lon))


def adoption_of(votes: Mapping[int, Vote], clues: Clues) -> Adoption:
    """The adopted waypoint from the votes held (own included), keyed by sender."""
    return adopt({s: vote_waypoint(v, clues.origin) for s, v in sorted(votes.items())}, clues.tolerance)
