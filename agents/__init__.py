"""geomav: MAV swarms that navigate by fallible place recognition, over a real, lossy Zenoh bus.

The public API: build a world, fly a mission on the in-process engine or as a swarm of processes,
read a recording back and audit its decisions. Everything else is importable too, by its module.

    import geomav
    world = geomav.generate(seed=1, n=10, k=6, indicators=geomav.default_indicators(5))
    flight = geomav.fly(world, geomav.algorithm(2), seed=1)
    params = geomav.RunParams("demo", seed=1, algorithm=geomav.algorithm(2))
    result = geomav.run_swarm(world, params, "recordings/demo.mcap")
    report = geomav.audit(geomav.load("recordings/demo.mcap"))
    verdict = geomav.check(geomav.load("recordings/demo.mcap"))

The names are imported on first use, so that the lower layers (geomav.bus, geomav.worldgen) can be
imported alone without the rest.
"""

import importlib

__version__ = "0.15.0"

_API = {
    "geomav.analysis.audit": ("AuditReport", "audit"),
    "geomav.analysis.check": ("CheckReport", "check"),
    "geomav.analysis.history": ("History", "load"),
    "geomav.analysis.results": ("RunResult", "summarize"),
    "geomav.bus.links": ("PERFECT", "Faults", "Link"),
    "geomav.bus.nemesis": ("Action",),
    "geomav.core.algorithms": ("Algorithm", "Share", "algorithm", "own_majority"),
    "geomav.core.recognition": ("Reply",),
    "geomav.core.recovery": ("Recovery", "recovery"),
    "geomav.errors": ("InputError",),
    "geomav.mission": ("RunParams",),
    "geomav.runtime.layout": ("SwarmOptions",),
    "geomav.runtime.swarm": ("run_swarm",),
    "geomav.sim.engine": ("Flight", "fly"),
    "geomav.worldgen": ("World", "default_indicators", "generate", "load_world"),
}
_HOME = {name: module for module, names in _API.items() for name in names}
__all__ = sorted(_HOME)


def __getattr__(name: str) -> object:
    if name not in _HOME:
        raise AttributeError(f"module 'geomav' has no attribute {name!r}")
    return getattr(importlib.import_module(_HOME[name]), name)


def __dir__() -> list[str]:
    return [*globals(), *__all__]
