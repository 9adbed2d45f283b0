"""What a run achieved, computed from its history against the world's truth."""

from __future__ import annotations

import math
from collections import Counter, defaultdict

import msgspec

from geomav.analysis.fidelity import Fidelity, fidelity
from geomav.analysis.history import History
from geomav.bus.channel.reception import cause_of
from geomav.bus.channel.settings import Channel
from geomav.bus.links import Faults
from geomav.bus.messages import Vote
from geomav.bus.records import DELIVERED, DROPPED, DUPLICATE, IGNORED, LATE, MALFORMED, ON_AIR, REFUSED, Exit
from geomav.core.geometry import largest_cluster
from geomav.core.recognition import TRUE_AREA
from geomav.mission import RunParams
from geomav.output import Output
from geomav.worldgen import Vec, World
from geomav.worldgen.frame import to_geo


class Choice(msgspec.Struct, frozen=True):
    """A group of agents that adopted the same waypoint, labelled true / decoy / other / none."""

    label: str
    agents: int
    lat: float | None = None
    lon: float | None = None


class StepCounts(msgspec.Struct, frozen=True):
    """A step's outcome and fates, as the result table and a live view (geomav.present.live) have them."""

    step: int
    true_lat: float
    true_lon: float
    correct: int
    agreement: float
    choices: list[Choice]
    tied: int
    deadlines: int
    voters: int
    received: int
    delivered: int
    dropped: int
    late: int
    duplicates: int
    ignored: int  # ignored, malformed and refused


class StepResult(StepCounts, frozen=True):
    on_course: int | None  # MAVs that searched the true area (None: not recorded, the MAVs did not fly)
    sent: int
    bytes_sent: int  # every transmission: messages and their copies, pulls' queries and replies
    recovered: int = 0  # messages delivered through a copy or a pull
    requests: int = 0  # pulls asked
    replies: int = 0  # messages sent back to pulls
    rounds_s: float | None = None  # from the step's first share sent to its last decision (wall seconds)


class RunResult(Output, frozen=True, tag="run"):
    """What `geomav swarm --json` prints; failure says why the run itself failed, if it did.
    reached: the surviving MAVs whose final position is the destination (to within the world's
    tolerance); success: more than half of the honest survivors reached it. killed, paused,
    restarted, liars (agent: strategy): what the nemesis did; failed: the agent processes that
    ended badly without the nemesis killing them; survivors: the MAVs that finished the mission."""

    run: str
    algorithm: int | str
    n: int
    m: int
    k: int
    seed: int
    layout: str
    recording: str
    steps: list[StepResult]
    reached: int
    success: bool
    messages: int
    agents_finished: int
    faults: Faults
    recovery: str = "none"
    loss_layer: str = "app"
    transport: str = "tcp"  # the protocol the links spoke: tcp, udp, or tls under --secure
    datagrams: int = 0  # through the transport relays while armed (transport layer)
    datagrams_dropped: int = 0
    missed: int = 0  # samples Zenoh's advanced subscribers reported lost for good (zenoh strategy)
    channel: Channel | None = None  # the shared 802.11 channel the MAVs talked on (None: the link model)
    lost_by: dict[str, int] = {}  # on the channel: the (transmission, receiver) pairs it lost, by cause
    survivors: int | None = None
    killed: list[int] = []
    paused: list[int] = []
    restarted: list[int] = []
    liars: dict[int, str] = {}
    failed: list[Exit] = []
    refused: int = 0  # messages refused: over the caps, or not their named sender's
    wall_s: float | None = None
    fidelity: Fidelity | None = None  # whether the host kept up with the model (None: the run did not fly)
    dilation_auto: str | None = None  # why --dilation auto picked the run's factor (None: it was given)
    warning: str | None = None
    failure: str | None = None


def label_of(world: World, step: int, point: Vec | None) -> str:
    """What an adopted waypoint is: the true one, the decoy's, another, or none."""
    if point is None:
        return "none"
    if world.is_waypoint(step, point):
        return "true"
    decoy = world.steps[step - 1].decoy_circle
    if decoy is not None and math.dist(point, decoy.along(world.steps[step - 1].v)) <= world.tolerance:
        return "decoy"
    return "other"


def groups(chosen: dict[int, Vec | None], tolerance: float) -> list[tuple[Vec | None, list[int]]]:
    """Agents grouped by adopted waypoint, largest group first; the undecided (None) last."""
    decided = sorted((a, p) for a, p in chosen.items() if p is not None)
    out: list[tuple[Vec | None, list[int]]] = []
    while decided:
        group = set(largest_cluster([p for _, p in decided], tolerance))
        out.append((decided[min(group)][1], [a for j, (a, _) in enumerate(decided) if j in group]))
        decided = [x for j, x in enumerate(decided) if j not in group]
    undecided = sorted(a for a, p in chosen.items() if p is None)
    return out + ([(None, undecided)] if undecided else [])


def choices_of(world: World, step: int, chosen: dict[int, Vec | None]) -> tuple[list[Choice], float]:
    """The agents' adopted waypoints of a step, grouped and labelled, and the agreement: the largest
    group that adopted one, as a share of the agents that decided."""
    choices = []
    for point, agents in groups(chosen, world.tolerance):
        lat, lon = (None, None) if point is None else to_geo(world.origin, point)
        choices.append(Choice(label_of(world, step, point), len(agents), lat, lon))
    decided = max((c.agents for c in choices if c.label != "none"), default=0)
    return choices, decided / len(chosen) if chosen else 0.0


def summarize(history: History, wall_s: float | None = None) -> RunResult:
    """What the run achieved, with its steps, its traffic and what the nemesis did."""
    world, p = history.world, history.params
    finished = sum(1 for _, e in history.lifecycle if e.event == "finished")
    survivors = history.survivors()
    liars = history.liars()
    reached = history.reached() & survivors
    honest = survivors - liars.keys()
    refused = sum(1 for _, r in history.received if r.fate == REFUSED and r.message is not None)

    def struck(action: str) -> list[int]:
        return sorted({n.agent for _, n in history.nemesis if n.action == action and n.carried_out})
    return RunResult(
        run=p.run, algorithm=p.algorithm.label, n=world.n, m=world.m, k=world.k, seed=p.seed, layout=world.layout,
        recording=history.path, steps=_steps(history), reached=len(reached),
        success=len(reached & honest) > len(honest) / 2, messages=sum(history.topics.values()),
        agents_finished=finished, faults=p.faults, recovery=p.recovery.label,
        loss_layer=p.loss_layer, transport=p.protocol, datagrams=sum(r.datagrams for _, r in history.relayed),
        datagrams_dropped=sum(r.dropped for _, r in history.relayed),
        missed=sum(m.count for _, m in history.missed if m.source != ON_AIR), channel=p.channel,
        lost_by=dict(Counter(cause_of(r.reason) for _, r in history.received if r.fate == DROPPED))
        if p.channel is not None else {},
        survivors=len(survivors), killed=struck("kill"), paused=struck("pause"), restarted=struck("restart"),
        liars=liars, failed=[e for _, e in history.exits if e.code != 0 and not e.scheduled],
        refused=refused, wall_s=wall_s, fidelity=fidelity(history), warning=history.warning,
    )


def _steps(history: History) -> list[StepResult]:
    """Each step's outcome, fates and costs (on course only where the MAVs flew, and so recorded it)."""
    world, origin = history.world, history.world.origin
    adopted, correct = history.adopted(), history.correct()
    tied: Counter[int] = Counter()
    deadlines: Counter[int] = Counter()
    voters: Counter[int] = Counter()
    searched = defaultdict(list)
    ended: dict[int, int] = {}
    for t, d in history.decisions:
        tied[d.step] += d.tied
        deadlines[d.step] += (d.share_end == "deadline") + (d.vote_end == "deadline")
        voters[d.step] += d.voter
        searched[d.step].append(d.area)
        ended[d.step] = max(ended.get(d.step, t), t)
    sent: Counter[int] = Counter()
    bytes_sent: Counter[int] = Counter()
    recovered: Counter[int] = Counter()
    requests: Counter[int] = Counter()
    replies: Counter[int] = Counter()
    began: dict[int, int] = {}
    fates: dict[str, Counter] = defaultdict(Counter)
    for t, s in history.sent:
        sent[s.message.step] += 1
        bytes_sent[s.message.step] += s.size
        if s.message.copy == 0 and not isinstance(s.message, Vote):
            began[s.message.step] = min(began.get(s.message.step, t), t)
    for _, r in history.received:
        if r.message is not None:
            fates[r.fate][r.message.step] += 1
            recovered[r.message.step] += r.fate == DELIVERED and r.recovered is not None
    for _, q in history.pulls:
        bytes_sent[q.step] += q.size if q.role in ("asked", "served") else 0
        requests[q.step] += q.role == "asked"
        replies[q.step] += len(q.replies)
    steps = []
    for i in (step.index for step in world.steps):
        choices, agreement = choices_of(world, i, adopted.get(i, {}))
        lat, lon = to_geo(origin, world.waypoints[i])
        steps.append(StepResult(
            step=i, true_lat=lat, true_lon=lon, correct=len(correct.get(i, ())),
            agreement=agreement, choices=choices, tied=tied[i],
            deadlines=deadlines[i], voters=voters[i],
            on_course=searched[i].count(TRUE_AREA) if history.has.flights else None,
            sent=sent[i], received=sum(f[i] for f in fates.values()),
            delivered=fates[DELIVERED][i], dropped=fates[DROPPED][i], late=fates[LATE][i],
            duplicates=fates[DUPLICATE][i], ignored=fates[IGNORED][i] + fates[MALFORMED][i] + fates[REFUSED][i],
            bytes_sent=bytes_sent[i],
            recovered=recovered[i], requests=requests[i], replies=replies[i],
            rounds_s=(ended[i] - began[i]) / 1e9 if i in began and i in ended else None,
        ))
    return steps


class Info(RunResult, kw_only=True, frozen=True, tag="info"):
    """What `geomav info --json` prints: the run's result, and what the recording says of itself."""

    params: RunParams
    outcome: str
    records_version: int
    topology: str
    topics: dict[str, int]
    provenance: dict[str, str]
    agents: list[int] | None = None  # a part of a run: the agents it holds
    part: dict[str, str] = {}  # an unmerged file of a run's parts folder: whose (see runtime.recover)
    recovered: dict[str, str] = {}  # a run recovered from its parts: what the cut left unknown
    filtered: dict[str, str] = {}  # an excerpt (geomav filter): the filter, and what it kept of which recording
    channels: list[ChannelInfo] = []  # per topic (an MCAP channel), sorted: its schema, records and time range
    start_ns: int | None = None  # the log time of the recording's first record (None: it holds none)
    end_ns: int | None = None


class ChannelInfo(msgspec.Struct, frozen=True):
    """One topic of a recording, as `mcap info` lists its channels: first_s and last_s are its first
    and last records' log times, in seconds after the recording's first record."""

    topic: str
    schema: str
    records: int
    first_s: float
    last_s: float


def info(history: History) -> Info:
    result = msgspec.structs.asdict(summarize(history))
    spans = history.channels
    start = min((c.first_ns for c in spans.values()), default=None)
    end = max((c.last_ns for c in spans.values()), default=None)
    channels = [ChannelInfo(topic, c.schema, history.topics[topic], (c.first_ns - start) / 1e9,
                            (c.last_ns - start) / 1e9) for topic, c in sorted(spans.items()) if start is not None]
    return Info(**result, params=history.params, outcome=history.outcome, records_version=history.records_version,
                topology=history.topology, topics=history.topics, provenance=history.provenance,
                agents=history.agents, part=history.part, recovered=history.recovered, filtered=history.filtered,
                channels=channels,
                start_ns=start, end_ns=end)
