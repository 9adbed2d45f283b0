"""The receive path's judgement, as pure functions of what arrived and what the receiver knows.

Admission: whether bytes are a message of this run, sent by the sender they name, in a
transmission that can exist; what is not is recorded with its fate and reason. What is admitted
is decoded once, into an Incoming, which carries the message and its envelope from there on:
through the medium (geomav.bus.medium: what the network does to it on its way to this receiver),
the wait for its delivery time, the inbox (the rest of its fate) and its record. No I/O here: the
agent's shell (geomav.runtime.receiving) reads the clock and the places these take, records the
verdict and schedules the delivery.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import msgspec

from geomav.bus import keys
from geomav.bus.bus import Arrival, Replied
from geomav.bus.links import reply_id, transmission_id
from geomav.bus.medium import Transmission, Vec
from geomav.bus.messages import (
    Envelope,
    MalformedMessage,
    Message,
    Points,
    decode,
    decode_envelope,
    kind_of,
    pulled_kind,
    served,
    signed,
    timed,
)
from geomav.bus.records import IGNORED, MALFORMED, REFUSED, Fate, Recovered
from geomav.core.recovery import Ask

RAW_CHARS = 200  # of bytes that are no message, what a record keeps


class SignatureCheck(Protocol):
    """What checks signatures (geomav.bus.io.security.Verifier, which imports Zenoh: not imported here)."""

    def check(self, sender: int, data: bytes, signature: bytes | None) -> str | None:
        """None if signature is sender's over data, else why not."""


class Rules(msgspec.Struct, frozen=True):
    """What a receiver admits: messages of run, not its own (me), numbered up to most_seq (more
    than any MAV numbers in a mission), in one of copies transmissions, signed when verifier is
    set (--secure)."""

    run: str
    me: int
    most_seq: int
    copies: int
    verifier: SignatureCheck | None = None


class Incoming(msgspec.Struct, kw_only=True, order=True, gc=False):
    """One transmission of a message as its receiver holds it, decoded once: what came off the bus
    (came: its key, bytes and arrival time), its message and envelope, how it came when it is not a
    first send (recovered; since: when the pull that brought it first asked, monotonic), and, once
    the medium has decided it, this delivery's delay (delay_ms), when it is due on the receiver's
    clock (due) and when the model has it arrive (arrives: mission seconds; None if its sender
    stamped no time). Ordered by when it is due, then as it came (order: a receiver's count)."""

    due: float = 0.0
    order: int = 0
    came: Arrival | Replied
    msg: Message
    envelope: Envelope
    recovered: Recovered | None = None
    since: float | None = None
    delay_ms: float = 0.0
    arrives: float | None = None

    def again(self) -> Incoming:
        """The same transmission, to be delivered once more (a link that doubles it)."""
        return Incoming(came=self.came, msg=self.msg, envelope=self.envelope, recovered=self.recovered,
                        since=self.since)

    @property
    def from_origin(self) -> bool:
        """Whether it came from its sender itself (not as a holder's reply to a pull)."""
        return isinstance(self.came, Arrival)


class Rejected(NamedTuple):
    """Not a message to offer: fate malformed, ignored or refused, with why; msg or raw (what
    arrived, cut) for its record."""

    fate: Fate
    reason: str
    msg: Message | None = None
    raw: str | None = None


def _raw(data: bytes) -> str:
    return data[:RAW_CHARS].decode("utf-8", "replace")


def admit(arrival: Arrival, rules: Rules) -> Incoming | Rejected:
    """Judge bytes published on a key: decodable, on the key of the sender they name, of this run, a
    transmission that can exist, and from that sender."""
    try:
        msg = decode(arrival.data)
        envelope = decode_envelope(arrival.attachment)
    except MalformedMessage as exc:
        return Rejected(MALFORMED, str(exc), raw=_raw(arrival.data))
    named = keys.message_of(arrival.key)
    if named is None or named[0] != msg.run or (named[1] != "stream" and (named[1] != kind_of(msg)
                                                                         or named[2] != msg.step)):
        return Rejected(MALFORMED, "key does not match payload", msg)
    author = named[3]
    if msg.run != rules.run:
        return Rejected(IGNORED, f"another run ({msg.run})", msg)
    most = rules.most_seq
    if (not 1 <= msg.seq <= most or (isinstance(msg, Points) and not all(1 <= p.seq <= most for p in msg.points))
            or not 0 <= msg.copy < rules.copies or msg.incarnation < 0):
        return Rejected(MALFORMED,
                        f"seq {msg.seq}, copy {msg.copy}, incarnation {msg.incarnation}: no such transmission", msg)
    refused = impostor(msg, author, envelope, rules)
    return Rejected(REFUSED, refused, msg) if refused else Incoming(came=arrival, msg=msg, envelope=envelope)


def admit_reply(replied: Replied, ask: Ask, rules: Rules) -> tuple[Incoming, int] | Rejected:
    """Judge a reply to a pull, and name its holder (who replied): what was asked for, from the
    origin it names."""
    request = ask.request
    try:
        msg = decode(replied.data)
        holder = keys.holder_of(replied.key)
        if ((msg.run, msg.step, msg.sender, pulled_kind(msg))
                != (request.run, request.step, request.origin, request.kind)):
            raise MalformedMessage("reply does not match the request")
        envelope = decode_envelope(replied.attachment)
    except (MalformedMessage, ValueError, IndexError) as exc:
        return Rejected(MALFORMED, str(exc), raw=_raw(replied.data))
    refused = impostor(msg, None, envelope, rules, by_holder=True)
    if not refused and rules.verifier is not None:  # and the reply is the holder's its key names
        why = rules.verifier.check(holder, served(replied.key, replied.data, envelope.at), envelope.holder)
        refused = f"holder {holder}: {why}" if why else ""
    if refused:
        return Rejected(REFUSED, refused, msg)
    return Incoming(came=replied, msg=msg, envelope=envelope, recovered=Recovered("pull", request.attempt, holder),
                    since=ask.since), holder


def impostor(msg: Message, author: int | None, envelope: Envelope, rules: Rules, by_holder: bool = False) -> str:
    """Why a message is not its sender's: its key names another sender, it claims to be the
    receiver's own, or (--secure) it does not bear its sender's signature, nor, straight from its
    sender, its sender's signature of when it went (a reply's time is its holder's to sign); "" if
    it is."""
    if author is not None and author != msg.sender:
        return f"sender {msg.sender} in the payload, {author} in the key"
    if msg.sender == rules.me:
        return f"sender {msg.sender} is this MAV"
    if rules.verifier is None:
        return ""
    why = rules.verifier.check(msg.sender, signed(msg), envelope.signature)
    if why or by_holder or envelope.at is None:
        return why or ""
    why = rules.verifier.check(msg.sender, timed(msg, envelope.at), envelope.timed)
    return f"its time: {why}" if why else ""


def sent(incoming: Incoming, at: float | None, pos: Vec | None) -> Transmission:
    """The transmission a message from its sender was, for the medium: from pos (its sender's
    place) at the model's time at (mission seconds), on its link's chain."""
    msg = incoming.msg
    chain = msg.seq, msg.copy, msg.incarnation
    return Transmission(msg.sender, msg.step, transmission_id(*chain), at, pos, len(incoming.came.data), chain)


def served_back(incoming: Incoming, holder: int, at: float | None, pos: Vec | None) -> Transmission:
    """The transmission a pull's reply was, for the medium: from its holder's place pos, keyed by
    the pull's attempt."""
    msg, attempt = incoming.msg, incoming.recovered.attempt if incoming.recovered else 0
    return Transmission(holder, msg.step, reply_id(msg.sender, msg.seq, attempt, msg.incarnation), at, pos,
                        len(incoming.came.data))


def repeated(msg: Message, offsets_s: list[float], delays_ms: tuple[float, ...]) -> Recovered:
    """How a further copy of a message came."""
    return Recovered("repeat", msg.copy, msg.sender, offsets_s[msg.copy] * 1000 + (delays_ms or (0.0,))[0])
