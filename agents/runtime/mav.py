"""One MAV as one process: the imperative shell around sense, share, decide, vote and move.

The shell owns the mission (its world feeds the recognition simulator, the only reader of the
truth), the bus and the recorder; the decision functions get only the clues and what arrived on the bus.
"""

from __future__ import annotations

import ctypes
import heapq
import itertools
import json
import math
import os
import queue
import signal
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import zenoh

from geomav.bus import keys
from geomav.bus.links import LinkModel
from geomav.bus.messages import MalformedMessage, Message, Vote, decode, encode, kind_of
from geomav.bus.recording import Recorder
from geomav.bus.records import (
    TOPIC_DECISION,
    TOPIC_LIFECYCLE,
    TOPIC_RECEIVED,
    TOPIC_SENT,
    Lifecycle,
    LocationFix,
    Received,
    Sent,
    Time,
    fix_topic,
)
from geomav.bus.records import Decision as DecisionRecord
from geomav.bus.topology import session_config
from geomav.bus.zenoh_bus import MEMBERSHIP, Arrival, ZenohBus
from geomav.core.algorithms import points_per_mav, queried, share, voter
from geomav.core.flight import outbound, search_area, start_of, timed
from geomav.core.inbox import IGNORED, LATE, Inbox
from geomav.core.protocol import POINTS, VOTES, estimate_of, expectations, own_decision, settle, share_fields
from geomav.core.recognition import sense
from geomav.core.subsets import adapted
from geomav.errors import EXIT_INTERRUPTED, EXIT_STARTUP
from geomav.mission import Mission, RunParams
from geomav.worldgen import Clues, Vec, World
from geomav.worldgen.frame import to_geo, to_local


class Interrupted(Exception):
    pass


class StartupTimeout(Exception):
    pass


def _raise_interrupted(signum: int, frame: object) -> None:
    raise Interrupted(signal.Signals(signum).name)


def _say(**event: object) -> None:
    """A progress line for the spawner on stdout."""
    print(json.dumps(event), flush=True)


class Mav:
    def __init__(self, world: World, params: RunParams, me: int, bus: ZenohBus, recorder: Recorder) -> None:
        self.world, self.params, self.me, self.bus, self.recorder = world, params, me, bus, recorder
        self.clues: Clues = world.clues()
        self.schedule = params.schedule(world)
        self.alg = params.algorithm  # this MAV's view of it: algorithm 3's N' and I' may adapt per waypoint
        self.inbox = Inbox(params.run, world.n, len(world.steps))
        self.seq = 0
        self.adopted: Vec | None = None  # what the last step adopted
        self.position: Vec = world.waypoints[0]
        self.places: dict[int, Vec] = {}  # step -> where this MAV queries, shares and votes
        self.early: dict[int, list[Arrival]] = {}  # arrivals of steps whose place is not known yet
        self.links = LinkModel(params.faults, params.seed)
        self.pending: list[tuple[float, int, Arrival, Message, float]] = []  # (due, order, ...): delayed deliveries
        self._order = itertools.count()
        self.ready_at: float | None = None

    # -- the bus, recorded --------------------------------------------------------------------
    def _publish(self, make: Callable[..., Message], step: int, **fields: object) -> None:
        self.seq += 1
        msg = make(run=self.params.run, step=step, sender=self.me, seq=self.seq,
                   pos=to_geo(self.clues.origin, self.position), **fields)
        key = keys.message(self.params.run, kind_of(msg), step, self.me)
        data = encode(msg)
        self.recorder.write(TOPIC_SENT, Sent(self.me, key, len(data), msg), time.time_ns())
        self.bus.publish(key, data)
        self.inbox.offer(msg)

    def _record(self, arrival: Arrival, fate: str, reason: str = "", msg: Message | None = None,
                delay_ms: float | None = None, raw: str | None = None, time_ns: int | None = None) -> None:
        record = Received(self.me, arrival.key, len(arrival.data), fate, reason, msg, raw, delay_ms)
        self.recorder.write(TOPIC_RECEIVED, record, time_ns or arrival.time_ns)

    def _arrive(self, arrival: Arrival) -> None:
        """Bytes from Zenoh: decode, then let the link model drop, delay or duplicate them.

        The distance is taken between the sender's and this MAV's places at the message's step, so
        a message of a step this MAV has not reached waits until it knows where it will be.
        """
        try:
            msg = decode(arrival.data)
        except MalformedMessage as exc:
            return self._record(arrival, "malformed", str(exc), raw=arrival.data[:200].decode("utf-8", "replace"))
        if keys.message(msg.run, kind_of(msg), msg.step, msg.sender) != arrival.key:
            return self._record(arrival, "malformed", "key does not match payload", msg)
        if msg.run != self.params.run:
            return self._record(arrival, IGNORED, f"another run ({msg.run})", msg)
        if msg.step not in self.places and self.inbox.step <= msg.step <= len(self.world.steps):
            self.early.setdefault(msg.step, []).append(arrival)
            return None
        elapsed = None if self.ready_at is None else time.monotonic() - self.ready_at
        here = self.places.get(msg.step, self.position)
        distance = None if msg.pos is None else math.dist(to_local(self.clues.origin, msg.pos), here)
        fate = self.links.fate(msg.sender, self.me, msg.seq, msg.step, elapsed, distance)
        if fate.dropped is not None:
            return self._record(arrival, "dropped", fate.dropped, msg)
        now = time.monotonic()
        for delay_ms in fate.delays_ms:
            heapq.heappush(self.pending, (now + delay_ms / 1000, next(self._order), arrival, msg, delay_ms))

    def _deliver_due(self) -> None:
        while self.pending and self.pending[0][0] <= time.monotonic():
            _, _, arrival, msg, delay_ms = heapq.heappop(self.pending)
            fate, reason = self.inbox.offer(msg)
            self._record(arrival, fate, reason, msg, delay_ms, time_ns=time.time_ns())

    def _wait(self, done: Callable[[], bool], deadline: float) -> str:
        """Handle arrivals and due deliveries until done() or the deadline (monotonic); how it ended."""
        while True:
            self._deliver_due()
            if done():
                return "complete"
            now = time.monotonic()
            if now >= deadline:
                return "deadline"
            wake = min(deadline, self.pending[0][0]) if self.pending else deadline
            try:
                event = self.bus.events.get(timeout=max(0.0, wake - now))
            except queue.Empty:
                continue
            if event != MEMBERSHIP:
                self._arrive(event)

    def _deadline(self, end_s: float) -> float:
        """When a round ending end_s into the mission (see `rounds`) ends at the latest, on the
        monotonic clock. An agent behind the schedule (a starved CPU) still gets a quarter deadline."""
        assert self.ready_at is not None
        return max(self.ready_at + end_s, time.monotonic() + self.params.deadline / 4)

    def _lifecycle(self, event: str, detail: str = "") -> None:
        self.recorder.write(TOPIC_LIFECYCLE, Lifecycle(self.me, event, detail), time.time_ns())
        self.recorder.flush()

    def _fix(self) -> None:
        lat, lon = to_geo(self.clues.origin, self.position)
        now = time.time_ns()
        sigma2 = self.clues.sigma ** 2
        fix = LocationFix(Time.of(now), f"mav{self.me}", lat, lon, 0.0, [sigma2, 0, 0, 0, sigma2, 0, 0, 0, 0], 2)
        self.recorder.write(fix_topic(self.me), fix, now)

    def _fly(self, legs: list[Vec], window_s: float) -> None:
        """Fly the legs in the window (handling arrivals meanwhile), a LocationFix at the end of each."""
        setoff = time.monotonic()
        for at_s, end in timed(self.position, legs, window_s):
            self._wait(lambda: False, setoff + at_s)
            self.position = end
            self._fix()

    # -- the mission --------------------------------------------------------------------------
    def start(self) -> None:
        self._lifecycle("started")
        everyone = frozenset(range(self.world.n))
        timeout = self.params.startup_timeout
        if self._wait(lambda: self.bus.alive >= everyone, time.monotonic() + timeout) != "complete":
            missing = sorted(everyone - self.bus.alive)
            raise StartupTimeout(f"{len(missing)} of {self.world.n} agents not present after {timeout:g} s: {missing[:10]}")
        self.ready_at = time.monotonic()
        self._lifecycle("ready")
        self._fix()
        _say(agent=self.me, event="ready")

    def step(self, step: int) -> None:
        alg, clues, sched = self.alg, self.clues, self.schedule
        area = search_area(start_of(self.position, self.adopted), clues, step)
        surveyed, replies = sense(self.world, self.params.seed, step, [self.me], [area], queried(alg, self.world.m))[0]
        self.places[step] = surveyed.place
        for arrival in self.early.pop(step, []):
            self._arrive(arrival)
        self._fly(outbound(self.adopted, area, surveyed.place), sched.flights_s[step - 1])
        shared = share(alg, self.me, replies, clues.sigma)
        votes_too = voter(alg, self.me, bool(shared.points))
        for make, body in share_fields(shared, clues.origin, votes_too):
            self._publish(make, step, **body)
        share_end = self._wait(lambda: self.inbox.share_complete(self.bus.alive), self._deadline(sched.share_end(step)))
        points = self.inbox.points()
        alive = sorted(self.bus.alive)
        expected_points, voters = expectations(self.inbox.announced(), alive, points_per_mav(alg, self.world.m))
        decision, lacked_points = own_decision(points, step, clues, alg, expected_points)
        estimate = estimate_of(decision, clues.origin)
        vote_end = "none"
        if alg.vote != "none":
            if votes_too:
                self._publish(Vote, step, estimate=estimate)
            vote_end = self._wait(lambda: self.inbox.votes_complete(voters & self.bus.alive),
                                  self._deadline(sched.vote_end(step)))
        votes = self.inbox.votes()
        settled = settle(decision, votes, clues, alg, len(voters))
        self.adopted = settled.adoption.waypoint
        self.alg = adapted(alg, self.params.algorithm, points, settled.circle, clues, self.world.n, self.world.m)
        self.recorder.write(TOPIC_DECISION, DecisionRecord(
            agent=self.me, step=step, points=[(p.sender, p.seq) for p in points],
            estimate=estimate, tied=decision is not None and decision.tied,
            votes=[(v.sender, v.seq) for v in votes.values()],
            adopted=None if self.adopted is None else to_geo(clues.origin, self.adopted),
            adopted_support=settled.adoption.support, members=len(alive), share_end=share_end, vote_end=vote_end,
            inliers=[] if decision is None else [(points[i].sender, points[i].seq) for i in decision.inliers],
            voter=votes_too, source=settled.source,
            lacking=[name for name, lacked in ((POINTS, lacked_points), (VOTES, settled.lacked_votes)) if lacked],
            expected_points=expected_points, expected_votes=len(voters), area=surveyed.kind,
            abstains=[(a.sender, a.seq) for a in self.inbox.abstains()], alive=alive,
            n_prime=None if alg.members is None else list(alg.members),
            i_prime=None if alg.indicators is None else list(alg.indicators),
        ), time.time_ns())
        self.recorder.flush()
        self.inbox.next_step()
        _say(agent=self.me, event="step", step=step)

    def finish(self) -> None:
        """Fly to the last adopted waypoint, then stay (bounded) until every live member is done, so
        nobody leaves while others still relay."""
        if self.adopted is not None:
            self._fly([self.adopted], self.schedule.home_s)
        self.bus.declare_done()
        self._wait(lambda: self.bus.done >= self.bus.alive, self._deadline(self.schedule.closing_end()))
        for _, _, arrival, msg, delay_ms in sorted(self.pending):  # still in flight: too late for anything
            self._record(arrival, LATE, "mission over", msg, delay_ms, time_ns=time.time_ns())
        self.pending.clear()
        self._lifecycle("finished")
        _say(agent=self.me, event="finished")


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this agent if its spawner dies, even by SIGKILL: no orphans."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the spawner's own teardown still reaps agents
        pass


def run(mission: Mission, me: int) -> int:
    """Fly agent me's part of the mission; the exit code: 0 done, 3 startup timed out, 130
    interrupted, 1 failed."""
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGINT, _raise_interrupted)
    parent = os.getppid()
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the request took effect
        return EXIT_INTERRUPTED
    world, params, setup = mission.world, mission.params, mission.agents[me]
    Path(setup.record).parent.mkdir(parents=True, exist_ok=True)
    recorder = Recorder(setup.record)
    bus = None
    code = 0
    try:
        config = session_config(setup.listen, setup.connect, mission.zenoh_config, connect_timeout=params.startup_timeout)
        try:
            bus = ZenohBus(config, params.run, me)
        except zenoh.ZError as exc:
            raise StartupTimeout(f"cannot open the Zenoh session: {str(exc).splitlines()[0]}") from None
        mav = Mav(world, params, me, bus, recorder)
        mav.start()
        for step in range(1, len(world.steps) + 1):
            mav.step(step)
        mav.finish()
    except Interrupted as exc:
        code = EXIT_INTERRUPTED
        recorder.write(TOPIC_LIFECYCLE, Lifecycle(me, "interrupted", str(exc)), time.time_ns())
    except StartupTimeout as exc:
        code = EXIT_STARTUP
        recorder.write(TOPIC_LIFECYCLE, Lifecycle(me, "failed", str(exc)), time.time_ns())
        print(f"geomav agent {me}: {exc}", file=sys.stderr)
    except Exception as exc:  # a bug: the recording must survive it; one line for the spawner, then the traceback
        code = 1
        recorder.write(TOPIC_LIFECYCLE, Lifecycle(me, "failed", f"{type(exc).__name__}: {exc}"), time.time_ns())
        print(f"geomav agent {me}: {type(exc).__name__}: {exc}", file=sys.stderr)
        traceback.print_exc()
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        recorder.close()
        if bus is not None:
            bus.close()
    return code
