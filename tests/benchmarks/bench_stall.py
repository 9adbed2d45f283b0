"""What Zenoh does when a TCP link stalls: a publisher and a subscriber, each in its own network
namespace, joined by geomav's IP forwarder, which drops every packet between them for a while.

Prints, per congestion control (block, drop): how long the longest put blocked, how many puts
returned and how many samples arrived during the stall, and how long after the link came back the
first sample arrived (TCP's retransmission backoff). Needs root (see geomav.bus.io.netns).

    python tests/benchmarks/bench_stall.py [--stall 3] [--rate 200] [--size 8192] [--before 2] [--after 6]
                                           [--settle 1] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from _smoke import check, parse

from geomav.bus.io.netns import PORT, Forwarder, address, usable
from geomav.bus.links import Faults, Partition

PUBLISHER = """
import json, sys, time, zenoh
cc, rate, size, run_s = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
conf = zenoh.Config.from_json5(json.dumps({"mode": "router", "listen": {"endpoints": [sys.argv[5]]},
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
s = zenoh.open(conf)
pub = s.declare_publisher("stall/x", congestion_control=getattr(zenoh.CongestionControl, cc.upper()))
print(json.dumps({"ready": True}), flush=True)
sys.stdin.readline()
start = time.monotonic(); puts = []
while time.monotonic() - start < run_s:
    t = time.monotonic(); pub.put(b"x" * size); puts.append((t - start, time.monotonic() - t))
    time.sleep(max(0.0, 1 / rate - (time.monotonic() - t)))
print(json.dumps({"puts": puts}), flush=True)
s.close()
"""

SUBSCRIBER = """
import json, sys, time, zenoh
conf = zenoh.Config.from_json5(json.dumps({"mode": "router", "connect": {"endpoints": [sys.argv[1]]},
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
s = zenoh.open(conf)
got = []
s.declare_subscriber("stall/x", lambda sample: got.append(time.monotonic()))
print(json.dumps({"ready": True}), flush=True)
start = float(sys.stdin.readline())
time.sleep(float(sys.argv[2]))
print(json.dumps({"got": [t - start for t in got]}), flush=True)
s.close()
"""


def once(cc: str, stall_s: float, rate: float, size: int, before_s: float, after_s: float,
         settle_s: float) -> dict[str, float]:
    """The stall begins before_s after the forwarder is armed; the puts go on until after_s after it
    (settle_s before: for the subscription to reach the publisher)."""
    run_s = before_s + stall_s + after_s
    faults = Faults(partitions=[Partition(groups=[[0]], start_s=before_s, end_s=before_s + stall_s)])
    forwarder = Forwarder(faults, 1, 2)
    forwarder.start()
    try:
        pub = subprocess.Popen(forwarder.command(0, [sys.executable, "-c", PUBLISHER, cc, str(rate), str(size),
                                                     str(run_s), f"tcp/{address(0)}:{PORT}"]),
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        json.loads(pub.stdout.readline())
        sub = subprocess.Popen(forwarder.command(1, [sys.executable, "-c", SUBSCRIBER, f"tcp/{address(0)}:{PORT}",
                                                     str(run_s + 1)]),
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        json.loads(sub.stdout.readline())
        time.sleep(settle_s)  # the subscription reaches the publisher
        forwarder.arm()
        begin = time.monotonic()
        sub.stdin.write(f"{begin}\n")
        sub.stdin.flush()
        pub.stdin.write("go\n")
        pub.stdin.flush()
        puts = json.loads(pub.stdout.readline())["puts"]
        got = json.loads(sub.stdout.readline())["got"]
        pub.wait(10)
        sub.wait(10)
    finally:
        relayed = forwarder.close()
    end = before_s + stall_s
    after = [t for t in got if t >= end]
    return {
        "longest_put_s": max(d for _, d in puts),
        "puts": len(puts),
        "puts_during_stall": sum(before_s <= t < end for t, _ in puts),
        "received": len(got),
        "received_during_stall": sum(before_s <= t < end for t in got),
        "first_after_stall_s": (after[0] - end) if after else float("nan"),
        "packets_dropped": sum(r.dropped for r in relayed),
    }


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--stall", type=float, default=3.0, help="seconds every packet is dropped")
    p.add_argument("--rate", type=float, default=200.0, help="puts per second")
    p.add_argument("--size", type=int, default=8192, help="bytes per put")
    p.add_argument("--before", type=float, default=2.0, help="seconds of puts before the stall")
    p.add_argument("--after", type=float, default=6.0, help="seconds of puts after the stall")
    p.add_argument("--settle", type=float, default=1.0, help="seconds for the subscription to reach the publisher")
    args = parse(p, stall=0.5, rate=50.0, size=512, before=0.5, after=0.5, settle=0.3)
    check(usable() is None, f"needs network namespaces: {usable()}")
    for cc in ("block", "drop"):
        r = once(cc, args.stall, args.rate, args.size, args.before, args.after, args.settle)
        print(f"{cc:5}: stall {args.stall:g} s at {args.rate:g} puts/s of {args.size} B: "
              f"longest put {r['longest_put_s']:.3f} s; "
              f"{r['puts']} puts ({r['puts_during_stall']} during the stall); {r['received']} received "
              f"({r['received_during_stall']} during it); first sample {r['first_after_stall_s']:.2f} s after the link "
              f"came back; {r['packets_dropped']} packets dropped")
        check(r["packets_dropped"] and r["received"] > r["received_during_stall"] and r["first_after_stall_s"] >= 0,
              f"{cc}: no stall, or nothing came through after it: {r}")


if __name__ == "__main__":
    main()
