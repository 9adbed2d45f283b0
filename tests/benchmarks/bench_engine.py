"""Benchmark: the Figure 7 grid on the in-process engine, against the same work in the process swarm.

Prints missions per second of each and their ratio. Not a test: run it by hand on a quiet machine,
    python tests/benchmarks/bench_engine.py [--iterations 1000] [--jobs CORES] [--swarm-missions 3] [--smoke]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from _smoke import check, parse

import geomav
from geomav.studies.cluster import Cluster
from geomav.studies.montecarlo import Setup, run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--iterations", type=int, default=1000)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--swarm-missions", type=int, default=3)
    parser.add_argument("--n", type=int, default=10, help="swarm size of the process-swarm missions")
    args = parse(parser, iterations=2, swarm_missions=1, n=4)

    setup = Setup((1, 2, 3, 4), tuple(range(10, 100, 10)), (0.0,), args.iterations, m=3, k=6, p=0.4, q=1.0)
    with Cluster(None, args.jobs) as where:  # its start is not the engine's time
        started = time.monotonic()
        points = run(setup, where)
        engine_s = time.monotonic() - started
    engine_missions = sum(p.missions for p in points)
    expected = 4 * 9 * args.iterations
    check(engine_missions == expected, f"the engine flew {engine_missions} of {expected} missions")
    engine_rate = engine_missions / engine_s
    print(f"engine: {engine_missions} missions (4 algorithms x 9 sizes x {args.iterations}) in {engine_s:.1f} s "
          f"with {args.jobs} jobs: {engine_rate:.1f} missions/s")

    started = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.swarm_missions):
            world = geomav.generate(i + 1, args.n, 6, geomav.default_indicators(3, 0.4, 1.0))
            params = geomav.RunParams(f"bench{i}", i + 1, geomav.algorithm(2))
            result = geomav.run_swarm(world, params, Path(tmp) / f"bench{i}.mcap", timeout=300.0)
            check(result.failure is None, f"process swarm mission {i}: {result.failure}")
    swarm_s = time.monotonic() - started
    swarm_rate = args.swarm_missions / swarm_s
    print(f"process swarm: {args.swarm_missions} missions of {args.n} agent processes in {swarm_s:.1f} s: "
          f"{swarm_rate:.3f} missions/s")
    print(f"ratio engine / process swarm: {engine_rate / swarm_rate:.0f}x")


if __name__ == "__main__":
    main()
