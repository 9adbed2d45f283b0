"""The medium: what the network does to the transmissions of a swarm, as one pure function.

Given a set of transmissions (who sent what, when in the model, from where, how many bytes, which
copy) and the receivers (who, and where), a medium returns each (transmission, receiver) fate: the
reason it is lost, or the delays of the copies that arrive. It is the one seam through which every
part of geomav meets the network: the agents (one receiver, its arrivals), the engine (a round at
once), what-if, check and the history (again from a recording), and the transport relays (one
datagram). The link model (geomav.bus.links: loss, bursts, latency, duplicates, reorder,
partitions, range; each link on its own) is its first implementation, and is built here, in one
place, for all of them.

A medium may need to know every transmission that could overlap one before it can decide it (a
shared radio channel): its horizon, the longest a transmission can take to be decided after its
instant (model seconds). A receiver on a shared channel holds its arrivals until it knows enough
(geomav.core.air); the link model decides each as it comes (horizon 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import msgspec

from geomav import draws
from geomav.bus.links import OWN, Blake2bLinkModel, Faults, LinkModel, Passage

Vec = tuple[float, float]  # local metres east and north of the world's origin
__all__ = ["OWN", "Listener", "Medium", "Passage", "Timed", "Transmission", "decide", "decide_all",
           "medium_of"]


class Transmission(msgspec.Struct, frozen=True, gc=False):
    """One transmission on the medium: its sender, the step it belongs to, what keys its draws
    (ident: see links.transmission_id, reply_id, query_id), when it went (at: mission seconds of the
    model; None before the mission), from where (pos; None: unknown), how many bytes (size), and for
    a message's transmission its place on the link's chain of messages (chain: seq, copy,
    incarnation; None for a pull's query or reply)."""

    sender: int
    step: int
    ident: tuple[int, ...]
    at: float | None = None
    pos: Vec | None = None
    size: int = 0
    chain: tuple[int, int, int] | None = None


class Listener(msgspec.Struct, frozen=True, gc=False):
    """A receiver, and where it is (None: unknown)."""

    agent: int
    pos: Vec | None = None


class Medium(Protocol):
    """What every medium answers. horizon_s: how long past a transmission's instant (model seconds)
    every transmission that could change its fate is known; 0 for a medium that decides each alone."""

    horizon_s: float

    def fates(self, sent: Sequence[Transmission], to: Sequence[Listener]) -> list[list[Passage]]:
        """Per transmission, per listener, what becomes of it there (OWN at its own sender)."""


@runtime_checkable
class Timed(Protocol):
    """A medium whose fates depend on when within a round each transmission goes (a shared channel):
    it says when a MAV hands each one to its radio, seconds after the instant it is due (its jitter),
    and how long a frame of a message of size bytes occupies the air.
    The link model is not one: it keys its fates on the round, and a copy's offset adds to its delay."""

    def launch_s(self, sender: int, step: int, ident: tuple[int, ...]) -> float: ...

    def airtime_us(self, size: int) -> float: ...


def medium_of(faults: Faults, seed: int, copies: int = 1, *, stream: int = draws.LINKS,
              blake2b: bool = False) -> Medium:
    """The link model of a run on the faults, drawn from stream (the relays draw their datagrams'
    fates from a stream of their own), by the counter-based draws or (blake2b) by those of records
    versions 1 and 2, so that a what-if of those recordings drops what their runs did. (A run on
    the shared channel: geomav.bus.channel.wifi.run_medium.)"""
    return (Blake2bLinkModel if blake2b else LinkModel)(faults, seed, copies, stream)


def decide(medium: Medium, sent: Transmission, to: Listener) -> Passage:
    """One transmission's fate at one listener (a medium of horizon 0 decides it alone)."""
    return medium.fates((sent,), (to,))[0][0]


def decide_all(medium: Medium, pairs: Sequence[tuple[Transmission, Listener]]) -> list[Passage]:
    """Each transmission's fate at its listener, decided alone (as decide does)."""
    return [decide(medium, sent, to) for sent, to in pairs]
