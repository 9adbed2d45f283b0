"""What a recording holds besides the messages themselves: the history of every exchange.

Each record is a msgspec Struct; its JSON Schema, generated from the Struct, is the MCAP schema.
Records, like messages, are never part of a reference cycle, so the garbage collector does not track
them (gc=False): decoding the 441 000 Received records of a 90-MAV run took 3.3 times as long with
every one of them tracked.
"""

from __future__ import annotations

import functools
from typing import Final, Literal

import msgspec

from geomav.bus.messages import Estimate, Message, MsgId

# The version of the records and their schemas, written in each recording's run metadata. What
# each version changed, and its golden recording, is the table in docs/recordings.md ("Records
# versions"); what a reader can ask of a recording of each is geomav.analysis.history.Capabilities.
RECORDS_VERSION = 15
JSON_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"


# What became of a transmission at a receiver (see Received), and an agent's milestones (see
# Lifecycle): every value any records version wrote. The records hold them as strings, so the
# schemas of the recordings stay as they were; the code names them by these types.
Fate = Literal["delivered", "dropped", "late", "duplicate", "ignored", "refused", "malformed"]
DELIVERED: Final = "delivered"
DROPPED: Final = "dropped"
LATE: Final = "late"
DUPLICATE: Final = "duplicate"
IGNORED: Final = "ignored"
REFUSED: Final = "refused"
MALFORMED: Final = "malformed"  # not a message of the protocol
Milestone = Literal["started", "ready", "skipped", "reconnected", "finished", "interrupted", "failed"]


class Sent(msgspec.Struct, frozen=True, gc=False):
    """A message as its sender published it (log time: send time)."""

    agent: int
    key: str
    size: int
    message: Message


class Recovered(msgspec.Struct, frozen=True, gc=False):
    """How a transmission other than a message's first send came: strategy (repeat, pull), attempt
    (repeat: the copy; pull: the attempt), source (who sent it: the origin, or the holder that
    replied), after_ms (repeat: since the first copy went out; pull: since the first request)."""

    strategy: str
    attempt: int
    source: int
    after_ms: float | None = None


class Received(msgspec.Struct, frozen=True, gc=False):
    """What became of one transmission of a message at one receiver (log time: when the receiver got
    it, or for a dropped one when the link dropped it).

    fate: delivered (kept for its step, after delay_ms injected by the link model), dropped (reason:
    the cause), late (its round was over when it was handed over), duplicate (a further copy),
    ignored (another run, unknown sender or step), refused (from version 6: over the per-sender caps,
    a sender in the payload that the key or the signature does not bear out; reason: which),
    malformed (raw: what arrived, cut to 200 characters).
    Every transmission to a receiver has one fate other than duplicate, and a message is delivered
    at most once. recovered: how a repeated copy or a pulled reply came (None: a first send).
    From version 7 a message of this run is named by id and copy, and message is left out on
    record (the Sent record holds it; geomav.analysis.history puts it back); an ignored, malformed
    or refused one, which may have no Sent record or not be what it claims, keeps its message or raw.
    From version 10 a message handed over (delivered, duplicate, late) has lag_ms, how long after the
    model had it arrive the receiver got it (the host's lag, see geomav.core.timing), and model_late,
    whether the model has it late too: a late fate it has not is the host's doing.
    """

    agent: int
    key: str
    size: int
    fate: str
    reason: str = ""
    message: Message | None = None
    raw: str | None = None
    delay_ms: float | None = None
    recovered: Recovered | None = None
    id: MsgId | None = None
    copy: int = 0
    lag_ms: float | None = None
    model_late: bool | None = None


class Pull(msgspec.Struct, frozen=True, gc=False):
    """One pull as its requester asked it (role "asked": of responder, None for every holder; size:
    the query's bytes) or as a responder handled it ("served": replies, the messages it sent back,
    size their bytes; "dropped": the link dropped the query, reason why; "malformed": a query that
    is not a Request, reason why; "refused", from records version 11: a query not signed by the
    requester it names, under --secure, reason why)."""

    agent: int
    role: str
    requester: int
    responder: int | None
    origin: int
    kind: str
    step: int
    attempt: int
    size: int
    replies: list[MsgId] = []
    reason: str = ""


ON_AIR: Final = "channel"  # the Missed source of frames heard too late on a shared channel


class Missed(msgspec.Struct, frozen=True, gc=False):
    """Samples a Zenoh advanced subscriber reported lost for good (the zenoh strategy): count of
    them from source, the publishing Zenoh entity; or (from version 14, source ON_AIR) frames a
    receiver on the shared channel heard after it had decided past their instant."""

    agent: int
    source: str
    count: int


class Relayed(msgspec.Struct, frozen=True, gc=False):
    """What the relay of one link did in one direction (sender -> receiver) while armed, and before."""

    sender: int
    receiver: int
    datagrams: int = 0  # while armed
    bytes: int = 0
    dropped: int = 0
    duplicated: int = 0
    delayed: int = 0  # held back by a latency or a reorder
    before_armed: int = 0  # forwarded untouched while the sessions opened


NOT_CARRIED_OUT = "not carried out"  # how a Nemesis record's detail begins when the strike did not happen


class Nemesis(msgspec.Struct, frozen=True, gc=False):
    """What the nemesis did to an agent (written by the spawner): action kill, pause, resume, crash,
    restart (a new process, in incarnation) or liar (strategy in detail); scheduled: when it was
    due ("step 3", "2.5 s", "from the start"); step: the step the agent was beginning (its progress
    as it reported it); at_s: seconds since the mission started."""

    agent: int
    action: str
    scheduled: str
    step: int | None
    at_s: float | None
    incarnation: int = 0
    detail: str = ""

    @property
    def carried_out(self) -> bool:
        return not self.detail.startswith(NOT_CARRIED_OUT)


class Router(msgspec.Struct, frozen=True, gc=False):
    """One of the hub's router processes, as the spawner saw it (records version 13): "up", listening
    on endpoint, or "down": it exited (code; negative: the signal), killed by the nemesis
    (scheduled) or not, its last line on stderr (last_words). Its clients carry on through the
    other routers; what was in flight through it is lost."""

    router: int
    event: str
    endpoint: str = ""
    code: int | None = None
    scheduled: bool = False
    last_words: str = ""


class Exit(msgspec.Struct, frozen=True, gc=False):
    """How an agent process ended (written by the spawner): its exit code (negative: the signal),
    whether the nemesis killed it, and the last line it wrote to stderr."""

    agent: int
    incarnation: int
    code: int
    scheduled: bool
    last_words: str = ""


class Decision(msgspec.Struct, frozen=True, gc=False):
    """One MAV's step: the messages it used, its own decision, the votes it counted, what it adopted.

    share_end and vote_end say how each round ended: "complete" (every live member was heard),
    "deadline", or "none" (no vote round). adopted is (lat, lon) or None when nothing was decided.
    inliers are the points on the chosen circle, empty when none was found (None in version 1, which
    did not record them). From version 4: voter, whether the MAV voted; source, where the adopted
    waypoint came from ("votes", or "own": its own decision); lacking, the quorums ("points",
    "votes") it missed; expected_points and expected_votes, what the quorums were taken of; area,
    what its search area held (recognition's "true area", "look-alikes" or "nothing"); n_prime and
    i_prime, algorithm 3's N' and I' as this MAV held them at the step (None: all, or not algorithm 3);
    abstains, the abstains it held; alive, the live members its expectations were taken over.
    """

    agent: int
    step: int
    points: list[MsgId]
    estimate: Estimate | None
    tied: bool
    votes: list[MsgId]
    adopted: tuple[float, float] | None
    adopted_support: int
    members: int
    share_end: str
    vote_end: str
    inliers: list[MsgId] | None = None
    voter: bool = True
    source: str = "votes"
    lacking: list[str] = []
    expected_points: int | None = None
    expected_votes: int | None = None
    area: str | None = None
    n_prime: list[int] | None = None
    i_prime: list[int] | None = None
    abstains: list[MsgId] = []
    alive: list[int] | None = None


class Lifecycle(msgspec.Struct, frozen=True, gc=False):
    """An agent's milestones: started, ready (all members present; a restarted agent: it rejoined),
    skipped (a step whose rounds were over when the agent came to it, or the swarm was past: it was
    frozen, or restarted), reconnected (woken from a freeze, it opened its Zenoh session anew),
    finished, interrupted, failed."""

    agent: int
    event: str
    detail: str = ""
    step: int | None = None  # the step skipped (from version 6)


class Round(msgspec.Struct, frozen=True, gc=False):
    """How one round of a step ended at one MAV (log time: when it ended; from version 9): round
    share or vote, end "complete" (every awaited member was heard) or "deadline"; held: the points
    (share) or votes it held then; awaited: the members it waited for."""

    agent: int
    step: int
    round: str
    end: str
    held: int
    awaited: int


class Telemetry(msgspec.Struct, frozen=True, gc=False):
    """What an agent published for a live view besides its traffic (from version 9, written as it
    ends): samples and their bytes on the telemetry key space, which neither the link model nor
    any decision touches."""

    agent: int
    samples: int
    bytes: int


class Time(msgspec.Struct, frozen=True, gc=False):
    sec: int
    nsec: int

    @classmethod
    def of(cls, ns: int) -> "Time":
        return cls(ns // 1_000_000_000, ns % 1_000_000_000)


class LocationFix(msgspec.Struct, frozen=True, gc=False):
    """foxglove.LocationFix, field for field, so Foxglove's Map panel shows the swarm. From records
    version 4 an agent writes one at every phase of a step (see geomav.core.flight)."""

    timestamp: Time
    frame_id: str
    latitude: float
    longitude: float
    altitude: float = 0.0
    position_covariance: list[float] = msgspec.field(default_factory=lambda: [0.0] * 9)
    position_covariance_type: int = 0


class GeoJSON(msgspec.Struct, frozen=True, gc=False):
    """foxglove.GeoJSON: a GeoJSON document as a string (circles, waypoints, the true path)."""

    geojson: str


# MCAP schema name of every record type; the topics they are written on.
SCHEMA_NAMES: dict[type[msgspec.Struct], str] = {
    Sent: "geomav.Sent",
    Received: "geomav.Received",
    Decision: "geomav.Decision",
    Lifecycle: "geomav.Lifecycle",
    Pull: "geomav.Pull",
    Missed: "geomav.Missed",
    Relayed: "geomav.Relayed",
    Nemesis: "geomav.Nemesis",
    Exit: "geomav.Exit",
    Router: "geomav.Router",
    Round: "geomav.Round",
    Telemetry: "geomav.Telemetry",
    LocationFix: "foxglove.LocationFix",
    GeoJSON: "foxglove.GeoJSON",
}
TYPES_BY_SCHEMA = {name: t for t, name in SCHEMA_NAMES.items()}

TOPIC_SENT = "/geomav/sent"
TOPIC_RECEIVED = "/geomav/received"
TOPIC_DECISION = "/geomav/decision"
TOPIC_LIFECYCLE = "/geomav/lifecycle"
TOPIC_PULL = "/geomav/pull"
TOPIC_MISSED = "/geomav/missed"
TOPIC_RELAY = "/geomav/relay"
TOPIC_NEMESIS = "/geomav/nemesis"
TOPIC_EXIT = "/geomav/exit"
TOPIC_ROUTER = "/geomav/router"
TOPIC_ROUND = "/geomav/round"
TOPIC_TELEMETRY = "/geomav/telemetry"
TOPIC_WORLD = "/world/geojson"


def fix_topic(agent: int) -> str:
    return f"/mav/{agent}/fix"


@functools.cache
def schema_of(record_type: type) -> bytes:
    """The JSON Schema of a record type with the record itself at the root (as Foxglove expects),
    nested Structs under $defs; it names its draft, as validators that guess pick an older one."""
    schema = msgspec.json.schema(record_type)
    defs = schema.pop("$defs", {})
    root = {"$schema": JSON_SCHEMA_DRAFT, **defs.pop(record_type.__name__)}
    if defs:
        root["$defs"] = defs
    return msgspec.json.encode(root)
