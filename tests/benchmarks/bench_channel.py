"""Benchmark: what the shared 802.11 medium costs to decide, and what it delivers: one share round of
n MAVs with points a MAV each (algorithm 3 at n = 90 sends 5), in a window of --window-ms, on the
`uav` preset in a 300 m square; the aim is 20 ms a round at n = 90 (docs/channel.md). Then the
engine's missions a second on the channel against the link model's (algorithm 2, --engine-n MAVs;
the aim: at least half as many).

    python tests/benchmarks/bench_channel.py [--n 90] [--points 5] [--window-ms 50] [--rounds 5]
                                             [--engine-n 30] [--missions 10] [--smoke]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _smoke import check, parse

from geomav.bus.channel.reception import DELIVERED
from geomav.bus.channel.settings import Channel, channel_of
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.links import PERFECT, Faults, Link
from geomav.bus.medium import Listener, Transmission
from geomav.core.algorithms import algorithm
from geomav.sim.engine import fly
from geomav.worldgen import default_indicators, generate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=90)
    parser.add_argument("--points", type=int, default=5, help="messages a MAV sends in the round")
    parser.add_argument("--window-ms", type=float, default=50.0, help="the senders' jitter window")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--engine-n", type=int, default=30)
    parser.add_argument("--missions", type=int, default=10)
    args = parse(parser, n=10, points=1, rounds=1, engine_n=6, missions=2)
    medium = WifiMedium(channel_of({"preset": "uav"}), seed=1)
    rng = np.random.default_rng(1)
    elapsed, delivered, pairs = 0.0, 0, 0
    for r in range(args.rounds):
        pos = [(float(x), float(y)) for x, y in rng.uniform(-150, 150, (args.n, 2))]
        sent = [Transmission(i, r, (k,), float(rng.uniform(0, args.window_ms / 1e3)), pos[i], 180)
                for i in range(args.n) for k in range(args.points)]
        to = [Listener(i, pos[i]) for i in range(args.n)]
        started = time.perf_counter()
        air = medium.air(sent, to)
        elapsed += time.perf_counter() - started
        delivered += air.counts()[DELIVERED]
        pairs += int(air.others.sum())
    frames = args.n * args.points
    print(f"one share round, n = {args.n}, {frames} frames of 180 B in {args.window_ms:g} ms: "
          f"{elapsed / args.rounds * 1e3:.1f} ms to decide ({frames * (args.n - 1)} pairs), "
          f"pdr {delivered / pairs:.3f}")
    check(0 < delivered <= pairs, f"{delivered} of {pairs} pairs delivered")
    rates = {name: _engine(args.engine_n, args.missions, faults, channel) for name, faults, channel in (
        ("perfect network", PERFECT, None), ("link model at 10 % loss", Faults(Link(loss=0.1)), None),
        ("shared channel (uav)", PERFECT, channel_of({"preset": "uav"})))}
    on_air = rates["shared channel (uav)"]
    print(f"engine, n = {args.engine_n}, algorithm 2, k 4: " + ", ".join(f"{rate:.1f} missions/s on the {name}"
                                                                       for name, rate in rates.items())
          + f"; the channel at {on_air / rates['perfect network']:.2f}x the perfect network's "
            f"({on_air / rates['link model at 10 % loss']:.2f}x the link model's)")
    check(all(rate > 0 for rate in rates.values()), "every engine flew")


def _engine(n: int, missions: int, faults: Faults, channel: Channel | None) -> float:
    """Missions a second of the engine, algorithm 2, on the faults or the channel."""
    started = time.perf_counter()
    for seed in range(missions):
        world = generate(seed, n, 4, default_indicators(3, p=0.3, q=1.0))
        fly(world, algorithm(2), seed, faults, channel=channel)
    return missions / (time.perf_counter() - started)


if __name__ == "__main__":
    main()
