"""Loss below Zenoh: a user-space UDP relay on every agent-to-agent link.

Kernel netem is not available here. In transport mode agent i listens on udp/127.0.0.1:P_i and
reaches agent j (j < i) through the relay of link (i, j): i sends to the relay's port, the relay
forwards to P_j from a socket of its own and sends j's answers back to i. Each datagram meets the
link model in its direction, drawn from its own stream by (seed, sender, receiver, datagram
counter): dropped, delayed, duplicated or held back. Zenoh's own machinery (keep-alives,
reliability, the advanced subscribers' recovery) therefore sees real lost datagrams.

The relays forward everything until armed: the Zenoh sessions open and the agents find each other
on a clean link (a session whose handshake is dropped never opens), and the spawner arms them when
every agent is ready, so loss starts with the mission.
"""

from __future__ import annotations

import asyncio
import functools
import socket
import threading
from collections.abc import Callable, Sequence

import msgspec

from geomav import draws
from geomav.bus.io.topology import LOOPBACK
from geomav.bus.links import Faults, check_transport, transmission_id
from geomav.bus.medium import Listener, Medium, Transmission, decide, medium_of
from geomav.bus.records import Relayed

LOOP_TIMEOUT_S = 5.0  # for the relays' loop to open or close its sockets


class Direction:
    """One direction of a link: the counter its datagrams are drawn by, and what became of them."""

    def __init__(self, sender: int, receiver: int) -> None:
        self.counts = Relayed(sender, receiver)
        self.sender, self.receiver, self.counter = sender, receiver, 0

    def add(self, **more: int) -> None:
        self.counts = msgspec.structs.replace(self.counts, **{k: getattr(self.counts, k) + v for k, v in more.items()})

    def delays(self, medium: Medium, size: int, elapsed_s: float | None) -> tuple[float, ...]:
        """The delays (ms) of the copies of one datagram to forward, none if it is dropped; elapsed_s
        None: not armed yet, forward it at once."""
        if elapsed_s is None:
            self.add(before_armed=1)
            return (0.0,)
        self.counter += 1
        fate = decide(medium, Transmission(self.sender, 1, transmission_id(self.counter), elapsed_s, None, size,
                                           (self.counter, 0, 0)), Listener(self.receiver))
        self.add(datagrams=1, bytes=size)
        if fate.dropped is not None:
            self.add(dropped=1)
            return ()
        self.add(duplicated=len(fate.delays_ms) - 1, delayed=int(fate.delays_ms[0] > 0))
        return fate.delays_ms


class _Link(asyncio.DatagramProtocol):
    """The relay of link (a, b): a connects to it; it forwards to b's port."""

    def __init__(self, relays: "Relays", a: int, b: int, b_port: int) -> None:
        self.relays, self.a, self.b, self.b_port = relays, a, b, b_port
        self.forth, self.back = Direction(a, b), Direction(b, a)
        self.client: tuple[str, int] | None = None
        self.front: asyncio.DatagramTransport | None = None  # where a's datagrams arrive
        self.upstream: asyncio.DatagramTransport | None = None  # towards b

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.front = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:  # from a
        self.client = addr
        if self.upstream is not None:
            self.relays.pass_on(self.forth, data, lambda d: self.upstream.sendto(d))

    def from_b(self, data: bytes) -> None:
        if self.client is not None and self.front is not None:
            client = self.client
            self.relays.pass_on(self.back, data, lambda d: self.front.sendto(d, client))


class _Upstream(asyncio.DatagramProtocol):
    def __init__(self, link: _Link) -> None:
        self.link = link

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:  # from b
        self.link.from_b(data)


def _serving(link: _Link) -> Callable[[], _Link]:
    """The protocol factory of a link's front: the link itself, bound now (not at the loop's next turn)."""
    return lambda: link


class Relays:
    """Every link's relay on one asyncio loop in a thread of the spawner."""

    def __init__(self, faults: Faults, seed: int, links: Sequence[tuple[int, int]], listen_ports: Sequence[int],
                 relay_ports: Sequence[int]) -> None:
        self.model = medium_of(check_transport(faults), seed, stream=draws.DATAGRAMS)
        self.links_wanted = list(zip(links, relay_ports, strict=True))
        self.listen_ports = listen_ports
        self.armed_at: float | None = None
        self.loop = asyncio.new_event_loop()
        self.links: list[_Link] = []
        self._thread = threading.Thread(target=self.loop.run_forever, name="geomav-relays", daemon=True)

    def start(self) -> None:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self._open(), self.loop).result(LOOP_TIMEOUT_S)

    async def _open(self) -> None:
        for (a, b), port in self.links_wanted:
            link = _Link(self, a, b, self.listen_ports[b])
            self.links.append(link)  # before its sockets, so that close() closes whichever were opened
            await self.loop.create_datagram_endpoint(_serving(link), local_addr=(LOOPBACK, port),
                                                     family=socket.AF_INET)
            link.upstream, _ = await self.loop.create_datagram_endpoint(
                functools.partial(_Upstream, link), remote_addr=(LOOPBACK, link.b_port), family=socket.AF_INET)

    def arm(self) -> None:
        """From now on every datagram meets the link model."""
        self.loop.call_soon_threadsafe(self._arm)

    def _arm(self) -> None:
        self.armed_at = self.loop.time()

    def pass_on(self, way: Direction, data: bytes, send) -> None:
        """Forward one datagram in one direction, as the link model says (runs on the loop)."""
        elapsed = None if self.armed_at is None else self.loop.time() - self.armed_at
        for delay_ms in way.delays(self.model, len(data), elapsed):
            if delay_ms > 0:
                self.loop.call_later(delay_ms / 1000, send, data)
            else:
                send(data)

    def close(self) -> list[Relayed]:
        """Stop every relay; what each direction of each link did."""
        async def shut() -> None:
            for link in self.links:
                for t in (link.front, link.upstream):
                    if t is not None:
                        t.close()
        if self._thread.is_alive():
            asyncio.run_coroutine_threadsafe(shut(), self.loop).result(LOOP_TIMEOUT_S)
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(LOOP_TIMEOUT_S)
        self.loop.close()
        return [c for link in self.links for c in (link.forth.counts, link.back.counts)]
