"""Benchmark: what telemetry and the live view cost a mission, as `geomav swarm` flies it.

    python tests/benchmarks/bench_live.py [--n 30] [--k 8] [--rounds 2] [--smoke]

Four ways to fly the same mission (algorithm 3, m 5, the same seed), in alternation, `rounds` times
each: without telemetry; with --telemetry and nobody listening; with --live and no client; with
--live and a client subscribed to every channel (a thread here, speaking the Foxglove WebSocket
protocol, counting what it gets). Wall time of the swarm command and the CPU seconds of the spawner
and every agent process (their rusage, once reaped), as medians and as ratios to the first.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from _smoke import check, parse
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

MODES = {"none": (), "telemetry": ("--telemetry",), "live": ("--live", "--live-port", "0"),
         "live + client": ("--live", "--live-port", "0")}


def watch(url: str, got: list[int]) -> None:
    """Subscribe to every channel the server advertises and count the messages until it closes."""
    for _ in range(200):
        try:
            ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10).__enter__()
            break
        except OSError:
            time.sleep(0.05)
    else:
        return
    subscribed = 0
    while True:
        try:
            frame = ws.recv(timeout=120)
        except (TimeoutError, ConnectionClosed):
            return
        if isinstance(frame, str):
            op = json.loads(frame)
            if op["op"] == "advertise":
                subs = [{"id": subscribed + i + 1, "channelId": c["id"]} for i, c in enumerate(op["channels"])]
                subscribed += len(subs)
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        elif frame[0] == 1:
            got[0] += 1


def fly(n: int, k: int, mode: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.mcap"
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.monotonic()
        p = subprocess.Popen([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(n), "--k", str(k), "--algorithm",
                              "3", "--m", "5", "--seed", "11", "--out", str(out), "--json", *MODES[mode]],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        got, client = [0], None
        if mode == "live + client":
            for line in p.stderr:
                found = re.search(r"ws://127\.0\.0\.1:\d+", line)
                if found:
                    client = threading.Thread(target=watch, args=(found.group(0), got))
                    client.start()
                    break
        stdout, stderr = p.communicate(timeout=600)
        wall = time.monotonic() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if client is not None:
            client.join(30)
        if p.returncode != 0:
            raise SystemExit(f"{mode}: {stderr.strip()[-300:]}")
        result = json.loads(stdout)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    check(cpu > 0 and (got[0] > 0 or mode != "live + client"),
          f"{mode}: {cpu:.2f} CPU s, the client got {got[0]} messages")
    return {"wall_s": wall, "cpu_s": cpu, "success": result["success"], "shown": got[0]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=30)
    parser.add_argument("--k", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=2)
    args = parse(parser, n=3, k=2, rounds=1)
    runs: dict[str, list[dict[str, float]]] = {mode: [] for mode in MODES}
    for _ in range(args.rounds):
        for mode in MODES:
            runs[mode].append(fly(args.n, args.k, mode))
    base = {what: statistics.median(r[what] for r in runs["none"]) for what in ("wall_s", "cpu_s")}
    print(f"n={args.n}, k={args.k}, algorithm 3, m 5, {args.rounds} runs each (medians; ratios to no telemetry)")
    for mode, rs in runs.items():
        wall, cpu = (statistics.median(r[what] for r in rs) for what in ("wall_s", "cpu_s"))
        shown = (f", the client got {statistics.median(r['shown'] for r in rs):.0f} messages"
                 if mode.endswith("client") else "")
        print(f"  {mode:14s} wall {wall:6.1f} s ({wall / base['wall_s']:.2f}x), CPU {cpu:6.1f} s "
              f"({cpu / base['cpu_s']:.2f}x), success {sum(r['success'] for r in rs)}/{len(rs)}{shown}")


if __name__ == "__main__":
    main()
