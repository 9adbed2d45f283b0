"""Benchmark: a study on two Dask workers against one, each worker a host of its own.

    python tests/benchmarks/bench_cluster.py [--sizes 10,20] [--iterations 100] [--runs 4] [--losses 0,0.3]
                                             [--mavs 5] [--k 3] [--workers 1,2] [--sweep-workers 1,2]
                                             [--hosts netns|embedded] [--smoke]

--hosts netns (the default; root and iproute2): a scheduler and a worker in one network namespace,
a second worker in another, joined by a veth pair, as tests/test_cluster.py's two hosts; the study is
run from the first. --hosts embedded: the embedded cluster, --jobs 1 (in this process) against
--jobs 2, on this host. The studies: `montecarlo --figure 7 --n SIZES` (--iterations missions a
point) and a sweep of algorithm 2 at --losses, --runs runs a cell, swarms of --mavs flying --k
waypoints (on the namespaces each worker has `--resources swarm=1`). Each prints its wall time on
each number of --workers (the sweep: --sweep-workers, by default the same), the speed-up over the
first, and whether the results agree (the montecarlo CSV byte for byte; the sweep's outcome
columns). The namespaces share this machine's cores: the ratio is bounded by them. --smoke: the
montecarlo on an embedded cluster of two, the sweep in this process.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from _smoke import check, parse

from geomav.studies.sweep import outcomes

HOSTS = [("gmbench_a", "gmbva", "10.216.0.1"), ("gmbench_b", "gmbvb", "10.216.0.2")]


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=10)


@contextlib.contextmanager
def namespaces() -> Iterator[None]:
    for name, _, _ in HOSTS:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)  # a run before, cut short
    try:
        for name, _, _ in HOSTS:
            ip("netns", "add", name)
        ip("link", "add", HOSTS[0][1], "type", "veth", "peer", "name", HOSTS[1][1])
        for name, link, address in HOSTS:
            ip("link", "set", link, "netns", name)
            ip("-n", name, "addr", "add", f"{address}/24", "dev", link)
            ip("-n", name, "link", "set", link, "up")
            ip("-n", name, "link", "set", "lo", "up")
        yield
    finally:
        for name, _, _ in HOSTS:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


def inside(host: int, *args: str) -> list[str]:
    return ["ip", "netns", "exec", HOSTS[host][0], *args]


@contextlib.contextmanager
def cluster(workers: int) -> Iterator[str]:
    """A scheduler on the first host and a worker on each of the first `workers` hosts: its address."""
    address = f"tcp://{HOSTS[0][2]}:8786"

    def dask(host: int, *args: str) -> subprocess.Popen:
        return subprocess.Popen(inside(host, sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *args[1:]),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)

    procs = [dask(0, "scheduler", "--host", HOSTS[0][2], "--port", "8786", "--no-dashboard")]
    try:
        procs += [dask(h, "worker", address, "--host", HOSTS[h][2], "--no-dashboard", "--nthreads", "1",
                       "--resources", "swarm=1") for h in range(workers)]
        joined = subprocess.run(inside(0, sys.executable, "-c", "import distributed; distributed.Client("
                                       f"'{address}', timeout=60).wait_for_workers({workers}, timeout=60)"),
                                capture_output=True, text=True, timeout=150)
        check(joined.returncode == 0, f"the workers did not join: {joined.stderr.strip()[-300:]}")
        yield address
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)


def timed(argv: list[str]) -> float:
    started = time.monotonic()
    done = subprocess.run(argv, capture_output=True, text=True, timeout=3600)
    check(done.returncode == 0 and json.loads(done.stdout).get("kind") != "error",
          f"{' '.join(argv[-8:])} failed: {done.stderr.strip()[-300:]}")
    return time.monotonic() - started


def on(hosts: str, workers: int, study: list[str]) -> float:
    """The study's wall time on `workers` workers."""
    geomav = [sys.executable, "-m", "geomav.cli", *study, "--json"]
    if hosts == "embedded":
        return timed([*geomav, "--jobs", str(workers)])
    with cluster(workers) as address:
        return timed(inside(0, *geomav, "--cluster", address))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10,20")
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--losses", default="0,0.3")
    parser.add_argument("--mavs", type=int, default=5)
    parser.add_argument("--k", type=int, default=3)
    parser.add_argument("--workers", default="1,2", help="comma-separated numbers of workers (at most 2 on netns)")
    parser.add_argument("--sweep-workers", default=None, help="the same for the sweep (default: --workers)")
    parser.add_argument("--hosts", choices=("netns", "embedded"), default="netns")
    args = parse(parser, sizes="10", iterations=10, runs=1, losses="0", mavs=3, k=2, workers="2", sweep_workers="1",
                 hosts="embedded")
    counts = [int(x) for x in args.workers.split(",")]
    swarms = [int(x) for x in (args.sweep_workers or args.workers).split(",")]
    if args.hosts == "netns" and max(counts + swarms) > len(HOSTS):
        raise SystemExit(f"bench_cluster.py: --hosts netns has {len(HOSTS)} hosts, a worker each")
    if args.hosts == "netns" and os.geteuid() != 0:
        raise SystemExit("bench_cluster.py: --hosts netns needs root (and iproute2); try --hosts embedded")
    with tempfile.TemporaryDirectory() as tmp, namespaces() if args.hosts == "netns" else contextlib.nullcontext():
        out = Path(tmp)
        figure = ["montecarlo", "--figure", "7", "--n", args.sizes, "--iterations", str(args.iterations)]
        fig7 = [out / f"fig7-{w}.png" for w in counts]
        walls = [on(args.hosts, w, [*figure, "-o", str(path)]) for w, path in zip(counts, fig7, strict=True)]
        same = len({path.with_suffix(".csv").read_bytes() for path in fig7}) == 1
        check(same, "the montecarlo CSVs differ between numbers of workers")
        print(f"montecarlo --figure 7 --n {args.sizes} --iterations {args.iterations} ({args.hosts}): "
              f"{said(counts, walls)}; the same CSV: {same}")
        sweep = ["sweep", "--algorithms", "2", "--loss", args.losses, "--n", str(args.mavs), "--k", str(args.k),
                 "--runs", str(args.runs)]
        walls = [on(args.hosts, w, [*sweep, "-o", str(out / f"sweep-{w}")]) for w in swarms]
        same = all(outcomes(out / f"sweep-{w}" / "sweep.csv") == outcomes(out / f"sweep-{swarms[0]}" / "sweep.csv")
                   for w in swarms)
        print(f"sweep of {len(args.losses.split(',')) * args.runs} swarms of {args.mavs} ({args.hosts}): "
              f"{said(swarms, walls)}; the same outcome columns: {same}")


def said(counts: list[int], walls: list[float]) -> str:
    return ", ".join(f"{w} worker(s) {wall:.1f} s" + (f" ({walls[0] / wall:.2f}x)" if j else "")
                     for j, (w, wall) in enumerate(zip(counts, walls, strict=True)))

if __name__ == "__main__":
    main()
