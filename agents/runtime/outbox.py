"""An agent's send path: its messages, numbered, each recorded before it goes out; their further
copies under the repeat strategy; and what a liar sends beside them (a replay of the step before,
a forgery under its victim's id)."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING

import msgspec

from geomav.bus import keys
from geomav.bus.messages import (
    Envelope,
    Message,
    Points,
    RefPoint,
    decode_envelope,
    encode,
    encode_envelope,
    kind_of,
    signed,
)
from geomav.core.liars import FORGED, victim
from geomav.worldgen.frame import to_geo

if TYPE_CHECKING:
    from geomav.runtime.mav import Mav

UNSIGNED = Envelope()  # what a message carries beside it without --secure
Replayed = tuple[str, bytes, bytes | None, Message]  # key, data and attachment as they went, and the message


class Outbox:
    def __init__(self, mav: Mav) -> None:
        self.mav = mav
        self.seq = 0  # the last sequence number this incarnation gave
        self.unsent = 0  # copies still to go out
        self.replays: list[Replayed] = []  # a replaying liar's, since it last replayed

    def key(self, msg: Message, sender: int) -> str:
        run = self.mav.params.run
        return keys.stream(run, sender) if self.mav.recovery.strategy == "zenoh" else \
            keys.message(run, kind_of(msg), msg.step, sender)

    def envelope(self, msg: Message) -> Envelope:
        """What msg carries beside it: this MAV's signature of it, under --secure, and the model time
        it goes at."""
        signer = self.mav.signer
        return Envelope(None if signer is None else signer.sign(signed(msg)), at=self.stamp())

    def send(self, key: str, msg: Message, envelope: Envelope = UNSIGNED, data: bytes | None = None,
             attachment: bytes | None = None) -> None:
        """Record and publish msg (data and attachment: its bytes as they were, for a replay)."""
        data = encode(msg) if data is None else data
        journal = self.mav.journal
        now = journal.sent(key, len(data), msg)
        self.mav.bus.publish(key, data, encode_envelope(envelope) if attachment is None else attachment)
        journal.went(msg, now)

    def message(self, make: Callable[..., Message], step: int, **fields: object) -> Message:
        """This MAV's next message, numbered on, sent from where it is."""
        mav = self.mav
        self.seq += 1
        return make(run=mav.params.run, step=step, sender=mav.me, seq=self.seq, incarnation=mav.incarnation,
                    pos=to_geo(mav.clues.origin, mav.position), **fields)

    def share(self, step: int, fields: list[tuple[type, dict[str, object]]]) -> None:
        """Publish a share: its points, or under --batch all of them in one message; or its abstain."""
        messages = [self.message(make, step, **body) for make, body in fields]
        points = [m for m in messages if isinstance(m, RefPoint)]  # all of them, or an abstain alone
        if self.mav.params.batch and points:
            self.seq += 1
            messages = [Points.of(points, self.seq)]
        for msg in messages:
            self.publish(msg)

    def publish(self, msg: Message) -> None:
        """Publish a message, and its further copies at their offsets under the repeat strategy; it
        counts for this MAV itself, and is held for pulls."""
        mav = self.mav
        key = self.key(msg, mav.me)
        envelope = self.envelope(msg)

        def send_later(copy: Message, envelope: Envelope) -> None:
            self.unsent -= 1
            self.send(key, copy, envelope)

        self.send(key, msg, envelope)
        for c, offset_s in enumerate(mav.recovery.copy_offsets_s(mav.params.deadline)[1:], 1):
            self.unsent += 1
            mav.timers.later(offset_s, functools.partial(send_later, msgspec.structs.replace(msg, copy=c),
                                                         msgspec.structs.replace(envelope, at=self.stamp(offset_s))))
        mav.inbox.offer(msg)
        mav.pulls.hold(msg, envelope.signature)
        if mav.strategy.replays:
            self.replays.append((key, encode(msg), encode_envelope(envelope), msg))

    def forge(self, make: Callable[..., Message], step: int, **fields: object) -> None:
        """A mimic's forgery: a message under its victim's id, sent on its own key (which the
        receivers' key check refuses) and on the victim's (which only --secure refuses); signed, if
        at all, with the mimic's own key, the only one it has."""
        mav = self.mav
        self.seq += 1
        msg = make(run=mav.params.run, step=step, sender=victim(mav.me, mav.world.n), seq=self.seq,
                   incarnation=FORGED, pos=to_geo(mav.clues.origin, mav.position), **fields)
        envelope = self.envelope(msg)
        for sender in (mav.me, msg.sender):
            self.send(self.key(msg, sender), msg, envelope)

    def stamp(self, later_s: float = 0.0) -> float | None:
        """The model time a transmission later_s from now goes at (None: before the mission)."""
        now = self.mav.model_now()
        return None if now is None else now + later_s

    def replay(self) -> None:
        """A replaying liar re-sends, as they were, the messages it sent and was delivered since it
        last replayed: in the step before (stamped with when they go again: the model replays them too)."""
        replays, self.replays = self.replays, []
        for key, data, attachment, msg in replays:
            envelope = msgspec.structs.replace(decode_envelope(attachment), at=self.stamp())
            self.send(key, msg, data=data, attachment=encode_envelope(envelope))
