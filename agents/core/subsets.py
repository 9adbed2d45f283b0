"""Algorithm 3's N' and I' per waypoint ("it adjusts and updates its set of MAVs and set of
indicators employed in each waypoint"), from what a MAV observed at the previous one, never the truth.

With adapt F, a MAV that adopted a waypoint leaves out, at the next one, the MAVs that shared points
but none on the adopted circle, and the indicators it queried that replied to fewer than F of the
MAVs it heard points from. Whoever sat a waypoint out gave no evidence, and is back at the one after:
a MAV or an indicator is excluded for one waypoint at a time, on fresh evidence. Fewer than three
MAVs left, or no indicator, means the evidence is too thin: all of them. A MAV that adopted nothing
keeps its sets. Under loss MAVs hold different points, so their N' and I' may differ. Each MAV acts
on its own: it queries its own I', shares if it is in its own N', and takes every point it
receives, so that no MAV is silenced by another's view.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Sequence

import msgspec

from geomav.bus.messages import RefPoint
from geomav.core.algorithms import Algorithm, queried
from geomav.core.geometry import inlier_tolerance
from geomav.worldgen import Circle, Clues
from geomav.worldgen.frame import to_local


def adapted(alg: Algorithm, points: Sequence[RefPoint], circle: Circle | None, clues: Clues, n: int, m: int) -> Algorithm:
    """The algorithm (its N' and I') this MAV flies the next waypoint with, having held points and
    adopted a waypoint on circle (None: none); alg itself unless it adapts."""
    if alg.adapt is None or circle is None:
        return alg
    tol = inlier_tolerance(clues.sigma)
    shared: set[int] = set()
    fitted: set[int] = set()
    replied: dict[int, set[int]] = defaultdict(set)
    for p in points:
        at = to_local(clues.origin, (p.lat, p.lon))
        shared.add(p.sender)
        replied[p.indicator].add(p.sender)
        dx, dy = at[0] - circle.centre[0], at[1] - circle.centre[1]
        if abs(math.sqrt(dx * dx + dy * dy) - circle.radius) <= tol:
            fitted.add(p.sender)
    members = tuple(u for u in range(n) if u not in shared or u in fitted)
    asked = set(queried(alg, m))
    indicators = tuple(i for i in range(m) if i not in asked or len(replied[i]) >= alg.adapt * len(shared))
    return msgspec.structs.replace(alg, members=members if len(members) >= 3 and len(members) < n else None,
                                   indicators=indicators if indicators and len(indicators) < m else None)
