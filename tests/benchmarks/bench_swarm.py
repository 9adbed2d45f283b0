"""Benchmark: a process swarm end to end as `geomav swarm` flies it, phase by phase, and its memory;
against a baseline of n bare Python processes that import zenoh and open their sessions in the
same topology.

    python tests/benchmarks/bench_swarm.py [--n 90] [--algorithm 3] [--m 5] [--k 11] [--agents-per-process 1]
                                           [--smoke] [-- more swarm flags]

Phases, from the recording's lifecycle (its modelled times taken back to the host's, --dilation):
start-up (the spawner's start until every agent is ready: forks, Zenoh sessions and their links,
everyone seen and heard), flight (until the last agent finished), and
the rest (the agents' exit, the merge and the result). Memory is sampled every 0.5 s over the
agent processes, the hub's routers and the fork server: PSS (shared pages split between the
processes that share them, what the machine pays) and RSS (each process counted whole); so is the
CPU they used (user and system, every thread), which, over the receptions the recording holds,
gives what a reception costs all-in (start-up included). With several agents per process, the
baseline is as many bare processes as the swarm has.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _smoke import check, parse

from geomav.analysis.history import load
from geomav.bus.io.topology import circulant_links, endpoint, free_ports, survivable

BARE = """
import json, sys, zenoh, numpy, msgspec, mcap
from geomav.bus.io.topology import session_config
session = zenoh.open(session_config(*json.loads(sys.argv[1])))
print("open", flush=True)
sys.stdin.read()
session.close()
"""


TICKS = os.sysconf("SC_CLK_TCK")


def memory_of(pattern: str, cpu: dict[str, float]) -> tuple[int, int]:
    """(PSS, RSS) in bytes summed over the processes whose command line matches pattern; the CPU
    seconds each has used so far go into cpu (by pid)."""
    pids = subprocess.run(["pgrep", "-f", "--", pattern], capture_output=True, text=True).stdout.split()
    pss = rss = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
                if line.startswith("Pss:"):
                    pss += int(line.split()[1]) * 1024
                elif line.startswith("Rss:"):
                    rss += int(line.split()[1]) * 1024
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            cpu[pid] = max(cpu.get(pid, 0.0), (int(fields[11]) + int(fields[12])) / TICKS)  # utime, stime
        except (OSError, IndexError, ValueError):
            pass
    return pss, rss


def bare(n: int) -> float:
    """Seconds for n fresh interpreters that import what an agent imports to open their Zenoh
    sessions in the agents' topology, each once its links are up."""
    ports = free_ports(n)
    configs = [json.dumps([[endpoint(ports[u])], [endpoint(ports[j]) for j in circulant_links(u, n, survivable(n))]])
               for u in range(n)]
    started = time.monotonic()
    procs = [subprocess.Popen([sys.executable, "-c", BARE, c], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              text=True) for c in configs]
    for p in procs:
        p.stdout.readline()
    took = time.monotonic() - started
    for p in procs:
        p.stdin.close()
    for p in procs:
        p.wait(timeout=30)
    return took


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=90)
    parser.add_argument("--algorithm", default="3")
    parser.add_argument("--m", default="5")
    parser.add_argument("--k", default="11")
    parser.add_argument("--agents-per-process", type=int, default=1)
    parser.add_argument("flags", nargs="*", help="more flags of geomav swarm (after --)")
    args = parse(parser, n=4, m="3", k="3")
    peak = [0, 0]
    cpu: dict[str, float] = {}
    stop = threading.Event()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap"
        work = Path(tmp) / ".run.parts"

        def sample() -> None:
            while not stop.wait(0.5):
                pss, rss = (a + b for a, b in zip(memory_of(f"--mission {work}/", cpu),
                                                  memory_of("geomav.runtime.forkserver", cpu), strict=True))
                peak[:] = max(peak[0], pss), max(peak[1], rss)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        started_ns = time.time_ns()
        result = subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(args.n), "--algorithm",
                                 args.algorithm, "--m", args.m, "--k", args.k, "--agents-per-process",
                                 str(args.agents_per_process), *args.flags, "--run", "bench",
                                 "--out", str(out), "--json"], capture_output=True, text=True)
        wall = (time.time_ns() - started_ns) / 1e9
        stop.set()
        check(result.stdout, f"geomav swarm printed no result: {result.stderr.strip()[-300:]}")
        report = json.loads(result.stdout)
        history = load(out)
        size = out.stat().st_size
    receptions = sum(1 for _, r in history.received if r.message is not None)
    ready = max(t for t, e in history.lifecycle if e.event == "ready")
    finished = max(t for t, e in history.lifecycle if e.event == "finished")
    # records speak modelled time, from the spawner's start on (--dilation): back to the host's
    # seconds, with the benchmark's start for the spawner's (a fraction of a second before it)
    dilation = history.params.dilation
    startup, flight = (ready - started_ns) * dilation / 1e9, (finished - ready) * dilation / 1e9
    status = "completed" if result.returncode == 0 else f"failed: {report.get('failure')}"
    processes = -(-args.n // args.agents_per_process)
    print(f"swarm --n {args.n} --algorithm {args.algorithm} --m {args.m} --k {args.k} --agents-per-process "
          f"{args.agents_per_process} {' '.join(args.flags)}: {status}, "
          f"success {report.get('success')}, {report.get('messages')} records")
    print(f"  wall {wall:.1f} s = start-up {startup:.1f} s + flight {flight:.1f} s + exit, merge and result "
          f"{wall - startup - flight:.1f} s")
    print(f"  memory peak: PSS {peak[0] / 2**30:.2f} GiB, RSS {peak[1] / 2**30:.2f} GiB; "
          f"recording {size / 2**20:.1f} MiB")
    total_cpu = sum(cpu.values())
    print(f"  CPU of the agents, routers and fork server: {total_cpu:.1f} s for {receptions} receptions, "
          f"{total_cpu / max(1, receptions) * 1e6:.0f} µs a reception all-in (start-up included; sampled every 0.5 s)")
    print(f"  baseline: {processes} bare Python processes import zenoh, numpy, msgspec and mcap and open their "
          f"sessions in {bare(processes):.1f} s")
    check(result.returncode == 0 and peak[0] > 0, f"the swarm {status}; memory peak {peak[0]} B")


if __name__ == "__main__":
    main()
