"""The bus messages: the single source of truth for what travels between MAVs.

Each message is a tagged msgspec Struct (tag field "kind") carrying the schema version, the run id,
the step, the sender, the sender's incarnation and its sequence number; (sender, seq, incarnation)
identifies a message in a run, whichever copy of it arrives (a sender restarted after a crash
numbers its messages from 1 again, in its next incarnation). Messages of every version from 1 on
decode (a field added since has a default). A pull's Request is not a message of the rounds: it
travels as a Zenoh query's payload.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

import msgspec

from geomav.errors import GeomavError

SCHEMA_VERSION = 8  # 2: voter on RefPoint and Abstain. 3: copy; the pull Request. 4: incarnation. 5: points.
# 6: the model time in the attachment (Envelope.at); the greeting (Hello). 7: Request.have by id (with the
# incarnation); a pull's query and reply signed by their senders (Envelope.served). 8: Hello.heard_ns, ask


class MalformedMessage(GeomavError, ValueError):
    """Bytes on the bus that are not a geomav message of a version this build reads."""


class BusMessage(msgspec.Struct, tag_field="kind", kw_only=True, frozen=True, gc=False):
    """The header every message carries; pos is the sender's (lat, lon), which the link model's
    distance-based loss needs (MAVs broadcast their position anyway): its place at the step. copy:
    which transmission of the message this is, under the repeat strategy (0: the first).
    incarnation: how many times the sender's process was restarted before it sent this."""

    version: int = SCHEMA_VERSION
    run: str
    step: int
    sender: int
    seq: int
    pos: tuple[float, float] | None = None
    copy: int = 0
    incarnation: int = 0


class RefPoint(BusMessage, tag="refpoint", frozen=True):
    """One GPS reference point; index of count points the sender shares this step.

    indicator is the indicator that replied, or -1 for the sender's own indicator majority. voter:
    the sender will vote this step (so the others know whose vote to wait for).
    """

    lat: float
    lon: float
    indicator: int
    index: int
    count: int
    voter: bool = True


class Abstain(BusMessage, tag="abstain", frozen=True):
    """The sender shares no point this step (nothing found, not a voter, ...), so nobody waits for it."""

    reason: str
    voter: bool = True


class Estimate(msgspec.Struct, frozen=True, gc=False):
    """A decided circle and its waypoint, in GPS coordinates."""

    lat: float
    lon: float
    centre_lat: float
    centre_lon: float
    radius: float
    support: int


class Vote(BusMessage, tag="vote", frozen=True):
    """The sender's own decision for the step; None when it could find no circle."""

    estimate: Estimate | None


class Point(msgspec.Struct, frozen=True, gc=False):
    """A reference point in a batch: what a RefPoint says beyond the batch's header, and its own seq."""

    seq: int
    lat: float
    lon: float
    indicator: int
    index: int
    count: int
    voter: bool = True


class Points(BusMessage, tag="points", frozen=True):
    """A sender's points of one step in one message (`--batch`, new in version 5), as one radio frame
    would carry them, the header once: the link model decides on the whole, and each point keeps
    its own seq, by which decisions name it (see refpoints)."""

    points: list[Point]

    def refpoints(self) -> list[RefPoint]:
        """The points as the RefPoints they stand for, each the sender's first copy."""
        header: dict[str, Any] = {"version": self.version, "run": self.run, "step": self.step, "sender": self.sender,
                                  "pos": self.pos, "incarnation": self.incarnation}
        return [RefPoint(**header, **msgspec.structs.asdict(p)) for p in self.points]

    @staticmethod
    def of(points: list[RefPoint], seq: int) -> "Points":
        """The batch of a sender's points of a step (its header theirs), numbered seq."""
        first = points[0]
        return Points(run=first.run, step=first.step, sender=first.sender, seq=seq, pos=first.pos,
                      incarnation=first.incarnation, points=[Point(p.seq, p.lat, p.lon, p.indicator, p.index, p.count,
                                                                   p.voter) for p in points])


Message = RefPoint | Abstain | Vote | Points
KINDS: dict[str, type[BusMessage]] = {"refpoint": RefPoint, "abstain": Abstain, "vote": Vote, "points": Points}
_KIND_OF = {t: kind for kind, t in KINDS.items()}  # each message type's tag
SHARE, VOTE = "share", "vote"  # what a pull asks for: a sender's share (its points or abstain), or its vote
PULLED = {SHARE: 1, VOTE: 2}  # as a word of the query's draws


def pulled_kind(message: BusMessage) -> str:
    return VOTE if isinstance(message, Vote) else SHARE


def round_of(message: BusMessage) -> tuple[int, str]:
    """The round a message counts in: its step's vote round, or its share round."""
    return message.step, pulled_kind(message)


def carried(message: Message) -> Sequence[Message]:
    """The messages a transmission carries: a batch's points, else the message itself."""
    return message.refpoints() if isinstance(message, Points) else [message]


MsgId = tuple[int, ...]  # (sender, seq), or (sender, seq, incarnation) for a restarted sender's


class Request(msgspec.Struct, tag="request", kw_only=True, frozen=True, forbid_unknown_fields=True):
    """A pull: requester asks for origin's share or vote of step, at attempt (0: of the origin
    itself; then of every holder). have: the ids of it the requester holds (sender, seq and, for a
    restarted origin, incarnation: two incarnations' seqs of one step are apart; schema version 7),
    so that only the rest comes back. pos: the requester's place, for the distance-based loss."""

    version: int = SCHEMA_VERSION
    run: str
    step: int
    requester: int
    origin: int
    kind: str
    attempt: int
    have: list[MsgId] = []
    pos: tuple[float, float] | None = None


class Hello(msgspec.Struct, tag="hello", kw_only=True, frozen=True):
    """A MAV's greeting as its mission starts (from geomav 0.9; not a message of the rounds, and not
    recorded): once it sees every member's token, and again while it has not heard every member,
    naming those it misses (missing), or while it does not know that every member has heard every
    other, naming those (ask): both greet again. first_ns: when its first greeting went (the
    mission's wall clock); heard_ns (schema 8): when it had heard every member (None: not yet). The
    mission starts once every member has heard every member, at the last heard_ns, for all alike:
    a MAV that hears the others late (their data routes to it came up late) is waited for, not
    left to skip step 1."""

    version: int = SCHEMA_VERSION
    run: str
    sender: int
    first_ns: int
    missing: list[int] = []
    heard_ns: int | None = None
    ask: list[int] = []


_encoder = msgspec.json.Encoder()
_decoder = msgspec.json.Decoder(Message)
_request = msgspec.json.Decoder(Request)
_hello = msgspec.json.Decoder(Hello)
_place = msgspec.json.Decoder(tuple[float, float])
_version = msgspec.json.Decoder(dict[str, object])


def msg_id(message: BusMessage) -> MsgId:
    """A message's id as records name it: (sender, seq) in a sender's first incarnation, as in
    every recording before schema version 4."""
    if message.incarnation:
        return message.sender, message.seq, message.incarnation
    return message.sender, message.seq


def kind_of(message: BusMessage) -> str:
    """The message's tag: its kind in keys and recordings."""
    return _KIND_OF[type(message)]


def encode(message: Message | Request | Hello) -> bytes:
    return _encoder.encode(message)


def decode(data: bytes) -> Message:
    """Decode bytes from the bus; MalformedMessage (one line) for anything else, versions named."""
    try:
        message = _decoder.decode(data)
    except msgspec.DecodeError as exc:
        try:
            version = _version.decode(data).get("version", SCHEMA_VERSION)
        except msgspec.DecodeError:
            version = SCHEMA_VERSION
        if readable(version):
            raise MalformedMessage(str(exc)) from None
    else:
        version = message.version
        if 1 <= version <= SCHEMA_VERSION:  # an int, as its Struct has it
            if isinstance(message, Points) and not message.points:
                raise MalformedMessage("a batch of no points")
            return message
    raise MalformedMessage(f"schema version {version!r}, this build reads versions 1 to {SCHEMA_VERSION}")


def readable(version: object) -> bool:
    return isinstance(version, int) and 1 <= version <= SCHEMA_VERSION


def decode_request(data: bytes) -> Request:
    """A query's payload; MalformedMessage (one line) unless it is a Request this build reads."""
    try:
        request = _request.decode(data)
    except msgspec.DecodeError as exc:
        raise MalformedMessage(str(exc)) from None
    if not readable(request.version) or request.kind not in PULLED:
        raise MalformedMessage(f"request of version {request.version!r} for {request.kind!r}")
    return request


def decode_hello(data: bytes) -> Hello | None:
    """A greeting's payload (None: not one this build reads)."""
    try:
        return _hello.decode(data)
    except msgspec.DecodeError:
        return None


class Envelope(msgspec.Struct, frozen=True, omit_defaults=True):
    """What travels beside a message as its Zenoh attachment: the signature of its sender (--secure;
    over `signed`'s bytes; of a pull's query, its requester's over the request), on a pull's reply
    the holder's (lat, lon) at the step, so that the requester's link model can take the distance,
    and the holder's own signature of the reply (over `served`'s bytes), and the model time it went
    at (mission seconds of its sender, see geomav.core.timing; from geomav 0.9), which the receiver
    measures the host's lag against and a partition cuts by. Under --secure the time is signed too
    (from geomav 0.15): by the sender with the transmission (`timed`), on a reply by its holder (in
    `served`'s bytes), so that a liar cannot move a message in time. The position is not: the
    receiver's link model only takes a distance from it."""

    signature: bytes | None = None
    pos: tuple[float, float] | None = None
    at: float | None = None
    holder: bytes | None = None  # a pull's reply: its holder's signature of it (--secure; schema version 7)
    timed: bytes | None = None  # the sender's signature of this transmission and its time (--secure; geomav 0.15)


_envelope = msgspec.json.Decoder(Envelope)
_TIME = struct.Struct("<d")  # a time as it is signed: its IEEE 754 double, as it travels in JSON


def served(key: str, data: bytes, at: float | None) -> bytes:
    """The bytes a holder signs as it serves a pull's reply: its key (which names the holder),
    payload and time (the envelope's `at`), so that a reply is the holder's it names, whoever
    relayed it, and went when it says."""
    return key.encode() + b"\0" + data + (b"" if at is None else b"\0" + _TIME.pack(at))


def timed(message: Message, at: float) -> bytes:
    """The bytes a sender signs with each transmission: the message as it goes (its copy too) and
    the time it goes at."""
    return encode(message) + b"\0" + _TIME.pack(at)


def signed(message: Message) -> bytes:
    """The bytes a sender signs: the message as its first copy, so one signature serves every
    copy of it, and a holder can pass it on with the message it serves."""
    return encode(msgspec.structs.replace(message, copy=0))


def encode_envelope(envelope: Envelope) -> bytes | None:
    return _encoder.encode(envelope) if envelope != Envelope() else None


NO_ENVELOPE = Envelope()  # what a message without an attachment carries beside it


def decode_envelope(data: bytes | None) -> Envelope:
    if data is None:
        return NO_ENVELOPE
    try:
        return _envelope.decode(data)
    except msgspec.DecodeError as exc:
        raise MalformedMessage(f"attachment: {exc}") from None
