"""The paper's Figure 3, under two readings of "the majority rule".

(a) 11 MAVs, 3 faulty; (b) 8 MAVs, 3 faulty. The faulty MAVs' points lie on a wrong circle S' that
crosses S at two reliable MAVs' places. The paper counts MAVs: the two at the crossing "wrongly
determine circle S'" (a) or "are deceived by the three faulty MAVs" (b), so S' has 3 + 2 = 5 MAVs,
and S has 6 in (a) ("majority rule (six MAVs)": S) but 3 in (b) ("majority rule (five MAVs)": S').

points (geomav's rule, what the emulation decides by): every point counts for every circle it
lies on, so the crossing points support both: (a) 8 against 5, S; (b) 5 against 5, a tie, which
geomav's tie rules break (these exact points fit both circles equally well, so the smaller centre
wins: S; under GPS noise, the tighter fit, a coin). Nothing in the points tells a crossing MAV to
side with S'; the paper states that it does. So (b) follows from the paper's rules only with that
statement added.

paper: each MAV counts once, for the circle it determined, the crossing MAVs for S' as the paper
says. It needs to know which circle is wrong, which no MAV knows, so it is a reading of the figure,
not a decision rule.
"""

from __future__ import annotations

import math

import msgspec

from geomav.core.algorithms import decide
from geomav.core.geometry import inlier_tolerance
from geomav.output import Output
from geomav.worldgen import Circle, Vec

READINGS = ("points", "paper")
S = Circle((0.0, 0.0), 100.0)
V = (1.0, 0.0)
SIGMA = 0.5


def _ring(circle: Circle, degrees: list[float]) -> list[Vec]:
    return [circle.along((math.cos(math.radians(a)), math.sin(math.radians(a)))) for a in degrees]


def arrangement(n: int, faulty: int) -> tuple[list[Vec], list[Vec], Circle]:
    """The figure's points: n - faulty reliable MAVs on S (the first and last at the crossings), the
    faulty ones on S', which passes through those two."""
    reliable = _ring(S, [200 + 160 * j / max(1, n - faulty - 1) for j in range(n - faulty)])
    a, b = reliable[0], reliable[-1]
    mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
    chord = math.dist(a, b)
    normal = ((b[1] - a[1]) / chord, (a[0] - b[0]) / chord)
    centre = (mid[0] + 150 * normal[0], mid[1] + 150 * normal[1])
    wrong = Circle(centre, math.dist(centre, a))
    start = math.degrees(math.atan2(a[1] - centre[1], a[0] - centre[0]))
    end = math.degrees(math.atan2(b[1] - centre[1], b[0] - centre[0]))
    span = (start - end) % 360
    return reliable, _ring(wrong, [end - (span + (360 - span) * (j + 1) / (faulty + 1)) for j in range(faulty)]), wrong


class Panel(msgspec.Struct, frozen=True):
    panel: str
    n: int
    faulty: int
    for_s: int  # points (or MAVs) counted for S
    for_s_prime: int
    outcome: str  # "S" or "S'"
    tied: bool


class Figure3(Output, frozen=True, tag="figure3"):
    """What `geomav model --figure 3 --json` prints: both panels under one reading."""

    reading: str
    panels: list[Panel]


def panel(name: str, n: int, faulty: int, reading: str) -> Panel:
    reliable, wrong_points, wrong = arrangement(n, faulty)
    if reading == "paper":
        for_s = len(reliable) - 2  # the two at the crossings side with S'
        for_s_prime = faulty + 2
        return Panel(name, n, faulty, for_s, for_s_prime, "S" if for_s > for_s_prime else "S'", for_s == for_s_prime)
    points = reliable + wrong_points
    decision = decide(points, V, SIGMA)
    assert decision is not None  # the figure's points make a circle (S's reliable ones alone do)
    on_s = math.dist(decision.circle.centre, S.centre) < math.dist(decision.circle.centre, wrong.centre)
    tol = inlier_tolerance(SIGMA)
    for_s, for_s_prime = (sum(abs(math.dist(p, c.centre) - c.radius) <= tol for p in points) for c in (S, wrong))
    return Panel(name, n, faulty, for_s, for_s_prime, "S" if on_s else "S'", decision.tied)


def figure3(reading: str = "points") -> Figure3:
    if reading not in READINGS:
        raise ValueError(f"unknown reading {reading!r}")
    return Figure3(reading, [panel("a", 11, 3, reading), panel("b", 8, 3, reading)])
