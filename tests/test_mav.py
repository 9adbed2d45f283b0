"""A real Mav driven through the in-memory bus in logical time (geomav.testing): the test plays the
rest of the swarm, so the receive path, pulls, skips, rejoins, liars and rounds are checked in
milliseconds, with no Zenoh and no process."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

from geomav.analysis.history import load
from geomav.bus import keys
from geomav.bus.bus import Arrival
from geomav.bus.links import Faults, Link
from geomav.bus.messages import (
    Abstain,
    Message,
    RefPoint,
    Request,
    Vote,
    decode,
    encode,
    encode_envelope,
    kind_of,
    msg_id,
)
from geomav.bus.nemesis import Action
from geomav.bus.recording import Recorder, RecordingError, read
from geomav.bus.recording import decode as decode_record
from geomav.bus.records import Decision, Lifecycle, Pull, Received
from geomav.core.algorithms import Algorithm, algorithm, queried, share, voter
from geomav.core.flight import search_area, start_of
from geomav.core.liars import FORGED, STUFF
from geomav.core.protocol import estimate_of, own_decision, share_fields
from geomav.core.recognition import sense
from geomav.core.recovery import recovery
from geomav.mission import RunParams
from geomav.runtime.mav import Mav
from geomav.testing import ManualClock, MemoryBus, Network
from geomav.testing.memory import intersects
from geomav.worldgen import World, default_indicators, generate
from geomav.worldgen.frame import to_geo, to_local

pytestmark = pytest.mark.fast

N = 5
RUN = "unit"


@pytest.fixture
def world() -> World:
    return generate(seed=7, n=N, k=3, indicators=default_indicators(3))


class Swarm:
    """One real Mav (agent 0) on a Network, and the others' messages as the test scripts them."""

    def __init__(self, world: World, tmp_path: Path, alg: Algorithm | None = None, **params: object) -> None:
        self.world, self.path = world, tmp_path / "mav0.mcap"
        self.params = RunParams(RUN, 7, alg or algorithm(2), deadline=1.0, **params).check(world)
        self.clock = ManualClock()
        self.net = Network(self.clock, RUN)
        self.recorder = Recorder(self.path)
        self.mav = self.make(0)
        self.seqs = [0] * N

    def make(self, incarnation: int) -> Mav:
        return Mav(self.world, self.params, 0, self.net.bus(0), self.recorder, clock=self.clock,
                   incarnation=incarnation)

    @property
    def bus(self) -> MemoryBus:
        return self.net.buses[0]

    def start(self) -> None:
        self.net.join(*range(1, N))
        self.mav.start()

    def mission_at(self, seconds: float) -> float:
        """The monotonic time `seconds` into the mission."""
        assert self.mav.ready_at is not None
        return self.mav.ready_at + seconds

    def shares(self, step: int) -> dict[int, list[Message]]:
        """Every MAV's share of step, on course, numbered on from its last message."""
        clues, alg = self.world.clues(), self.params.algorithm
        start = self.world.waypoints[step - 1]
        area = search_area(start_of(start, None if step == 1 else start), clues, step)
        out = {}
        for u, (surveyed, replies) in enumerate(sense(self.world, self.params.seed, step, range(N), [area] * N,
                                                      queried(alg, self.world.m))):
            shared = share(alg, u, replies, clues.sigma)
            out[u] = []
            for make, body in share_fields(shared, clues.origin, voter(alg, u, bool(shared.points))):
                self.seqs[u] += 1
                out[u].append(make(run=RUN, step=step, sender=u, seq=self.seqs[u],
                                   pos=to_geo(clues.origin, surveyed.place), **body))
        return out

    def vote(self, u: int, step: int, points: list[RefPoint]) -> Vote:
        clues = self.world.clues()
        decision = own_decision(points, step, clues, self.params.algorithm, len(points))[0]
        self.seqs[u] += 1
        return Vote(run=RUN, step=step, sender=u, seq=self.seqs[u], pos=points[0].pos,
                    estimate=estimate_of(decision, clues.origin))

    def put(self, msg: Message, at: float | None = None, key: str | None = None) -> None:
        self.net.put(key or keys.message(RUN, kind_of(msg), msg.step, msg.sender), encode(msg), at=at,
                     sender=msg.sender)

    def play_step(self, step: int, senders: range | list[int] = range(1, N), votes: bool = True,
                  vote_for: list[RefPoint] | None = None) -> dict[int, list[Message]]:
        """The others share (and vote) at step, a tenth of a deadline into each round."""
        schedule = self.params.schedule(self.world)
        shares = self.shares(step)
        for u in senders:
            for msg in shares[u]:
                self.put(msg, at=self.mission_at(schedule.share_start(step) + 0.1))
        if votes:
            points = vote_for or [p for u in range(N) for p in shares[u] if isinstance(p, RefPoint)]
            for u in senders:
                self.put(self.vote(u, step, points), at=self.mission_at(schedule.vote_start(step) + 0.1))
        return shares

    def records(self) -> list[msgspec.Struct]:
        self.recorder.flush()
        return [decode_record(r) for r in read(self.path).records]

    def of(self, kind: type) -> list:
        return [r for r in self.records() if isinstance(r, kind)]


def test_a_step_with_every_share_and_vote_on_time_ends_both_rounds_complete(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    shares = s.play_step(1)
    s.mav.step(1)
    [decision] = s.of(Decision)
    theirs = {(m.sender, m.seq) for u in range(1, N) for m in shares[u] if isinstance(m, RefPoint)}
    assert theirs <= {tuple(p) for p in decision.points}
    assert ((decision.share_end, decision.vote_end, decision.members, decision.source)
            == ("complete", "complete", N, "votes"))
    assert world.is_waypoint(1, s.mav.adopted) and len(decision.votes) == N
    # what it sent went on the message keys, its share first, then its vote, each on disk first
    sent = [(key, decode(data)) for agent, key, data, _ in s.net.published]
    assert [type(m) for _, m in sent] == [type(m) for m in shares[0]] + [Vote]
    assert all(key == keys.message(RUN, kind_of(m), 1, 0) for key, m in sent)
    # the two rounds took logical time only: about a tenth of a deadline each, on the mission's clock
    assert s.clock.monotonic() < s.mission_at(s.params.schedule(world).vote_start(1) + 0.2)


def test_the_mav_adopts_the_votes_majority_over_its_own_decision(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    shares = s.shares(1)
    wrong = [RefPoint(run=RUN, step=1, sender=1, seq=90 + i, pos=(0.0, 0.0), lat=lat, lon=lon, indicator=0, index=i,
                      count=3) for i, (lat, lon) in enumerate(to_geo(world.origin, p) for p in
                                                              [(500.0, 0.0), (0.0, 500.0), (-500.0, 0.0)])]
    schedule = s.params.schedule(world)
    for u in range(1, N):
        for msg in shares[u]:
            s.put(msg, at=s.mission_at(schedule.share_start(1) + 0.1))
        # four of five vote for a circle through three far points: the majority is theirs
        s.put(s.vote(u, 1, wrong), at=s.mission_at(schedule.vote_start(1) + 0.1))
    s.mav.step(1)
    [decision] = s.of(Decision)
    assert decision.source == "votes" and decision.adopted_support == N - 1
    assert not world.is_waypoint(1, s.mav.adopted)
    own = decision.estimate  # its own decision was the true waypoint
    assert own is not None and world.is_waypoint(1, to_local(world.origin, (own.lat, own.lon)))


def test_a_lost_round_ends_at_its_deadline_and_the_mav_decides_alone(world, tmp_path):
    s = Swarm(world, tmp_path, faults=Faults(Link(loss=1.0)))
    s.start()
    s.play_step(1)
    s.mav.step(1)
    [decision] = s.of(Decision)
    assert (decision.share_end, decision.vote_end) == ("deadline", "deadline")
    assert {p[0] for p in decision.points} == {0} and [v[0] for v in decision.votes] == [0]  # its own alone
    fates = {r.fate for r in s.of(Received)}
    assert fates == {"dropped"} and all(r.reason for r in s.of(Received))
    deadline = s.params.schedule(world)
    assert s.clock.monotonic() >= s.mission_at(deadline.vote_end(1))


def test_the_receive_path_judges_what_arrives(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    point = s.shares(1)[1][0]
    garbage = Arrival(keys.message(RUN, "refpoint", 1, 1), b"\xffnot json", None, s.clock.time_ns())
    arrivals = [
        garbage,
        Arrival(keys.message("other", kind_of(point), 1, 1), encode(msgspec.structs.replace(point, run="other")),
                None, 0),
        Arrival(keys.message(RUN, kind_of(point), 1, 2), encode(point), None, 0),  # sender 1 on sender 2's key
        Arrival(keys.message(RUN, kind_of(point), 1, 1), encode(msgspec.structs.replace(point, seq=10**9)), None, 0),
        Arrival(keys.message(RUN, kind_of(point), 1, 0), encode(msgspec.structs.replace(point, sender=0)), None, 0),
    ]
    for arrival in arrivals:
        s.mav.receiving.arrive(arrival)
    got = [(r.fate, r.reason) for r in s.of(Received)]
    assert got[0][0] == "malformed" and s.of(Received)[0].raw.startswith("\ufffdnot json")
    assert got[1] == ("ignored", "another run (other)")
    assert got[2] == ("refused", "sender 1 in the payload, 2 in the key")
    assert got[3][0] == "malformed" and "no such transmission" in got[3][1]
    assert got[4] == ("refused", "sender 0 is this MAV")
    assert s.mav.inbox.points() == [] and not s.mav.receiving.pending


def test_a_delayed_message_is_delivered_after_its_latency_and_a_second_copy_is_a_duplicate(world, tmp_path):
    s = Swarm(world, tmp_path, faults=Faults(Link(latency_ms=200.0)))
    s.start()
    s.mav.places[1] = s.mav.position  # it knows where it is at step 1
    point = s.shares(1)[1][0]
    s.put(point)
    s.put(point)  # Zenoh carried it twice
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.1)
    assert s.of(Received) == []  # both still on their way
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.2)
    first, second = s.of(Received)
    assert (first.fate, first.delay_ms, second.fate) == ("delivered", 200.0, "duplicate")


def test_a_message_of_a_step_whose_place_is_unknown_waits_for_it(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    s.play_step(1)
    early = s.shares(2)[1][0]
    s.put(early, at=s.mission_at(0.05))  # step 2's point during step 1
    s.mav.step(1)
    ident = msg_id(early)
    assert not any(tuple(r.id or ()) == ident for r in s.of(Received))  # not judged yet
    assert s.mav.receiving.early[2]
    s.play_step(2, senders=[2, 3, 4])
    s.mav.step(2)
    [received] = [r for r in s.of(Received) if tuple(r.id or ()) == ident]
    assert received.fate == "delivered"
    assert ident in {tuple(p) for p in s.of(Decision)[1].points}


def test_the_pull_client_asks_for_a_missing_share_and_takes_the_reply(world, tmp_path):
    s = Swarm(world, tmp_path, recovery=recovery("pull"))
    s.start()
    shares = s.play_step(1, senders=[2, 3, 4])  # agent 1's share is lost
    schedule = s.params.schedule(world)

    def answer_when_asked() -> None:
        for question in s.net.questions:
            request = msgspec.json.decode(question.payload, type=Request)
            if request.origin == 1 and request.kind == "share" and request.attempt == 0:
                for msg in shares[1]:
                    s.net.answer(question, 1, encode(msg), encode_envelope(s.mav.outbox.envelope(msg)))
    s.net.at(s.mission_at(schedule.share_start(1) + 0.3), answer_when_asked)
    s.mav.step(1)
    asked = [p for p in s.of(Pull) if p.role == "asked" and p.origin == 1]
    assert asked and asked[0].responder == 1 and asked[0].kind == "share"
    pulled = [r for r in s.of(Received) if r.recovered is not None]
    assert {r.recovered.strategy for r in pulled} == {"pull"} and {r.fate for r in pulled} == {"delivered"}
    assert len(pulled) == len(shares[1]) and s.of(Decision)[0].share_end == "complete"


def test_the_pull_server_serves_what_it_holds_and_then_what_arrives(world, tmp_path):
    s = Swarm(world, tmp_path, recovery=recovery("pull"))
    s.start()
    s.mav.places[1] = s.mav.position
    shares = s.shares(1)
    first, *rest = shares[1]
    s.put(first)
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    request = Request(run=RUN, step=1, requester=2, origin=1, kind="share", attempt=1, have=[], pos=first.pos)
    query = s.net.query(keys.held(RUN, None, "share", 1, 1), encode(request))
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    assert [decode(data) for _, data, _ in query.replies] == [first]
    for msg in rest:
        s.put(msg)
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    assert [decode(data).seq for _, data, _ in query.replies] == [m.seq for m in shares[1]]
    served = [p for p in s.of(Pull) if p.role == "served"]
    assert [tuple(r) for p in served for r in p.replies] == [(1, m.seq) for m in shares[1]]
    # a query that is no request of this run is malformed, and ended
    bad = s.net.query(keys.held(RUN, 0, "share", 1, 1), b"garbage")
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    assert bad.dropped and s.of(Pull)[-1].role == "malformed"


def test_a_mav_that_comes_to_a_round_after_it_ended_skips_the_step(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    s.play_step(1)
    s.clock.advance(s.params.schedule(world).share_end(1) + 1.0)  # frozen through the share round
    s.mav.step(1)
    assert s.of(Decision) == []
    [skipped] = [e for e in s.of(Lifecycle) if e.event == "skipped"]
    assert skipped.step == 1 and "share round was over" in skipped.detail
    assert s.mav.inbox.step == 2  # on to the next step, from where it is


def test_a_restarted_mav_rejoins_at_the_swarms_step_and_skips_what_it_missed(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.mav = s.make(incarnation=1)
    s.net.join(1, 2, 3, 4, step=2)  # the others are at step 2
    joined_ns = s.clock.time_ns() - int(1.5e9)  # the mission started 1.5 s ago
    s.mav.start(joined_ns)
    assert s.mav.first_step == 2 and "at step 2" in s.of(Lifecycle)[-1].detail
    s.mav.step(1)
    assert s.of(Lifecycle)[-1].event == "skipped" and "the swarm was past it" in s.of(Lifecycle)[-1].detail
    # its messages are of its new incarnation
    s.play_step(2)
    s.mav.step(2)
    assert {decode(data).incarnation for _, _, data, _ in s.net.published} == {1}


@pytest.mark.parametrize("strategy", ["stuff", "mimic", "replay", "wrong-vote"])
def test_a_liar_sends_what_its_strategy_says(world, tmp_path, strategy):
    s = Swarm(world, tmp_path, faults=Faults(nemesis=[Action("liar", [0], strategy=strategy)]))
    s.start()
    played = {}
    for step in (1, 2):
        played[step] = s.play_step(step)
        s.mav.step(step)
    sent = [(key, decode(data)) for _, key, data, _ in s.net.published]
    votes = [m for _, m in sent if isinstance(m, Vote)]
    if strategy == "stuff":
        assert len(votes) == 2 * STUFF and sum(isinstance(m, RefPoint) for _, m in sent) == 2 * STUFF
    elif strategy == "mimic":
        forged = [(key, m) for key, m in sent if m.incarnation == FORGED]
        assert {m.sender for _, m in forged} == {1}  # its victim
        assert {keys.sender_of(key) for key, _ in forged} == {0, 1}  # on its own key and the victim's
    elif strategy == "replay":
        # at step 2 it re-sends, on their own keys, the others' messages it was delivered at step 1
        others = {msg_id(m) for u in range(1, N) for m in played[1][u]}
        replayed = {msg_id(m) for key, m in sent if m.sender != 0 and keys.sender_of(key) == m.sender}
        assert others <= replayed
    else:  # its honest decision on record, a vote for the fake circle's waypoint on the bus
        first = s.of(Decision)[0]
        assert first.estimate is not None and votes[0].estimate is not None
        assert (votes[0].estimate.lat, votes[0].estimate.lon) != (first.estimate.lat, first.estimate.lon)


def test_the_mav_finishes_when_every_live_member_is_done_and_records_what_was_still_on_its_way(world, tmp_path):
    s = Swarm(world, tmp_path, faults=Faults(Link(latency_ms=5000.0)))
    s.start()
    for step in (1, 2):
        s.play_step(step)
        s.mav.step(step)
    s.net.finish(1, 2, 3, 4)
    s.mav.finish()
    assert s.of(Lifecycle)[-1].event == "finished"
    late = [r for r in s.of(Received) if r.fate == "late"]
    assert late and {r.reason for r in late} == {"mission over"}
    assert 0 in s.net.finished


def test_a_stop_on_the_bus_interrupts_the_flight(world, tmp_path):
    from geomav.errors import Interrupted

    s = Swarm(world, tmp_path)
    s.start()
    s.net.stop(0, at=s.mission_at(0.05))
    with pytest.raises(Interrupted):
        s.mav.step(1)


def test_the_recording_reads_back_as_a_history(world, tmp_path):
    # a Mav's own file is a part without run metadata: the swarm merges it; its records decode
    s = Swarm(world, tmp_path)
    s.start()
    s.play_step(1)
    s.mav.step(1)
    s.recorder.close()
    records = [decode_record(r) for r in read(s.path).records]
    assert {type(r).__name__ for r in records} >= {"Lifecycle", "Sent", "Received", "Decision", "Round", "LocationFix"}
    with pytest.raises(RecordingError, match="not a geomav recording"):
        load(s.path)


@pytest.mark.parametrize(("a", "b", "meet"), [
    ("geomav/r/held/*/share/1/2", "geomav/r/held/3/**", True),
    ("geomav/r/held/3/share/1/2", "geomav/r/held/3/**", True),
    ("geomav/r/held/4/share/1/2", "geomav/r/held/3/**", False),
    ("geomav/r/**", "geomav/r/vote/1/2", True),
    ("geomav/r/vote/1", "geomav/r/vote/1/2", False),
])
def test_key_expressions_meet_as_zenohs_do(a, b, meet):
    assert intersects(a, b) is meet and intersects(b, a) is meet


def test_an_abstain_counts_as_a_whole_share(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    shares = s.play_step(1, senders=[1, 2, 3])
    s.seqs[4] += 1
    s.put(Abstain(run=RUN, step=1, sender=4, seq=s.seqs[4], pos=shares[3][0].pos, reason="no reply", voter=False),
          at=s.mission_at(s.params.schedule(world).share_start(1) + 0.1))
    s.mav.step(1)
    [decision] = s.of(Decision)
    assert decision.share_end == "complete" and [tuple(a) for a in decision.abstains] == [(4, s.seqs[4])]
