"""How much to slow a run's clock so that its host keeps up with its model (--dilation auto).

A round's messages all arrive at once in the model; the host takes a while to carry and handle
them, and a round it has not handled by its deadline ends there, by the host's doing. So the
factor is what brings the host's time for the busiest round under a share of the deadline, from
the round's receptions (n (n - 1) times what each MAV sends in it, copies included), what a
reception costs a host of this kind (measured here, with one agent a process and with ten) and a
short calibration of this host's speed against the one it was measured on.
"""

from __future__ import annotations

import os
import time

import msgspec

from geomav.bus.messages import RefPoint, decode, encode
from geomav.core.algorithms import points_per_mav
from geomav.core.timing import SHARE_OF_DEADLINE
from geomav.mission import RunParams
from geomav.worldgen import World

# CPU seconds a reception costs all-in (the agents, their Zenoh sessions and the routers), on the
# machine the figures of docs/performance.md were measured on, by topology: the hub (every agent
# process a client of the swarm's routers) and the circulant of agent routers (through which Zenoh
# routes every message); with one agent a process, and with ten
RECEPTION_S = {"hub": {1: 110e-6, 10: 110e-6}, "circulant": {1: 180e-6, 10: 110e-6}}
CALIBRATION_S = 0.011  # what `calibration_s` took there
STEP = 0.5  # factors are rounded up to a multiple of this


def receptions(world: World, params: RunParams) -> int:
    """The messages the busiest round of a step has received, by every MAV."""
    alg = params.algorithm
    share = 1 if params.batch else points_per_mav(alg, world.m)
    per_sender = max(share, 1 if alg.vote != "none" else 0) * params.recovery.copies
    return world.n * (world.n - 1) * per_sender


def reception_s(agents_per_process: int, hub: bool) -> float:
    """What a reception costs on the reference machine (between its two measured layouts, by the
    share of a process's receptions that stay inside it)."""
    cost = RECEPTION_S["hub" if hub else "circulant"]
    if agents_per_process <= 1:
        return cost[1]
    inside = min(1.0, (agents_per_process - 1) / 9)
    return cost[1] + inside * (cost[10] - cost[1])


def needed(world: World, params: RunParams, agents_per_process: int, cores: int, speed: float) -> float:
    """The factor for a run on `cores` cores of a host `speed` times as slow as the reference one."""
    cost = reception_s(agents_per_process, bool(params.routers))
    busiest_s = receptions(world, params) * cost * speed / max(1, cores)
    factor = busiest_s / (SHARE_OF_DEADLINE * params.deadline)
    return max(1.0, -(-factor // STEP) * STEP)


def calibration_s() -> float:
    """A short measure of this host's speed at what a reception does in Python: encode, decode
    (the fastest of 9 runs of 10 000 encodes and decodes, after one to warm up: a process's first
    runs here took up to twice as long as its later ones, and the median of five picked factors
    twice apart from one run of a command to the next)."""
    point = RefPoint(run="calibration", step=1, sender=1, seq=1, pos=(43.6, 1.44), lat=43.6, lon=1.44, indicator=0,
                     index=0, count=1)
    times = []
    for _ in range(10):
        started = time.perf_counter()
        for _ in range(10_000):
            decode(encode(point))
        times.append(time.perf_counter() - started)
    return min(times[1:])


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


class Picked(msgspec.Struct, frozen=True):
    """The factor --dilation auto picked, and why: the busiest round's receptions, what one costs a
    host of this kind (reception_s: the reference machine's, for the topology and layout), how
    slow this host is against it (speed, from the calibration it took: calibration_s against
    CALIBRATION_S), over how many cores."""

    factor: float
    receptions: int
    reception_s: float
    calibration_s: float
    speed: float
    cores: int

    def line(self) -> str:
        return (f"{self.receptions} receptions in the busiest round at {self.reception_s * 1e6:.0f} µs each on the "
                f"reference host, this one {self.speed:.2f}x as slow (calibration {self.calibration_s * 1000:.1f} "
                f"ms against {CALIBRATION_S * 1000:.1f}), on {self.cores} core(s)")


def auto(world: World, params: RunParams, agents_per_process: int, swarms: int = 1) -> Picked:
    """The factor this host needs for the run, one of `swarms` flown at once, from its expected load
    and a calibration; and why."""
    calibrated, shared = calibration_s(), max(1, cores() // swarms)
    speed = calibrated / CALIBRATION_S
    return Picked(needed(world, params, agents_per_process, shared, speed), receptions(world, params),
                  reception_s(agents_per_process, bool(params.routers)), calibrated, speed, shared)
