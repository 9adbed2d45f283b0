"""Zenoh's own recovery over a lossy UDP link: a plain subscriber, and advanced subscribers that
recover by periodic queries or by the publisher's heartbeats, each receiving 2000 puts of an
advanced publisher through one of geomav's transport relays.

The heartbeat variant stalls: the advanced subscriber sends a recovery query only while no other
is pending, and holds every later sample back until the gap before it is filled. A query (or its
final reply) lost on the link stays pending until it times out, after 10 s: meanwhile heartbeats
are ignored and nothing is delivered, and when it times out the gap is given up (reported as
missed). Periodic queries do not wait on the pending one. The last rows set the session's
`queries_default_timeout` to 0.5 s, which changes nothing: the advanced subscriber's queries do not
take that default, and zenoh-python 1.10 exposes no timeout of their own.

    python tests/benchmarks/bench_zenoh_recovery.py [--loss 0.2] [--puts 2000] [--wait 4] [--settle 1] [--smoke]
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from datetime import timedelta

import zenoh
from _smoke import check, parse
from zenoh import ext

from geomav.bus.io.relay import Relays
from geomav.bus.io.topology import free_ports, release_ports
from geomav.bus.links import Faults, Link


def config(listen: list[str], connect: list[str], query_timeout_ms: int | None) -> zenoh.Config:
    conf = {"mode": "router", "listen": {"endpoints": listen}, "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"unicast": {"open_timeout": 500}}}
    if query_timeout_ms is not None:
        conf["queries_default_timeout"] = query_timeout_ms
    return zenoh.Config.from_json5(json.dumps(conf))


def once(variant: str, loss: float, puts: int, query_timeout_ms: int | None, wait_s: float,
         settle_s: float) -> tuple[int, int, int]:
    """Samples received wait_s and twice wait_s after the last put, and misses reported (settle_s: for
    the subscription to reach the publisher first)."""
    a_port, b_port, relay_port = ports = free_ports(3)
    relays = Relays(Faults(Link(loss=loss)), 1, [(1, 0)], [a_port, b_port], [relay_port])
    relays.start()
    a = zenoh.open(config([f"udp/127.0.0.1:{a_port}"], [], query_timeout_ms))
    b = zenoh.open(config([f"udp/127.0.0.1:{b_port}"], [f"udp/127.0.0.1:{relay_port}"], query_timeout_ms))
    got, misses, lock = set(), [0], threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            got.add(int(sample.payload.to_bytes()))

    try:
        pub = ext.declare_advanced_publisher(
            a, "bench/recovery", cache=ext.CacheConfig(max_samples=puts),
            sample_miss_detection=(ext.MissDetectionConfig(heartbeat=0.1) if variant == "heartbeat"
                                   else ext.MissDetectionConfig()),
            publisher_detection=True)
        if variant == "plain":
            sub = b.declare_subscriber("bench/recovery", on_sample)
        else:
            recovery = ext.RecoveryConfig(heartbeat=True) if variant == "heartbeat" else \
                ext.RecoveryConfig(periodic_queries=timedelta(seconds=0.2))
            sub = ext.declare_advanced_subscriber(b, "bench/recovery", on_sample, recovery=recovery,
                                                  history=ext.HistoryConfig(detect_late_publishers=True))
            sub.sample_miss_listener(lambda miss: misses.__setitem__(0, misses[0] + miss.nb))
        time.sleep(settle_s)
        relays.arm()
        for i in range(puts):
            pub.put(str(i).encode())
            time.sleep(0.001)
        time.sleep(wait_s)
        with lock:
            at4 = len(got)
        time.sleep(wait_s)
        with lock:
            at8 = len(got)
        del sub
    finally:
        b.close()
        a.close()
        relays.close()
        release_ports(ports)
    return at4, at8, misses[0]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--loss", type=float, default=0.2)
    p.add_argument("--puts", type=int, default=2000)
    p.add_argument("--wait", type=float, default=4.0, help="seconds after the last put, twice, to count what came")
    p.add_argument("--settle", type=float, default=1.0, help="seconds for the subscription to reach the publisher")
    p.add_argument("--query-timeouts", action=argparse.BooleanOptionalAction, default=True,
                   help="also recover with a 500 ms query timeout (the same paths, a shorter timeout)")
    args = parse(p, puts=100, wait=0.4, settle=0.3, query_timeouts=False)
    variants = [("plain", None), ("periodic", None), ("heartbeat", None)]
    for variant, timeout_ms in variants + [("heartbeat", 500), ("periodic", 500)] * args.query_timeouts:
        at4, at8, missed = once(variant, args.loss, args.puts, timeout_ms, args.wait, args.settle)
        when = "" if timeout_ms is None else f", query timeout {timeout_ms} ms"
        print(f"{variant:9}{when:24}: {at4}/{args.puts} within {args.wait:g} s, {at8} within {2 * args.wait:g} s; "
              f"{missed} reported missed ({args.loss:.0%} datagram loss)")
        if variant == "plain":  # the link lost some and carried the rest (the heartbeat variant may stall at once)
            check(0 < at8 < args.puts, f"plain: {at8} of {args.puts} puts arrived at {args.loss:.0%} loss")
        elif variant == "periodic":
            check(at8, "periodic: nothing arrived")


if __name__ == "__main__":
    main()
