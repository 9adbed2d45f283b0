"""The paper's four decisional algorithms (section 4) as pure functions.

They differ in what each MAV queries and shares; all then decide the same way: the circle with the
most support among the shared points, and the waypoint p = c + R v on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec

from geomav.core.geometry import Fit, best_circle, inlier_tolerance, largest_cluster
from geomav.core.recognition import Reply
from geomav.worldgen import Circle, Vec

NAMES = {1: "single indicator", 2: "hierarchical", 3: "flat", 4: "threshold"}


class Algorithm(msgspec.Struct, frozen=True):
    """Which algorithm, with its parameters.

    indicator: the one indicator of algorithm 1. threshold: algorithm 4's t (a MAV with more than
    t replies votes). members, indicators: algorithm 3's N' and I' (None: all).
    """

    number: int = 2
    indicator: int = 0
    threshold: int = 1
    members: tuple[int, ...] | None = None
    indicators: tuple[int, ...] | None = None

    @property
    def name(self) -> str:
        return NAMES[self.number]

    def check(self, n: int, m: int) -> "Algorithm":
        """Raise ValueError (one line) if the parameters do not fit a swarm of n MAVs with m indicators."""
        if self.number not in NAMES:
            raise ValueError(f"unknown algorithm {self.number} (choose 1, 2, 3 or 4)")
        if not 0 <= self.indicator < m:
            raise ValueError(f"--indicator must be in 0..{m - 1}, got {self.indicator}")
        if self.threshold < 0:
            raise ValueError(f"--threshold must be >= 0, got {self.threshold}")
        for name, values, bound in (("MAV", self.members, n), ("indicator", self.indicators, m)):
            if values is not None and (not values or any(not 0 <= x < bound for x in values)):
                raise ValueError(f"algorithm 3's {name} subset must be non-empty ids in 0..{bound - 1}")
        return self


class Share(msgspec.Struct, frozen=True):
    """What a MAV publishes in the share phase: its points, or nothing and the reason why."""

    points: list[Reply]
    reason: str = ""


class Decision(msgspec.Struct, frozen=True):
    """A MAV's own answer for a step: the circle it found, the waypoint on it, and the indices of
    the points on the circle (its support)."""

    circle: Circle
    waypoint: Vec
    inliers: tuple[int, ...]
    tied: bool

    @property
    def support(self) -> int:
        return len(self.inliers)


def queried(alg: Algorithm, m: int) -> list[int]:
    if alg.number == 1:
        return [alg.indicator]
    if alg.number == 3 and alg.indicators is not None:
        return sorted(alg.indicators)
    return list(range(m))


def own_majority(replies: Sequence[Reply], sigma: float) -> tuple[Vec, int] | None:
    """The mean of the largest cluster of a MAV's own replies, and its size.

    Replies within twice the inlier tolerance of one another agree. Equal clusters: the one around
    the reply of the lowest-numbered indicator wins.
    """
    ordered = sorted(replies, key=lambda r: r.indicator)
    cluster = largest_cluster([r.point for r in ordered], 2 * inlier_tolerance(sigma))
    if not cluster:
        return None
    xs, ys = zip(*(ordered[i].point for i in cluster))
    return (math.fsum(xs) / len(xs), math.fsum(ys) / len(ys)), len(cluster)


def share(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    """The points MAV mav shares under alg, given its own replies (from queried(alg, m))."""
    if not replies:
        return Share([], "no reply")
    if alg.number == 1:
        return Share([replies[0]])
    if alg.number == 3:
        if alg.members is not None and mav not in alg.members:
            return Share([], "not in N'")
        return Share(sorted(replies, key=lambda r: r.indicator))
    if alg.number == 4 and len(replies) <= alg.threshold:
        return Share([], f"{len(replies)} replies, not more than t={alg.threshold}")
    majority = own_majority(replies, sigma)
    assert majority is not None
    return Share([Reply(-1, majority[0])])


def decide(points: Sequence[Vec], v: Vec, sigma: float) -> Decision | None:
    """The circle most points lie on and its waypoint c + R v, or None when no circle can be found."""
    fit: Fit | None = best_circle(points, sigma)
    if fit is None:
        return None
    return Decision(fit.circle, fit.circle.along(v), fit.inliers, fit.tied)
