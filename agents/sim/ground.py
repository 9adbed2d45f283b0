"""The engine as ground truth (`geomav check --engine`): a recorded mission flown again on the
in-process engine, in logical time, with the same world, parameters, seed and link model, and its
decisions compared one by one with the swarm's. A swarm whose host kept up takes the engine's
decisions wherever the engine models what the run did; where it does not, nothing is compared.
"""

from __future__ import annotations

import math

from geomav.analysis.audit import TOLERANCE_M
from geomav.analysis.engine import Difference, EngineCheck
from geomav.analysis.history import History
from geomav.errors import InputError
from geomav.sim.engine import engine_lies, fly
from geomav.worldgen import Vec
from geomav.worldgen.frame import to_local


def unmodelled(history: History) -> str:
    """Why the engine cannot fly the recorded run alike ("": it can)."""
    p = history.params
    link = p.faults.link
    why = [what for cannot, what in (
        (not history.has.flights, "the MAVs of recordings before version 4 did not fly"),
        (p.loss_layer == "transport", "the loss acts below Zenoh, per datagram"),
        (p.recovery.strategy == "zenoh", "Zenoh's own recovery"),
        (p.batch, "batches (--batch)"),
        (bool(link.latency_ms or link.jitter_ms) or any(o.link.latency_ms or o.link.jitter_ms
                                                        for o in p.faults.overrides),
         "latency: the engine's rounds last their deadline from the schedule's latest start, a swarm's from "
         "when it got there"),
        (any(q.start_s is not None or q.end_s is not None for q in p.faults.partitions), "timed partitions"),
        (p.channel is not None and p.recovery.strategy == "pull",
         "pulls on the shared channel: the swarm decided each query and reply alone, the engine puts them on the air"),
    ) if cannot]
    try:
        engine_lies(p.faults, history.world.n, p.seed, history.world)
    except InputError as exc:
        why.append(str(exc))
    return "; ".join(why)


def against_engine(history: History) -> EngineCheck:
    why = unmodelled(history)
    if why:
        return EngineCheck(not_modelled=why)
    p, world = history.params, history.world
    flight = fly(world, p.algorithm, p.seed, p.faults, p.deadline * 1000, p.run, p.speed, p.time_scale, p.recovery,
                 p.channel)
    honest = set(range(world.n)) - history.liars().keys()
    differences, compared = [], 0
    for _, d in history.decisions:
        if d.agent not in honest:
            continue
        compared += 1
        recorded = None if d.adopted is None else to_local(world.origin, d.adopted)
        engine = flight.steps[d.step - 1].adopted[d.agent]
        if not _same(recorded, engine):
            differences.append(Difference(d.agent, d.step, _rounded(recorded), _rounded(engine)))
    return EngineCheck(compared, differences)


def _same(a: Vec | None, b: Vec | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and math.dist(a, b) <= TOLERANCE_M)


def _rounded(v: Vec | None) -> tuple[float, float] | None:
    return None if v is None else (round(float(v[0]), 3), round(float(v[1]), 3))
