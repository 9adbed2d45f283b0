"""A run as a live view shows it: the topics a Foxglove client gets, computed from what the agents
tell (see geomav.bus.io.telemetry), whether they tell it now or a recording tells it again.

The view is a function of the samples in the order they come, so a live run and the playback of
its recording show the same panels, and a seek replays the samples before it without showing them.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterator

import msgspec

from geomav.analysis.history import History
from geomav.analysis.results import StepCounts, choices_of, label_of
from geomav.bus.io.telemetry import Fates, Tally
from geomav.bus.messages import Vote
from geomav.bus.records import (
    DELIVERED,
    DROPPED,
    DUPLICATE,
    IGNORED,
    LATE,
    MALFORMED,
    REFUSED,
    TOPIC_DECISION,
    TOPIC_LIFECYCLE,
    TOPIC_ROUND,
    TOPIC_WORLD,
    Decision,
    GeoJSON,
    Lifecycle,
    LocationFix,
    Round,
    fix_topic,
    schema_of,
)
from geomav.worldgen import Vec, World
from geomav.worldgen.frame import to_geo, to_local
from geomav.worldgen.geojson import world_geojson

TOPIC_VOTE = "/geomav/vote"
TOPIC_FATES = "/geomav/fates"
TOPIC_STEPS = "/geomav/steps"
TOPIC_LATEST = "/geomav/latest"
NOT_OFFERED = (IGNORED, MALFORMED, REFUSED)  # the fates the table counts as ignored


class StepView(StepCounts, frozen=True):
    """A step as far as the swarm has told it: the numbers of the result table, which equal them once
    every MAV has told its step, and how many MAVs have decided it so far."""

    decided: int


class Steps(msgspec.Struct, frozen=True):
    """Every step told so far, in order: what the plot panel draws, a point a step."""

    steps: list[StepView]


class Row(msgspec.Struct, frozen=True):
    """One MAV's latest decision, as a table row."""

    agent: int
    step: int
    label: str  # true, decoy, other, none
    lat: float | None
    lon: float | None
    support: int
    source: str
    share_end: str
    vote_end: str
    area: str | None


class Latest(msgspec.Struct, frozen=True):
    """Every MAV's latest decision: what the table panel shows."""

    rows: list[Row]


def channels(world: World) -> dict[str, tuple[str, bytes]]:
    """topic -> (schema name, JSON Schema) of every topic the view shows, each MAV's fix first."""
    out = {fix_topic(u): ("foxglove.LocationFix", schema_of(LocationFix)) for u in range(world.n)}
    out[TOPIC_WORLD] = ("foxglove.GeoJSON", schema_of(GeoJSON))
    for topic, t in ((TOPIC_STEPS, Steps), (TOPIC_LATEST, Latest), (TOPIC_DECISION, Decision),
                     (TOPIC_ROUND, Round), (TOPIC_VOTE, Vote), (TOPIC_FATES, Fates), (TOPIC_LIFECYCLE, Lifecycle)):
        out[topic] = (f"geomav.{t.__name__}", schema_of(t))
    return out


class View:
    """The view of one run: feed it samples, show what it returns."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.adopted: dict[int, dict[int, Vec | None]] = defaultdict(dict)  # step -> agent -> waypoint
        self.decisions: dict[int, list[Decision]] = defaultdict(list)
        self.fates: dict[int, Counter] = defaultdict(Counter)  # step -> fate -> transmissions
        self.latest: dict[int, Row] = {}
        self.fixes: dict[int, LocationFix] = {}
        self.shown: dict[int, StepView] = {}  # each step told so far, as last computed (a decision recomputes its own)

    def start(self) -> list[tuple[str, msgspec.Struct]]:
        """What a client gets first: the world."""
        return [(TOPIC_WORLD, GeoJSON(world_geojson(self.world)))]

    def feed(self, agent: int, kind: str, record: msgspec.Struct) -> list[tuple[str, msgspec.Struct]]:
        """(topic, message) to show for one sample of an agent."""
        if kind == "fix":
            assert isinstance(record, LocationFix)
            self.fixes[agent] = record
            return [(fix_topic(agent), record)]
        if kind == "decision":
            assert isinstance(record, Decision)
            return [(TOPIC_DECISION, record), *self._decided(record)]
        if kind == "fates":
            assert isinstance(record, Fates)
            for link in record.links:
                self.fates[link.step][link.fate] += link.count
            return [(TOPIC_FATES, record), (TOPIC_STEPS, self._changed({link.step for link in record.links}))]
        return [({"round": TOPIC_ROUND, "vote": TOPIC_VOTE, "lifecycle": TOPIC_LIFECYCLE}[kind], record)]

    def _decided(self, d: Decision) -> list[tuple[str, msgspec.Struct]]:
        if not 1 <= d.step <= len(self.world.steps):
            return []
        point = None if d.adopted is None else to_local(self.world.origin, d.adopted)
        self.adopted[d.step][d.agent] = point
        self.decisions[d.step].append(d)
        label = label_of(self.world, d.step, point)
        lat, lon = (None, None) if d.adopted is None else d.adopted
        self.latest[d.agent] = Row(d.agent, d.step, label, lat, lon, d.adopted_support, d.source, d.share_end,
                                   d.vote_end, d.area)
        return [(TOPIC_STEPS, self._changed({d.step})),
                (TOPIC_LATEST, Latest([self.latest[u] for u in sorted(self.latest)]))]

    def _changed(self, steps: set[int]) -> Steps:
        for s in steps:
            if 1 <= s <= len(self.world.steps):
                self.shown[s] = self.step(s)
        return self.steps()

    def steps(self) -> Steps:
        return Steps([self.shown[s] for s in sorted(self.shown)])

    def step(self, step: int) -> StepView:
        chosen = self.adopted.get(step, {})
        choices, agreement = choices_of(self.world, step, chosen)
        decisions, fates = self.decisions.get(step, []), self.fates.get(step, Counter())
        lat, lon = to_geo(self.world.origin, self.world.waypoints[step])
        return StepView(
            step=step, true_lat=lat, true_lon=lon, decided=len(chosen),
            correct=sum(self.world.is_waypoint(step, p) for p in chosen.values()), agreement=agreement,
            choices=choices, tied=sum(d.tied for d in decisions),
            deadlines=sum((d.share_end == "deadline") + (d.vote_end == "deadline") for d in decisions),
            voters=sum(d.voter for d in decisions), received=sum(fates.values()), delivered=fates[DELIVERED],
            dropped=fates[DROPPED], late=fates[LATE], duplicates=fates[DUPLICATE],
            ignored=sum(fates[f] for f in NOT_OFFERED))

    def now(self) -> list[tuple[str, msgspec.Struct]]:
        """Where things stand, for a client after a seek: the world, each MAV's last fix, the steps so
        far, the latest decisions."""
        out = (self.start() + [(fix_topic(u), fix) for u, fix in sorted(self.fixes.items())]
               + [(TOPIC_STEPS, self.steps())])
        return out + ([(TOPIC_LATEST, Latest([self.latest[u] for u in sorted(self.latest)]))] if self.latest else [])


Told = tuple[int, int, str, msgspec.Struct]  # (time ns, agent, kind, record)
FLUSHED_AT = ("skipped", "finished")  # the lifecycle events before which an agent tells its fates


def told(history: History) -> list[Told]:
    """What the recorded agents told, or would have told, as they recorded it: their fixes, rounds,
    votes (first copies), decisions and lifecycle, and their fates, tallied between the same points
    as an agent tallies them (see runtime.journal.Journal.tell_fates), in time order. (An agent tells
    it finished as it declares itself done, before the swarm's last wait; a recording has it after,
    with what came late meanwhile. An arrival is logged when it came and tallied when it was handled, so one near
    a step's end may fall in the next sample live.)"""
    # (time, agent, order, kind, record or (step, sender, fate))
    events: list[tuple[int, int, int, str, msgspec.Struct | tuple[int, int, str]]] = []
    for agent, fixes in history.fixes.items():
        events += [(t, agent, 0, "fix", f) for t, f in fixes]
    events += [(t, r.agent, 0, "round", r) for t, r in history.rounds]
    events += [(t, s.agent, 0, "vote", s.message) for t, s in history.sent
               if isinstance(s.message, Vote) and s.message.copy == 0]
    events += [(t, d.agent, 1, "decision", d) for t, d in history.decisions]
    events += [(t, e.agent, 1, "lifecycle", e) for t, e in history.lifecycle]
    events += [(t, r.agent, 0, "received", (r.message.step, r.message.sender, r.fate))
               for t, r in history.received if r.message is not None]
    events.sort(key=lambda e: e[:3])
    tallies: dict[int, Tally] = defaultdict(Tally)
    out: list[Told] = []
    for t, agent, _, kind, record in events:
        if isinstance(record, tuple):  # received
            tallies[agent].add(*record)
            continue
        if isinstance(record, Lifecycle) and record.event == "started":  # a new incarnation counts afresh
            tallies.pop(agent, None)
        if isinstance(record, Decision) or (isinstance(record, Lifecycle) and record.event in FLUSHED_AT):
            fates = tallies[agent].take(agent, record.step)
            if fates is not None:
                out.append((t, agent, "fates", fates))
        out.append((t, agent, kind, record))
    return out


def shown(view: View, samples: list[Told]) -> Iterator[tuple[int, str, msgspec.Struct]]:
    """(time, topic, message) of each sample through the view, in order."""
    for t, agent, kind, record in samples:
        for topic, message in view.feed(agent, kind, record):
            yield t, topic, message
