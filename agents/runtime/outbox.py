"""An agent's send path: its messages, numbered, each recorded before it goes out; their further
copies under the repeat strategy (when: geomav.core.recovery); and what a liar sends beside them
(a replay of the step before, a forgery under its victim's id)."""

from __future__ import annotations

import functools
from collections.abc import Callable

import msgspec

from geomav.bus import keys
from geomav.bus.bus import Bus
from geomav.bus.io.security import Signer
from geomav.bus.messages import (
    Envelope,
    Message,
    Points,
    RefPoint,
    encode,
    encode_envelope,
    kind_of,
    signed,
    timed,
)
from geomav.core.inbox import Inbox
from geomav.core.liars import FORGED, victim
from geomav.core.receive import Incoming
from geomav.core.recovery import Recovery
from geomav.runtime.events import Timers
from geomav.runtime.journal import Journal
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.whereabouts import Whereabouts

UNSIGNED = Envelope()  # what a message carries beside it without --secure
Replayed = tuple[str, bytes, Envelope, Message]  # key and data as they went, the envelope, and the message


class Outbox:
    """me, run, n, incarnation: this MAV, its run and swarm, its process's restarts; deadline_s: a
    round's; held: what else becomes of a message this MAV sends (held for pulls, on the air on a
    shared channel; None: nothing); replays: whether this MAV is a replaying liar, which keeps what
    it was delivered to send again."""

    def __init__(self, me: int, run: str, n: int, incarnation: int, recovery: Recovery, deadline_s: float,
                 bus: Bus, journal: Journal, timers: Timers, time: MissionTime, where: Whereabouts, inbox: Inbox,
                 signer: Signer | None, held: Callable[[Message, bytes | None], None] | None,
                 replays: bool) -> None:
        self.me, self.run, self.n, self.incarnation = me, run, n, incarnation
        self.recovery, self.deadline_s, self.bus, self.journal, self.timers = recovery, deadline_s, bus, journal, timers
        self.time, self.where, self.inbox, self.signer, self.held = time, where, inbox, signer, held
        self.replaying = replays
        self.seq = 0  # the last sequence number this incarnation gave
        self.unsent = 0  # copies still to go out
        self.replays: list[Replayed] = []  # a replaying liar's, since it last replayed

    def key(self, msg: Message, sender: int) -> str:
        return keys.stream(self.run, sender) if self.recovery.strategy == "zenoh" else \
            keys.message(self.run, kind_of(msg), msg.step, sender)

    def envelope(self, msg: Message, at: float | None) -> Envelope:
        """What a transmission of msg carries beside it: the model time it goes at and, under
        --secure, this MAV's signatures of the message and of this transmission at that time."""
        if self.signer is None:
            return Envelope(at=at)
        return Envelope(self.signer.sign(signed(msg)), at=at,
                        timed=None if at is None else self.signer.sign(timed(msg, at)))

    def send(self, key: str, msg: Message, envelope: Envelope = UNSIGNED, data: bytes | None = None) -> None:
        """Record and publish msg (data: its bytes as they were, for a replay)."""
        data = encode(msg) if data is None else data
        now = self.journal.sent(key, len(data), msg)
        self.bus.publish(key, data, encode_envelope(envelope))
        self.journal.went(msg, now)

    def message(self, make: Callable[..., Message], step: int, **fields: object) -> Message:
        """This MAV's next message, numbered on, sent from where it is."""
        self.seq += 1
        return make(run=self.run, step=step, sender=self.me, seq=self.seq, incarnation=self.incarnation,
                    pos=self.where.gps(), **fields)

    def share(self, step: int, fields: list[tuple[type, dict[str, object]]], batch: bool) -> None:
        """Publish a share: its points, or (batch) all of them in one message; or its abstain."""
        messages = [self.message(make, step, **body) for make, body in fields]
        points = [m for m in messages if isinstance(m, RefPoint)]  # all of them, or an abstain alone
        if batch and points:
            self.seq += 1
            messages = [Points.of(points, self.seq)]
        for msg in messages:
            self.publish(msg)

    def publish(self, msg: Message) -> None:
        """Publish a message, and its further copies at their offsets under the repeat strategy; it
        counts for this MAV itself, and goes to held."""
        key = self.key(msg, self.me)
        envelope = self.envelope(msg, self.time.stamp())

        def send_later(copy: Message, envelope: Envelope) -> None:
            self.unsent -= 1
            self.send(key, copy, envelope)

        self.send(key, msg, envelope)
        for c, offset_s in enumerate(self.recovery.copy_offsets_s(self.deadline_s)[1:], 1):
            self.unsent += 1
            copy = msgspec.structs.replace(msg, copy=c)
            self.timers.later(offset_s, functools.partial(send_later, copy,
                                                          self.envelope(copy, self.time.stamp(offset_s))))
        self.inbox.offer(msg)
        if self.held is not None:
            self.held(msg, envelope.signature)
        if self.replaying:
            self.replays.append((key, encode(msg), envelope, msg))

    def keep(self, incoming: Incoming) -> None:
        """A replaying liar keeps a message it was delivered, its bytes as they came, to send again."""
        self.replays.append((incoming.came.key, incoming.came.data, incoming.envelope, incoming.msg))

    def forge(self, make: Callable[..., Message], step: int, **fields: object) -> None:
        """A mimic's forgery: a message under its victim's id, sent on its own key (which the
        receivers' key check refuses) and on the victim's (which only --secure refuses); signed, if
        at all, with the mimic's own key, the only one it has."""
        self.seq += 1
        msg = make(run=self.run, step=step, sender=victim(self.me, self.n), seq=self.seq, incarnation=FORGED,
                   pos=self.where.gps(), **fields)
        envelope = self.envelope(msg, self.time.stamp())
        for sender in (self.me, msg.sender):
            self.send(self.key(msg, sender), msg, envelope)

    def replay(self) -> None:
        """A replaying liar re-sends, as they were, the messages it sent and was delivered since it
        last replayed: in the step before, stamped with when they go again (the model replays them
        too). Its own it signs again at that time; the others' it cannot, so under --secure their
        receivers refuse them: their time is not their sender's."""
        replays, self.replays = self.replays, []
        for key, data, envelope, msg in replays:
            at = self.time.stamp()
            again = self.envelope(msg, at) if msg.sender == self.me else msgspec.structs.replace(envelope, at=at)
            self.send(key, msg, again, data=data)
