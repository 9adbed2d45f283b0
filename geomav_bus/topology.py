"""How the agents' Zenoh sessions find each other, loopback only unless told otherwise.

Each agent is a Zenoh router listening on its own tcp/127.0.0.1 port and connecting to two earlier
agents, i-1 and i//2 (i-2 where those coincide): a chain with chords, diameter O(log n), that still
holds together when any one agent dies. Multicast scouting and gossip are off: on these machines a
90-peer gossip mesh did not converge in 25 s; this topology starts 90 agents in about 6 s.
"""

from __future__ import annotations

import json
import random
import socket
import threading
from pathlib import Path

import zenoh

from geomav.errors import InputError

LOOPBACK = "127.0.0.1"
DESCRIPTION = "router chain with chords (i-1, i//2)"  # as recordings name it
UDP_OPEN_TIMEOUT_MS = 500


def endpoint(port: int, host: str = LOOPBACK, protocol: str = "tcp") -> str:
    return f"{protocol}/{host}:{port}"


_handed_out: set[int] = set()
_lock = threading.Lock()


def _ephemeral_range() -> tuple[int, int]:
    try:
        low, high = Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split()
        return int(low), int(high)
    except (OSError, ValueError):
        return 32768, 60999


def free_ports(count: int) -> list[int]:
    """count distinct free loopback ports for agents to listen on.

    They are drawn below the kernel's ephemeral range, so that no outgoing connection (of this
    swarm or of another one flown beside it) takes a port between its choice and its use, and
    never twice in one process.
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
            if port in _handed_out:
                continue
            try:  # free for TCP and UDP alike: a port may carry either
                for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
                    with socket.socket(socket.AF_INET, kind) as s:
                        s.bind((LOOPBACK, port))
            except OSError:
                continue
            _handed_out.add(port)
            ports.append(port)
    if len(ports) < count:
        raise OSError(f"could not find {count} free loopback ports")
    return ports


def release_ports(ports: list[int]) -> None:
    """Hand ports back once the agents that listened on them are gone."""
    with _lock:
        _handed_out.difference_update(ports)


def ring_links(agent: int) -> list[int]:
    """The earlier agents that agent connects to."""
    if agent == 0:
        return []
    chord = agent // 2 if agent // 2 != agent - 1 else agent - 2
    return sorted({agent - 1, chord} - {-1})


def mesh_links(agent: int) -> list[int]:
    """The earlier agents that agent connects to in transport mode: all of them, each link through
    its own relay, so that a message crosses one lossy link from its sender to each receiver, as
    the application-level link model has it."""
    return list(range(agent))


def session_config(listen: list[str], connect: list[str], config_file: str | Path | None = None,
                   connect_timeout: float = 60.0) -> zenoh.Config:
    """A router-mode config on the given endpoints with multicast scouting and gossip off.

    A user's Zenoh config file, if given, is taken as it is (for runs across real hosts); endpoints
    given as well are added to it.
    """
    if config_file is not None:
        try:
            config = zenoh.Config.from_file(str(config_file))
        except Exception as exc:  # zenoh raises its own error types for unreadable files
            reason = str(exc).splitlines()[0].split(" at /")[0]  # drop the Rust source location
            raise InputError(f"cannot load Zenoh config {config_file}: {reason}") from None
        if listen:
            config.insert_json5("listen/endpoints", json.dumps(listen))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(connect))
        return config
    return zenoh.Config.from_json5(json.dumps({
        "mode": "router",
        "listen": {"endpoints": listen or [endpoint(0)]},
        # open() returns only once every connect endpoint is up (retrying quickly while the earlier
        # agents start), so an agent announces itself only when its links exist.
        "connect": {
            "endpoints": connect,
            "timeout_ms": int(connect_timeout * 1000),
            "exit_on_failure": True,
            "retry": {"period_init_ms": 50, "period_max_ms": 500, "period_increase_factor": 1.5},
        },
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        # a UDP open whose peer was not listening yet is not refused, only unanswered: retry soon
        **({"transport": {"unicast": {"open_timeout": UDP_OPEN_TIMEOUT_MS}}}
           if any(e.startswith("udp/") for e in connect) else {}),
    }))
