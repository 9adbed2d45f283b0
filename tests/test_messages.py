import msgspec
import pytest

from geomav.bus import keys
from geomav.bus.messages import (
    SCHEMA_VERSION,
    Abstain,
    Estimate,
    MalformedMessage,
    Points,
    RefPoint,
    Vote,
    carried,
    decode,
    encode,
    kind_of,
)
from geomav.bus.records import SCHEMA_NAMES, schema_of
from geomav.core.inbox import DELIVERED, DUPLICATE, IGNORED, LATE, Inbox
from geomav.errors import InputError

pytestmark = pytest.mark.fast


def point(run="r", step=1, sender=0, seq=1, index=0, count=1):
    return RefPoint(run=run, step=step, sender=sender, seq=seq, lat=43.6, lon=1.44, indicator=2, index=index,
                    count=count)


def vote(run="r", step=1, sender=0, seq=9):
    return Vote(run=run, step=step, sender=sender, seq=seq, estimate=Estimate(43.6, 1.4, 43.5, 1.3, 80.0, 7))


@pytest.mark.parametrize("message", [
    point(), Abstain(run="r", step=2, sender=1, seq=4, reason="no reply"), vote(),
    Vote(run="r", step=1, sender=0, seq=2, estimate=None),
    Points.of([point(seq=1, index=0, count=2), point(seq=2, index=1, count=2)], seq=3),
])
def test_messages_round_trip_with_kind_and_version(message):
    data = encode(message)
    assert decode(data) == message
    raw = msgspec.json.decode(data)
    assert raw["kind"] == kind_of(message) and raw["version"] == SCHEMA_VERSION


@pytest.mark.parametrize("data", [b"", b"garbage", b'{"kind": "vote"}', b'{"kind": "teleport", "run": "r"}', b"[1,2]"])
def test_garbage_is_malformed(data):
    with pytest.raises(MalformedMessage):
        decode(data)


def test_a_batch_stands_for_its_points_and_holds_at_least_one():
    points = [point(seq=1, index=0, count=2), point(seq=2, index=1, count=2)]
    batch = Points.of(points, seq=3)
    assert carried(batch) == points and carried(points[0]) == [points[0]]
    assert len(encode(batch)) < sum(len(encode(p)) for p in points)  # the header once
    with pytest.raises(MalformedMessage, match="no points"):
        decode(encode(msgspec.structs.replace(batch, points=[])))
    inbox = Inbox("r", 3, 2, cap=None)  # its points count one by one; a copy of it is a duplicate
    assert inbox.offer(batch) == (DELIVERED, "") and inbox.has_shared(0) and len(inbox.points()) == 2
    assert inbox.offer(msgspec.structs.replace(batch, copy=1))[0] == DUPLICATE


def test_other_schema_versions_are_named():
    data = msgspec.json.encode({**msgspec.to_builtins(point()), "version": 99})
    with pytest.raises(MalformedMessage, match="version 99"):
        decode(data)


def test_keys():
    assert keys.message("run1", "vote", 3, 7) == "geomav/run1/vote/3/7"
    assert keys.alive_of(keys.alive("run1", 12, 3, "a1b2")) == (12, 3)
    for bad in ("", "a/b", "x*", " pad"):
        with pytest.raises(InputError):
            keys.check_run_id(bad)


def test_schemas_are_generated_from_the_structs():
    assert SCHEMA_NAMES[next(t for t in SCHEMA_NAMES if t.__name__ == "LocationFix")] == "foxglove.LocationFix"
    for record_type in SCHEMA_NAMES:
        schema = msgspec.json.decode(schema_of(record_type))
        generated = msgspec.json.schema(record_type)
        defs = generated["$defs"]
        assert schema["properties"] == defs[record_type.__name__]["properties"]
        assert all(schema["$defs"][k] == v for k, v in defs.items() if k != record_type.__name__)


def test_inbox_ignores_other_runs_finished_steps_and_duplicates():
    inbox = Inbox("r", n=3, steps=3)
    assert inbox.offer(point(run="other")) == (IGNORED, "another run (other)")
    assert inbox.offer(point(sender=5))[0] == IGNORED
    assert inbox.offer(point(step=9))[0] == IGNORED
    assert inbox.offer(point()) == (DELIVERED, "")
    assert inbox.offer(point()) == (DUPLICATE, "")
    assert inbox.offer(point(step=2, sender=1, seq=5)) == (DELIVERED, "")  # early: kept for step 2
    assert inbox.has_shared(0) and not inbox.has_shared(1)
    assert [p.sender for p in inbox.points()] == [0]
    assert inbox.offer(point(sender=2, seq=3)) == (LATE, "share round of step 1 is over")
    assert inbox.offer(vote()) == (DELIVERED, "")
    inbox.next_step()
    assert inbox.offer(vote(sender=1, seq=10)) == (LATE, "step 1 is finished")
    assert inbox.has_shared(1) and [p.sender for p in inbox.points()] == [1]


def test_inbox_rounds_complete_when_every_member_is_heard():
    inbox = Inbox("r", n=3, steps=2)
    inbox.offer(point(sender=0, seq=1, index=0, count=2))
    inbox.offer(Abstain(run="r", step=1, sender=1, seq=1, reason="no reply"))
    assert not inbox.share_complete(frozenset({0, 1}))  # sender 0 promised two points
    inbox.offer(point(sender=0, seq=2, index=1, count=2))
    assert inbox.share_complete(frozenset({0, 1})) and not inbox.share_complete(frozenset({0, 1, 2}))
    inbox.points()
    inbox.offer(vote(sender=0, seq=3))
    assert inbox.votes_complete(frozenset({0})) and not inbox.votes_complete(frozenset({0, 1}))
