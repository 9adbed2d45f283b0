"""Telemetry: what agents tell a live view, on a key space of its own.

    geomav-telemetry/<run>/<agent>/<kind>   a sample (kind: see KINDS), its time in the attachment
    geomav-telemetry/<run>/world            queryable: the run's world, for an observer that joins

Nothing here is MAV traffic: the link model never sees it, no decision reads it, and the agents'
subscription (geomav/**) does not match it. Samples go out with congestion control DROP, so a slow
observer costs the swarm samples, never a blocked agent.
"""

from __future__ import annotations

import struct

import msgspec
import zenoh

from geomav.bus.messages import Vote
from geomav.bus.records import Decision, Lifecycle, LocationFix, Round
from geomav.errors import GeomavError

ROOT = "geomav-telemetry"
_TIME = struct.Struct("<q")


class LinkFate(msgspec.Struct, frozen=True, gc=False):
    """How many transmissions of sender's messages of step took this fate at the receiver."""

    step: int
    sender: int
    fate: str
    count: int


class Fates(msgspec.Struct, frozen=True, gc=False):
    """The fates a MAV recorded since its last report, sent as it ends a step (step) or the mission
    (step None): one sample a step, not one per transmission."""

    agent: int
    step: int | None
    links: list[LinkFate]


# kind -> what its samples hold; the kinds a live view shows, in the order it names them
KINDS: dict[str, type[msgspec.Struct]] = {"fix": LocationFix, "round": Round, "vote": Vote, "decision": Decision,
                                          "fates": Fates, "lifecycle": Lifecycle}
_DECODERS = {kind: msgspec.json.Decoder(t) for kind, t in KINDS.items()}
_encode = msgspec.json.Encoder().encode


def key(run: str, agent: int | str = "*", kind: str = "*") -> str:
    return f"{ROOT}/{run}/{agent}/{kind}"


def world_key(run: str) -> str:
    return f"{ROOT}/{run}/world"


def runs_key() -> str:
    """Every run's world: what an observer asks when it is not told the run."""
    return f"{ROOT}/*/world"


def run_of_world_key(world: str) -> str:
    return world.split("/")[1]


def sample(record: msgspec.Struct, time_ns: int) -> tuple[bytes, bytes]:
    """A sample's payload (the record as JSON, as recordings hold it) and attachment (its time)."""
    return _encode(record), _TIME.pack(time_ns)


class BadSample(GeomavError, ValueError):
    """A telemetry sample that is not one: one line."""


def decode(key_expr: str, payload: bytes, attachment: bytes | None) -> tuple[int, str, msgspec.Struct, int]:
    """(agent, kind, record, time ns) of a sample; BadSample for anything else on the key space."""
    parts = key_expr.split("/")
    if len(parts) != 4 or parts[3] not in _DECODERS or not (parts[2].isascii() and parts[2].isdigit()):
        raise BadSample(f"unknown telemetry key {key_expr}")
    if attachment is None or len(attachment) != _TIME.size:
        raise BadSample(f"{key_expr}: no time attached")
    try:
        record = _DECODERS[parts[3]].decode(payload)
    except msgspec.DecodeError as exc:
        raise BadSample(f"{key_expr}: {exc}") from None
    return int(parts[2]), parts[3], record, _TIME.unpack(attachment)[0]


class Tally:
    """The fates a MAV counts for its next Fates sample."""

    def __init__(self) -> None:
        self.counts: dict[tuple[int, int, str], int] = {}

    def add(self, step: int, sender: int, fate: str) -> None:
        k = (step, sender, fate)
        self.counts[k] = self.counts.get(k, 0) + 1

    def take(self, agent: int, step: int | None) -> Fates | None:
        """The Fates so far (None: nothing counted), and count afresh."""
        if not self.counts:
            return None
        counts, self.counts = self.counts, {}
        return Fates(agent, step, [LinkFate(s, sender, fate, c) for (s, sender, fate), c in sorted(counts.items())])


class Teller:
    """An agent's telemetry on a session: its samples, and the world for observers that join late."""

    def __init__(self, session: zenoh.Session, run: str, agent: int, world: bytes) -> None:
        self.session, self.run, self.agent = session, run, agent
        self._world = session.declare_queryable(world_key(run), lambda query: query.reply(world_key(run), world),
                                                complete=True)

    def tell(self, kind: str, payload: bytes, attachment: bytes) -> bool:
        """Whether the sample went out: telemetry that fails (a session closing) fails no agent."""
        try:
            self.session.put(key(self.run, self.agent, kind), payload, attachment=attachment,
                             congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.BACKGROUND)
        except zenoh.ZError:
            return False
        return True

    def close(self) -> None:
        try:
            self._world.undeclare()
        except zenoh.ZError:  # the session is closing
            pass


def worlds(session: zenoh.Session, run: str | None, timeout_s: float) -> dict[str, bytes]:
    """run -> its world, from the agents that serve it (run None: every run that answers in time)."""
    found: dict[str, bytes] = {}
    replies = session.get(runs_key() if run is None else world_key(run), timeout=timeout_s,
                          consolidation=zenoh.ConsolidationMode.NONE)
    for reply in replies:
        if reply.ok is not None:
            found.setdefault(run_of_world_key(str(reply.ok.key_expr)), reply.ok.payload.to_bytes())
    return found

