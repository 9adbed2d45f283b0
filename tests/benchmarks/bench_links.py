"""Benchmark: the cost of one link-model decision and of one swarm's draws of recognition.

    python tests/benchmarks/bench_links.py [--decisions 200000] [--steps 1000] [--smoke]
"""

from __future__ import annotations

import argparse
import time

from _smoke import check, parse

import geomav
from geomav.bus.links import LinkModel
from geomav.core.recognition import uniforms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--decisions", type=int, default=200_000)
    parser.add_argument("--steps", type=int, default=1000, help="steps of recognition draws")
    args = parse(parser, decisions=2000, steps=10)
    for name, link in (("Bernoulli loss 0.2", geomav.Link(loss=0.2)),
                       ("loss 0.2, normal latency 30 ms ± 10 ms", geomav.Link(loss=0.2, latency_ms=30, jitter_ms=10,
                                                                              distribution="normal"))):
        model = LinkModel(geomav.Faults(link), seed=1)
        started = time.perf_counter()
        dropped = sum(model.fate(seq % 10, (seq + 1) % 10, seq, 1).dropped is not None for seq in range(args.decisions))
        print(f"one link-model decision ({name}): {(time.perf_counter() - started) / args.decisions * 1e6:.2f} µs")
        check(0 < dropped < args.decisions, f"{name}: {dropped} of {args.decisions} dropped")
    started = time.perf_counter()
    for step in range(args.steps):
        draws = uniforms(1, step, range(90), range(6))
    per_step_ms = (time.perf_counter() - started) / args.steps * 1e3
    print(f"one step's recognition draws of 90 MAVs x 6 indicators: {per_step_ms:.3f} ms")
    check(draws.shape[:2] == (90, 6), f"a step drew uniforms of shape {draws.shape} for 90 MAVs x 6 indicators")


if __name__ == "__main__":
    main()
