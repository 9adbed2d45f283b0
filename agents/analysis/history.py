"""A recording read back as history: the run's parameters, its world and every typed record.

Recordings of every records version read, and this module is the one that knows what each version
recorded: a History says what its recording can answer as named capabilities (History.has), and
the rules that differ between versions (who reached the destination, the schedule, the draws) are
History's. Readers ask those, never the version (its changelog: docs/recordings.md).
"""

from __future__ import annotations

import functools
from collections import defaultdict
from collections.abc import Mapping
from pathlib import Path

import msgspec

from geomav.bus.channel.wifi import run_medium
from geomav.bus.io import recording
from geomav.bus.links import Faults
from geomav.bus.medium import Medium
from geomav.bus.messages import SCHEMA_VERSION, msg_id, readable
from geomav.bus.nemesis import liars
from geomav.bus.records import (
    Decision,
    Exit,
    Lifecycle,
    LocationFix,
    Missed,
    Nemesis,
    Pull,
    Received,
    Relayed,
    Round,
    Router,
    Sent,
    Telemetry,
)
from geomav.core.algorithms import Algorithm
from geomav.core.geometry import Sampler, counter_triples, pcg64_triples
from geomav.core.rounds import Schedule, schedule
from geomav.mission import RunParams, ids_of, recorded
from geomav.worldgen import Vec, World, WorldError
from geomav.worldgen.frame import to_local
from geomav.worldgen.model import decode_world


class Capabilities(msgspec.Struct, frozen=True):
    """What a recording can answer, each named for what a reader asks (from records version N on):

    inliers (2)          each Decision names its inliers; before, the audit compares a circle's support
    counter_draws (3)    the run drew its link fates and RANSAC triples from geomav.draws; before, from
                         blake2b and PCG64
    flights (4)          the MAVs flew and searched where they were, and each Decision says what area;
                         before, none flew, each searched where the paper has it (the true area), and a
                         MAV that once adopted a wrong waypoint was lost
    decision_inputs (4)  a Decision records what it was taken with besides its messages: whether its MAV
                         voted, N' and I', the live members and what its quorums expected
    exits (6)            Exit records say how every agent process ended (if the spawner got to write them)
    message_ids (7)      a Received record names its message by id and copy; its Sent record holds it
    timing (10)          a Received record of a message handed over says the host's lag and whether the
                         model has it late (see geomav.analysis.fidelity); before, nothing was measured
    reply_ids (11)       a served pull names its replies by their whole ids, a restarted origin's with its
                         incarnation; before, by (sender, seq)
    """

    inliers: bool
    counter_draws: bool
    flights: bool
    decision_inputs: bool
    exits: bool
    message_ids: bool
    timing: bool
    reply_ids: bool

    @classmethod
    def of(cls, records_version: int, exits: bool) -> "Capabilities":
        """A recording's, from its records version and whether it holds Exit records."""
        v = records_version  # the one place that compares it
        return cls(inliers=v >= 2, counter_draws=v >= 3, flights=v >= 4, decision_inputs=v >= 4, exits=v >= 6 and exits,
                   message_ids=v >= 7, timing=v >= 10, reply_ids=v >= 11)


class ChannelSpan(msgspec.Struct, gc=False):
    """One topic of a recording: its schema, and the log times (ns) of its first and last records."""

    schema: str
    first_ns: int
    last_ns: int


class History(msgspec.Struct, dict=True):  # dict: for the cached capabilities
    """A recording as read: its run, its world, its records by kind (each with its log time)."""

    path: str
    params: RunParams
    outcome: str
    records_version: int
    world: World
    sent: list[tuple[int, Sent]]
    received: list[tuple[int, Received]]
    decisions: list[tuple[int, Decision]]
    lifecycle: list[tuple[int, Lifecycle]]
    pulls: list[tuple[int, Pull]]
    missed: list[tuple[int, Missed]]
    relayed: list[tuple[int, Relayed]]
    nemesis: list[tuple[int, Nemesis]]
    exits: list[tuple[int, Exit]]
    fixes: dict[int, list[tuple[int, LocationFix]]]
    topics: dict[str, int]
    provenance: dict[str, str]
    warning: str | None = None
    topology: str = ""
    agents: list[int] | None = None  # a part of a run (swarm --ids): the agents it holds; None: every one
    rounds: list[tuple[int, Round]] = msgspec.field(default_factory=list)  # from records version 9
    telemetry: list[tuple[int, Telemetry]] = msgspec.field(default_factory=list)
    routers: list[tuple[int, Router]] = msgspec.field(default_factory=list)  # from records version 13: the hub's
    part: dict[str, str] = {}  # an unmerged part of a run (11 on): whose (kind, agents, incarnation, recording)
    recovered: dict[str, str] = {}  # a run recovered from its parts (11 on): what its cut left unknown
    channels: dict[str, ChannelSpan] = {}  # per topic: its schema, and when its first and last records were logged
    filtered: dict[str, str] = {}  # an excerpt (geomav filter, 15 on): the filter applied, and what it kept

    @functools.cached_property
    def has(self) -> Capabilities:
        """What this recording can answer (read once its records are: exits come from them)."""
        return Capabilities.of(self.records_version, bool(self.exits))

    def medium(self, faults: Faults, copies: int = 1) -> Medium:
        """The medium of this run's seed with the draws its run made (blake2b before counter-based
        draws), so that the recorded faults drop again what they dropped: its shared channel, if it
        flew on one."""
        return run_medium(faults, self.params.seed, copies, self.params.channel, blake2b=not self.has.counter_draws)

    @property
    def sampler(self) -> Sampler:
        """The RANSAC draws this recording's decisions were made with (PCG64 triples before
        counter-based draws; see geometry.pcg64_triples)."""
        return counter_triples if self.has.counter_draws else pcg64_triples

    def adopted(self) -> dict[int, dict[int, Vec | None]]:
        """Per step, per agent that recorded it, the waypoint adopted (local frame; None: none)."""
        out: dict[int, dict[int, Vec | None]] = defaultdict(dict)
        for _, d in self.decisions:
            out[d.step][d.agent] = None if d.adopted is None else to_local(self.world.origin, d.adopted)
        return out

    def final(self) -> dict[int, Vec]:
        """Where each agent ended: its last LocationFix."""
        return {agent: to_local(self.world.origin, (fixes[-1][1].latitude, fixes[-1][1].longitude))
                for agent, fixes in self.fixes.items() if fixes}

    def reached(self) -> set[int]:
        """The agents that reached the destination (see reached_from)."""
        return self.reached_from(self.adopted(), self.final())

    def reached_from(self, adopted: Mapping[int, Mapping[int, Vec | None]], final: Mapping[int, Vec]) -> set[int]:
        """The agents that reached the destination as this recording's run counted it, given the
        waypoints they adopted (per step, per agent) and where they ended (as recorded, or as a
        what-if has them): those whose final position is the destination; where the MAVs did not
        fly (a MAV that once adopted a wrong waypoint was lost), those right at every step."""
        last = len(self.world.steps)
        if not self.has.flights:
            right = (self._right(step, adopted.get(step, {})) for step in range(1, last + 1))
            return set(range(self.world.n)).intersection(*right)
        return {agent for agent, at in final.items() if self.world.is_waypoint(last, at)}

    def survivors(self) -> set[int]:
        """The agents whose last process finished the mission (and, where the recording says how
        processes ended, whose last process exited 0)."""
        last: dict[int, str] = {}
        for _, e in self.lifecycle:
            last[e.agent] = e.event if e.event != "skipped" else last.get(e.agent, "")
        if not self.has.exits:
            return {agent for agent, event in last.items() if event == "finished"}
        ended = {e.agent: e for _, e in self.exits}  # each agent's last incarnation
        return {agent for agent, e in ended.items() if e.code == 0 and last.get(agent) == "finished"}

    def liars(self) -> dict[int, str]:
        """agent -> lying strategy, as the run's nemesis planned it."""
        return liars(self.params.faults.nemesis, self.world.n, self.params.seed)

    def schedule(self, deadline_s: float) -> Schedule:
        """The run's schedule with another round deadline (no flights where the MAVs did not fly)."""
        p = self.params
        flights = schedule(self.world.clues(), deadline_s, p.speed, p.time_scale)
        if self.has.flights:
            return flights
        return msgspec.structs.replace(flights, flights_s=tuple(0.0 for _ in flights.flights_s), home_s=0.0)

    def views(self) -> dict[tuple[int, int], Algorithm]:
        """(agent, step) -> the algorithm as that agent held it: its recorded N' and I'."""
        alg = self.params.algorithm
        return {(d.agent, d.step): msgspec.structs.replace(
            alg, members=None if d.n_prime is None else tuple(d.n_prime),
            indicators=None if d.i_prime is None else tuple(d.i_prime)) for _, d in self.decisions}

    def correct(self) -> dict[int, set[int]]:
        """Per step, the agents whose adopted waypoint is the true one."""
        return {step: self._right(step, chosen) for step, chosen in self.adopted().items()}

    def _right(self, step: int, chosen: Mapping[int, Vec | None]) -> set[int]:
        return {a for a, p in chosen.items() if self.world.is_waypoint(step, p)}


def load(path: str | Path) -> History:
    """Read a geomav recording of any records version; RecordingError (one line) if it is not one."""
    contents = recording.read(path)
    run = recorded(recording.run_metadata(contents, path), path)
    world_json = recording.world_of(contents.attachments)
    if world_json is None:
        raise recording.RecordingError(f"{path} holds no {recording.WORLD_ATTACHMENT} attachment")
    try:
        world = decode_world(world_json)
    except WorldError as exc:
        raise recording.RecordingError(f"{path}: bad world: {exc}") from None
    recovered = contents.metadata.get(recording.RECOVERED_METADATA, {})
    try:
        ids_of(recovered.get("cut", ""))
    except ValueError:
        raise recording.RecordingError(f"{path}: bad {recording.RECOVERED_METADATA} metadata: agents cut short "
                                       f"{recovered['cut']!r}") from None
    out = History(str(path), run.params, run.outcome, run.records_version, world, [], [], [], [], [], [], [], [], [],
                  defaultdict(list), defaultdict(int), contents.metadata.get(recording.PROVENANCE_METADATA, {}),
                  contents.warning, run.topology, run.agents,
                  part=contents.metadata.get(recording.PART_METADATA, {}),
                  recovered=recovered, filtered=contents.metadata.get(recording.FILTER_METADATA, {}))
    lists: dict[type, list] = {Sent: out.sent, Received: out.received, Decision: out.decisions,
                               Lifecycle: out.lifecycle, Pull: out.pulls, Missed: out.missed, Relayed: out.relayed,
                               Nemesis: out.nemesis, Exit: out.exits, Round: out.rounds, Telemetry: out.telemetry,
                               Router: out.routers}
    channels: dict[str, ChannelSpan] = {}
    for raw in contents.records:
        out.topics[raw.topic] += 1
        span = channels.get(raw.topic)
        if span is None:
            channels[raw.topic] = ChannelSpan(raw.schema, raw.log_time, raw.log_time)
        else:
            span.first_ns, span.last_ns = min(span.first_ns, raw.log_time), max(span.last_ns, raw.log_time)
        try:
            record = recording.decode(raw)
        except msgspec.DecodeError as exc:
            raise recording.RecordingError(f"{path}: undecodable {raw.schema} record on {raw.topic}: {exc}") from None
        if isinstance(record, LocationFix):
            out.fixes[int(raw.topic.split("/")[2])].append((raw.log_time, record))
        elif type(record) in lists:  # the world's GeoJSON is for Foxglove; the world itself is attached
            lists[type(record)].append((raw.log_time, record))
    out.fixes, out.topics, out.channels = dict(out.fixes), dict(out.topics), channels
    out.received = _resolved(out.sent, out.received, out.has.message_ids)
    versions = {m.version for m in [s.message for _, s in out.sent] + [r.message for _, r in out.received if r.message]}
    unreadable = sorted(v for v in versions if not readable(v))
    if unreadable:
        raise recording.RecordingError(
            f"{path} holds messages of schema version(s) {unreadable}; "
            f"this geomav reads versions 1 to {SCHEMA_VERSION}")
    return out


def _resolved(sent: list[tuple[int, Sent]], received: list[tuple[int, Received]],
              by_id: bool) -> list[tuple[int, Received]]:
    """Received records with their messages, where they name them by id and copy (by_id; one whose
    Sent record was lost, as a file cut short, stays without, as do those that keep their own)."""
    if not by_id:
        return received
    messages = {(msg_id(s.message), s.message.copy): s.message for _, s in sent}
    replace = msgspec.structs.replace
    return [(t, r) if r.id is None else (t, replace(r, message=messages.get((r.id, r.copy)))) for t, r in received]
