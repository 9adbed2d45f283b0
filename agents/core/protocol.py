"""The pure steps of a round, shared by the process agent, the in-process engine and the audit:
what a MAV publishes, what it decides from what it received, what it adopts from the votes.

Points travel as GPS coordinates, so decisions are made on points converted back from the
messages, exactly as a receiver sees them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from geomav.bus.messages import Abstain, Estimate, RefPoint, Vote
from geomav.core.algorithms import Decision, Share, decide
from geomav.core.geometry import Sampler, counter_triples
from geomav.core.voting import Adoption, adopt
from geomav.worldgen import Clues, Vec
from geomav.worldgen.frame import to_geo, to_local


def share_fields(shared: Share, origin: tuple[float, float]) -> list[tuple[type, dict[str, object]]]:
    """The messages (type and body) that publish a MAV's share: its points, or one abstain."""
    if not shared.points:
        return [(Abstain, {"reason": shared.reason})]
    out: list[tuple[type, dict[str, object]]] = []
    for index, reply in enumerate(shared.points):
        lat, lon = to_geo(origin, reply.point)
        out.append((RefPoint, {"lat": lat, "lon": lon, "indicator": reply.indicator, "index": index,
                               "count": len(shared.points)}))
    return out


def decision_of(points: Sequence[RefPoint], step: int, clues: Clues, sampler: Sampler = counter_triples) -> Decision | None:
    """A MAV's own decision from the points it holds, ordered by (sender, index)."""
    return decide([to_local(clues.origin, (p.lat, p.lon)) for p in points], clues.v[step], clues.sigma, sampler)


def estimate_of(decision: Decision | None, origin: tuple[float, float]) -> Estimate | None:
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
