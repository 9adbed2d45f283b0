"""Adopting the swarm's decision from the votes a MAV received (its own included)."""

from __future__ import annotations

from collections.abc import Mapping

import msgspec

from geomav.core.geometry import largest_cluster
from geomav.worldgen import Vec


class Adoption(msgspec.Struct, frozen=True):
    """The adopted waypoint, how many votes agreed with it, how many votes were cast, and whose
    vote it is (None: no vote's)."""

    waypoint: Vec | None
    support: int
    votes: int
    sender: int | None = None


def adopt(votes: Mapping[int, Vec | None], tolerance: float) -> Adoption:
    """The waypoint of the largest group of votes within tolerance of each other.

    Votes are taken in sender order and a tie goes to the group around the lowest sender, whose own
    waypoint is adopted (a real decision, not an average). Undecided votes (None) count for nothing.
    """
    decided = [(sender, w) for sender, w in sorted(votes.items()) if w is not None]
    group = largest_cluster([w for _, w in decided], tolerance)
    if not group:
        return Adoption(None, 0, len(decided))
    sender, waypoint = decided[group[0]]
    return Adoption(waypoint, len(group), len(decided), sender)
