"""The channel probe: no mission, only broadcasts on the shared medium, for a user to see what a
channel delivers before flying a swarm on it, and for the tests to hold it to its closed forms and
to ns-3. Bursts: n senders uniform in a disc, one broadcast each at a uniform instant of a window;
or a curve: one sender, one receiver at each distance, a broadcast every 10 ms."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np

from geomav import draws
from geomav.bus.channel.reception import CAUSES, DELIVERED
from geomav.bus.channel.settings import Channel
from geomav.bus.channel.wifi import Air, WifiMedium
from geomav.bus.medium import Listener, Transmission
from geomav.output import Output

PROBE = 0x9A0BE  # the stream of the probe's own draws: where the senders are, when they send
CURVE_PERIOD_S = 0.01
_RADIUS, _ANGLE, _WHEN = range(3)


class CurvePoint(msgspec.Struct, frozen=True):
    distance_m: float
    pdr: float


class ChannelReport(Output, frozen=True, tag="channel"):
    """What the medium made of the probe's frames: pdr, the share of (frame, receiver) pairs
    delivered; by_cause, the shares of every cause; airtime_us, one frame's; busy_s, how long the
    medium was busy, summed over the bursts (the distances); curve, with distances, the pdr at each."""

    channel: dict[str, Any]  # every setting of the channel probed, defaults included
    seed: int
    size: int
    frames: int
    pdr: float
    by_cause: dict[str, float]
    airtime_us: float
    busy_s: float
    curve: list[CurvePoint] | None = None


def burst(n: int, size: int, window_s: float, radius_m: float, seed: int,
          index: int) -> tuple[list[Transmission], list[Listener]]:
    """Burst index of a probe: n senders uniform in a disc, each sending once at 1 s + U[0, window_s]."""
    ids = draws.words(np.arange(n))
    r = radius_m * np.sqrt(draws.uniform(seed, PROBE, index, ids, _RADIUS))
    a = 2 * math.pi * draws.uniform(seed, PROBE, index, ids, _ANGLE)
    at = 1.0 + window_s * draws.uniform(seed, PROBE, index, ids, _WHEN)
    pos = [(float(x), float(y)) for x, y in zip(r * np.cos(a), r * np.sin(a), strict=True)]
    return [Transmission(i, index, (0,), float(at[i]), pos[i], size) for i in range(n)], \
        [Listener(i, pos[i]) for i in range(n)]


def bursts(channel: Channel, n: int, size: int, jitter_s: float, radius_m: float, count: int,
           seed: int) -> ChannelReport:
    """count bursts of n senders in a disc of radius_m, each sending once in [0, jitter_s]."""
    medium = WifiMedium(channel, seed)
    runs = [medium.air(*burst(n, size, jitter_s, radius_m, seed, b)) for b in range(count)]
    return _report(medium, size, runs, None)


def curve(channel: Channel, distances_m: list[float], size: int, count: int, seed: int) -> ChannelReport:
    """count broadcasts, CURVE_PERIOD_S apart, from one sender to a receiver at each distance."""
    medium = WifiMedium(channel, seed)
    runs, points = [], []
    for i, d in enumerate(distances_m):
        sent = [Transmission(0, i, (k,), CURVE_PERIOD_S * k, (0.0, 0.0), size) for k in range(count)]
        air = medium.air(sent, [Listener(1, (float(d), 0.0))])
        runs.append(air)
        points.append(CurvePoint(float(d), float((air.cause == DELIVERED).mean())))
    return _report(medium, size, runs, points)


def _report(medium: WifiMedium, size: int, runs: list[Air], points: list[CurvePoint] | None) -> ChannelReport:
    pairs = sum(int(air.others.sum()) for air in runs)
    counts = np.sum([air.counts() for air in runs], axis=0)
    by_cause = {name: int(c) / max(1, pairs) for name, c in zip(CAUSES, counts, strict=True)}
    frames = sum(air.cause.shape[0] for air in runs)
    return ChannelReport(msgspec.structs.asdict(medium.channel), medium.seed, size, frames, by_cause["delivered"],
                         by_cause, medium.airtime_us(size), math.fsum(air.busy_s for air in runs), points)
