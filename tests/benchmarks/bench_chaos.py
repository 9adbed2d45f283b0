"""Benchmark: what the chaos defences cost a process swarm, as `geomav swarm` flies it.

    python tests/benchmarks/bench_chaos.py [--n 10,30,90] [--secure-n 10,30] [--k 8] [--smoke]

Topology: the default hub (two routers of the swarm's, every agent process their client) against
the circulant of agent routers (--routers 0: it survives floor((n-1)/2) deaths within a budget of
links) and its ring (--survive 1, one link each way), in links opened and in start-up time (from
the first agent's start to the last agent's ready, as their recordings say). --secure: start-up time,
and messages delivered per second of rounds (the (message, receiver) pairs delivered, over the
seconds from each step's first share to its last decision), signatures and authentication against
none, on the same seeds.
"""

from __future__ import annotations

import argparse
import functools
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _smoke import check, parse

from geomav.analysis.history import load
from geomav.bus.io.topology import circulant_links, survivable


@functools.cache  # the default topology's flight is the plain one --secure is compared with
def fly(n: int, k: int, *flags: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap"
        result = subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(n), "--k", str(k),
                                 "--algorithm", "3", "--m", "5", "--deadline", "3", "--out", str(out), "--json",
                                 *flags],
                                capture_output=True, text=True)
        if result.returncode != 0:
            raise SystemExit(f"n={n} {flags}: {result.stderr.strip()[:300]}")
        run = json.loads(result.stdout)
        history = load(out)
    started = min(t for t, e in history.lifecycle if e.event == "started")
    ready = max(t for t, e in history.lifecycle if e.event == "ready")
    rounds = sum(s["rounds_s"] or 0.0 for s in run["steps"])
    delivered = sum(s["delivered"] for s in run["steps"])
    check(delivered and rounds, f"n={n} {flags}: {delivered} delivered in {rounds} s of rounds")
    return {"startup_s": (ready - started) / 1e9, "wall_s": run["wall_s"],
            "per_s": delivered / rounds if rounds else 0.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", default="10,30,90")
    parser.add_argument("--secure-n", default="10,30")
    parser.add_argument("--k", type=int, default=8)
    args = parse(parser, n="5", secure_n="5", k=2)  # n = 5: the default survives 2 deaths, the ring 1
    for n in (int(x) for x in args.n.split(",") if x):
        got = fly(n, args.k)
        print(f"n={n} hub (2 routers, {n + 1} links): start-up {got['startup_s']:.2f} s, wall {got['wall_s']:.1f} s, "
              f"{got['per_s']:.0f} deliveries per second of rounds")
        for survive, name, flags in ((1, "ring", ("--survive", "1")), (survivable(n), "circulant", ())):
            links = sum(len(circulant_links(u, n, survive)) for u in range(n))
            got = fly(n, args.k, "--routers", "0", *flags)
            print(f"n={n} {name} (survives {survive}, {links} links): start-up {got['startup_s']:.2f} s, "
                  f"wall {got['wall_s']:.1f} s, {got['per_s']:.0f} deliveries per second of rounds")
    for n in (int(x) for x in args.secure_n.split(",") if x):
        plain, secure = fly(n, args.k), fly(n, args.k, "--secure")
        print(f"n={n} --secure: start-up {secure['startup_s']:.2f} s against {plain['startup_s']:.2f} s; "
              f"{secure['per_s']:.0f} against {plain['per_s']:.0f} deliveries per second of rounds "
              f"({secure['per_s'] / plain['per_s']:.2f}x)")


if __name__ == "__main__":
    main()
