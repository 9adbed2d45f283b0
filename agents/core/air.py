"""The shared channel's rounds, as the engine plays them and as one receiver hears them.

On a shared channel a transmission's fate depends on every frame that overlaps it, so a round goes
on the air as the schedule synchronises it: each MAV hands copy c of each of its messages of the
round to its radio at the round's scheduled start, plus the copy's offset, plus its send jitter
(the medium's launch_s), wherever its own model is; a delay counts from when its sender sent it,
on the sender's model clock. The frames' instants are a pure function of (round, copy, sender,
message), so the engine, every receiver and the checker place them alike, and the swarm needs no
central medium.

A frame's fate at a receiver depends only on the frames queued before it ended (the MAC and the
receivers are causal), so a receiver decides it once it knows every frame of its round queued
until then: its reach. A receiver knows a sender's frames up to the last copy offset at which it
has heard all of them (a sender's frames come in the order it sends them, and its first says how
many it sends a copy). Every copy-0 frame of a round overlaps the others, so a receiver holds a
round's frames until it has heard every live sender it awaits: no longer than the round lasts
anyway, since it awaits them to end it. At its own deadline for the round it decides what it
holds with what it knows; a frame heard after it decided past its instant came too late, and is
counted (a sender the host held back, or one it did not await).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Generic, Protocol, TypeVar

import msgspec
import numpy as np

from geomav.bus.channel.wifi import Air
from geomav.bus.links import REPLY, Passage, transmission_id
from geomav.bus.medium import Listener, Timed, Transmission, Vec
from geomav.bus.messages import SHARE, Message, RefPoint, round_of
from geomav.core.rounds import Schedule

T = TypeVar("T")
EPSILON_S = 1e-9  # what the reach is rounded by: the frames' instants are of microseconds
Group = tuple[int, str]  # a round: (step, "share" or "vote")
Key = tuple[int, tuple[int, ...]]  # a frame: (sender, ident)


class Channel(Timed, Protocol):
    """What the rounds need of a shared medium (geomav.bus.channel.wifi.WifiMedium)."""

    horizon_s: float

    def air(self, sent: Sequence[Transmission], to: Sequence[Listener]) -> Air: ...


def round_start(schedule: Schedule, step: int, kind: str) -> float:
    """When a round starts on the schedule (mission seconds)."""
    return schedule.share_start(step) if kind == SHARE else schedule.vote_start(step)


def handed_s(schedule: Schedule, offsets_s: Sequence[float], msg: Message) -> float:
    """When a message's copy is handed to its radio on the schedule: its round's start and its offset."""
    return round_start(schedule, *round_of(msg)) + offsets_s[msg.copy]


def frame(channel: Timed, schedule: Schedule, offsets_s: Sequence[float], msg: Message, size: int,
          pos: Vec | None) -> Transmission:
    """A message's copy on the channel, from pos: handed over, then its sender's send jitter later."""
    ident = transmission_id(msg.seq, msg.copy, msg.incarnation)
    at = handed_s(schedule, offsets_s, msg) + channel.launch_s(msg.sender, msg.step, ident)
    return Transmission(msg.sender, msg.step, ident, at, pos, size, (msg.seq, msg.copy, msg.incarnation))


def pull_frame(channel: Timed, sender: int, step: int, ident: tuple[int, ...], handed: float, size: int,
               pos: Vec | None) -> Transmission:
    """A pull's query or reply on the channel: handed to its sender's radio at handed (mission
    seconds), on the air its send jitter later. A query is one broadcast, heard by every responder
    it asks; a reply is the responder's broadcast of one message for one requester."""
    return Transmission(sender, step, ident, handed + channel.launch_s(sender, step, ident), pos, size)


def reply_frame_id(origin: int, seq: int, attempt: int, incarnation: int, requester: int) -> tuple[int, ...]:
    """A reply's frame on the channel: unlike the link's reply_id it names the requester, so that a
    holder's replies of one message to two requesters are two frames, drawn apart."""
    return (REPLY, origin, seq, attempt, incarnation, requester)


class _Round(Generic[T]):
    """A round's frames as one receiver heard them, and what it holds of each until decided."""

    def __init__(self) -> None:
        self.frames: dict[Key, Transmission] = {}
        self.handed: dict[Key, float] = {}  # when each frame was handed over (the schedule's mission seconds)
        self.held: dict[Key, list[T]] = {}  # undecided frames' holdings
        self.copies: dict[tuple[int, int], set[tuple[int, ...]]] = {}  # (sender, copy) -> its frames heard
        self.count: dict[int, int] = {}  # sender -> its messages a copy, as they announce it
        self.opened = False  # whether this receiver entered the round
        self.until_s = math.inf  # its deadline for the round, on its model's clock
        self.expected: frozenset[int] = frozenset()  # the others it awaits frames of
        self.reached = -math.inf  # the reach it last decided to
        self.next_s = -math.inf  # the least reach at which a held frame can be decided, as last computed
        self.fresh = True  # frames heard since


class Rounds(Generic[T]):
    """One receiver's (me's) rounds on the channel: the frames it hears (its own too), each held
    until its round is known far enough to decide it."""

    def __init__(self, channel: Channel, schedule: Schedule, offsets_s: Sequence[float], me: int) -> None:
        self.channel, self.schedule, self.offsets_s, self.me = channel, schedule, list(offsets_s), me
        self.rounds: dict[Group, _Round[T]] = {}
        self.too_late = 0  # frames heard after this receiver had decided past them

    def opened(self, group: Group, expected: frozenset[int], until_s: float) -> None:
        """This receiver entered a round, awaiting frames of expected until until_s (its deadline for
        it, on its model's clock)."""
        r = self.rounds.setdefault(group, _Round())
        r.opened, r.expected, r.until_s, r.fresh = True, expected - {self.me}, until_s, True

    def heard(self, msg: Message, size: int, pos: Vec | None, holding: T | None) -> None:
        """A copy of a message heard, holding what to hand back once it is decided; or (holding
        None) this receiver's own message, every copy of it at once."""
        r = self.rounds.setdefault(round_of(msg), _Round())
        for copy in (msg.copy,) if holding is not None else range(len(self.offsets_s)):
            m = msg if copy == msg.copy else msgspec.structs.replace(msg, copy=copy)
            t = frame(self.channel, self.schedule, self.offsets_s, m, size, pos)
            key = (t.sender, t.ident)
            if key not in r.frames and (t.at or 0.0) <= r.reached:
                self.too_late += 1
            r.frames.setdefault(key, t)
            r.handed[key] = handed_s(self.schedule, self.offsets_s, m)
            if holding is not None:
                r.held.setdefault(key, []).append(holding)
            r.copies.setdefault((t.sender, copy), set()).add(t.ident)
        r.count[msg.sender] = msg.count if isinstance(msg, RefPoint) else 1
        r.fresh = True

    def reach(self, group: Group, model_s: float | None, alive: frozenset[int]) -> float:
        """How far into its round (the schedule's mission seconds) this receiver knows every frame,
        its model at model_s and alive the senders still live."""
        r = self.rounds.get(group)
        if r is None or not r.opened or model_s is None:
            return -math.inf
        if model_s >= r.until_s:
            return math.inf
        known = min((self._known(r, s) for s in r.expected & alive), default=math.inf)
        return round_start(self.schedule, *group) + known

    def _known(self, r: _Round[T], sender: int) -> float:
        """The offset into the round up to which sender's frames are all heard (inf: every one)."""
        count, known = r.count.get(sender), -math.inf
        for copy, offset in enumerate(self.offsets_s):
            if count is None or len(r.copies.get((sender, copy), ())) < count:
                return known
            known = offset
        return math.inf

    def decide(self, model_s: float | None, alive: frozenset[int],
               where: Callable[[int], Listener]) -> list[tuple[T, Passage]]:
        """The held frames this receiver can decide now (its model at model_s, alive the senders
        still live; where(step): where it listens then), each holding with its passage here."""
        out: list[tuple[T, Passage]] = []
        for group, r in self.rounds.items():
            if r.held:
                reach = self.reach(group, model_s, alive) + EPSILON_S
                if r.fresh or reach >= r.next_s:
                    out += self._decided(r, reach, where(group[0]))
        return out

    def _decided(self, r: _Round[T], reach: float, where: Listener) -> list[tuple[T, Passage]]:
        r.fresh = False
        if reach == -math.inf:
            return []
        lowest = min(r.frames[k].at or 0.0 for k in r.held)
        if reach < lowest:  # none can be decided: each ends after its instant
            r.next_s = lowest
            return []
        keys = list(r.frames)
        sent = [r.frames[k] for k in keys]
        air = self.channel.air(sent, [where])
        fates = air.passages([r.handed[k] for k in keys], 0)
        out: list[tuple[T, Passage]] = []
        due = [math.inf]
        for f, key in enumerate(keys):
            if key not in r.held:
                continue
            end = float(air.end_s[f]) if not np.isnan(air.end_s[f]) else (sent[f].at or 0.0) + self.channel.horizon_s
            if end <= reach:
                out += [(holding, fates[f]) for holding in r.held.pop(key)]
            else:
                due.append(end)
        r.reached, r.next_s = max(r.reached, reach), min(due)
        return out

    def wake_s(self) -> float:
        """The model time (mission seconds) at which this receiver's deadline for a round lets it
        decide what it still holds of it (inf: none)."""
        return min((r.until_s for r in self.rounds.values() if r.held and r.opened), default=math.inf)

    def forget(self, step: int) -> list[T]:
        """The rounds of step and before are over: what they still held, handed back undecided."""
        left: list[T] = []
        for group in [g for g in self.rounds if g[0] <= step]:
            left += [h for held in self.rounds.pop(group).held.values() for h in held]
        return left
