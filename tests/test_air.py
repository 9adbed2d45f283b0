"""The shared channel's rounds (geomav.core.air): every receiver, from the frames it hears in
whatever order, decides what the whole round on the medium decides; and no sooner than it knows
every frame that could change a fate."""

from __future__ import annotations

import math
import random

import msgspec
import numpy as np
import pytest

from geomav.bus.channel.settings import Channel
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.medium import Listener, Transmission
from geomav.bus.messages import RefPoint, Vote
from geomav.core.air import Rounds, frame, handed_s
from geomav.core.rounds import Schedule

pytestmark = pytest.mark.fast

SCHEDULE = Schedule(deadline_s=1.0, flights_s=(20.0, 20.0), home_s=10.0)
OFFSETS = [0.0, 0.25]  # repeat:2 at a deadline of 1 s


def _points(n: int, k: int, rng: random.Random) -> tuple[list[RefPoint], list[tuple[float, float]]]:
    places = [(rng.uniform(-60, 60), rng.uniform(-60, 60)) for _ in range(n)]
    points = [RefPoint(run="r", step=1, sender=s, seq=i + 1, pos=(0.0, 0.0), lat=0.0, lon=0.0, indicator=0, index=i,
                       count=k) for s in range(n) for i in range(k)]
    return points, places


def test_a_frame_goes_at_its_rounds_scheduled_start_its_copys_offset_and_its_jitter():
    medium = WifiMedium(Channel(send_jitter_ms=10.0), 3)
    vote = Vote(run="r", step=2, sender=4, seq=9, pos=(0.0, 0.0), copy=1, estimate=None)
    t = frame(medium, SCHEDULE, OFFSETS, vote, 120, (1.0, 2.0))
    assert handed_s(SCHEDULE, OFFSETS, vote) == SCHEDULE.vote_start(2) + 0.25
    assert 0 <= t.at - handed_s(SCHEDULE, OFFSETS, vote) <= 0.010
    assert t.at - handed_s(SCHEDULE, OFFSETS, vote) == pytest.approx(medium.launch_s(4, 2, t.ident), abs=1e-12)
    assert (t.sender, t.size, t.pos, t.chain) == (4, 120, (1.0, 2.0), (9, 1, 0))


@pytest.mark.parametrize("seed", range(4))
def test_every_receiver_decides_what_the_whole_round_decides(seed):
    rng = random.Random(seed)
    n, k = 12, 3
    medium = WifiMedium(Channel(fading="nakagami", send_jitter_ms=4.0), seed)
    points, places = _points(n, k, rng)
    copies = [msgspec.structs.replace(p, copy=c) for p in points for c in range(len(OFFSETS))]
    sent = [frame(medium, SCHEDULE, OFFSETS, m, 180, places[m.sender]) for m in copies]
    whole = medium.air(sent, [Listener(v, places[v]) for v in range(n)])
    everyone = frozenset(range(n))
    for v in range(n):
        rounds = Rounds[int](medium, SCHEDULE, OFFSETS, v)
        rounds.opened((1, "share"), frozenset(range(n)), SCHEDULE.share_end(1))
        for p in (p for p in points if p.sender == v):
            rounds.heard(p, 180, places[v], None)  # its own, every copy at once
        heard = [i for i, m in enumerate(copies) if m.sender != v]
        rng.shuffle(heard)
        heard.sort(key=lambda i: copies[i].copy)  # a sender's copies come in the order it sends them
        decided: dict[int, object] = {}
        for i in heard:
            rounds.heard(copies[i], 180, places[copies[i].sender], i)
            decided.update(rounds.decide(SCHEDULE.share_start(1), everyone, lambda step, v=v: Listener(v, places[v])))
        assert sorted(decided) == sorted(heard)  # all of them, once every sender's frames were heard
        expected = whole.passages([handed_s(SCHEDULE, OFFSETS, m) for m in copies], v)
        for i, passage in decided.items():
            assert passage.dropped == expected[i].dropped
            assert passage.delays_ms == pytest.approx(expected[i].delays_ms, abs=1e-6)
        assert rounds.too_late == 0


def test_a_fate_depends_only_on_the_frames_queued_before_it_ended():
    """What lets a receiver decide early: cut the frames at any instant, and every frame that ended
    by then (or was dropped a horizon before) has the fate it has among all of them."""
    rng = random.Random(1)
    medium = WifiMedium(Channel(fading="nakagami", exponent=2.0), 8)
    pos = [(rng.uniform(-50, 50), rng.uniform(-50, 50)) for _ in range(20)]
    sent = [Transmission(s, 1, (k, c), 10.0 + off + rng.uniform(0, 0.01), pos[s], 300)
            for s in range(20) for k in range(4) for c, off in enumerate((0.0, 0.2))]
    to = [Listener(0, pos[0])]
    whole = medium.air(sent, to)
    checked = 0
    for cut in (10.002, 10.005, 10.01, 10.03, 10.2, 10.204):
        part = [i for i, t in enumerate(sent) if t.at <= cut]
        air = medium.air([sent[i] for i in part], to)
        for j, i in enumerate(part):
            end = air.end_s[j]
            if (not np.isnan(end) and end <= cut) or sent[i].at + medium.horizon_s <= cut:
                checked += 1
                assert air.cause[j, 0] == whole.cause[i, 0]
                assert (math.isnan(air.delivered_s[j, 0]) and math.isnan(whole.delivered_s[i, 0])) or \
                    air.delivered_s[j, 0] == pytest.approx(whole.delivered_s[i, 0], abs=1e-9)
    assert checked > 100


def test_a_receiver_knows_a_sender_up_to_the_last_copy_it_heard_whole():
    medium = WifiMedium(Channel(), 1)
    rounds = Rounds[int](medium, SCHEDULE, OFFSETS, 0)
    start, share, alive = SCHEDULE.share_start(1), (1, "share"), frozenset({0, 1, 2})
    rounds.opened(share, frozenset({0, 1, 2}), until_s=8.0)
    one = [RefPoint(run="r", step=1, sender=1, seq=i + 1, pos=(0.0, 0.0), lat=0.0, lon=0.0, indicator=0, index=i,
                    count=2) for i in range(2)]
    two = msgspec.structs.replace(one[0], sender=2, count=1)
    assert rounds.reach(share, 5.0, alive) == -math.inf  # nothing heard
    rounds.heard(one[0], 100, (0.0, 0.0), 0)
    rounds.heard(two, 100, (5.0, 0.0), 1)
    assert rounds.reach(share, 5.0, alive) == -math.inf  # 1 announced two points: one is still to come
    assert rounds.reach(share, 5.0, frozenset({0, 2})) == start  # unless 1 is gone: 2's first copy is whole
    rounds.heard(one[1], 100, (0.0, 0.0), 2)
    assert rounds.reach(share, 5.0, alive) == start  # the first copies are all heard, not the second
    assert rounds.reach(share, 8.0, alive) == math.inf  # at its deadline it decides with what it knows
    for m in (*one, two):
        rounds.heard(msgspec.structs.replace(m, copy=1), 100, (0.0, 0.0), 3)
    assert rounds.reach(share, 5.0, alive) == math.inf
    assert rounds.reach((1, "vote"), 5.0, alive) == -math.inf  # a round it has not entered
    assert rounds.wake_s() == 8.0 and len(rounds.decide(5.0, alive, lambda step: Listener(0, (0.0, 0.0)))) == 6
    assert rounds.wake_s() == math.inf
