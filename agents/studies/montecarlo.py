"""Thousands of missions on the in-process engine: mission success against swarm size (Figure 7).

Iteration i flies the world of seed base + i for every algorithm and loss rate, so the curves are
paired: they differ by algorithm and loss only. Work is split by (swarm size, block of iterations)
over processes; results do not depend on the split.

The paper's Figure 7 (`FIGURE7`) gives each algorithm its own m (1, 5, 7, 10) and draws, for each
mission, each indicator's error probability from its kind's literature range (counter-based, by
mission seed and indicator). Beside the missions it puts the paper's equations at p = the mean of
the draws, and the exact model averaged over the draws of the first EXACT_SAMPLE missions.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

from geomav import draws
from geomav.analysis.stats import wilson
from geomav.analysis.theory import exact_error, paper_error, voting_q
from geomav.bus.channel.reception import CAUSES
from geomav.bus.channel.settings import Channel, sending
from geomav.bus.links import Faults, Link
from geomav.core.algorithms import algorithm, default_threshold
from geomav.core.recovery import in_logical_time, recovery
from geomav.errors import InputError
from geomav.output import Output
from geomav.sim.engine import engine_lies, fly
from geomav.studies import liars
from geomav.studies.cells import Store, results
from geomav.studies.cluster import Cluster
from geomav.studies.files import write_csv
from geomav.worldgen import Indicator, World, default_indicators, generate
from geomav.worldgen.generate import p_range

BLOCK = 50
EXACT_SAMPLE = 20


class Setup(msgspec.Struct, frozen=True):
    algorithms: tuple[int, ...]
    ns: tuple[int, ...]
    losses: tuple[float, ...]
    iterations: int
    m: int = 3
    k: int = 6
    p: float | None = 0.3
    q: float | None = 1.0
    layout: str = "coherent"
    threshold: int | None = None
    seed: int = 1
    deadline_ms: float = 1000.0
    ms: tuple[int, ...] | None = None  # one m per algorithm (else m for all)
    qs: tuple[float, ...] | None = None  # one q per algorithm (else q for all)
    drawn: bool = False  # each mission draws each indicator's p from its literature range
    vote: str = "paper"
    recoveries: tuple[str, ...] = ("none",)  # every mission flies under each recovery strategy
    burst: float | None = None  # mean loss-burst length (> 1: Gilbert-Elliott)
    liars: tuple[int, ...] = (0,)  # every mission flies with each number of colluding liars
    liar_strategy: str = "fake-circle"
    defences: tuple[str, ...] = ("caps",)  # and under each defence (see studies.liars)
    channel: Channel | None = None  # on this shared 802.11 channel instead of the link model (loss 0)
    sends: tuple[str, ...] = ()  # on the channel: every mission flies under each send jitter (MS or tdma:SLOT_MS)

    def channel_for(self, send: str) -> Channel | None:
        """The channel a mission flies on under a send setting ("": the setup's own)."""
        if self.channel is None or not send:
            return self.channel
        return msgspec.structs.replace(self.channel, **sending(send)).check()

    def m_of(self, index: int) -> int:
        return self.m if self.ms is None else self.ms[index]

    def q_of(self, index: int) -> float | None:
        return self.q if self.qs is None else self.qs[index]

    def check(self) -> "Setup":
        """This setup, or InputError (one line) for one that cannot be flown, before any work starts."""
        if self.iterations < 1 or not self.ns or any(n < 3 for n in self.ns):
            raise InputError("--iterations must be >= 1, every --n >= 3")
        for name, values in (("m", self.ms), ("q", self.qs)):
            if values is not None and len(values) != len(self.algorithms):
                raise InputError(f"{len(values)} values of {name} for {len(self.algorithms)} algorithms")
        for loss in self.losses:
            Faults(Link(loss=loss, burst=self.burst)).check()
        if self.channel is not None and (any(self.losses) or self.burst is not None):
            raise InputError("--channel wifi replaces the link model: its loss emerges; give no --loss or --burst")
        if self.sends and self.channel is None:
            raise InputError("--send-jitter says when the MAVs hand messages to the radio: give --channel wifi with it")
        for text in self.sends:
            self.channel_for(text)
        for text in self.recoveries:
            in_logical_time(recovery(text))
        liars.check(self.liars, self.liar_strategy, self.defences, max(self.ns))
        for j, number in enumerate(self.algorithms):
            world = generate(self.seed, min(self.ns), self.k,
                             default_indicators(self.m_of(j), self.p, self.q_of(j)), self.layout)
            algorithm(number, self.threshold, vote=self.vote).check(world.n, world.m)
        engine_lies(liars.with_liars(Faults(), 1, self.liar_strategy), world.n, self.seed, world)  # one it can model
        return self


# the caption's algorithms and m; q = 1 as Eq. 1-3 assume, and for algorithm 4 the q at which about
# half the MAVs vote, the round(n/2) voters its model assumes (with q = 1 every MAV would vote)
FIGURE7 = {"algorithms": (1, 2, 3, 4), "ms": (1, 5, 7, 10), "drawn": True, "p": None, "q": 1.0,
           "qs": (1.0, 1.0, 1.0, voting_q(10, default_threshold(10)))}


def indicators_of(setup: Setup, m: int, q: float | None, seed: int) -> list[Indicator]:
    """The mission's indicators: their p drawn from the literature ranges if the setup says so."""
    indicators = default_indicators(m, setup.p, q)
    if not setup.drawn:
        return indicators
    out = []
    for i, ind in enumerate(indicators):
        low, high = p_range(ind)
        out.append(msgspec.structs.replace(ind, p=low + (high - low) * draws.uniform(seed, draws.PRIORS, i)))
    return out


class Point(msgspec.Struct, frozen=True):
    algorithm: int
    n: int
    loss: float
    recovery: str
    liars: int
    defence: str
    missions: int
    successes: int
    success: float
    low: float
    high: float
    steps: int  # steps flown with the swarm on course
    step_errors: int  # of those, steps where the majority adopted a wrong waypoint
    exact_success: float | None  # (1 - exact step error)^(k-1), for no loss (drawn p: averaged over draws)
    paper_success: float | None  # (1 - the paper's step error)^(k-1), at the mean p
    m: int = 3
    mean_p: float | None = None
    sent_per_step: float = 0.0  # transmissions of messages (copies included), per step
    bytes_per_step: float = 0.0  # messages, copies, queries and replies, per step
    requests_per_step: float = 0.0
    replies_per_step: float = 0.0
    rounds_s_per_step: float = 0.0  # logical seconds from a step's share round to the end of its vote round
    send: str = ""  # on the channel: the send jitter flown ("": the channel's own)
    airtime_s_per_step: float = 0.0  # on the channel: the frames' airtime (copies, and pulls' that went on the air)
    share_delivery: float = 1.0  # of the (share message, other MAV) pairs, those held by the deadline
    weak_per_step: float = 0.0  # on the channel: (frame, receiver) pairs lost, by cause
    faded_per_step: float = 0.0
    collided_per_step: float = 0.0
    transmitting_per_step: float = 0.0
    overflow_per_step: float = 0.0
    channel_exact: float | None = None  # the exact model with each point held at the share_delivery measured


class MonteCarloReport(Output, frozen=True, tag="montecarlo"):
    """What `geomav montecarlo --json` prints (and its .json file holds): the setup, every point;
    cells: the blocks of missions the study is made of, reused: how many of them an earlier run of
    it had finished (see studies.cells)."""

    setup: Setup
    wall_s: float
    points: list[Point]
    cells: int = 0
    reused: int = 0


Key = tuple[int, int, float, str, int, str, str]  # (alg, n, loss, recovery, liars, defence, send)
Counts = dict[Key, list[float]]  # -> missions, wins, steps, errors,
# p sum, p count, exact success sum, exact count, steps flown, sent, bytes, requests, replies, rounds seconds,
# airtime seconds, share delivery, and the pairs lost by each cause (CAUSES[1:])
ROW = 21


def _block(setup: Setup, n: int, start: int, stop: int) -> Counts:
    counts: Counts = {}
    algs = [(algorithm(number, setup.threshold, vote=setup.vote), setup.m_of(j), setup.q_of(j))
            for j, number in enumerate(setup.algorithms)]
    strategies = {text: recovery(text) for text in setup.recoveries}
    for i in range(start, stop):
        seed = setup.seed + i
        worlds: dict[tuple[int, float | None], World] = {}  # the algorithms of one m and q fly one world
        for alg, m, q in algs:
            if (m, q) not in worlds:
                worlds[m, q] = generate(seed, n, setup.k, indicators_of(setup, m, q, seed), setup.layout)
            world = worlds[m, q]
            for loss, strategy, count, defence, send in itertools.product(
                    setup.losses, setup.recoveries, setup.liars, setup.defences, setup.sends or ("",)):
                if count >= n:  # more liars than this swarm has MAVs
                    continue
                faults = liars.with_liars(Faults(Link(loss=loss, burst=setup.burst)), count, setup.liar_strategy)
                mission = fly(world, liars.defended(alg, defence), seed, faults, setup.deadline_ms,
                              recovery=strategies[strategy], channel=setup.channel_for(send))
                row = counts.setdefault((alg.number, n, loss, strategy, count, defence, send), [0.0] * ROW)
                row[0] += 1
                row[1] += mission.success
                for s in mission.steps:
                    if s.on_course > n / 2:
                        row[2] += 1
                        row[3] += s.correct <= n / 2
                    flown = (1, s.sent, s.bytes_sent, s.requests, s.replies, s.rounds_s, s.airtime_s, s.share_delivery)
                    for j, x in enumerate((*flown, *(s.lost or (0,) * len(CAUSES[1:]))), 8):
                        row[j] += x
                if setup.drawn:
                    row[4] += math.fsum(ind.p for ind in world.indicators)
                    row[5] += m
                    if i < EXACT_SAMPLE and loss == 0:
                        row[6] += _exact_success(setup, alg.number, n, [ind.p for ind in world.indicators], q)
                        row[7] += 1
    return counts


def _exact_success(setup: Setup, number: int, n: int, ps: Sequence[float], q: float | None) -> float:
    q = 1.0 if q is None else q
    return (1 - exact_error(number, n, ps, q, threshold=setup.threshold)) ** (setup.k - 1)


Block = tuple[int, int, int]  # (n, first iteration, end)
Rows = list[tuple[Key, list[float]]]  # a block's counts, as stored


def run(setup: Setup, where: Cluster | None = None, on_block: Callable[[int], None] = lambda done: None,
        store: Store | None = None) -> list[Point]:
    """Every point: the blocks of missions run on `where` (an entered Cluster; None: in this
    process), those the store holds reused, each new one stored as it finishes; added up in the
    blocks' order. A block depends on the setup but for which sizes and how many iterations it has."""
    blocks = [(n, s, min(s + BLOCK, setup.iterations)) for n in setup.ns for s in range(0, setup.iterations, BLOCK)]
    done = results(_rows, setup, blocks, msgspec.structs.replace(setup, ns=(), iterations=0), Rows, where, store,
                   on_block)
    totals: Counts = {}
    for rows in done:
        for key, row in rows:
            acc = totals.setdefault(key, [0.0] * ROW)
            for j, x in enumerate(row):
                acc[j] += x
    strategies = {text: j for j, text in enumerate(setup.recoveries)}
    defences = {text: j for j, text in enumerate(setup.defences)}
    sends = {text: j for j, text in enumerate(setup.sends or ("",))}
    return [_point(setup, key, totals[key])
            for key in sorted(totals, key=lambda k: (*k[:3], strategies[k[3]], k[4], defences[k[5]], sends[k[6]]))]


def _rows(setup: Setup, n: int, start: int, stop: int) -> Rows:
    return list(_block(setup, n, start, stop).items())


def _point(setup: Setup, key: Key, row: Sequence[float]) -> Point:
    alg, n, loss, strategy, count, defence, send = key
    missions, wins, steps, errors = (int(x) for x in row[:4])
    m = setup.m_of(setup.algorithms.index(alg))
    low, high = wilson(wins, missions)
    exact = paper = mean_p = None
    if loss == 0 and count == 0 and setup.layout == "coherent":
        if setup.drawn:
            mean_p = row[4] / row[5]
            exact = row[6] / row[7] if row[7] else None
        elif setup.p is not None:
            mean_p = setup.p
            exact = _exact_success(setup, alg, n, [setup.p] * m, setup.q_of(setup.algorithms.index(alg)))
        if mean_p is not None:
            paper = (1 - paper_error(alg, n, m, mean_p)) ** (setup.k - 1)
    flown = max(1.0, row[8])
    per_step = [x / flown for x in row[9:ROW]]
    on_channel = None
    if setup.channel is not None and count == 0 and setup.layout == "coherent" and not setup.drawn and setup.p:
        q = setup.q_of(setup.algorithms.index(alg))
        on_channel = (1 - exact_error(alg, n, [setup.p] * m, (1.0 if q is None else q) * per_step[6],
                                      threshold=setup.threshold)) ** (setup.k - 1)
    sent, sent_bytes, requests, replies, rounds_s, airtime_s, delivery, *lost = per_step
    weak, faded, collided, transmitting, overflow = lost
    return Point(alg, n, loss, strategy, count, defence, missions, wins, wins / missions, low, high, steps, errors,
                 exact, paper, m, mean_p, sent, sent_bytes, requests, replies, rounds_s, send, airtime_s, delivery,
                 weak, faded, collided, transmitting, overflow, on_channel)


def write(report: MonteCarloReport, out: Path) -> list[Path]:
    """The points as CSV and the whole report as JSON, beside the figure out."""
    csv_path, json_path = out.with_suffix(".csv"), out.with_suffix(".json")
    write_csv(csv_path, report.points, Point)
    json_path.write_bytes(msgspec.json.format(msgspec.json.encode(report)))
    return [csv_path, json_path]
