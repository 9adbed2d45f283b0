"""Benchmark: wall time and memory of real process swarms, as `geomav swarm` flies them.

    python tests/benchmarks/bench_swarm.py [--n 30,90] [--algorithm 3]

Memory is the sum over agent processes of their resident set, sampled while the swarm flies.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path


def rss_of_agents(work: Path) -> int:
    """Total resident memory (bytes) of the agent processes flying the mission in the parts folder work."""
    pids = subprocess.run(["pgrep", "-f", "--", f"--mission {work}/"], capture_output=True, text=True).stdout.split()
    total = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) * 1024
        except OSError:
            pass
    return total


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", default="30,90")
    parser.add_argument("--algorithm", default="3")
    args = parser.parse_args()
    for n in (int(x) for x in args.n.split(",")):
        run = f"bench-n{n}"
        peak = [0]
        stop = threading.Event()

        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp) / ".run.parts"  # where the spawner puts the mission file for a recording run.mcap

            def sample() -> None:
                while not stop.wait(0.5):
                    peak[0] = max(peak[0], rss_of_agents(work))

            sampler = threading.Thread(target=sample, daemon=True)
            sampler.start()
            started = time.monotonic()
            result = subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(n), "--algorithm",
                                     args.algorithm, "--run", run, "--out", str(Path(tmp) / "run.mcap"), "--json"],
                                    capture_output=True, text=True)
            wall = time.monotonic() - started
            stop.set()
            size = (Path(tmp) / "run.mcap").stat().st_size
        status = "completed" if result.returncode == 0 else f"failed: {result.stderr.strip()[:200]}"
        print(f"n={n} algorithm {args.algorithm}: {status} in {wall:.1f} s wall; agents' memory peak "
              f"{peak[0] / 2**30:.2f} GiB; recording {size / 2**20:.1f} MiB")


if __name__ == "__main__":
    main()
