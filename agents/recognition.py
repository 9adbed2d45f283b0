"""The place-recognition simulator: the only code that reads the world's truth.

Every query draws from its own counter-based stream (seed, step, MAV, indicator), so a reply does
not depend on which other queries were made or in what order: algorithm 1's reply from indicator 0
is the same reply algorithm 2 sees from indicator 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import msgspec
import numpy as np

from worldgen import Vec, World

SENSE_STREAM = 0x5E45E


class Reply(msgspec.Struct, frozen=True):
    """A GPS fix (local frame) that indicator says is the MAV's place."""

    indicator: int
    point: Vec


def on_course(world: World, path: Sequence[Vec | None]) -> bool:
    """Whether the waypoints a MAV adopted so far (steps 1, 2, ...) are all the true ones."""
    return all(p is not None and math.dist(p, world.waypoints[i]) <= world.tolerance for i, p in enumerate(path, 1))


def sense(world: World, seed: int, step: int, mav: int, indicators: Sequence[int], path: Sequence[Vec | None]) -> list[Reply]:
    """The replies MAV mav gets at step from the given indicators, having flown path so far.

    An off-course MAV searches the wrong area and finds nothing. Otherwise indicator i replies with
    probability q_i; a reply is the MAV's place with probability 1 - p_i, else one of its decoys; the
    GPS fix adds isotropic Gaussian noise sigma.
    """
    if not on_course(world, path):
        return []
    place = world.steps[step - 1].places[mav]
    replies = []
    for i in indicators:
        ind = world.indicators[i]
        rng = np.random.default_rng([seed, SENSE_STREAM, step, mav, i])
        heard, wrong, pick = rng.random(3)
        if heard >= ind.q:
            continue
        truth = place.decoys[int(pick * len(place.decoys))] if wrong < ind.p else place.position
        noise = rng.normal(0.0, world.sigma, 2)
        replies.append(Reply(i, (truth[0] + float(noise[0]), truth[1] + float(noise[1]))))
    return replies
