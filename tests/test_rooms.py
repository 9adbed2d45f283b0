"""Each room of the agent alone, given what it works with, on the in-memory bus and a manual clock:
no Mav around it. What the rooms do together is test_mav's and test_mav_receiving's."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest
from scripted import RUN, N

from geomav.bus import keys, messages
from geomav.bus.bus import Arrival, Asked, Replied
from geomav.bus.channel.settings import Channel
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.io.recording import Recorder, read
from geomav.bus.io.recording import decode as decode_record
from geomav.bus.links import PERFECT, Faults, Link
from geomav.bus.medium import medium_of
from geomav.bus.messages import Envelope, RefPoint, Request, Vote, decode, encode, encode_envelope, kind_of, msg_id
from geomav.bus.records import (
    TOPIC_DECISION,
    TOPIC_RECEIVED,
    Decision,
    Lifecycle,
    LocationFix,
    Missed,
    Pull,
    Received,
    Sent,
    Time,
    fix_topic,
)
from geomav.core.air import Rounds
from geomav.core.algorithms import algorithm
from geomav.core.inbox import Inbox
from geomav.core.receive import Rules
from geomav.core.recovery import NONE, Ask, Recovery, recovery
from geomav.mission import RunParams
from geomav.runtime.away import Away
from geomav.runtime.events import Timers
from geomav.runtime.greeting import Greeting
from geomav.runtime.journal import Journal
from geomav.runtime.membership import Membership
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.outbox import Outbox
from geomav.runtime.pulls import Pulls
from geomav.runtime.receiving import Receiving
from geomav.runtime.whereabouts import Whereabouts
from geomav.testing import ManualClock, Network
from geomav.worldgen import default_indicators, generate
from geomav.worldgen.frame import to_geo

pytestmark = pytest.mark.fast

DEADLINE = 1.0


class Rooms:
    """Agent 0's collaborators, each on its own: the in-memory bus, the journal on a recording, the
    timers, the mission's time (started), where it is, its inbox and the medium."""

    def __init__(self, tmp_path: Path, faults: Faults = PERFECT, strategy: Recovery = NONE) -> None:
        self.world = generate(seed=7, n=N, k=4, indicators=default_indicators(3))  # three steps
        self.params = RunParams(RUN, 7, algorithm(2), faults, deadline=DEADLINE, recovery=strategy).check(self.world)
        self.clock = ManualClock()
        self.net = Network(self.clock, RUN)
        self.net.join(*range(1, N))
        self.membership = Membership(self.net.bus(0), reopen=lambda: self.net.bus(0))
        self.path = tmp_path / "agent0.mcap"
        self.recorder = Recorder(self.path)
        self.journal = Journal(0, self.recorder, self.membership, self.clock)
        self.timers = Timers(self.clock)
        self.time = MissionTime(self.clock, self.params.schedule(self.world), DEADLINE * strategy.shortest_round)
        self.time.start(self.clock.monotonic())
        self.where = Whereabouts(self.world.origin, self.world.waypoints[0])
        self.inbox = Inbox(RUN, N, len(self.world.steps))
        self.medium = medium_of(faults, 7, strategy.copies)
        self.rules = Rules(RUN, 0, 100, strategy.copies)
        self.handed: list[tuple[tuple[int, ...], str]] = []
        self.receiving = Receiving(self.rules, self.inbox, self.medium, self.time, self.where, self.journal,
                                   self.timers, self.membership, len(self.world.steps),
                                   strategy.copy_offsets_s(DEADLINE), lambda i, fate: self.handed.append(
                                       (msg_id(i.msg), fate)))

    def point(self, sender: int, seq: int, step: int = 1, index: int = 0, **more: object) -> RefPoint:
        return RefPoint(run=RUN, step=step, sender=sender, seq=seq, pos=to_geo(self.world.origin, (10.0 * sender, 0.0)),
                        lat=43.6, lon=1.44, indicator=0, index=index, count=1, **more)

    def arrival(self, msg: messages.Message, at: float | None = None) -> Arrival:
        attachment = None if at is None else encode_envelope(Envelope(at=at))
        return Arrival(keys.message(RUN, kind_of(msg), msg.step, msg.sender), encode(msg), attachment,
                       self.clock.time_ns())

    def spin(self, seconds: float, asked=None, arrived=None) -> None:
        """The agent's loop alone, for `seconds` of logical time: timers, due deliveries, and the
        bus's queries (asked) and arrivals (arrived) to the room under test."""
        end = self.clock.monotonic() + seconds
        while self.clock.monotonic() < end:
            self.timers.run_due()
            self.receiving.deliver_due(end)
            wake = min(end, self.timers.next_due(), self.receiving.next_due())
            event = self.membership.next_event(max(0.0, wake - self.clock.monotonic()))
            if isinstance(event, Asked) and asked is not None:
                asked(event)
            elif isinstance(event, Arrival) and arrived is not None:
                arrived(event)

    def of(self, kind: type) -> list:
        self.recorder.flush()
        return [r for r in map(decode_record, read(self.path).records) if isinstance(r, kind)]


class Counting:
    """A msgspec decoder that counts what it decodes (by the bytes)."""

    def __init__(self, decoder: msgspec.json.Decoder) -> None:
        self.decoder, self.seen = decoder, []

    def decode(self, data: bytes) -> object:
        self.seen.append(bytes(data))
        return self.decoder.decode(data)


def test_the_receive_path_decodes_each_arrival_once_whatever_becomes_of_it(tmp_path, monkeypatch):
    r = Rooms(tmp_path, Faults(Link(latency_ms=50.0, duplicate=1.0)), recovery("pull"))
    bodies, envelopes = Counting(messages._decoder), Counting(messages._envelope)
    monkeypatch.setattr(messages, "_decoder", bodies)
    monkeypatch.setattr(messages, "_envelope", envelopes)
    r.where.arrive(1, r.where.position)
    now, early, skipped, late = r.point(1, 1), r.point(2, 1, step=2), r.point(3, 1, step=3), r.point(4, 1)
    arrivals = [r.arrival(m, at=0.1) for m in (now, early, skipped)]
    for arrival in arrivals:
        r.receiving.arrive(arrival)
    r.spin(0.2)  # now: delivered, then its link's second copy a duplicate
    r.where.arrive(2, r.where.position)
    r.receiving.place_known(2)  # early: on its way now
    r.spin(0.2)
    r.receiving.skipped(3)  # skipped: late, as it came
    request = Request(run=RUN, step=1, requester=0, origin=4, kind="share", attempt=0)
    r.receiving.arrive(r.arrival(late, at=0.1))
    r.receiving.too_late("mission over")
    reply = Replied(Ask(request, r.clock.monotonic()), keys.held(RUN, 4, "share", 1, 4), encode(late), None,
                    r.clock.time_ns())
    r.receiving.replied(reply)
    r.spin(0.2)
    fates = [(tuple(x.id), x.fate) for x in r.of(Received)]
    assert fates[:3] == [((1, 1), "delivered"), ((1, 1), "duplicate"), ((2, 1), "delivered")]
    assert ((3, 1), "late") in fates and ((4, 1), "late") in fates and ((4, 1), "delivered") in fates
    # every arrival decoded once, body and envelope, however many fates it took
    assert sorted(bodies.seen) == sorted([a.data for a in arrivals] + [encode(late)] * 2)
    assert len(envelopes.seen) == 4  # the four attachments (the reply came without one)
    assert r.handed == [((1, 1), "delivered"), ((1, 1), "duplicate"), ((2, 1), "delivered"),
                        ((2, 1), "duplicate")]  # what came from its origin and reached the inbox


def test_an_arrival_waits_out_its_delay_even_in_a_wait_that_lasts_longer(tmp_path):
    r = Rooms(tmp_path, Faults(Link(latency_ms=50.0)))
    r.where.arrive(1, r.where.position)
    came = r.clock.time_ns() + 10_000_000
    r.net.put(keys.message(RUN, "refpoint", 1, 1), encode(r.point(1, 1)), sender=1, at=r.clock.monotonic() + 0.01)
    r.spin(0.1, arrived=r.receiving.arrive)  # it came 0.01 s in, in a wait that lasts 0.1 s
    r.recorder.flush()
    [(when, got)] = [(x.log_time, decode_record(x)) for x in read(r.path).records if x.topic == TOPIC_RECEIVED]
    assert got.fate == "delivered" and got.delay_ms == 50.0 and when - came == pytest.approx(50e6, abs=1e3)


def test_what_is_no_message_is_recorded_and_offered_to_nobody(tmp_path):
    r = Rooms(tmp_path)
    point = r.point(1, 1)
    r.receiving.arrive(Arrival(keys.message(RUN, "refpoint", 1, 2), encode(point), None, 0))  # on another's key
    r.receiving.arrive(Arrival(keys.message(RUN, "refpoint", 1, 1), b"{", None, 0))
    assert [(x.fate, x.message is not None, x.raw) for x in r.of(Received)] == [("refused", True, None),
                                                                               ("malformed", False, "{")]
    assert not r.receiving.pending and r.handed == []


def test_what_is_still_queued_when_the_mission_ends_is_recorded_late_never_absent(tmp_path):
    r = Rooms(tmp_path)
    r.receiving.let_go(r.arrival(r.point(1, 1)), "mission over: still queued, never handled")
    r.receiving.let_go(Arrival(keys.message(RUN, "refpoint", 1, 1), b"{", None, 0), "mission over")
    assert [(x.fate, x.reason, x.id) for x in r.of(Received)] == [
        ("late", "mission over: still queued, never handled", (1, 1)), ("malformed", "Input data was truncated", None)]
    assert r.inbox.held(1, "share", 1) == set() and r.handed == []  # recorded, offered to nobody


def _on_air(r: Rooms, **channel: object) -> None:
    """Agent 0's receive path on one shared channel, in its share round of step 1 (deadline 1 s)."""
    r.receiving.air = Rounds(WifiMedium(Channel(**channel), 7), r.time.schedule, [0.0], 0)
    r.where.arrive(1, r.where.position)
    r.receiving.opened((1, "share"), frozenset(range(N)), r.clock.monotonic() + DEADLINE)


def test_on_a_shared_channel_a_receiver_holds_a_rounds_frames_until_it_knows_them_all(tmp_path):
    r = Rooms(tmp_path)
    _on_air(r, send_jitter_ms=0.0)  # synchronised: every frame goes at the same instant
    for sender in (1, 2, 3):
        r.receiving.arrive(r.arrival(r.point(sender, 1), at=0.0))
    r.spin(0.1)
    assert r.of(Received) == []  # 4 is still to be heard from, and its frame could overlap theirs
    r.receiving.arrive(r.arrival(r.point(4, 1), at=0.0))
    r.spin(0.01)
    got = {x.id[0]: x for x in r.of(Received)}
    assert sorted(got) == [1, 2, 3, 4]  # the nearest (10 m) may capture agent 0's receiver; the others collide
    assert all(got[s].fate == "dropped" and got[s].reason.startswith("collided with ") for s in (2, 3, 4))


def test_on_a_shared_channel_a_silent_member_holds_a_round_back_until_its_deadline(tmp_path):
    r = Rooms(tmp_path)
    _on_air(r)  # a 10 ms send jitter: frames apart
    for sender in (1, 2, 3):
        r.receiving.arrive(r.arrival(r.point(sender, 1), at=0.0))
    r.spin(0.9)
    assert r.of(Received) == []
    r.spin(0.2)  # the deadline: what it holds is decided with what it knows
    assert sorted(x.fate for x in r.of(Received)) == ["delivered"] * 3
    assert r.of(Missed) == []
    r.receiving.arrive(r.arrival(r.point(4, 1), at=0.0))  # heard after the receiver decided past it
    r.spin(0.1)
    assert [(m.source, m.count) for m in r.of(Missed)] == [("channel", 1)]
    assert len(r.of(Received)) == 4


def test_on_a_shared_channel_a_member_gone_is_not_awaited(tmp_path):
    r = Rooms(tmp_path)
    _on_air(r)
    for sender in (1, 2, 3):
        r.receiving.arrive(r.arrival(r.point(sender, 1), at=0.0))
    r.spin(0.1)
    assert r.of(Received) == []
    r.net.leave(4)
    r.spin(0.1)
    assert sorted(x.fate for x in r.of(Received)) == ["delivered"] * 3


def test_the_pull_client_asks_at_its_attempts_and_the_server_serves_what_it_holds(tmp_path):
    r = Rooms(tmp_path, strategy=recovery("pull"))
    pulls = Pulls(0, RUN, N, len(r.world.steps), r.params.recovery, DEADLINE, r.inbox, r.membership, r.time,
                  r.where, r.medium, r.journal, r.timers, None, None)
    r.where.arrive(1, r.where.position)
    for sender in (1, 2):
        r.inbox.offer(r.point(sender, 1))
    pulls.start(1, "share", r.clock.monotonic() + DEADLINE)
    started = r.clock.monotonic()
    r.spin(DEADLINE, asked=pulls.asked)
    asked = [(msgspec.json.decode(q.payload, type=Request), q.key) for q in r.net.questions]
    assert sorted((q.origin, q.attempt) for q, _ in asked) == [(o, a) for o in (3, 4) for a in range(3)]
    assert {key for q, key in asked if q.attempt == 0} == {keys.held(RUN, o, "share", 1, o) for o in (3, 4)}
    # every attempt timed from the first ask: a quarter of a round in
    assert all(q.tag.since - started == pytest.approx(0.25 * DEADLINE) for q in r.net.questions)
    # the server: what it holds of an origin, but what the requester has; then what comes
    first, second = r.point(3, 1), r.point(3, 2, index=1)
    pulls.hold(first, None)
    query = r.net.query(keys.held(RUN, None, "share", 1, 3),
                        encode(Request(run=RUN, step=1, requester=2, origin=3, kind="share", attempt=1)))
    r.spin(0.01, asked=pulls.asked)
    pulls.hold(second, None)
    assert [decode(data) for _, data, _ in query.replies] == [first, second]
    assert [p.role for p in r.of(Pull)][-2:] == ["served", "served"]
    pulls.close(2)
    assert query.dropped and not pulls.holding


def test_a_query_for_a_step_whose_place_is_unknown_waits_for_it(tmp_path):
    r = Rooms(tmp_path, strategy=recovery("pull"))
    pulls = Pulls(0, RUN, N, len(r.world.steps), r.params.recovery, DEADLINE, r.inbox, r.membership, r.time,
                  r.where, r.medium, r.journal, r.timers, None, None)
    query = r.net.query(keys.held(RUN, None, "share", 2, 3),
                        encode(Request(run=RUN, step=2, requester=2, origin=3, kind="share", attempt=1)))
    r.spin(0.01, asked=pulls.asked)
    assert pulls.early[2] and r.of(Pull) == []
    r.where.arrive(2, r.where.position)
    pulls.place_known(2)
    r.spin(0.01)
    assert [p.role for p in r.of(Pull)] == ["served"] and not query.dropped
    pulls.end_queries()
    assert query.dropped


def test_the_outbox_numbers_records_and_repeats_what_it_sends(tmp_path):
    r = Rooms(tmp_path, strategy=recovery("repeat:3"))
    held = []
    outbox = Outbox(0, RUN, N, 0, r.params.recovery, DEADLINE, r.membership, r.journal, r.timers, r.time, r.where,
                    r.inbox, None, lambda m, sig: held.append(msg_id(m)), replays=True)
    vote = outbox.message(Vote, 1, estimate=None)
    outbox.publish(vote)
    assert outbox.unsent == 2 and held == [(0, 1)] and r.inbox.votes() == {0: vote}
    r.spin(DEADLINE)
    sent = [(decode(data).copy, msgspec.json.decode(a, type=Envelope).at) for _, _, data, a in r.net.published]
    assert [c for c, _ in sent] == [0, 1, 2] and outbox.unsent == 0
    assert [round(at - sent[0][1], 6) for _, at in sent] == [0.0, round(DEADLINE / 6, 6), round(DEADLINE / 3, 6)]
    assert [s.message.copy for s in r.of(Sent)] == [0, 1, 2]  # each on record before it went
    outbox.forge(Vote, 1, estimate=None)
    forged = r.net.published[-2:]  # under its victim's id (agent 1's), on its own key and the victim's
    assert {keys.sender_of(key) for _, key, _, _ in forged} == {0, 1} and decode(forged[0][2]).sender == 1
    outbox.replay()
    assert r.net.published[-1][2] == encode(vote)  # the replaying liar's, as it went


def test_under_secure_the_outbox_signs_each_transmission_with_its_time(tmp_path):
    from geomav.bus.io.security import Signer, Verifier, new_keys
    from geomav.bus.messages import timed

    r = Rooms(tmp_path, strategy=recovery("repeat:2"))
    (private, public), = new_keys(1)
    outbox = Outbox(0, RUN, N, 0, r.params.recovery, DEADLINE, r.membership, r.journal, r.timers, r.time, r.where,
                    r.inbox, Signer(private), None, replays=True)
    vote = outbox.message(Vote, 1, estimate=None)
    outbox.publish(vote)
    r.spin(DEADLINE)
    outbox.replay()  # its own message again, later: signed again at its new time
    verifier = Verifier([public])
    went = [(decode(data), msgspec.json.decode(a, type=Envelope)) for _, _, data, a in r.net.published]
    assert [m.copy for m, _ in went] == [0, 1, 0] and len({e.at for _, e in went}) == 3
    assert all(verifier.check(0, timed(m, e.at), e.timed) is None for m, e in went)


def test_membership_carries_on_through_a_reopened_bus(tmp_path):
    r = Rooms(tmp_path)
    membership = r.membership
    r.net.join(3, step=2)
    assert membership.members(1) == {0, 1, 2, 3, 4} and membership.members(2) == {0, 3}
    membership.at_step(2)
    membership.declare_done()
    old = membership.bus
    assert membership.reopen() is old and old.closed and membership.bus is not old
    assert membership.bus.step == 2 and 0 in r.net.finished


def test_a_mav_back_from_away_resumes_from_its_recording_and_reopens_its_bus(tmp_path):
    r = Rooms(tmp_path, strategy=recovery("pull"))
    pulls = Pulls(0, RUN, N, len(r.world.steps), r.params.recovery, DEADLINE, r.inbox, r.membership, r.time,
                  r.where, r.medium, r.journal, r.timers, None, None)
    away = Away(r.params, len(r.world.steps), r.clock, r.time, r.membership, pulls, r.journal)
    earlier = Recorder(tmp_path / "earlier.mcap")
    lat, lon = to_geo(r.world.origin, (120.0, 40.0))
    earlier.write(fix_topic(0), LocationFix(Time.of(0), "mav0", lat, lon), 1)
    earlier.write(TOPIC_DECISION, Decision(agent=0, step=2, points=[], estimate=None, tied=False, votes=[],
                                               adopted=to_geo(r.world.origin, (5.0, 6.0)), adopted_support=3,
                                               members=N, share_end="complete", vote_end="complete"), 2)
    earlier.close()
    position, adopted = away.resume([tmp_path / "earlier.mcap", tmp_path / "missing.mcap"], r.world.origin)
    assert position == pytest.approx((120.0, 40.0)) and adopted == pytest.approx((5.0, 6.0))
    assert away.decided_before == 2
    away.woke()
    assert away.thawed.is_set() and r.membership.bus.closed
    drained = []
    away.reconnect(lambda done, deadline: "complete", lambda bus, handle: drained.append((bus, handle)))
    assert not away.thawed.is_set() and away.thaws == 1 and drained[0][1] is True
    assert not r.membership.bus.closed and [e.event for e in r.of(Lifecycle)] == ["reconnected"]


def test_the_greeting_greets_until_it_has_heard_every_member(tmp_path):
    r = Rooms(tmp_path)
    greeting = Greeting(0, N, r.params, r.clock, r.membership, r.timers)
    greeting.until_heard()
    assert greeting.missing() == [1, 2, 3, 4] and not greeting.settled()
    for u in range(1, N):
        r.net.put(keys.hello(RUN, u), encode(messages.Hello(run=RUN, sender=u, first_ns=r.clock.time_ns(),
                                                            heard_ns=r.clock.time_ns())), sender=u)
    r.spin(0.01, arrived=greeting.greeted)
    assert greeting.missing() == [] and greeting.settled()
    said = [messages.decode_hello(data) for _, key, data, _ in r.net.published if keys.is_hello(key)]
    assert said[0].heard_ns is None and said[-1].heard_ns is not None  # it says when it had heard them all


def test_mission_time_and_whereabouts(tmp_path):
    r = Rooms(tmp_path)
    r.clock.advance(0.3)
    assert r.time.elapsed() == pytest.approx(0.3) and r.time.stamp(0.1) == pytest.approx(0.4)
    end = r.params.schedule(r.world).share_end(1)
    assert r.time.deadline(end) == pytest.approx(r.time.at(end)) and not r.time.late_for(end)
    r.clock.advance(end + 1)
    assert r.time.late_for(end) and r.time.deadline(end) == pytest.approx(r.clock.monotonic() + r.time.slack)
    where = r.where
    assert not where.knows(1) and where.at(1) == where.position
    where.arrive(1, (30.0, 40.0))
    assert where.knows(1) and where.local(where.where(1)) == pytest.approx((30.0, 40.0))
    assert where.local(None) is None
