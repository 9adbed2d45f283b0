"""geomav: MAV swarms that navigate by fallible place recognition, over a real, lossy Zenoh bus.

The public API: build a world, fly a mission on the in-process engine or as a swarm of processes,
read a recording back and audit its decisions. Everything else is importable too, by its module.

    import geomav
    world = geomav.generate(seed=1, n=10, k=6, indicators=geomav.default_indicators(5))
    flight = geomav.fly(world, geomav.algorithm(2, world.m), seed=1)
    params = geomav.RunParams("demo", seed=1, algorithm=geomav.algorithm(2, world.m))
    result = geomav.run_swarm(world, params, "recordings/demo.mcap")
    report = geomav.audit(geomav.load("recordings/demo.mcap"))
"""

__version__ = "0.2.0"  # first, so that modules imported below can read it

from geomav.analysis.audit import AuditReport, audit  # noqa: E402
from geomav.analysis.history import History, load  # noqa: E402
from geomav.analysis.results import RunResult, summarize  # noqa: E402
from geomav.bus.links import PERFECT, Faults, Link  # noqa: E402
from geomav.core.algorithms import Algorithm, Share, algorithm, own_majority  # noqa: E402
from geomav.core.recognition import Reply  # noqa: E402
from geomav.errors import InputError  # noqa: E402
from geomav.mission import RunParams  # noqa: E402
from geomav.runtime.swarm import run_swarm  # noqa: E402
from geomav.sim.engine import Flight, fly  # noqa: E402
from geomav.worldgen import World, default_indicators, generate, load_world  # noqa: E402

__all__ = [
    "Algorithm", "AuditReport", "Faults", "Flight", "History", "InputError", "Link", "PERFECT", "Reply",
    "RunParams", "RunResult", "Share", "World", "algorithm", "audit", "default_indicators", "fly", "generate",
    "load", "load_world", "own_majority", "run_swarm", "summarize",
]
