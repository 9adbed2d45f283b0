"""Benchmark: the wall time of faithful runs (see docs/performance.md, "Faithful timing"), and what
Zenoh's runtime threads cost them: the same swarm flown with each ZENOH_RUNTIME setting in turn,
alternating, so that the machine's drift falls on both alike.

    python tests/benchmarks/bench_faithful.py [--n 90] [--algorithm 3] [--m 5] [--k 11]
                                              [--agents-per-process 1] [--dilation auto] [--repeat 2] [--smoke]

Each run prints its wall time, the CPU time of the spawner and every agent process, its dilation
and its verdict; then the mean per setting. "default" is geomav's own setting, "zenoh" Zenoh's
(one runtime per role, six worker threads).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _smoke import check, parse

from geomav.bus.io.topology import AGENT_RUNTIME, ZENOH_RUNTIME

SETTINGS = {"default": AGENT_RUNTIME, "zenoh": ZENOH_RUNTIME}


def fly(args: argparse.Namespace, runtime: str, out: Path) -> tuple[float, float, dict]:
    """Wall and CPU seconds of one swarm, and its result."""
    env = {**os.environ, "ZENOH_RUNTIME": runtime}  # the agents take it as given
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(args.n), "--algorithm",
                           str(args.algorithm), "--m", str(args.m), "--k", str(args.k), "--seed", "1",
                           "--agents-per-process", str(args.agents_per_process), "--dilation", args.dilation,
                           "--out", str(out), "--json"], capture_output=True, text=True, env=env, timeout=1800)
    wall = time.monotonic() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    check(done.returncode == 0, f"the swarm failed: {done.stderr.strip()[-300:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=90)
    parser.add_argument("--algorithm", default="3")
    parser.add_argument("--m", type=int, default=5)
    parser.add_argument("--k", type=int, default=11)
    parser.add_argument("--agents-per-process", type=int, default=1)
    parser.add_argument("--dilation", default="auto")
    parser.add_argument("--repeat", type=int, default=2)
    args = parse(parser, n=5, k=3, m=3, repeat=1)
    times: dict[str, list[tuple[float, float]]] = {name: [] for name in SETTINGS}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            for name, runtime in SETTINGS.items():
                wall, cpu, result = fly(args, runtime, Path(tmp) / f"{name}-{r}.mcap")
                fidelity = result["fidelity"]
                print(f"{name:8s} run {r + 1}: {wall:6.1f} s wall, {cpu:6.1f} CPU-s, "
                      f"dilation {fidelity['dilation']:g}, "
                      f"{fidelity['verdict']}, {result['reached']}/{result['n']} reached", flush=True)
                check(fidelity["verdict"] in ("faithful", "degraded"), f"no verdict: {fidelity}")
                times[name].append((wall, cpu))
    for name, runs in times.items():
        print(f"{name:8s} mean: {sum(w for w, _ in runs) / len(runs):6.1f} s wall, "
              f"{sum(c for _, c in runs) / len(runs):6.1f} CPU-s over {len(runs)} runs")


if __name__ == "__main__":
    main()
