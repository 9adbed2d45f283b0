"""Benchmark: an agent's receive path without Zenoh, against msgspec decode alone.

    python tests/benchmarks/bench_receive.py [--messages 100000] [--loss 0.2] [--instructions] [--smoke]

The real Mav handles each arrival as it does in a swarm (decode, key and sender checks, the link
model's fate, the inbox, holding it for pulls, its Received record written to an MCAP file), on
the in-memory bus of geomav.testing, with nobody else there. The messages are algorithm 3's
reference points of step 1 from 89 senders, as agent 0 of a 90-MAV swarm gets them, uncapped so
that each is delivered. --smoke: 2 000 messages, to see that it runs. --instructions: also the
instructions a message costs, counted by callgrind (valgrind), which the machine's noise does not
touch: four runs, the path and the arrivals alone at 2 000 and 6 000 messages, and the difference.
"""

from __future__ import annotations

import argparse
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import msgspec
from _smoke import check, parse

import geomav
from geomav.bus import keys
from geomav.bus.bus import Arrival
from geomav.bus.io import recording
from geomav.bus.io.recording import Recorder
from geomav.bus.messages import RefPoint, decode, encode, kind_of
from geomav.bus.records import Received
from geomav.core.algorithms import Algorithm
from geomav.mission import RunParams
from geomav.runtime.mav import Mav
from geomav.testing import ManualClock, Network
from geomav.worldgen.generate import default_indicators, generate


def arrivals(run: str, n: int, m: int, count: int) -> list[Arrival]:
    out = []
    while len(out) < count:
        seq = len(out) // (n - 1) + 1
        sender = len(out) % (n - 1) + 1
        msg = RefPoint(run=run, step=1, sender=sender, seq=seq, pos=(45.0, 7.0), lat=45.001, lon=7.001,
                       indicator=seq % m, index=(seq - 1) % m, count=m)
        out.append(Arrival(keys.message(run, kind_of(msg), 1, sender), encode(msg), None, time.time_ns()))
    return out


def receiver(params: RunParams, world: geomav.World, recorder: Recorder, most_seq: int) -> Mav:
    """Agent 0 of the swarm, at its place of step 1, on the host's clock."""
    mav = Mav(world, params, 0, Network(ManualClock(), params.run).bus(0), recorder)  # the host's clock
    mav.where.arrive(1, mav.where.position)
    receiving = mav.receiving  # more of a sender's points than a mission has: the count, uncapped
    receiving.rules = msgspec.structs.replace(receiving.rules, most_seq=most_seq)
    return mav


def instructions(loss: float, sizes: tuple[int, int] = (2_000, 6_000)) -> float:
    """Instructions a message costs on the receive path: callgrind's count of runs of this script at
    two sizes, less that of building the arrivals alone, by the difference in messages."""
    counted = {}
    for what in ("path", "arrivals"):
        for size in sizes:
            run = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
                                  __file__, "--messages", str(size), "--loss", str(loss), "--only", what],
                                 capture_output=True, text=True, timeout=1800,
                                 env={**os.environ, "PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"})  # runs alike
            found = re.search(r"Collected : (\d+)", run.stderr)
            check(run.returncode == 0 and found, f"callgrind counted nothing: {run.stderr.strip()[-300:]}")
            assert found is not None
            counted[what, size] = int(found.group(1))
    low, high = sizes
    return ((counted["path", high] - counted["path", low]) - (counted["arrivals", high] - counted["arrivals", low])) \
        / (high - low)


def only(what: str, params: RunParams, world: geomav.World, incoming: list[Arrival]) -> None:
    """Under callgrind: the receive path over the arrivals (path), or nothing more (arrivals)."""
    if what == "path":
        with tempfile.TemporaryDirectory() as tmp:
            recorder = Recorder(Path(tmp) / "mav0.mcap")
            receiving = receiver(params, world, recorder, len(incoming)).receiving
            for a in incoming:
                receiving.arrive(a)
                receiving.deliver_due(math.inf)
            recorder.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--messages", type=int, default=100_000)
    parser.add_argument("--loss", type=float, default=0.0)
    parser.add_argument("--instructions", action="store_true", help="count instructions a message (valgrind)")
    parser.add_argument("--only", choices=("path", "arrivals"), help=argparse.SUPPRESS)  # what callgrind counts
    args = parse(parser, messages=2_000)
    world = generate(seed=1, n=90, k=11, indicators=default_indicators(5), layout="coherent")
    params = RunParams("bench", 1, Algorithm(3, caps=False), geomav.Faults(geomav.Link(loss=args.loss))).check(world)
    incoming = arrivals(params.run, world.n, world.m, args.messages)
    if args.only:
        return only(args.only, params, world, incoming)

    started = time.perf_counter()
    for a in incoming:
        decode(a.data)
    decode_s = time.perf_counter() - started

    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(Path(tmp) / "mav0.mcap")
        receiving = receiver(params, world, recorder, args.messages).receiving
        started = time.perf_counter()
        for a in incoming:
            receiving.arrive(a)
            receiving.deliver_due(math.inf)
        path_s = time.perf_counter() - started
        recorder.close()
        size = (Path(tmp) / "mav0.mcap").stat().st_size
        fates = Counter(record.fate for record in map(recording.decode, recording.read(Path(tmp) / "mav0.mcap").records)
                        if isinstance(record, Received))
    print(f"msgspec decode alone: {args.messages / decode_s:,.0f} msg/s")
    check(sum(fates.values()) == args.messages and fates["delivered"] and (args.loss or not fates["dropped"]),
          f"the messages did not take their fates: {dict(fates)} of {args.messages}")
    print(f"receive path (decode, fate, inbox, record), loss {args.loss:g}: {args.messages / path_s:,.0f} msg/s "
          f"({path_s / args.messages * 1e6:.1f} µs a message; {path_s / decode_s:.0f}x decode alone); "
          f"recording {size / args.messages:.0f} B a message; fates {dict(fates)}")
    if args.instructions:
        print(f"instructions a message on the receive path (callgrind): {instructions(args.loss):,.0f}")
    return None


if __name__ == "__main__":
    main()
