"""The paper's four decisional algorithms (section 4) as pure functions, and the plug-in point.

They differ in what each MAV queries and shares; all then decide the same way: the circle with the
most support among the shared points, and the waypoint p = c + R v on it. The four built-in
sharing rules are registered by number; a researcher's own rule ("more sophisticated majority
strategies", the paper's conclusion), a function (mav, replies, sigma) -> Share named
"module:function" (see geomav.plugins), runs wherever the built-in ones do: the swarm, the engine,
the what-if.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, cast

import msgspec

from geomav import plugins
from geomav.core.geometry import Fit, Sampler, best_circle, counter_triples, inlier_tolerance, largest_cluster
from geomav.core.recognition import Reply
from geomav.errors import InputError
from geomav.worldgen import Circle, Vec

NAMES = {1: "single indicator", 2: "hierarchical", 3: "flat", 4: "threshold"}
VOTE_POLICIES = ("paper", "all", "none")


def default_threshold(m: int) -> int:
    """Algorithm 4's t when none is given: a MAV with more than half its indicators' replies votes."""
    return m // 2


class Share(msgspec.Struct, frozen=True):
    """What a MAV publishes in the share phase: its points, or nothing and the reason why."""

    points: list[Reply]
    reason: str = ""


class Algorithm(msgspec.Struct, frozen=True):
    """Which algorithm, with its parameters.

    indicator: the one indicator of algorithm 1. threshold: algorithm 4's t (a MAV with more than
    t replies votes; None: default_threshold(m), resolved by check). members, indicators:
    algorithm 3's N' and I' (None: all). rule: a plug-in sharing rule "module:function" instead of
    a numbered one (its MAVs query every indicator). vote: who votes (see `voter`). quorum: a
    fraction F; a decision then needs more than F of the expected points or votes (see protocol).
    adapt: a fraction F; algorithm 3 then updates N' and I' at every waypoint (see subsets).
    caps: a receiver takes no more of a sender a step than an honest MAV sends (see protocol.refusal).
    chernoff: the eps at which Eq. 5 picked the threshold (None: given, or the default).
    """

    number: int = 2
    indicator: int = 0
    threshold: int | None = None
    members: tuple[int, ...] | None = None
    indicators: tuple[int, ...] | None = None
    rule: str | None = None
    vote: str = "paper"
    quorum: float | None = None
    adapt: float | None = None
    caps: bool = True
    chernoff: float | None = None

    @property
    def label(self) -> int | str:
        """The number, or the plug-in's "module:function"."""
        return self.rule or self.number

    def check(self, n: int, m: int) -> "Algorithm":
        """This algorithm for n MAVs with m indicators, its threshold resolved; InputError (one line)
        if the parameters do not fit."""
        if self.threshold is None:
            return msgspec.structs.replace(self, threshold=default_threshold(m)).check(n, m)
        if self.rule is not None:
            plugins.rule(self.rule)
        elif self.number not in NAMES:
            raise InputError(f"unknown algorithm {self.number} (choose 1, 2, 3 or 4, or module:function)")
        if self.vote not in VOTE_POLICIES:
            raise InputError(f"unknown vote policy {self.vote!r} (choose {', '.join(VOTE_POLICIES)})")
        if self.quorum is not None and not 0.0 <= self.quorum < 1.0:
            raise InputError(f"--quorum must be a fraction in [0, 1), got {self.quorum}")
        if self.adapt is not None and (self.rule is not None or self.number != 3 or not 0.0 < self.adapt <= 1.0):
            raise InputError(f"--adapt is algorithm 3's, a fraction in (0, 1], got {self.adapt}")
        if not 0 <= self.indicator < m:
            raise InputError(f"--indicator must be in 0..{m - 1}, got {self.indicator}")
        if self.threshold < 0:
            raise InputError(f"--threshold must be >= 0, got {self.threshold}")
        for name, values, bound in (("MAV", self.members, n), ("indicator", self.indicators, m)):
            if values is not None and (not values or len(set(values)) < len(values)
                                       or any(not 0 <= x < bound for x in values)):
                raise InputError(f"algorithm 3's {name} subset must be distinct ids in 0..{bound - 1}, not empty")
        return self


def algorithm(spec: int | str, threshold: int | None = None, **options: Any) -> Algorithm:
    """The algorithm a user names (1-4, or "module:function"); check(n, m) fits it to a world."""
    if isinstance(spec, str) and not spec.isdigit():
        return Algorithm(0, threshold=threshold, rule=spec, **options)
    return Algorithm(int(spec), threshold=threshold, **options)


class OwnDecision(msgspec.Struct, frozen=True):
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
    if alg.rule is None and alg.number == 1:
        return [alg.indicator]
    if alg.rule is None and alg.number == 3 and alg.indicators is not None:
        return sorted(alg.indicators)
    return list(range(m))


def points_per_mav(alg: Algorithm, m: int) -> int:
    """The most points one MAV shares in a step: every indicator's reply in algorithm 3 and a
    plug-in's, else one point."""
    return len(queried(alg, m)) if alg.rule is not None or alg.number == 3 else 1


def cap(alg: Algorithm, m: int) -> int | None:
    """The points a receiver takes of one sender a step (None: no caps): what an honest MAV shares
    at most under the algorithm as configured, whose N' and I' adapted views only ever narrow."""
    return points_per_mav(alg, m) if alg.caps else None


def own_majority(replies: Sequence[Reply], sigma: float) -> tuple[Vec, int] | None:
    """The mean of the largest cluster of a MAV's own replies, and its size.

    Replies within twice the inlier tolerance of one another agree. Equal clusters: the one around
    the reply of the lowest-numbered indicator wins.
    """
    ordered = sorted(replies, key=lambda r: r.indicator)
    cluster = largest_cluster([r.point for r in ordered], 2 * inlier_tolerance(sigma))
    if not cluster:
        return None
    xs, ys = zip(*(ordered[i].point for i in cluster), strict=True)
    return (math.fsum(xs) / len(xs), math.fsum(ys) / len(ys)), len(cluster)


def _majority_point(replies: Sequence[Reply], sigma: float) -> Share:
    majority = own_majority(replies, sigma)
    assert majority is not None  # replies is not empty
    return Share([Reply(-1, majority[0])])


def _single(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    return Share([replies[0]])


def _hierarchical(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    return _majority_point(replies, sigma)


def _flat(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    if alg.members is not None and mav not in alg.members:
        return Share([], "not in N'")
    return Share(sorted(replies, key=lambda r: r.indicator))


def _threshold(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    assert alg.threshold is not None  # check resolves it
    if len(replies) <= alg.threshold:
        return Share([], f"{len(replies)} replies, not more than t={alg.threshold}")
    return _majority_point(replies, sigma)


BUILT_IN: dict[int, Callable[[Algorithm, int, Sequence[Reply], float], Share]] = {
    1: _single, 2: _hierarchical, 3: _flat, 4: _threshold,
}


def share(alg: Algorithm, mav: int, replies: Sequence[Reply], sigma: float) -> Share:
    """The points MAV mav shares under alg, given its own replies (from queried(alg, m))."""
    if not replies:
        return Share([], "no reply")
    if alg.rule is not None:
        return cast(Share, plugins.rule(alg.rule)(mav, list(replies), sigma))  # a rule returns a Share (see plugins)
    return BUILT_IN[alg.number](alg, mav, replies, sigma)


def voter(alg: Algorithm, mav: int, sharing: bool) -> bool:
    """Whether mav votes this step, sharing points or not.

    paper: as each algorithm's text says: algorithm 3's N' ("all MAVs u in N' pick the majority"),
    algorithm 4's VOTERS (the MAVs that shared a point: more than t replies), and every MAV in
    algorithms 1 and 2 and a plug-in's ("all MAVs adopt the outcome of the swarm majority"). all:
    every MAV. none: nobody; there is no vote round and each MAV keeps its own decision.
    """
    if alg.vote != "paper":
        return alg.vote == "all"
    if alg.rule is None and alg.number == 3:
        return alg.members is None or mav in alg.members
    if alg.rule is None and alg.number == 4:
        return sharing
    return True


def decide(points: Sequence[Vec], v: Vec, sigma: float, sampler: Sampler = counter_triples) -> OwnDecision | None:
    """The circle most points lie on and its waypoint c + R v, or None when no circle can be found."""
    fit: Fit | None = best_circle(points, sigma, sampler)
    if fit is None:
        return None
    return OwnDecision(fit.circle, fit.circle.along(v), fit.inliers, fit.tied)
