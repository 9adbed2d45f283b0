"""Loss below TCP: each agent in a network namespace of its own, joined by a user-space IP forwarder.

A stream proxy cannot drop a TCP segment, only delay or stall the stream. To let Zenoh's TCP links
meet real loss (the kernel's retransmission, head-of-line blocking), agent u runs in namespace
geomav-<spawner pid>-<swarm>-<u>, whose only interfaces are lo and a TUN device addressed 10.213.x.y/16
(x.y = u + 1). The spawner holds every TUN's file descriptor: each IP packet one agent sends to
another is read there, meets the link model of (sender, receiver) by its packet counter, as the
UDP relays' datagrams do (see relay), and is written to the receiver's TUN, dropped, delayed or
doubled. Nothing leaves the machine: the namespaces hold no other interface. Needs root, iproute2
and /dev/net/tun; namespaces left by a spawner that was killed are removed by the next one.
"""

from __future__ import annotations

import fcntl
import heapq
import itertools
import os
import selectors
import struct
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from geomav import draws
from geomav.bus.io.pids import gone
from geomav.bus.io.relay import Direction
from geomav.bus.links import Faults, check_transport
from geomav.bus.medium import medium_of
from geomav.bus.records import Relayed
from geomav.errors import InputError

PREFIX = "geomav-"
SUBNET = (10, 213)
PORT = 7447  # every agent's, each in its own namespace
_TUNSETIFF, _IFF_TUN, _IFF_NO_PI = 0x400454CA, 0x0001, 0x1000
_NETNS_DIR = Path("/var/run/netns")
_swarms = itertools.count()


def address(u: int) -> str:
    return f"{SUBNET[0]}.{SUBNET[1]}.{(u + 1) >> 8}.{(u + 1) & 0xFF}"


def agent_of(packet: bytes, offset: int) -> int:
    """The agent an IPv4 address (at offset in the packet) belongs to; -1 for any other."""
    a, b, c, d = packet[offset:offset + 4]
    return (c << 8 | d) - 1 if (a, b) == SUBNET else -1


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if done.returncode != 0:
        raise InputError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")


def usable() -> str | None:
    """Why agents cannot be put in namespaces here (None: they can)."""
    if os.geteuid() != 0:
        return "it needs root"
    if not os.path.exists("/dev/net/tun"):
        return "it needs /dev/net/tun"
    if subprocess.run(["which", "ip"], capture_output=True).returncode != 0:
        return "it needs iproute2 (ip)"
    return None


def stale() -> list[str]:
    """The namespaces of spawners that are gone (each named by its spawner's pid first)."""
    if not _NETNS_DIR.is_dir():
        return []
    names = [entry.name for entry in _NETNS_DIR.iterdir() if entry.name.startswith(PREFIX)]
    return [name for name in names if len(parts := name.removeprefix(PREFIX).split("-")) == 3
            and parts[0].isdigit() and gone(int(parts[0]))]


def remove_stale() -> None:
    """Remove the namespaces of spawners that are gone."""
    for name in stale():
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)


class Forwarder:
    """The namespaces of one swarm, their TUN devices, and the thread that forwards between them."""

    def __init__(self, faults: Faults, seed: int, n: int) -> None:
        why = usable()
        if why is not None:
            raise InputError(f"TCP under transport loss puts each agent in a network namespace: {why}")
        self.model = medium_of(check_transport(faults), seed, stream=draws.DATAGRAMS)
        self.n = n
        self.swarm = next(_swarms) % 256  # swarms flown at once by one spawner (a sweep) keep apart
        self.names = [f"{PREFIX}{os.getpid()}-{self.swarm}-{u}" for u in range(n)]
        self.fds: list[int] = []
        self.ways = {(a, b): Direction(a, b) for a in range(n) for b in range(n) if a != b}
        self.armed_at: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._forward, name="geomav-forwarder", daemon=True)

    def start(self) -> None:
        remove_stale()
        try:
            for u, name in enumerate(self.names):
                _ip("netns", "add", name)
                device = f"gm{os.getpid():x}-{self.swarm:x}-{u:x}"  # at most 15 characters
                fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
                self.fds.append(fd)
                fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", device.encode(), _IFF_TUN | _IFF_NO_PI))
                _ip("link", "set", device, "netns", name)
                _ip("-n", name, "addr", "add", f"{address(u)}/16", "dev", device)
                _ip("-n", name, "link", "set", device, "up")
                _ip("-n", name, "link", "set", "lo", "up")
        except BaseException:
            self.close()
            raise
        self._thread.start()

    def command(self, u: int, argv: Sequence[str]) -> list[str]:
        """argv run inside agent u's namespace."""
        return ["ip", "netns", "exec", self.names[u], *argv]

    def arm(self) -> None:
        self.armed_at = time.monotonic()

    def _forward(self) -> None:
        selector = selectors.DefaultSelector()
        for u, fd in enumerate(self.fds):
            selector.register(fd, selectors.EVENT_READ, u)
        later: list[tuple[float, int, int, bytes]] = []  # (due, order, to agent, packet)
        order = itertools.count()
        while not self._stop.is_set():
            wait = 0.2 if not later else max(0.0, min(0.2, later[0][0] - time.monotonic()))
            for key, _ in selector.select(wait):
                try:
                    packet = os.read(key.fd, 65535)
                except (BlockingIOError, OSError):
                    continue
                if len(packet) < 20 or packet[0] >> 4 != 4:
                    continue
                src, dst = agent_of(packet, 12), agent_of(packet, 16)
                way = self.ways.get((src, dst))
                if way is None:  # to or from no agent: nothing of the swarm's
                    continue
                elapsed = None if self.armed_at is None else time.monotonic() - self.armed_at
                for delay_ms in way.delays(self.model, len(packet), elapsed):
                    heapq.heappush(later, (time.monotonic() + delay_ms / 1000, next(order), dst, packet))
            while later and later[0][0] <= time.monotonic():
                _, _, dst, packet = heapq.heappop(later)
                try:
                    os.write(self.fds[dst], packet)
                except OSError:  # the receiver's queue is full: the kernel would drop it too
                    pass
        selector.close()

    def close(self) -> list[Relayed]:
        """Stop forwarding, remove the namespaces; what each direction of each link did."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for fd in self.fds:
            os.close(fd)
        self.fds.clear()
        for name in self.names:
            subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=10)
        return [way.counts for way in self.ways.values() if way.counts.datagrams or way.counts.before_armed]
