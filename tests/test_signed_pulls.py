"""Pulls under --secure: a query is its requester's, a reply its holder's and its origin's, each
proven by a signature; and an origin's two incarnations of one step are held, asked and served
apart. A real Mav on the in-memory bus (see scripted)."""

from __future__ import annotations

import msgspec
import pytest
from scripted import RUN, Swarm, small_world

from geomav.bus import keys
from geomav.bus.messages import Envelope, Request, decode, encode, encode_envelope, msg_id, served, signed
from geomav.bus.records import Pull, Received
from geomav.core.recovery import recovery

pytestmark = pytest.mark.fast


@pytest.fixture
def s(tmp_path):
    swarm = Swarm(small_world(), tmp_path, recovery=recovery("pull"), secure=True)
    swarm.start()
    swarm.mav.where.arrive(1, swarm.mav.where.position)
    return swarm


def _held(s: Swarm, origin: int = 1) -> list:
    """Origin's share of step 1, delivered to the Mav as origin signed it."""
    shares = s.shares(1)[origin]
    for msg in shares:
        envelope = Envelope(s.signers[origin].sign(signed(msg)))
        s.net.put(keys.message(RUN, "refpoint" if msg.__class__.__name__ == "RefPoint" else "abstain", 1, origin),
                  encode(msg), encode_envelope(envelope), sender=origin)
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    return shares


def _ask(s: Swarm, request: Request, signer: int | None):
    data = encode(request)
    envelope = None if signer is None else encode_envelope(Envelope(s.signers[signer].sign(data)))
    query = s.net.query(keys.held(RUN, None, request.kind, 1, request.origin), data, attachment=envelope)
    s.mav.wait(lambda: False, s.clock.monotonic() + 0.01)
    return query


def test_a_query_is_served_only_if_its_requester_signed_it(s):
    shares = _held(s)
    request = Request(run=RUN, step=1, requester=2, origin=1, kind="share", attempt=1, pos=shares[0].pos)
    for signer, why in ((None, "unsigned"), (3, "bad signature")):  # none, or another member's
        query = _ask(s, request, signer)
        assert query.replies == [] and query.dropped
        assert [(p.role, p.requester, p.reason) for p in s.of(Pull)][-1] == ("refused", 2, why)
    query = _ask(s, request, 2)
    assert [decode(data) for _, data, _ in query.replies] == shares
    for key, data, attachment in query.replies:  # each reply signed by its origin, and by its holder
        envelope = msgspec.json.decode(attachment, type=Envelope)
        assert s.verifier.check(1, signed(decode(data)), envelope.signature) is None
        assert s.verifier.check(0, served(key, data, envelope.at), envelope.holder) is None  # its time too


def test_a_reply_is_taken_only_if_its_origin_and_its_holder_signed_it(s):
    s.play_step(1, senders=[2, 3, 4], votes=False)  # unsigned: refused; the Mav then pulls for every share
    genuine = s.shares(1)[1][0]
    forged = msgspec.structs.replace(genuine, lat=genuine.lat + 0.001)
    cases = [  # (message, origin's signature over, holder's signer): only the last is whole
        (forged, s.signers[3].sign(signed(forged)), 3),  # a holder forges the origin's point
        (genuine, s.signers[1].sign(signed(genuine)), None),  # no holder's signature
        (genuine, s.signers[1].sign(signed(genuine)), 2),  # holder 2's signature on holder 3's reply
        (genuine, s.signers[1].sign(signed(genuine)), 3),
    ]

    def answer() -> None:  # holder 3 answers the first query to every holder for origin 1's share
        for question in s.net.questions:
            request = msgspec.json.decode(question.payload, type=Request)
            if request.origin == 1 and request.attempt > 0:
                key = question.key.replace("/held/*/", "/held/3/", 1)
                for msg, origin_signature, holder in cases:
                    data = encode(msg)
                    sign = None if holder is None else s.signers[holder].sign(served(key, data, None))
                    s.net.answer(question, 3, data, encode_envelope(Envelope(origin_signature, holder=sign)))
                return
        s.net.at(s.clock.monotonic() + 0.05, answer)
    s.net.at(s.mission_at(s.params.schedule(s.world).share_start(1)), answer)
    s.mav.step(1)
    replies = [r for r in s.of(Received) if "/held/3/" in r.key]
    assert [(r.fate, r.reason) for r in replies] == [
        ("refused", "bad signature"), ("refused", "holder 3: unsigned"), ("refused", "holder 3: bad signature"),
        ("delivered", "")]


def test_an_origins_two_incarnations_of_a_step_are_asked_and_served_apart(s):
    first = _held(s)  # from origin 1's first incarnation
    assert set(s.mav.pulls.holding[(1, "share", 1)]) == {msg_id(m) for m in first}

    def pull(have: list) -> list:
        request = Request(run=RUN, step=1, requester=2, origin=1, kind="share", attempt=1, have=have,
                          pos=first[0].pos)
        return [decode(data) for _, data, _ in _ask(s, request, 2).replies]
    # the requester holds what the restarted origin sent under the same seqs: the first's still come
    assert pull([(1, m.seq, 1) for m in first]) == first
    assert pull([msg_id(m) for m in first]) == []
    served_ids = [tuple(r) for p in s.of(Pull) if p.role == "served" for r in p.replies]
    assert served_ids == [msg_id(m) for m in first]


def test_a_message_moved_in_time_is_refused_under_secure(s):
    from geomav.bus.bus import Arrival
    from geomav.bus.messages import timed
    from geomav.core.receive import Incoming, Rejected, Rules, admit

    rules = Rules(RUN, 0, 100, 1, s.verifier)
    [point] = s.shares(1)[1][:1]
    key, data = keys.message(RUN, "refpoint", 1, 1), encode(point)

    def arriving(at: float | None, time_signed_at: float | None) -> Incoming | Rejected:
        stamp = None if time_signed_at is None else s.signers[1].sign(timed(point, time_signed_at))
        envelope = Envelope(s.signers[1].sign(signed(point)), at=at, timed=stamp)
        return admit(Arrival(key, data, encode_envelope(envelope), 0), rules)

    assert isinstance(arriving(12.5, 12.5), Incoming)  # its sender's, and when it says
    moved, unsigned = arriving(14.0, 12.5), arriving(12.5, None)  # a liar's replay stamped anew; no time signed
    assert isinstance(moved, Rejected) and (moved.fate, moved.reason) == ("refused", "its time: bad signature")
    assert isinstance(unsigned, Rejected) and unsigned.reason == "its time: unsigned"
