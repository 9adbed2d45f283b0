"""Where a MAV is during a step: the legs between its phases, from the clues and what it adopted.

Positions follow the mission's logical schedule, never the wall clock. Step i begins where step i-1
left the MAV: at p_0, or at the place it searched from, having voted there. It flies to the waypoint
it adopted (if it adopted one), then along d_i for reach_i to the search area, then to its place
(recognition says where that is), and queries, shares and votes from there. After the last step it
flies to the waypoint it adopted. So a message's position is its sender's place at the message's
step, the same in every run of a seed, and the distance-based loss acts on real separations.
"""

from __future__ import annotations

import math

from geomav.worldgen import Clues, Vec

# The scale of a search area: the true one holds its circle (radius 60 to 120 m) within it; a wrong
# one's look-alikes may lie further (anywhere in its 200 m cell). It sizes the flight window only.
SEARCH_RADIUS_M = 150.0
SPEED_M_S = 10.0
TIME_SCALE = 1000.0  # mission seconds per wall second, for the flights (the rounds run in wall time)


def start_of(here: Vec, adopted: Vec | None) -> Vec:
    """Where the MAV sets off along d: the waypoint it adopted, else where it is (it hovered)."""
    return here if adopted is None else adopted


def search_area(start: Vec, clues: Clues, step: int) -> Vec:
    """The centre of the area a MAV searches at step, flying reach_step along d_step from start."""
    d, reach = clues.d[step], clues.reach[step]
    return (start[0] + reach * d[0], start[1] + reach * d[1])


def outbound(adopted: Vec | None, area: Vec, place: Vec) -> list[Vec]:
    """Where the step's legs end: the adopted waypoint (if any), the search area, the MAV's place."""
    return ([] if adopted is None else [adopted]) + [area, place]


def flight_s(clues: Clues, step: int, speed: float, time_scale: float) -> float:
    """Wall seconds of step's flight window: back to a waypoint on the last circle, reach_step along
    d, into the search area (3 search radii and the reach), at speed, scaled. Every MAV flies its legs
    in this window, whatever their length, so that the schedule is one for all."""
    return (clues.reach[step] + 3 * SEARCH_RADIUS_M) / speed / time_scale


def home_s(speed: float, time_scale: float) -> float:
    """Wall seconds of the last leg, from the last place to the destination (a chord of the circle)."""
    return 2 * SEARCH_RADIUS_M / speed / time_scale


def timed(here: Vec, legs: list[Vec], window_s: float) -> list[tuple[float, Vec]]:
    """When (wall seconds into the window) the MAV reaches the end of each leg, the window shared
    out by leg length."""
    lengths, at = [], here
    for leg in legs:
        lengths.append(math.dist(at, leg))
        at = leg
    total = math.fsum(lengths)
    out, elapsed = [], 0.0
    for leg, length in zip(legs, lengths, strict=True):
        elapsed += length
        out.append((window_s * (elapsed / total if total > 0 else 1.0), leg))
    return out
