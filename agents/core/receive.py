"""The receive path's judgement, as pure functions of what arrived and what the receiver knows.

Admission: whether bytes are a message of this run, sent by the sender they name, in a
transmission that can exist; what is not is recorded with its fate and reason. Passage: what the
link model (geomav.bus.links, a function of the seed and the message's ids) does to an admitted
message on its way to this receiver, and how a further copy of it was recovered; the inbox then
gives the rest of its fate. No I/O here: the agent's shell (geomav.runtime.receiving) reads the
clock and the places these take, records the verdict and schedules the delivery.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import msgspec

from geomav.bus import keys
from geomav.bus.links import LinkModel, Passage
from geomav.bus.messages import (
    Envelope,
    MalformedMessage,
    Message,
    Points,
    Request,
    decode,
    decode_envelope,
    kind_of,
    pulled_kind,
    served,
    signed,
)
from geomav.bus.records import IGNORED, MALFORMED, REFUSED, Fate, Recovered

RAW_CHARS = 200  # of bytes that are no message, what a record keeps


class SignatureCheck(Protocol):
    """What checks signatures (geomav.bus.security.Verifier, which imports Zenoh: not imported here)."""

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


Admitted = tuple[Message, Envelope]  # a plain tuple: a NamedTuple costs 0.2 µs an arrival to build


class Rejected(NamedTuple):
    """Not a message to offer: fate malformed, ignored or refused, with why; msg or raw (what
    arrived, cut) for its record."""

    fate: Fate
    reason: str
    msg: Message | None = None
    raw: str | None = None


def _raw(data: bytes) -> str:
    return data[:RAW_CHARS].decode("utf-8", "replace")


def admit(key: str, data: bytes, attachment: bytes | None, rules: Rules) -> Admitted | Rejected:
    """Judge bytes published on key: decodable, on the key of the sender they name, of this run, a
    transmission that can exist, and from that sender."""
    try:
        msg = decode(data)
        envelope = decode_envelope(attachment)
    except MalformedMessage as exc:
        return Rejected(MALFORMED, str(exc), raw=_raw(data))
    try:
        author: int | None = keys.sender_of(key)
    except ValueError:
        author = None
    if author is None or key not in (keys.message(msg.run, kind_of(msg), msg.step, author),
                                     keys.stream(msg.run, author)):
        return Rejected(MALFORMED, "key does not match payload", msg)
    if msg.run != rules.run:
        return Rejected(IGNORED, f"another run ({msg.run})", msg)
    seqs = [msg.seq, *(p.seq for p in msg.points)] if isinstance(msg, Points) else [msg.seq]
    if (not all(1 <= seq <= rules.most_seq for seq in seqs) or not 0 <= msg.copy < rules.copies
            or msg.incarnation < 0):
        return Rejected(MALFORMED,
                        f"seq {msg.seq}, copy {msg.copy}, incarnation {msg.incarnation}: no such transmission", msg)
    refused = impostor(msg, author, envelope, rules)
    return Rejected(REFUSED, refused, msg) if refused else (msg, envelope)


def admit_reply(key: str, data: bytes, attachment: bytes | None, request: Request,
                rules: Rules) -> tuple[Admitted, int] | Rejected:
    """Judge a reply to request, and name its holder (who replied): what was asked for, from the
    origin it names."""
    try:
        msg = decode(data)
        holder = keys.holder_of(key)
        if ((msg.run, msg.step, msg.sender, pulled_kind(msg))
                != (request.run, request.step, request.origin, request.kind)):
            raise MalformedMessage("reply does not match the request")
        envelope = decode_envelope(attachment)
    except (MalformedMessage, ValueError, IndexError) as exc:
        return Rejected(MALFORMED, str(exc), raw=_raw(data))
    refused = impostor(msg, None, envelope, rules)
    if not refused and rules.verifier is not None:  # and the reply is the holder's its key names
        why = rules.verifier.check(holder, served(key, data), envelope.holder)
        refused = f"holder {holder}: {why}" if why else ""
    return Rejected(REFUSED, refused, msg) if refused else ((msg, envelope), holder)


def impostor(msg: Message, author: int | None, envelope: Envelope, rules: Rules) -> str:
    """Why a message is not its sender's: its key names another sender, it claims to be the
    receiver's own, or (--secure) it does not bear its sender's signature; "" if it is."""
    if author is not None and author != msg.sender:
        return f"sender {msg.sender} in the payload, {author} in the key"
    if msg.sender == rules.me:
        return f"sender {msg.sender} is this MAV"
    if rules.verifier is None:
        return ""
    return rules.verifier.check(msg.sender, signed(msg), envelope.signature) or ""


def passage(msg: Message, me: int, links: LinkModel, elapsed_s: float | None, distance_m: float | None,
            offsets_s: list[float]) -> tuple[Passage, Recovered | None]:
    """What the link does to an admitted message on its way to me (elapsed_s into the mission, from
    distance_m away), and how it came if it is a further copy (offsets_s: when each copy went out)."""
    passed = links.fate(msg.sender, me, msg.seq, msg.step, elapsed_s, distance_m, copy=msg.copy,
                        incarnation=msg.incarnation)
    return passed, repeated(msg, offsets_s, passed.delays_ms) if msg.copy else None


def repeated(msg: Message, offsets_s: list[float], delays_ms: tuple[float, ...]) -> Recovered:
    """How a further copy of a message came."""
    return Recovered("repeat", msg.copy, msg.sender, offsets_s[msg.copy] * 1000 + (delays_ms or (0.0,))[0])
