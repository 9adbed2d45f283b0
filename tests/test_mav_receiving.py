"""A real Mav's receive path and pulls, driven through the in-memory bus in logical time (see
scripted.Swarm): what it admits, delays, holds back for a place, asks for and serves."""

from __future__ import annotations

import msgspec
import pytest
from scripted import RUN, Swarm, small_world

from geomav.bus import keys
from geomav.bus.bus import Arrival
from geomav.bus.links import Faults, Link
from geomav.bus.messages import (
    Request,
    decode,
    encode,
    encode_envelope,
    kind_of,
    msg_id,
)
from geomav.bus.records import Decision, Pull, Received
from geomav.core.recovery import recovery
from geomav.testing.memory import intersects
from geomav.worldgen import World

pytestmark = pytest.mark.fast


@pytest.fixture
def world() -> World:
    return small_world()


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
        # a key that names no sender: before the split it was taken, and the payload's sender with it
        Arrival(keys.message(RUN, kind_of(point), 1, 1).rsplit("/", 1)[0] + "/None", encode(point), None, 0),
    ]
    for arrival in arrivals:
        s.mav.receiving.arrive(arrival)
    got = [(r.fate, r.reason) for r in s.of(Received)]
    assert got[0][0] == "malformed" and s.of(Received)[0].raw.startswith("\ufffdnot json")
    assert got[1] == ("ignored", "another run (other)")
    assert got[2] == ("refused", "sender 1 in the payload, 2 in the key")
    assert got[3][0] == "malformed" and "no such transmission" in got[3][1]
    assert got[4] == ("refused", "sender 0 is this MAV")
    assert got[5] == ("malformed", "key does not match payload")
    assert s.mav.inbox.points() == [] and not s.mav.receiving.pending


def test_a_delayed_message_is_delivered_after_its_latency_and_a_second_copy_is_a_duplicate(world, tmp_path):
    s = Swarm(world, tmp_path, faults=Faults(Link(latency_ms=200.0)))
    s.start()
    s.mav.where.arrive(1, s.mav.where.position)  # it knows where it is at step 1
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
                    envelope = s.mav.outbox.envelope(msg, s.mav.time.stamp())
                    s.net.answer(question, 1, encode(msg), encode_envelope(envelope))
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
    s.mav.where.arrive(1, s.mav.where.position)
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


@pytest.mark.parametrize(("a", "b", "meet"), [
    ("geomav/r/held/*/share/1/2", "geomav/r/held/3/**", True),
    ("geomav/r/held/3/share/1/2", "geomav/r/held/3/**", True),
    ("geomav/r/held/4/share/1/2", "geomav/r/held/3/**", False),
    ("geomav/r/**", "geomav/r/vote/1/2", True),
    ("geomav/r/vote/1", "geomav/r/vote/1/2", False),
])
def test_key_expressions_meet_as_zenohs_do(a, b, meet):
    assert intersects(a, b) is meet and intersects(b, a) is meet


def test_a_late_message_says_whether_the_host_or_the_model_made_it_late(world, tmp_path):
    s = Swarm(world, tmp_path)
    s.start()
    schedule = s.params.schedule(world)
    start, end = schedule.share_start(1), schedule.share_end(1)
    shares = s.shares(1)
    for u in (1, 2):  # on time
        for msg in shares[u]:
            s.put(msg, at=s.mission_at(start + 0.1), sent=start + 0.1)
    for msg in shares[3]:  # sent on time in the model, held back by the host past the deadline
        s.put(msg, at=s.mission_at(end + 0.2), sent=start + 0.1)
    for msg in shares[4]:  # sent after the deadline in the model too
        s.put(msg, at=s.mission_at(end + 0.2), sent=end + 0.1)
    s.mav.step(1)
    by_sender = {r.id[0]: r for r in s.of(Received)}
    on_time, held, sent_late = by_sender[1], by_sender[3], by_sender[4]
    assert on_time.fate == "delivered" and on_time.model_late is False and on_time.lag_ms == pytest.approx(0, abs=1)
    assert held.fate == "late" and held.model_late is False and held.lag_ms == pytest.approx(1100, abs=1)
    assert sent_late.fate == "late" and sent_late.model_late is True and sent_late.lag_ms == pytest.approx(100, abs=1)


def test_a_round_does_not_take_what_the_model_has_arrive_after_its_deadline(world, tmp_path):
    s = Swarm(world, tmp_path, faults=Faults(Link(latency_ms=300.0)))
    s.start()
    schedule = s.params.schedule(world)
    s.play_step(1, senders=[1, 2, 3])
    for msg in s.shares(1)[4]:  # due 0.1 s after the share round's deadline
        went = schedule.share_end(1) - 0.2
        s.put(msg, at=s.mission_at(went), sent=went)
    s.net.at(s.mission_at(schedule.share_end(1) - 0.05), lambda: s.clock.advance(0.3))  # the host stalls past both
    s.mav.step(1)
    late = [r for r in s.of(Received) if r.id[0] == 4]
    assert late and {(r.fate, r.model_late) for r in late} == {("late", True)}
