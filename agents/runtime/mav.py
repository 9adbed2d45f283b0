"""One MAV's mission: the imperative shell around sense, share, decide, vote and move.

The shell owns the mission (its world feeds the recognition simulator, the only reader of the
truth), the bus and the journal; the decision functions get only the clues and what arrived. A
step goes in named phases: reach the MAV's place (fly to the search area, sense, fly on), the
share round, the MAV's own decision, the vote round, the adoption. Beside it: the send path
(outbox), the receive path (receiving, over core.receive), the pulls, the timers and the journal.
The process around it (signals, threads, exit codes) is geomav.runtime.process.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from geomav.bus import keys
from geomav.bus.bus import STOP, Arrival, Asked, Bus, Event, Miss, Replied
from geomav.bus.links import LinkModel
from geomav.bus.messages import SHARE, VOTE, RefPoint, Vote, msg_id
from geomav.bus.nemesis import liars
from geomav.bus.recording import Recorder
from geomav.bus.records import Decision
from geomav.bus.security import Signer, Verifier
from geomav.core.algorithms import OwnDecision, Share, cap, points_per_mav, queried, share, voter
from geomav.core.flight import outbound, search_area, start_of, timed
from geomav.core.inbox import Inbox
from geomav.core.liars import most_per_step, strategy
from geomav.core.protocol import POINTS, VOTES, estimate_of, expectations, own_decision, settle, share_fields
from geomav.core.receive import Rules
from geomav.core.recognition import Reply, Survey, sense
from geomav.core.subsets import adapted
from geomav.core.timing import ModelClock
from geomav.errors import Interrupted, StartupTimeout
from geomav.mission import RunParams
from geomav.runtime.away import reconnect, rejoin, resume
from geomav.runtime.clock import SYSTEM, Clock
from geomav.runtime.events import Timers
from geomav.runtime.greeting import Greeting
from geomav.runtime.journal import Journal
from geomav.runtime.outbox import Outbox
from geomav.runtime.pulls import Pulls
from geomav.runtime.receiving import Receiving
from geomav.runtime.spawned import say
from geomav.worldgen import Vec, World
from geomav.worldgen.frame import to_geo, to_local


class _Shared(NamedTuple):
    """What a step's share round left: the points held, the live members, how the round ended,
    whether this MAV said it votes, and a mimic's forgery (share and vote) to send too."""

    points: list[RefPoint]
    alive: list[int]
    end: str
    votes_too: bool
    forgery: tuple[Share, OwnDecision] | None


class Mav:
    """clock: what rounds and deadlines are measured on; incarnation: how many times this MAV's
    process was restarted; signer and verifier: the --secure signatures (None: off); reopen: a new
    bus, for a MAV woken from a freeze."""

    def __init__(self, world: World, params: RunParams, me: int, bus: Bus, recorder: Recorder, *,
                 clock: Clock = SYSTEM, incarnation: int = 0, signer: Signer | None = None,
                 verifier: Verifier | None = None, reopen: Callable[[], Bus] | None = None) -> None:
        self.world, self.params, self.me, self.bus, self.clock = world, params, me, bus, clock
        self.incarnation, self.signer, self.reopen = incarnation, signer, reopen
        self.thawed = threading.Event()  # set by the watchdog: the process was frozen, its session closed
        self.thaws = 0  # how many times it reconnected
        self.done_declared = False
        self.clues = world.clues()
        self.schedule = params.schedule(world)
        self.alg = params.algorithm  # this MAV's view of it: algorithm 3's N' and I' may adapt per waypoint
        self.recovery = params.recovery
        self.inbox = Inbox(params.run, world.n, len(world.steps), cap(params.algorithm, world.m))
        self.strategy = strategy(liars(params.faults.nemesis, world.n, params.seed).get(me), world, params.seed, me)
        self.links = LinkModel(params.app_faults, params.seed, params.recovery.copies)
        self.first_step = 1  # a restarted MAV: the first step it takes part in
        self.decided_before = 0  # and the last its earlier incarnations decided
        self.adopted: Vec | None = None  # what the last step adopted
        self.position: Vec = world.waypoints[0]
        self.places: dict[int, Vec] = {}  # step -> where this MAV queries, shares and votes
        self.ready_at: float | None = None  # when the mission started (monotonic)
        self.round: tuple[int, str] = (0, SHARE)  # the step and kind of the round this MAV is in
        self.round_end = 0.0  # its deadline (monotonic)
        self.awaited: frozenset[int] = frozenset()  # the voters whose vote this round waits for
        ends = {SHARE: self.schedule.share_end, VOTE: self.schedule.vote_end}
        self.model = ModelClock(lambda step, kind: ends[kind](step), params.deadline * self.recovery.shortest_round)
        self.journal = Journal(me, recorder, bus, clock)
        self.timers = Timers(clock)
        self.outbox = Outbox(self)
        most_seq = (most_per_step(world.m) + params.batch) * len(world.steps)  # a batch is numbered too
        self.receiving = Receiving(self, Rules(params.run, me, most_seq, params.recovery.copies, verifier))
        self.pulls = Pulls(self)
        self.greeting = Greeting(self)

    # -- where and when ------------------------------------------------------------------------
    def elapsed(self) -> float | None:
        """Seconds since the mission started (None: not yet)."""
        return None if self.ready_at is None else self.clock.monotonic() - self.ready_at

    def model_now(self) -> float | None:
        """The model's time now (mission seconds; None: the mission has not started)."""
        elapsed = self.elapsed()
        return None if elapsed is None else self.model.now(elapsed)

    def synced(self, model_s: float) -> None:
        """A phase boundary: the model is at model_s now."""
        elapsed = self.elapsed()
        assert elapsed is not None
        self.model.sync(model_s, elapsed)

    def closed(self, step: int, kind: str, end: str) -> None:
        """A round closed: the model's clock goes on from where the round ended in the model."""
        elapsed = self.elapsed()
        assert elapsed is not None
        self.model.close((step, kind), end == "complete", elapsed)

    def distance(self, pos: tuple[float, float] | None, step: int) -> float | None:
        """From pos to where this MAV is at step (where it is now, if it does not know yet)."""
        return None if pos is None else math.dist(to_local(self.clues.origin, pos),
                                                  self.places.get(step, self.position))

    def where(self, step: int) -> tuple[float, float]:
        """Where this MAV is at step, as GPS (where it is now, if it does not know yet)."""
        return to_geo(self.clues.origin, self.places.get(step, self.position))

    def members(self) -> frozenset[int]:
        """The live members this MAV waits for: those at its step or the one before (see ZenohBus.present)."""
        return self.bus.present(self.inbox.step - 1)

    def deadline(self, end_s: float) -> float:
        """When a round ending end_s into the mission (see `rounds`) ends at the latest, on the
        monotonic clock. An agent behind the schedule (a starved CPU) still gets a quarter deadline,
        or what its recovery strategy's pulls need."""
        assert self.ready_at is not None
        return max(self.ready_at + end_s, self.clock.monotonic() + self.params.deadline * self.recovery.shortest_round)

    def late_for(self, end_s: float) -> bool:
        """Whether this MAV comes to a round that ended, on the mission's clock, more than the slack a
        loaded CPU gets ago: it was frozen, or restarted. It then skips the step (see `step`), as it
        does a step the swarm is past: most of the others are two steps on."""
        assert self.ready_at is not None
        return self.clock.monotonic() - (self.ready_at + end_s) > self.params.deadline * self.recovery.shortest_round

    # -- the loop ------------------------------------------------------------------------------
    def wait(self, done: Callable[[], bool], deadline: float) -> str:
        """Handle arrivals, pulls, due deliveries and timers until done() or the deadline (monotonic);
        how it ended."""
        while True:
            if self.thawed.is_set() and self.reopen is not None:
                reconnect(self)
            self.timers.run_due()
            self.receiving.deliver_due(deadline)
            if done():
                return "complete"
            now = self.clock.monotonic()
            if now >= deadline:
                return "deadline"
            wake = min(deadline, self.timers.next_due(), self.receiving.next_due())
            event = self.bus.next_event(self.clock.wall_s(max(0.0, wake - now)))
            if event is not None:
                self.handle(event)

    def handle(self, event: Event) -> None:
        if isinstance(event, Arrival):
            if keys.is_hello(event.key):
                return self.greeting.greeted(event)
            self.receiving.arrive(event)
        elif isinstance(event, Asked):
            self.pulls.asked(event)
        elif isinstance(event, Replied):
            self.pulls.replied(event)
        elif isinstance(event, Miss):
            self.journal.missed(event.source, event.count, event.time_ns)
        elif event == STOP:
            raise Interrupted("SIGTERM")

    def drain(self, bus: Bus, handle: bool) -> None:
        """Empty a bus's events, those that come meanwhile too: its queries end, the rest is handled
        (handle) or let go."""
        while events := bus.queued():
            for event in events:
                if isinstance(event, Asked):
                    event.query.drop()
                elif handle:
                    self.handle(event)

    def fly(self, legs: list[Vec], window_s: float) -> None:
        """Fly the legs in the window (handling arrivals meanwhile), a LocationFix at the end of each."""
        setoff, model_s = self.clock.monotonic(), self.model.model_s
        for at_s, end in timed(self.position, legs, window_s):
            self.wait(lambda: False, setoff + at_s)
            self.position = end
            self.fix()
        self.synced(model_s + window_s)

    def fix(self) -> None:
        self.journal.fix(*to_geo(self.clues.origin, self.position), self.clues.sigma)

    # -- the mission ---------------------------------------------------------------------------
    def start(self, joined_ns: int | None = None) -> None:
        """Wait for the whole swarm; the mission starts when it is there. A restarted MAV (joined_ns:
        when the mission started, wall clock) waits only to hear one other member, then takes up the
        mission's clock where it is."""
        self.journal.milestone("started", "" if not self.incarnation else f"incarnation {self.incarnation}")
        if joined_ns is not None:
            return rejoin(self, joined_ns)
        timeout = self.params.startup_timeout
        everyone = frozenset(range(self.world.n))
        if self.wait(lambda: self.bus.alive >= everyone, self.clock.monotonic() + timeout) != "complete":
            missing = sorted(everyone - self.bus.alive)
            raise StartupTimeout(f"{len(missing)} of {self.world.n} agents not present after {timeout:g} s: "
                                 f"{missing[:10]}")
        self.greeting.until_heard()
        if self.wait(self.greeting.settled, self.clock.monotonic() + timeout) != "complete":
            missing, unsettled = self.greeting.missing(), self.greeting.unsettled()
            raise StartupTimeout(f"{len(missing)} of {self.world.n} agents present but not heard after {timeout:g} s: "
                                 f"{missing[:10]}" if missing else f"{len(unsettled)} of {self.world.n} agents not "
                                 f"known to have heard every member after {timeout:g} s: {unsettled[:10]}")
        start_ns = self.greeting.start_ns()
        self.wait(lambda: False, self.clock.monotonic() + (start_ns - self.clock.time_ns()) / 1e9)
        self.ready_at = self.clock.monotonic() - max(0, self.clock.time_ns() - start_ns) / 1e9
        self.synced(0.0)
        self.journal.milestone("ready")
        self.fix()
        say(agent=self.me, event="ready")

    def skip(self, step: int, what: str, why: str = "") -> None:
        """The rule for a MAV that was away: it shares, votes and decides nothing at a step whose
        round it missed, and takes the next one from where it is; the swarm's votes bring it back.
        What came early for the step is late now."""
        self.receiving.skipped(step)
        self.synced(self.elapsed() or 0.0)  # the model's MAV was away as long: its clock takes up the host's
        self.journal.milestone("skipped", why or f"step {step}: its {what} round was over when this MAV came to it",
                               step)
        self._end_step(step)

    def step(self, step: int) -> None:
        """One step, phase by phase; a MAV that was away skips it (see skip)."""
        if step <= self.decided_before:
            return self.skip(step, "", f"step {step}: decided by an earlier incarnation")
        if step < self.first_step or self.bus.swarm_step() > step + 1:
            return self.skip(step, "", f"step {step}: the swarm was past it")
        if self.late_for(self.schedule.share_end(step)):
            return self.skip(step, SHARE)
        surveyed, replies = self._reach_place(step)
        if self.late_for(self.schedule.share_end(step)):
            return self.skip(step, SHARE)
        thaws = self.thaws  # a freeze inside a round: the rule applies when it wakes, too
        per_mav = points_per_mav(self.alg, self.world.m)
        shared = self._share_round(step, replies, surveyed.place, per_mav, thaws)
        if shared is None:
            return None
        expected_points, voters = expectations(self.inbox.announced(), shared.alive, per_mav)
        decision, lacked_points = own_decision(shared.points, step, self.clues, self.alg, expected_points)
        voted = self._vote_round(step, decision, voters, shared, surveyed.place, thaws)
        if voted is None:
            return None
        self._adopt(step, surveyed, shared, decision, lacked_points, voted, voters, expected_points)

    def _reach_place(self, step: int) -> tuple[Survey, list[Reply]]:
        """Fly to the step's search area, sense there, and fly on to the place this MAV found."""
        self.bus.at_step(step)
        area = search_area(start_of(self.position, self.adopted), self.clues, step)
        surveyed, replies = sense(self.world, self.params.seed, step, [self.me], [area],
                                  queried(self.alg, self.world.m))[0]
        self.places[step] = surveyed.place
        for event in self.receiving.take_early(step):
            self.handle(event)
        self.fly(outbound(self.adopted, area, surveyed.place), self.schedule.flights_s[step - 1])
        return surveyed, replies

    def _start_round(self, step: int, kind: str, deadline: float) -> None:
        self.round, self.round_end = (step, kind), deadline
        self.pulls.start(step, kind)

    def _share_round(self, step: int, replies: list[Reply], place: Vec, per_mav: int, thaws: int) -> _Shared | None:
        """Share (as this MAV's strategy has it) and hear the others' shares, until every live member's
        is whole or the deadline; None if it skipped the step, having slept through the round."""
        alg, origin = self.alg, self.clues.origin
        honest = share(alg, self.me, replies, self.clues.sigma)
        shared = self.strategy.share(step, honest, per_mav, place)
        votes_too = self.strategy.says_votes(alg, voter(alg, self.me, bool(honest.points)))
        deadline = self.deadline(self.schedule.share_end(step))
        self._start_round(step, SHARE, deadline)
        if self.strategy.replays:
            self.outbox.replay()
        self.outbox.share(step, share_fields(shared, origin, votes_too))
        forgery = self.strategy.forgery(step, per_mav)
        if forgery is not None:
            for make, body in share_fields(forgery[0], origin, True):
                self.outbox.forge(make, step, **body)
        end = self.wait(lambda: self.inbox.share_complete(self.members()), deadline)
        self.closed(step, SHARE, end)
        if self.thaws != thaws and self.late_for(self.schedule.share_end(step)):
            self.skip(step, SHARE)
            return None
        points = self.inbox.points()
        alive = sorted(self.members())
        self.journal.round(step, SHARE, end, len(points), len(alive))
        return _Shared(points, alive, end, votes_too, forgery)

    def _vote_round(self, step: int, decision: OwnDecision | None, voters: frozenset[int], shared: _Shared, place: Vec,
                    thaws: int) -> tuple[dict[int, Vote], str] | None:
        """Vote (if this MAV said it would) and hear the awaited voters, until they are all heard or
        the deadline: the votes held and how the round ended ("none": no vote round); None if it
        skipped the step."""
        if self.alg.vote == "none":
            return self.inbox.votes(), "none"
        if self.late_for(self.schedule.vote_end(step)):
            self.skip(step, VOTE)
            return None
        deadline = self.deadline(self.schedule.vote_end(step))
        self.awaited = voters
        self._start_round(step, VOTE, deadline)
        origin = self.clues.origin
        if shared.votes_too:
            mine = self.strategy.vote(step, decision, place)
            for _ in range(self.strategy.votes_per_round):
                self.outbox.publish(self.outbox.message(Vote, step, estimate=estimate_of(mine, origin)))
        if shared.forgery is not None:
            self.outbox.forge(Vote, step, estimate=estimate_of(shared.forgery[1], origin))
        end = self.wait(lambda: self.inbox.votes_complete(voters & self.members()), deadline)
        self.closed(step, VOTE, end)
        if self.thaws != thaws and self.late_for(self.schedule.vote_end(step)):
            self.skip(step, VOTE)
            return None
        votes = self.inbox.votes()
        self.journal.round(step, VOTE, end, len(votes), len(voters & self.members()))
        return votes, end

    def _adopt(self, step: int, surveyed: Survey, shared: _Shared, decision: OwnDecision | None, lacked_points: bool,
               voted: tuple[dict[int, Vote], str], voters: frozenset[int], expected_points: int) -> None:
        """Take the votes' majority (or this MAV's own decision), adapt the view of the algorithm, and
        record the step."""
        alg, origin = self.alg, self.clues.origin
        votes, vote_end = voted
        settled = settle(decision, votes, self.clues, alg, len(voters))
        self.adopted = settled.adoption.waypoint
        self.alg = adapted(alg, self.params.algorithm, shared.points, settled.circle, self.clues, self.world.n,
                           self.world.m)
        self.journal.tell_fates(step)
        points = shared.points
        self.journal.decision(Decision(
            agent=self.me, step=step, points=[msg_id(p) for p in points],
            estimate=estimate_of(decision, origin), tied=decision is not None and decision.tied,
            votes=[msg_id(v) for v in votes.values()],
            adopted=None if self.adopted is None else to_geo(origin, self.adopted),
            adopted_support=settled.adoption.support, members=len(shared.alive), share_end=shared.end,
            vote_end=vote_end, inliers=[] if decision is None else [msg_id(points[i]) for i in decision.inliers],
            voter=shared.votes_too, source=settled.source,
            lacking=[name for name, lacked in ((POINTS, lacked_points), (VOTES, settled.lacked_votes)) if lacked],
            expected_points=expected_points, expected_votes=len(voters), area=surveyed.kind,
            abstains=[msg_id(a) for a in self.inbox.abstains()], alive=shared.alive,
            n_prime=None if alg.members is None else list(alg.members),
            i_prime=None if alg.indicators is None else list(alg.indicators),
        ))
        self._end_step(step)

    def _end_step(self, step: int) -> None:
        self.journal.flush()
        self.inbox.next_step()
        self.pulls.close(step)  # a requester behind this MAV may still be in this step's rounds
        say(agent=self.me, event="step", step=step)

    def finish(self) -> None:
        """Fly to the last adopted waypoint, then stay (bounded) until every live member is done, so
        nobody leaves while others still relay."""
        if self.adopted is not None:
            self.fly([self.adopted], self.schedule.home_s)
        # told before the swarm disbands, while the observer's router is sure to be there: told after
        # the wait, a "finished" was lost 2 times in 15 (the router closed before it forwarded it)
        self.journal.tell_fates(None)
        self.journal.tell_milestone("finished")
        self.bus.declare_done()
        self.done_declared = True
        self.wait(lambda: self.bus.done >= self.members() and not self.outbox.unsent,
                  self.deadline(self.schedule.closing_end()))
        self.receiving.too_late("mission over")
        self.pulls.end_queries()  # over with the mission
        self.drain(self.bus, handle=False)
        self.journal.milestone("finished", told=True)
        say(agent=self.me, event="finished")

    def fly_mission(self, joined_ns: int | None = None, earlier: list[Path] | None = None) -> None:
        """The whole mission: resumed from the earlier incarnations' recordings (if restarted), every
        step, home."""
        if earlier:
            resume(self, earlier)
        self.start(joined_ns)
        for step in range(1, len(self.world.steps) + 1):
            self.step(step)
        self.finish()
