"""One MAV's mission: the imperative shell around sense, share, decide, vote and move.

The shell owns the mission (its world feeds the recognition simulator, the only reader of the
truth) and composes the rooms that carry it out, each given what it works with: when the mission is
(missiontime), where the MAV is (whereabouts), the swarm and the bus (membership), the send path
(outbox), the receive path (receiving, over core.receive), the pulls, a MAV back from away, the
greeting, the timers and the journal. The decision functions get only the clues and what arrived.
A step goes in named phases: reach the MAV's place (fly to the search area, sense, fly on), the
share round, the MAV's own decision, the vote round, the adoption. The process around it
(signals, threads, exit codes) is geomav.runtime.process.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import msgspec

from geomav.bus import keys
from geomav.bus.bus import STOP, Arrival, Asked, Bus, Event, Miss, Replied
from geomav.bus.channel.wifi import WifiMedium, run_medium
from geomav.bus.io.recording import Recorder
from geomav.bus.io.security import Signer, Verifier
from geomav.bus.messages import SHARE, VOTE, Message, RefPoint, Vote, msg_id
from geomav.bus.nemesis import liars
from geomav.bus.records import DELIVERED, Decision, Fate
from geomav.core.air import Rounds
from geomav.core.algorithms import OwnDecision, Share, cap, points_per_mav, queried, share, voter
from geomav.core.flight import outbound, search_area, start_of, timed
from geomav.core.inbox import Inbox
from geomav.core.liars import most_per_step, strategy
from geomav.core.protocol import POINTS, VOTES, estimate_of, expectations, own_decision, settle, share_fields
from geomav.core.receive import Incoming, Rules
from geomav.core.recognition import Reply, Survey, sense
from geomav.core.subsets import adapted
from geomav.errors import Interrupted, StartupTimeout
from geomav.mission import RunParams
from geomav.runtime.away import Away
from geomav.runtime.clock import SYSTEM, Clock
from geomav.runtime.events import Timers
from geomav.runtime.greeting import Greeting
from geomav.runtime.journal import Journal
from geomav.runtime.membership import Membership
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.outbox import Outbox
from geomav.runtime.pulls import Pulls
from geomav.runtime.receiving import Receiving
from geomav.runtime.spawned import say
from geomav.runtime.whereabouts import Whereabouts
from geomav.worldgen import Vec, World
from geomav.worldgen.frame import to_geo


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
        self.world, self.params, self.me, self.clock = world, params, me, clock
        self.clues = world.clues()
        self.schedule = params.schedule(world)
        self.alg = params.algorithm  # this MAV's view of it: algorithm 3's N' and I' may adapt per waypoint
        self.adopted: Vec | None = None  # what the last step adopted
        self._voting: tuple[frozenset[int], frozenset[int], frozenset[int]] | None = None  # see _awaited
        steps, recovery, run = len(world.steps), params.recovery, params.run
        self.strategy = strategy(liars(params.faults.nemesis, world.n, params.seed).get(me), world, params.seed, me)
        self.membership = Membership(bus, reopen)
        self.time = MissionTime(clock, self.schedule, params.deadline * recovery.shortest_round)
        self.where = Whereabouts(self.clues.origin, world.waypoints[0])
        self.inbox = Inbox(run, world.n, steps, cap(params.algorithm, world.m))
        self.journal = Journal(me, recorder, self.membership, clock)
        self.timers = Timers(clock)
        medium = run_medium(params.app_faults, params.seed, recovery.copies, params.channel)
        offsets_s = recovery.copy_offsets_s(params.deadline)
        air = Rounds[Incoming](medium, self.schedule, offsets_s, me) if isinstance(medium, WifiMedium) else None
        self.pulls = Pulls(me, run, world.n, steps, recovery, params.deadline, self.inbox, self.membership, self.time,
                           self.where, medium, self.journal, self.timers, signer, verifier)
        held = self.pulls.hold if recovery.strategy == "pull" else None
        self.outbox = Outbox(me, run, world.n, incarnation, recovery, params.deadline, self.membership, self.journal,
                             self.timers, self.time, self.where, self.inbox, signer, self._sent, self.strategy.replays)
        most_seq = (most_per_step(world.m) + params.batch) * steps  # a batch is numbered too
        self.receiving = Receiving(Rules(run, me, most_seq, recovery.copies, verifier), self.inbox, medium, self.time,
                                   self.where, self.journal, self.timers, self.membership, steps, offsets_s,
                                   self._handed if held is not None or self.strategy.replays else None, air)
        self.greeting = Greeting(me, world.n, params, clock, self.membership, self.timers)
        self.away = Away(params, steps, clock, self.time, self.membership, self.pulls, self.journal)

    def _sent(self, msg: Message, signature: bytes | None) -> None:
        """A message this MAV sent: held for pulls, and on a shared channel on the air with the others'."""
        if self.params.recovery.strategy == "pull":
            self.pulls.hold(msg, signature)
        self.receiving.own(msg)

    def _handed(self, incoming: Incoming, fate: Fate) -> None:
        """A message from its origin reached the inbox: held for pulls, and a replaying liar's to replay."""
        if self.params.recovery.strategy == "pull":
            msg = incoming.msg
            self.pulls.hold(msg if msg.copy == 0 else msgspec.structs.replace(msg, copy=0),
                            incoming.envelope.signature)
        if self.strategy.replays and fate == DELIVERED:
            self.outbox.keep(incoming)

    # -- the loop ------------------------------------------------------------------------------
    def wait(self, done: Callable[[], bool], deadline: float) -> str:
        """Handle arrivals, pulls, due deliveries and timers until done() or the deadline (monotonic);
        how it ended."""
        while True:
            if self.away.thawed.is_set() and self.membership.can_reopen:
                self.away.reconnect(self.wait, self.drain)
            self.timers.run_due()
            self.receiving.deliver_due(deadline)
            if done():
                return "complete"
            now = self.clock.monotonic()
            if now >= deadline:
                return "deadline"
            wake = min(deadline, self.timers.next_due(), self.receiving.next_due())
            event = self.membership.next_event(self.clock.wall_s(max(0.0, wake - now)))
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
            self.receiving.replied(event)
        elif isinstance(event, Miss):
            self.journal.missed(event.source, event.count, event.time_ns)
        elif event == STOP:
            raise Interrupted("SIGTERM")

    def drain(self, bus: Bus, handle: bool) -> None:
        """Empty a bus's events, those that come meanwhile too: its queries end, the rest is handled
        (handle) or let go, recorded late (a message) or missed."""
        while events := bus.queued():
            for event in events:
                if isinstance(event, Asked):
                    event.query.drop()
                elif handle:
                    self.handle(event)
                elif isinstance(event, Arrival | Replied):
                    self.receiving.let_go(event, "mission over: still queued, never handled")
                elif isinstance(event, Miss):
                    self.journal.missed(event.source, event.count, event.time_ns)

    def fly(self, legs: list[Vec], window_s: float) -> None:
        """Fly the legs in the window (handling arrivals meanwhile), a LocationFix at the end of each."""
        setoff, model_s = self.clock.monotonic(), self.time.model.model_s
        for at_s, end in timed(self.where.position, legs, window_s):
            self.wait(lambda: False, setoff + at_s)
            self.where.move(end)
            self.fix()
        self.time.synced(model_s + window_s)

    def fix(self) -> None:
        self.journal.fix(*self.where.gps(), self.clues.sigma)

    # -- the mission ---------------------------------------------------------------------------
    def start(self, joined_ns: int | None = None) -> None:
        """Wait for the whole swarm; the mission starts when it is there. A restarted MAV (joined_ns:
        when the mission started, wall clock) waits only to hear one other member, then takes up the
        mission's clock where it is."""
        incarnation = self.outbox.incarnation
        self.journal.milestone("started", "" if not incarnation else f"incarnation {incarnation}")
        if joined_ns is not None:
            self.away.rejoin(joined_ns, self.wait)
        else:
            self._gather()
            self.journal.milestone("ready")
        self.fix()
        say(agent=self.me, event="ready")

    def _gather(self) -> None:
        """Until every member is present and has heard every member; then the mission starts, on one
        clock for all (see runtime.greeting)."""
        timeout, n, membership, greeting = self.params.startup_timeout, self.world.n, self.membership, self.greeting
        everyone = frozenset(range(n))
        if self.wait(lambda: membership.alive >= everyone, self.clock.monotonic() + timeout) != "complete":
            missing = sorted(everyone - membership.alive)
            raise StartupTimeout(f"{len(missing)} of {n} agents not present after {timeout:g} s: {missing[:10]}")
        greeting.until_heard()
        if self.wait(greeting.settled, self.clock.monotonic() + timeout) != "complete":
            missing, unsettled = greeting.missing(), greeting.unsettled()
            raise StartupTimeout(f"{len(missing)} of {n} agents present but not heard after {timeout:g} s: "
                                 f"{missing[:10]}" if missing else f"{len(unsettled)} of {n} agents not "
                                 f"known to have heard every member after {timeout:g} s: {unsettled[:10]}")
        start_ns = greeting.start_ns()
        self.wait(lambda: False, self.clock.monotonic() + (start_ns - self.clock.time_ns()) / 1e9)
        self.time.start(self.clock.monotonic() - max(0, self.clock.time_ns() - start_ns) / 1e9)

    def skip(self, step: int, what: str, why: str = "") -> None:
        """The rule for a MAV that was away: it shares, votes and decides nothing at a step whose
        round it missed, and takes the next one from where it is; the swarm's votes bring it back.
        What came early for the step is late now."""
        self.receiving.skipped(step)
        self.pulls.skipped(step)
        self.time.synced(self.time.elapsed() or 0.0)  # the model's MAV was away as long: its clock takes up the host's
        self.journal.milestone("skipped", why or f"step {step}: its {what} round was over when this MAV came to it",
                               step)
        self._end_step(step)

    def step(self, step: int) -> None:
        """One step, phase by phase; a MAV that was away skips it (see skip)."""
        late_for, away = self.time.late_for, self.away
        if step <= away.decided_before:
            return self.skip(step, "", f"step {step}: decided by an earlier incarnation")
        if step < away.first_step or self.membership.swarm_step() > step + 1:
            return self.skip(step, "", f"step {step}: the swarm was past it")
        if late_for(self.schedule.share_end(step)):
            return self.skip(step, SHARE)
        surveyed, replies = self._reach_place(step)
        if late_for(self.schedule.share_end(step)):
            return self.skip(step, SHARE)
        thaws = away.thaws  # a freeze inside a round: the rule applies when it wakes, too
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
        self.membership.at_step(step)
        area = search_area(start_of(self.where.position, self.adopted), self.clues, step)
        surveyed, replies = sense(self.world, self.params.seed, step, [self.me], [area],
                                  queried(self.alg, self.world.m))[0]
        self.where.arrive(step, surveyed.place)
        self.receiving.place_known(step)
        self.pulls.place_known(step)
        self.fly(outbound(self.adopted, area, surveyed.place), self.schedule.flights_s[step - 1])
        return surveyed, replies

    def _closed(self, step: int, kind: str, end: str, thaws: int) -> bool:
        """A round ended: on the model's clock too; whether this MAV slept through it (it skips the step)."""
        self.time.closed(step, kind, end)
        end_s = self.schedule.share_end(step) if kind == SHARE else self.schedule.vote_end(step)
        if self.away.thaws != thaws and self.time.late_for(end_s):
            self.skip(step, kind)
            return True
        return False

    def _share_round(self, step: int, replies: list[Reply], place: Vec, per_mav: int, thaws: int) -> _Shared | None:
        """Share (as this MAV's strategy has it) and hear the others' shares, until every live member's
        is whole or the deadline; None if it skipped the step, having slept through the round."""
        alg, origin, outbox, inbox = self.alg, self.clues.origin, self.outbox, self.inbox
        honest = share(alg, self.me, replies, self.clues.sigma)
        shared = self.strategy.share(step, honest, per_mav, place)
        votes_too = self.strategy.says_votes(alg, voter(alg, self.me, bool(honest.points)))
        deadline = self.time.deadline(self.schedule.share_end(step))
        self.pulls.start(step, SHARE, deadline)
        self.receiving.opened((step, SHARE), self.membership.members(step), deadline)
        if self.strategy.replays:
            outbox.replay()
        outbox.share(step, share_fields(shared, origin, votes_too), self.params.batch)
        forgery = self.strategy.forgery(step, per_mav)
        if forgery is not None:
            for make, body in share_fields(forgery[0], origin, True):
                outbox.forge(make, step, **body)
        end = self.wait(lambda: inbox.share_complete(self.membership.members(step)), deadline)
        if self._closed(step, SHARE, end, thaws):
            return None
        points = inbox.points()
        alive = sorted(self.membership.members(step))
        self.journal.round(step, SHARE, end, len(points), len(alive))
        return _Shared(points, alive, end, votes_too, forgery)

    def _vote_round(self, step: int, decision: OwnDecision | None, voters: frozenset[int], shared: _Shared, place: Vec,
                    thaws: int) -> tuple[dict[int, Vote], str] | None:
        """Vote (if this MAV said it would) and hear the awaited voters, until they are all heard or
        the deadline: the votes held and how the round ended ("none": no vote round); None if it
        skipped the step."""
        if self.alg.vote == "none":
            return self.inbox.votes(), "none"
        if self.time.late_for(self.schedule.vote_end(step)):
            self.skip(step, VOTE)
            return None
        deadline = self.time.deadline(self.schedule.vote_end(step))
        self.pulls.start(step, VOTE, deadline, voters)
        self.receiving.opened((step, VOTE), voters, deadline)
        origin, outbox = self.clues.origin, self.outbox
        if shared.votes_too:
            mine = self.strategy.vote(step, decision, place)
            for _ in range(self.strategy.votes_per_round):
                outbox.publish(outbox.message(Vote, step, estimate=estimate_of(mine, origin)))
        if shared.forgery is not None:
            outbox.forge(Vote, step, estimate=estimate_of(shared.forgery[1], origin))
        end = self.wait(lambda: self.inbox.votes_complete(self._awaited(voters, step)), deadline)
        if self._closed(step, VOTE, end, thaws):
            return None
        votes = self.inbox.votes()
        self.journal.round(step, VOTE, end, len(votes), len(voters & self.membership.members(step)))
        return votes, end

    def _awaited(self, voters: frozenset[int], step: int) -> frozenset[int]:
        """The voters still members: kept, as the membership is, until it changes (a round asks at
        every event)."""
        members = self.membership.members(step)
        if self._voting is None or self._voting[0] is not voters or self._voting[1] is not members:
            self._voting = voters, members, voters & members
        return self._voting[2]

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
        membership = self.membership
        membership.declare_done()
        self.wait(lambda: membership.done >= membership.members(self.inbox.step) and not self.outbox.unsent,
                  self.time.deadline(self.schedule.closing_end()))
        self.receiving.too_late("mission over")
        self.pulls.end_queries()  # over with the mission
        self.drain(membership, False)
        self.journal.milestone("finished", told=True)
        say(agent=self.me, event="finished")

    def fly_mission(self, joined_ns: int | None = None, earlier: list[Path] | None = None) -> None:
        """The whole mission: resumed from the earlier incarnations' recordings (if restarted), every
        step, home."""
        if earlier:
            position, self.adopted = self.away.resume(earlier, self.clues.origin)
            if position is not None:
                self.where.move(position)
        self.start(joined_ns)
        for step in range(1, len(self.world.steps) + 1):
            self.step(step)
        self.finish()
