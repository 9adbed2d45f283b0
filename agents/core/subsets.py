"""Algorithm 3's N' and I' per waypoint ("it adjusts and updates its set of MAVs and set of
indicators employed in each waypoint"), from what a MAV observed at the previous one, never the truth.

With adapt F, a MAV that adopted a waypoint leaves out, at the next one, the MAVs that shared points
but none on the adopted circle, and the indicators it queried that replied to fewer than F of the
MAVs it heard points from, within the N' and I' the run started with (`--members`, `--subset`).
Whoever sat a waypoint out gave no evidence there, and is back at the next waypoint the MAV adopts
one. Fewer than three MAVs left, or no indicator, means the evidence is too thin: the starting sets.
A MAV that adopted nothing keeps its sets until it adopts a waypoint again.

Under loss MAVs hold different points, so their N' and I' may differ. Each MAV acts on its own
view: it queries its own I' and shares only if it is in its own N', and it takes every point it
receives, so that no MAV is silenced by another's view. In effect a MAV whose points missed the
circle it adopted sits the next waypoint out; its view of the others' membership is recorded
(`n_prime`) but only says whom it expected to share.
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


def adapted(view: Algorithm, start: Algorithm, points: Sequence[RefPoint], circle: Circle | None, clues: Clues,
            n: int, m: int) -> Algorithm:
    """The view (N' and I') this MAV flies the next waypoint with, having flown this one with view,
    held points and adopted a waypoint on circle (None: none); start is the run's algorithm."""
    if start.adapt is None or circle is None:
        return view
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
    mavs = range(n) if start.members is None else start.members
    kinds = range(m) if start.indicators is None else start.indicators
    members = tuple(u for u in mavs if u not in shared or u in fitted)
    asked = set(queried(view, m))
    indicators = tuple(i for i in kinds if i not in asked or len(replied[i]) >= start.adapt * len(shared))
    keep_members = len(members) < 3 or len(members) == len(mavs)
    keep_indicators = not indicators or len(indicators) == len(kinds)
    return msgspec.structs.replace(view, members=start.members if keep_members else members,
                                   indicators=start.indicators if keep_indicators else indicators)
