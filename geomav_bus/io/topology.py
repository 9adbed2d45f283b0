"""How the agents' Zenoh sessions find each other, loopback only unless told otherwise.

The hub (the default): a few router processes of the swarm's own, about one a core, each listening
on its own tcp/127.0.0.1 port and linked to the others, and every agent process a Zenoh client of
them: it connects to its home router (routers in turn) and, if that one dies, to the next that
answers (Zenoh's client reconnects by itself, within a quarter second here). No agent carries
another's traffic, so any agent may die, and any router but one. A reception costs a router one
send and its client one read: 6-9 µs of CPU all-in at n = 90 on 2 cores, against 14-29 µs through
the circulant of agent routers (docs/performance.md).

The circulant (--routers 0, and transport mode's mesh): each agent is a Zenoh router listening on
its own port. The links form the circulant graph C_n(1..r): agent i is linked to i +- 1, ..., i +-
r (mod n), each link opened by the later of its two agents. Its connectivity is 2r, so with r =
ceil((f + 1) / 2) any f agents may die and the survivors still reach each other through the router
mesh; by default f = floor((n - 1) / 2), as many as a majority can outlive, within a budget of links
(see survivable). Multicast scouting and gossip are off: on these machines a 90-peer gossip mesh
did not converge in 25 s.
"""

from __future__ import annotations

import json
import random
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import zenoh

from geomav.errors import HostExhausted, InputError

LOOPBACK = "127.0.0.1"
UDP_OPEN_TIMEOUT_MS = 500
RETRY_MAX_S = 0.5  # the longest a session waits between two tries of a link: a restarted agent's links are up by then
DEFAULT_ROUTERS = 2  # a hub's router processes: about one a core here, and one to carry on if the other dies
# A hub router's send queue to each session: 16 batches (Zenoh's own: 2). The agents' puts block
# rather than drop (see ZenohBus.publish), so a router whose queue to a client is full waits, and
# every client with it: a deeper queue lets a client the host left unscheduled for a while (a round
# to it is 90 MAVs' points, 134 kB) catch up without holding up the others. (Puts that drop lost
# thousands of messages a run at n = 90 on 2 cores, with this queue and 50 ms of waiting.)
ROUTER_QUEUE = {"size": {"data": 16}}
# How long a client waits for a router to answer a new link: a frozen router's accepted socket stays
# silent, and Zenoh's own 10 s left its clients with no router for lease + 10 s
CLIENT_OPEN_TIMEOUT_MS = 1000


# Zenoh's runtimes in an agent process (ZENOH_RUNTIME, unless set): every role handed over to one
# runtime of one worker thread, a process's traffic being one MAV's or a few; Zenoh's own has five
# runtimes and six workers, and 90 such processes ran 1 200 threads on 2 cores
AGENT_RUNTIME = ("(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app), "
                 "app: (worker_threads: 1))")
ZENOH_RUNTIME = ("(app: (worker_threads: 1), acc: (worker_threads: 1), tx: (worker_threads: 1), "
                 "rx: (worker_threads: 2), net: (worker_threads: 1))")  # Zenoh 1.x's own, for comparison


def lease_s(deadline_s: float) -> float:
    """Zenoh's transport lease: how long a frozen agent's links, and its liveliness token, outlast
    it. One round deadline, so a frozen MAV leaves the membership before the next round has waited
    it out; no less than 3 s (at 1 s, 90 routers under load evicted each other: 94 false deletes)
    and no more than Zenoh's default, 10 s."""
    return min(10.0, max(3.0, deadline_s))


def endpoint(port: int, host: str = LOOPBACK, protocol: str = "tcp") -> str:
    return f"{protocol}/{host}:{port}"


_held: dict[int, socket.socket] = {}  # port -> this process's claim on it (see free_ports)
_lock = threading.Lock()


def _ephemeral_range() -> tuple[int, int]:
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def _claim(port: int) -> socket.socket | None:
    """This host's claim on a port for geomav, held until closed (or this process ends): an abstract
    Unix socket named after it, which a second spawner cannot bind while the first holds it."""
    claim = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        claim.bind(f"\0geomav-port-{port}")
    except OSError:
        claim.close()
        return None
    return claim


def free_ports(count: int) -> list[int]:
    """count distinct free loopback ports for agents to listen on.

    They are drawn below the kernel's ephemeral range, so that no outgoing connection takes a port
    between its choice and its use, and each is claimed on this host until release_ports: another
    spawner (a sweep's other worker, a second swarm) never picks it in the while before its agent
    listens on it.
    """
    low = 10_000
    high = min(_ephemeral_range()[0], 65_536)
    rng = random.Random()
    ports: list[int] = []
    with _lock:
        for _ in range(100 * count):
            if len(ports) == count:
                break
            port = rng.randrange(low, high)
            if port in _held or not _free(port) or (claim := _claim(port)) is None:
                continue
            _held[port] = claim
            ports.append(port)
    if len(ports) < count:
        release_ports(ports)
        raise HostExhausted(f"could not find {count} free loopback ports in {low}-{high - 1} "
                            f"(below the ephemeral range): too many runs or listeners on this host")
    return ports


def _free(port: int) -> bool:
    try:  # free for TCP and UDP alike: a port may carry either
        for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
            with socket.socket(socket.AF_INET, kind) as s:
                s.bind((LOOPBACK, port))
    except OSError:
        return False
    return True


def release_ports(ports: list[int]) -> None:
    """Hand ports back once the agents that listened on them are gone."""
    with _lock:
        for port in ports:
            claim = _held.pop(port, None)
            if claim is not None:
                claim.close()


# What the default topology may cost: C_30(1..8), 240 links, started in 3.7 s here, C_90(1..3), 270
# links, in 20 s; C_90(1..8), 720 links, and C_90(1..23), 2070, did not within 60 s.
LINKS_AT_MOST = 270


def survivable(n: int) -> int:
    """The deaths a swarm of n is built to survive by default: all but a majority, as far as
    LINKS_AT_MOST links allow (at n = 90: 5)."""
    return min((n - 1) // 2, 2 * max(1, LINKS_AT_MOST // n) - 1)


def reach(n: int, survive: int) -> int:
    """r of C_n(1..r) for a graph that stays connected when `survive` agents die."""
    return min(n // 2, max(1, -(-(survive + 1) // 2)))


def circulant_links(agent: int, n: int, survive: int) -> list[int]:
    """The earlier agents that agent connects to: its neighbours in C_n(1..r) below it."""
    r = reach(n, survive)
    return sorted(j for d in range(1, r + 1) for j in {(agent - d) % n, (agent + d) % n} if j < agent)


def description(n: int, survive: int) -> str:
    """The circulant topology as recordings name it."""
    return f"router circulant C_{n}(1..{reach(n, survive)}), survives {survive} deaths"


def hub_description(routers: int, processes: int) -> str:
    """The hub topology as recordings name it."""
    return (f"hub: {routers} router process{'es' * (routers > 1)}, each of the {processes} agent processes their "
            f"client; survives any agent's death" + (f" and {routers - 1} router's" if routers > 1 else ""))


def home_routers(process: int, routers: int) -> list[int]:
    """The routers an agent process connects to, in order: its home (the processes in turn), then
    the others, which its client reaches if its home dies."""
    home = process % routers
    return [home] + [r for r in range(routers) if r != home]


def mesh_links(agent: int) -> list[int]:
    """The earlier agents that agent connects to in transport mode: all of them, each link through
    its own relay, so that a message crosses one lossy link from its sender to each receiver, as
    the application-level link model has it."""
    return list(range(agent))


def zenoh_reason(exc: Exception) -> str:
    """Zenoh's error in one line, without the Rust source locations it names."""
    return str(exc).splitlines()[0].split(" at /")[0]


Role = Literal["router", "hub", "client"]  # an agent's router (circulant), a hub's router, a hub's client


def session_config(listen: list[str], connect: list[str], config_file: str | Path | None = None,
                   connect_timeout: float = 60.0, lease: float = 10.0, wait_for_links: bool = True,
                   role: Role = "router") -> zenoh.Config:
    """A config on the given endpoints with multicast scouting and gossip off, and the transport
    lease (seconds; a keep-alive every quarter of it). role: a router (an agent's in the circulant,
    or a hub's, whose send queues are deeper), or a hub's client (it listens nowhere and connects to
    the first of its routers that answers: see connect_client). wait_for_links (a router): open
    only once every connect endpoint is up (within connect_timeout), else at once, the links
    retried meanwhile.

    A user's Zenoh config file, if given, is taken as it is (for runs across real hosts; a hub's
    client in client mode); endpoints given as well are added to it. InputError for a file or an
    endpoint Zenoh does not take.
    """
    if config_file is not None:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh raises its own error types for unreadable files
            raise InputError(f"cannot load Zenoh config {config_file}: {zenoh_reason(exc)}") from None
        try:
            if role == "client":
                config.insert_json5("mode", json.dumps("client"))
            if listen:
                config.insert_json5("listen/endpoints", json.dumps(listen))
            if connect:
                config.insert_json5("connect/endpoints", json.dumps(connect))
        except zenoh.ZError as exc:
            raise InputError(f"bad Zenoh endpoint: {zenoh_reason(exc)}") from None
        return config
    try:
        return zenoh.Config.from_json5(json.dumps(_generated(listen, connect, connect_timeout, lease, wait_for_links,
                                                             role)))
    except zenoh.ZError as exc:
        raise InputError(f"bad Zenoh endpoint: {zenoh_reason(exc)}") from None


def _generated(listen: list[str], connect: list[str], connect_timeout: float, lease: float, wait_for_links: bool,
               role: Role) -> dict[str, object]:
    client = role == "client"
    unicast = {"open_timeout": CLIENT_OPEN_TIMEOUT_MS} if client else \
        {"open_timeout": UDP_OPEN_TIMEOUT_MS} if any(e.startswith("udp/") for e in connect) else {}
    return {
        "mode": "client" if client else "router",
        "listen": {"endpoints": [] if client else listen or [endpoint(0)]},
        # a router's open() returns only once every connect endpoint is up (retrying quickly while the
        # earlier agents start), so an agent announces itself only when its links exist. A client's
        # tries each of its routers once: with a wait, Zenoh 1.10 retries the first one only
        "connect": {
            "endpoints": connect,
            "timeout_ms": int(connect_timeout * 1000) if wait_for_links and not client else 0,
            "exit_on_failure": wait_for_links or client,
            "retry": {"period_init_ms": 50, "period_max_ms": int(RETRY_MAX_S * 1000), "period_increase_factor": 1.5},
        },
        # no scouting, and so no wait for it (open() would take 0.5 s more)
        "scouting": {"delay": 0, "multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"tx": {"lease": int(lease * 1000), "keep_alive": 4,
                            **({"queue": ROUTER_QUEUE} if role == "hub" else {})}},
            # a UDP open whose peer was not listening yet is not refused, only unanswered: retry soon
            **({"unicast": unicast} if unicast else {}),
        },
    }


def connect_client(config: zenoh.Config, within_s: float, gone: Callable[[], bool] = lambda: False) -> zenoh.Session:
    """A hub client's session: zenoh.open tries each router once, so it is tried again (every 0.1 s,
    for within_s, or until gone() says to give up) while none answers; zenoh.ZError, naming the
    routers, if none did."""
    end = time.monotonic() + within_s
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError:
            if time.monotonic() >= end or gone():
                raise
        time.sleep(0.1)
