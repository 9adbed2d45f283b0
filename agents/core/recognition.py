"""The place-recognition simulator: the only code that reads the world's truth.

Every query draws counter-based uniforms (`draws`) of (seed, step, MAV, indicator, purpose), so a
reply does not depend on which other queries were made or in what order: algorithm 1's reply from
indicator 0 is the same reply algorithm 2 sees from indicator 0, and a whole swarm's queries can be
drawn in one vectorised call (the in-process engine) with the very values one agent draws alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import msgspec
import numpy as np

from geomav import draws
from geomav.worldgen import Vec, World
from geomav.worldgen.portable import cos_sin, log

_HEARD, _WRONG, _PICK, _NOISE1, _NOISE2 = range(5)  # the purposes of one query's five draws


class Reply(msgspec.Struct, frozen=True):
    """A GPS fix (local frame) that indicator says is the MAV's place."""

    indicator: int
    point: Vec


def uniforms(seed: int, step: int, mavs: Sequence[int], indicators: Sequence[int]) -> np.ndarray:
    """Uniforms in [0, 1) of shape (len(mavs), len(indicators), 5), one per purpose."""
    return draws.uniform(seed, draws.SENSE, step, draws.words(mavs)[:, None, None],
                         draws.words(indicators)[None, :, None], draws.words(range(5))[None, None, :])


def on_course(world: World, path: Sequence[Vec | None]) -> bool:
    """Whether the waypoints a MAV adopted so far (steps 1, 2, ...) are all the true ones."""
    return all(world.is_waypoint(i, p) for i, p in enumerate(path, 1))


def sense_swarm(world: World, seed: int, step: int, mavs: Sequence[int], indicators: Sequence[int]) -> list[list[Reply]]:
    """The replies each of mavs (all on course) gets at step from the given indicators.

    Indicator i replies with probability q_i; a reply is the MAV's place with probability 1 - p_i,
    else one of its decoys; the GPS fix adds isotropic Gaussian noise sigma (Box-Muller, on the
    portable log, cos and sin, so that a fix has the same bits on every machine).
    """
    if not mavs or not indicators:
        return [[] for _ in mavs]
    u = uniforms(seed, step, np.asarray(mavs), np.asarray(indicators))
    p = np.array([world.indicators[i].p for i in indicators])
    q = np.array([world.indicators[i].q for i in indicators])
    heard, wrong = u[..., _HEARD] < q, u[..., _WRONG] < p
    radius = world.sigma * np.sqrt(-2.0 * log(1.0 - u[..., _NOISE1]))  # 1 - u is exact: u is k / 2**53
    cos, sin = cos_sin(2.0 * np.pi * u[..., _NOISE2])
    dx, dy = radius * cos, radius * sin
    places = world.steps[step - 1].places
    out = []
    for a, mav in enumerate(mavs):
        place = places[mav]
        replies = []
        for b, ind in enumerate(indicators):
            if not heard[a, b]:
                continue
            truth = place.decoys[int(u[a, b, _PICK] * len(place.decoys))] if wrong[a, b] else place.position
            replies.append(Reply(ind, (truth[0] + float(dx[a, b]), truth[1] + float(dy[a, b]))))
        out.append(replies)
    return out


def sense(world: World, seed: int, step: int, mav: int, indicators: Sequence[int], path: Sequence[Vec | None]) -> list[Reply]:
    """The replies MAV mav gets at step, having flown path so far: nothing when off course (it
    searches the wrong area)."""
    if not on_course(world, path):
        return []
    return sense_swarm(world, seed, step, [mav], indicators)[0]
