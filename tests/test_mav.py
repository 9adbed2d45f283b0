"""A real Mav driven through the in-memory bus in logical time (geomav.testing, see scripted.Swarm):
its steps, rounds, votes, skips, rejoins, liars, telemetry and end, in milliseconds, with no Zenoh
and no process."""

from __future__ import annotations

import pytest
from scripted import RUN, N, Swarm, small_world

from geomav.analysis.history import load
from geomav.bus import keys
from geomav.bus.io.recording import RecordingError, read
from geomav.bus.io.recording import decode as decode_record
from geomav.bus.links import Faults, Link
from geomav.bus.messages import (
    Abstain,
    RefPoint,
    Vote,
    decode,
    kind_of,
    msg_id,
)
from geomav.bus.nemesis import Action
from geomav.bus.records import Decision, Lifecycle, Received
from geomav.core.liars import FORGED, STUFF
from geomav.worldgen import World
from geomav.worldgen.frame import to_geo, to_local

pytestmark = pytest.mark.fast


@pytest.fixture
def world() -> World:
    return small_world()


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
    sent = [(key, decode(data)) for agent, key, data, _ in s.published()]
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
    assert s.mav.away.first_step == 2 and "at step 2" in s.of(Lifecycle)[-1].detail
    s.mav.step(1)
    assert s.of(Lifecycle)[-1].event == "skipped" and "the swarm was past it" in s.of(Lifecycle)[-1].detail
    # its messages are of its new incarnation
    s.play_step(2)
    s.mav.step(2)
    assert {decode(data).incarnation for _, _, data, _ in s.published()} == {1}


@pytest.mark.parametrize("strategy", ["stuff", "mimic", "replay", "wrong-vote"])
def test_a_liar_sends_what_its_strategy_says(world, tmp_path, strategy):
    s = Swarm(world, tmp_path, faults=Faults(nemesis=[Action("liar", [0], strategy=strategy)]))
    s.start()
    played = {}
    for step in (1, 2):
        played[step] = s.play_step(step)
        s.mav.step(step)
    sent = [(key, decode(data)) for _, key, data, _ in s.published()]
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


def test_a_mavs_own_file_holds_its_records_and_is_a_recording_only_once_merged(world, tmp_path):
    # a Mav's own file is a part without run metadata: the spawner merges it into the run's recording
    s = Swarm(world, tmp_path)
    s.start()
    s.play_step(1)
    s.mav.step(1)
    s.recorder.close()
    records = [decode_record(r) for r in read(s.path).records]
    assert {type(r).__name__ for r in records} >= {"Lifecycle", "Sent", "Received", "Decision", "Round", "LocationFix"}
    with pytest.raises(RecordingError, match="not a geomav recording"):
        load(s.path)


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


def test_a_member_that_leaves_is_not_waited_for(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    s.play_step(1, senders=[1, 2, 3])  # agent 4 never shares: its process died as the step began
    s.net.leave(4, at=s.mission_at(0.05))
    s.mav.step(1)
    [decision] = s.of(Decision)
    assert (decision.share_end, decision.vote_end, decision.members) == ("complete", "complete", N - 1)
    assert decision.alive == [0, 1, 2, 3]


def test_what_a_mav_tells_a_live_view_goes_out_beside_its_records(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.mav = s.make(0, telling=True)
    s.start()
    s.play_step(1)
    s.mav.step(1)
    s.mav.journal.told_so_far()
    kinds = [kind for agent, kind, _ in s.net.told if agent == 0]
    assert {"lifecycle", "fix", "round", "vote", "decision", "fates"} <= set(kinds)
    assert kinds.count("decision") == 1 and kinds.count("round") == 2
    [telemetry] = [r for r in s.records() if type(r).__name__ == "Telemetry"]
    assert (telemetry.samples, telemetry.bytes) == (len(kinds), sum(len(p) for a, _, p in s.net.told if a == 0))
