"""Benchmark: what the shared 802.11 medium costs to decide, and what it delivers: one share round of
n MAVs with points a MAV each (algorithm 3 at n = 90 sends 5), in a window of --window-ms, on the
`uav` preset in a 300 m square; the aim is 20 ms a round at n = 90 (docs/channel.md).

    python tests/benchmarks/bench_channel.py [--n 90] [--points 5] [--window-ms 50] [--rounds 5] [--smoke]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _smoke import check, parse

from geomav.bus.channel.reception import DELIVERED
from geomav.bus.channel.settings import channel_of
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.medium import Listener, Transmission


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=90)
    parser.add_argument("--points", type=int, default=5, help="messages a MAV sends in the round")
    parser.add_argument("--window-ms", type=float, default=50.0, help="the senders' jitter window")
    parser.add_argument("--rounds", type=int, default=5)
    args = parse(parser, n=10, points=1, rounds=1)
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


if __name__ == "__main__":
    main()
