"""Benchmark: reading a recording (what audit, info, check and merge are bound by), against the mcap
library's own reader of the same file.

    python tests/benchmarks/bench_read.py [--recording RUN.mcap] [--n 90] [--k 11] [--smoke]

Without --recording it flies `geomav swarm --n 90 --algorithm 3 --m 5 --k 11` first (a minute or two).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _smoke import check, parse, recording
from mcap.reader import make_reader

from geomav.analysis.audit import audit
from geomav.analysis.history import load
from geomav.bus.io.recording import Reader


def timed(what: str, count: int, action) -> float:
    started = time.perf_counter()
    action()
    took = time.perf_counter() - started
    print(f"  {what}: {took:.2f} s, {count / took:,.0f} records/s")
    return took


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--recording", type=Path)
    parser.add_argument("--n", type=int, default=90, help="MAVs of the swarm flown without --recording")
    parser.add_argument("--k", type=int, default=11, help="waypoints of the swarm flown without --recording")
    args = parse(parser, n=5, k=3)
    with tempfile.TemporaryDirectory() as tmp:
        path = recording(args.recording, args.n, args.k, tmp)
        count = sum(1 for _ in Reader(path))
        check(count, f"{path} holds no records")
        print(f"{path}: {count} records, {path.stat().st_size / 2**20:.1f} MiB")

        def with_mcap() -> None:
            with open(path, "rb") as f:
                for _ in make_reader(f).iter_messages():
                    pass

        baseline = timed("mcap's reader (baseline)", count, with_mcap)
        raw = timed("geomav's reader, records undecoded", count, lambda: sum(1 for _ in Reader(path)))
        history = [None]
        decoded = timed("read as a history (decoded, messages resolved)", count,
                        lambda: history.__setitem__(0, load(path)))
        report = [None]
        timed("audit of that history", count, lambda: report.__setitem__(0, audit(history[0])))
        check(report[0].decisions and report[0].ok,
              f"the audit reproduced {report[0].reproduced} of {report[0].decisions} decisions")
        print(f"  raw reading {baseline / raw:.1f}x the mcap reader's speed; a history {baseline / decoded:.1f}x")


if __name__ == "__main__":
    main()
