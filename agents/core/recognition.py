"""The place-recognition simulator: the only code that reads the world's truth.

A MAV searches where it is. Flying reach_i along d_i from where the previous step left it, it reaches
a search area. Within the world's tolerance of the true one (it started from p_(i-1)), it finds its
own place there and queries its indicators: each replies with probability q_i (as the conditions at
the waypoint have it), with the place, or, with probability p_i (the MAV's own, where the world
gives one per MAV), one of the place's decoys.
Anywhere else it is in a wrong area, which holds, with the world's `lookalikes` probability,
look-alikes of the step's places: one circle of them, so the wrong points of MAVs searching there
agree with each other. There a MAV flies to the look-alike
of its place, and an indicator that replies mistakes it for the place with probability p_i (else it
rightly says "not here"). Where a wrong area holds nothing, a MAV finds nothing. Wrong areas are not
in the world file: a look-alike circle is a seeded function of the world's seed, the step and the
area's cell on a LOOKALIKE_CELL_M grid, so the same wrong spot always holds the same look-alikes.

Every query draws counter-based uniforms (`draws`) of (seed, step, MAV, indicator, purpose), so a
reply does not depend on which other queries were made or in what order, and a whole swarm's
queries can be drawn in one vectorised call (the in-process engine) with the very values one agent
draws alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np

from geomav import draws
from geomav.worldgen import Circle, Vec, World
from geomav.worldgen.portable import cos_sin, log, unit

_HEARD, _WRONG, _PICK, _NOISE1, _NOISE2 = range(5)  # the purposes of one query's five draws
_EXISTS, _CX, _CY, _RADIUS, _PLACE = range(5)  # the purposes of a wrong area's draws (_PLACE, MAV: its look-alike)
LOOKALIKE_CELL_M = 200.0
LOOKALIKE_RADIUS_M = (60.0, 120.0)  # as the generator's circles

TRUE_AREA, LOOKALIKES, NOTHING = "true area", "look-alikes", "nothing"


class Reply(msgspec.Struct, frozen=True):
    """A GPS fix (local frame) that indicator says is the MAV's place."""

    indicator: int
    point: Vec


class Survey(msgspec.Struct, frozen=True):
    """What a MAV finds in its search area: where its place (or the look-alike of it) is, which it
    flies to and queries from, and which kind of area it was."""

    place: Vec
    kind: str  # TRUE_AREA, LOOKALIKES or NOTHING


def uniforms(seed: int, step: int, mavs: Sequence[int] | np.ndarray,
             indicators: Sequence[int] | np.ndarray) -> np.ndarray:
    """Uniforms in [0, 1) of shape (len(mavs), len(indicators), 5), one per purpose."""
    return draws.uniform(seed, draws.SENSE, step, draws.words(mavs)[:, None, None],
                         draws.words(indicators)[None, :, None], draws.words(range(5))[None, None, :])


def _cell(world: World, step: int, area: Vec) -> tuple[list[int], int]:
    """The area's cell on the look-alike grid, and the hash all of the cell's draws extend."""
    cell = [math.floor(c / LOOKALIKE_CELL_M) for c in area]
    return cell, draws.hash64(world.seed, draws.LOOKALIKES, step, *(c & draws.MASK for c in cell))


def lookalike_circle(world: World, step: int, area: Vec) -> Circle | None:
    """The circle of look-alikes of step's places in the wrong area's cell, or None if it holds none."""
    return _lookalikes(world, *_cell(world, step, area))


def _lookalikes(world: World, cell: list[int], h: int) -> Circle | None:
    u = [draws.to_unit(draws.extend(h, purpose)) for purpose in range(_PLACE)]
    if u[_EXISTS] >= world.lookalikes:
        return None
    low, high = LOOKALIKE_RADIUS_M
    centre = ((cell[0] + u[_CX]) * LOOKALIKE_CELL_M, (cell[1] + u[_CY]) * LOOKALIKE_CELL_M)
    return Circle(centre, low + (high - low) * u[_RADIUS])


def survey(world: World, step: int, mav: int, area: Vec) -> Survey:
    """Where MAV mav's place is for a search of step's places in the area centred at area."""
    if math.dist(area, world.search_area(step)) <= world.tolerance:
        return Survey(world.steps[step - 1].places[mav].position, TRUE_AREA)
    cell, h = _cell(world, step, area)
    circle = _lookalikes(world, cell, h)
    if circle is None:
        return Survey(area, NOTHING)
    angle = 2 * math.pi * draws.to_unit(draws.extend(h, _PLACE, mav))
    return Survey(circle.along(unit(angle)), LOOKALIKES)


def sense(world: World, seed: int, step: int, mavs: Sequence[int], areas: Sequence[Vec],
          indicators: Sequence[int]) -> list[tuple[Survey, list[Reply]]]:
    """Each MAV's survey of its search area and the replies its indicators give there.

    The GPS fix adds isotropic Gaussian noise sigma (Box-Muller, on the portable log, cos and sin,
    so that a fix has the same bits on every machine).
    """
    surveys = [survey(world, step, u, a) for u, a in zip(mavs, areas, strict=True)]
    if not mavs or not indicators:
        return [(s, []) for s in surveys]
    u = uniforms(seed, step, np.asarray(mavs), np.asarray(indicators))
    rows = world.error_probabilities()
    p = np.array([[rows[mav][i] for i in indicators] for mav in mavs])  # each MAV's own
    qs = world.reply_probabilities(step)
    q = np.array([qs[i] for i in indicators])
    heard, wrong = u[..., _HEARD] < q, u[..., _WRONG] < p
    radius = world.sigma * np.sqrt(-2.0 * log(1.0 - u[..., _NOISE1]))  # 1 - u is exact: u is k / 2**53
    cos, sin = cos_sin(2.0 * np.pi * u[..., _NOISE2])
    dx, dy = radius * cos, radius * sin
    places = world.steps[step - 1].places
    out = []
    for a, (mav, surveyed) in enumerate(zip(mavs, surveys, strict=True)):
        replies = []
        for b, ind in enumerate(indicators):
            if not heard[a, b] or surveyed.kind == NOTHING or (surveyed.kind == LOOKALIKES and not wrong[a, b]):
                continue
            if surveyed.kind == LOOKALIKES:
                truth = surveyed.place
            else:
                place = places[mav]
                truth = place.decoys[int(u[a, b, _PICK] * len(place.decoys))] if wrong[a, b] else place.position
            replies.append(Reply(ind, (truth[0] + float(dx[a, b]), truth[1] + float(dy[a, b]))))
        out.append((surveyed, replies))
    return out
