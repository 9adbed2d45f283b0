"""Benchmark: the cost of one link-model decision and of one swarm's draws of recognition.

    python tests/benchmarks/bench_links.py [--decisions 200000]
"""

from __future__ import annotations

import argparse
import time

import geomav
from geomav.bus.links import LinkModel
from geomav.core.recognition import uniforms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--decisions", type=int, default=200_000)
    args = parser.parse_args()
    for name, link in (("Bernoulli loss 0.2", geomav.Link(loss=0.2)),
                       ("loss 0.2, normal latency 30 ms ± 10 ms", geomav.Link(loss=0.2, latency_ms=30, jitter_ms=10,
                                                                              distribution="normal"))):
        model = LinkModel(geomav.Faults(link), seed=1)
        started = time.perf_counter()
        for seq in range(args.decisions):
            model.fate(seq % 10, (seq + 1) % 10, seq, 1)
        print(f"one link-model decision ({name}): {(time.perf_counter() - started) / args.decisions * 1e6:.2f} µs")
    started = time.perf_counter()
    for step in range(1000):
        uniforms(1, step, range(90), range(6))
    print(f"one step's recognition draws of 90 MAVs x 6 indicators: {(time.perf_counter() - started):.3f} ms")


if __name__ == "__main__":
    main()
