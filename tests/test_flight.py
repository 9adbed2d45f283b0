"""The mission as the paper flies it: MAVs that fly, search where they are, come back, and vote as the
algorithms say; on the engine and on real process swarms."""

import math
import shutil
from collections import defaultdict

import msgspec
import pytest
from conftest import swarm

import geomav as api
from geomav.bus.links import Faults, Link
from geomav.bus.messages import RefPoint, Vote
from geomav.core.algorithms import Algorithm, decide
from geomav.core.recognition import LOOKALIKES, NOTHING, TRUE_AREA, lookalike_circle, sense
from geomav.core.subsets import adapted
from geomav.sim.engine import fly
from geomav.worldgen import default_indicators, generate
from geomav.worldgen.frame import to_geo, to_local

needs_pgrep = pytest.mark.skipif(shutil.which("pgrep") is None, reason="needs pgrep to find the agent processes")


@pytest.mark.fast
def test_a_mav_once_off_course_comes_back_and_counts_as_reached():
    for seed in range(200):
        world = generate(seed, 10, 6, default_indicators(3, 0.3))
        mission = fly(world, Algorithm(2), seed, Faults(Link(loss=0.4)))
        last = len(world.steps)
        back = [u for u in range(10) if world.is_waypoint(last, mission.final[u])
                and any(not world.is_waypoint(s.step, s.adopted[u]) for s in mission.steps[:-1])]
        if back:
            break
    else:
        pytest.fail("no MAV came back in 200 lossy missions")
    u = back[0]
    wrong = next(s.step for s in mission.steps if not world.is_waypoint(s.step, s.adopted[u]))
    # the step after its wrong (or no) waypoint it searched elsewhere than its place...
    assert math.dist(mission.steps[wrong].places[u], world.steps[wrong].places[u].position) > world.tolerance
    # ...and once it adopted the swarm's waypoint again it was back at its place on the true circle
    again = next(s.step for s in mission.steps[wrong:] if world.is_waypoint(s.step, s.adopted[u]))
    if again < last:
        assert mission.steps[again].places[u] == world.steps[again].places[u].position
    assert mission.reached == sum(world.is_waypoint(last, p) for p in mission.final) and mission.reached >= 1


@pytest.mark.fast
def test_an_off_course_mav_senses_the_look_alikes_of_the_area_it_is_in():
    world = msgspec.structs.replace(generate(3, 6, 3, default_indicators(3, p=1.0, q=1.0)), lookalikes=1.0)
    true_area = world.search_area(2)
    wrong = (true_area[0] + 2000.0, true_area[1] - 1500.0)
    circle = lookalike_circle(world, 2, wrong)
    sensed = sense(world, 5, 2, range(6), [wrong] * 6, [0, 1, 2])
    for survey, replies in sensed:
        assert survey.kind == LOOKALIKES
        assert abs(math.dist(survey.place, circle.centre) - circle.radius) < 1e-6
        assert math.dist(survey.place, wrong) < 2 * 200.0  # in the area's cell
        assert len(replies) == 3 and all(math.dist(r.point, survey.place) < 8 * world.sigma for r in replies)
    # the look-alikes agree with each other: their points make one circle, the look-alike circle
    found = decide([r.point for _, replies in sensed for r in replies], world.steps[1].v, world.sigma)
    assert found.support == 18 and math.dist(found.circle.centre, circle.centre) < 5
    # the same wrong spot always holds the same look-alikes (another run's seed: other GPS noise only)
    assert [s.place for s, _ in sense(world, 99, 2, range(6), [wrong] * 6, [0])] == [s.place for s, _ in sensed]
    # an indicator that does not err rejects a look-alike; an area without look-alikes holds nothing
    honest = msgspec.structs.replace(world, indicators=default_indicators(3, p=0.0, q=1.0))
    assert all(not replies for _, replies in sense(honest, 5, 2, range(6), [wrong] * 6, [0, 1, 2]))
    empty = msgspec.structs.replace(world, lookalikes=0.0)
    assert all(s.kind == NOTHING and s.place == wrong and not r
               for s, r in sense(empty, 5, 2, range(6), [wrong] * 6, [0]))
    # in the true area, a MAV finds its own place
    assert [s.kind for s, _ in sense(world, 5, 2, range(6), [true_area] * 6, [0])] == [TRUE_AREA] * 6


def _track(history, agent):
    return [to_local(history.world.origin, (f.latitude, f.longitude)) for _, f in history.fixes[agent]]


@needs_pgrep
@pytest.mark.swarm
def test_flights_follow_d_and_the_places_and_are_the_same_in_two_runs(tmp_path):
    args = ("--n", "4", "--k", "3", "--m", "3", "--p", "0", "--q", "1", "--seed", "5")
    _, first = swarm(tmp_path, "fly-a", *args)
    _, second = swarm(tmp_path, "fly-b", *args)
    world, clues = first.world, first.world.clues()
    adopted = {(d.agent, d.step): to_local(world.origin, d.adopted) for _, d in first.decisions}
    for u in range(4):
        expected, start = [world.waypoints[0]], world.waypoints[0]
        for i in (1, 2):
            if i > 1:
                start = adopted[(u, i - 1)]
                expected.append(start)  # back to the waypoint it adopted
            d = clues.d[i]
            expected += [(start[0] + clues.reach[i] * d[0], start[1] + clues.reach[i] * d[1]),  # along d_i
                         world.steps[i - 1].places[u].position]  # its own place: it searched the true area
        expected.append(adopted[(u, 2)])  # home
        got = _track(first, u)
        assert len(got) == len(expected) and all(math.dist(a, b) < 1e-3 for a, b in zip(got, expected, strict=True))
        assert math.dist(got[1], world.search_area(1)) < 1e-6 and world.is_waypoint(2, got[-1])
        again = _track(second, u)
        assert len(again) == len(got) and all(math.dist(a, b) < 1e-6 for a, b in zip(got, again, strict=True))
    # every message carries its sender's place at its step
    for _, s in first.sent:
        place = world.steps[s.message.step - 1].places[s.message.sender].position
        assert math.dist(to_local(world.origin, s.message.pos), place) < 1e-3


@needs_pgrep
@pytest.mark.swarm
def test_range_loss_drops_messages_between_on_course_mavs(tmp_path):
    faults = tmp_path / "range.toml"
    faults.write_text("[range]\nreliable_m = 40.0\nrange_m = 260.0\nexponent = 1.0\n")
    _, history = swarm(tmp_path, "range", "--n", "6", "--k", "3", "--m", "3", "--p", "0", "--q", "1", "--seed", "2",
                       "--faults", faults, "--deadline", "0.5")
    world = history.world
    area = {(d.agent, d.step): d.area for _, d in history.decisions}
    cut = [r for _, r in history.received if r.fate == "dropped" and r.reason == "distance"]
    between_on_course = [r for r in cut if area[(r.agent, r.message.step)] == area[(r.message.sender, r.message.step)]
                         == "true area"]
    assert between_on_course
    for r in between_on_course:
        step = world.steps[r.message.step - 1]
        apart = math.dist(step.places[r.message.sender].position, step.places[r.agent].position)
        assert apart > 40.0  # within reliable_m nothing is lost


def _vote_senders(history) -> dict[int, set[int]]:
    out = defaultdict(set)
    for _, s in history.sent:
        if isinstance(s.message, Vote):
            out[s.message.step].add(s.message.sender)
    return out


@needs_pgrep
@pytest.mark.parametrize("algorithm, extra", [("4", ("--q", "0.6", "--threshold", "1")), ("3", ("--members", "0,2,3"))])
@pytest.mark.swarm
def test_under_the_paper_policy_only_the_algorithms_voters_vote(tmp_path, algorithm, extra):
    result, history = swarm(tmp_path, f"paper{algorithm}", "--n", "5", "--k", "3", "--m", "3", "--p", "0.2",
                            "--seed", "7", "--algorithm", algorithm, *extra)
    sharing = defaultdict(set)
    for _, s in history.sent:
        if isinstance(s.message, RefPoint):
            sharing[s.message.step].add(s.message.sender)
    expected = {i: sharing[i] if algorithm == "4" else {0, 2, 3} for i in (1, 2)}
    assert _vote_senders(history) == expected and any(len(v) < 5 for v in expected.values())
    for _, d in history.decisions:
        assert d.voter == (d.agent in expected[d.step])
        assert d.vote_end == "complete"  # everyone knew whose vote to wait for
        assert {sender for sender, _ in d.votes} == expected[d.step]
    assert api.audit(history).ok and result["steps"][0]["voters"] == len(expected[1])


@needs_pgrep
@pytest.mark.swarm
def test_without_a_vote_round_each_mav_keeps_its_own_decision(tmp_path):
    result, history = swarm(tmp_path, "novote", "--n", "5", "--k", "3", "--m", "3", "--p", "0.3", "--seed", "4",
                            "--vote", "none")
    assert not _vote_senders(history)
    for _, d in history.decisions:
        assert d.vote_end == "none" and d.source == "own" and not d.voter and not d.votes
        assert (d.adopted is None) == (d.estimate is None)
        if d.estimate is not None:
            assert math.dist(d.adopted, (d.estimate.lat, d.estimate.lon)) < 1e-12
    assert api.audit(history).ok and all(s["voters"] == 0 for s in result["steps"])


@pytest.mark.fast
def test_a_quorum_withholds_thin_decisions_and_says_so():
    world = generate(6, 9, 4, default_indicators(3, 0.3))
    loose = fly(world, Algorithm(2), 6, Faults(Link(loss=0.3)))
    strict = fly(world, Algorithm(2, quorum=0.75), 6, Faults(Link(loss=0.3)))
    decided = [sum(d is not None for d in s.decisions) for s in (loose, strict) for s in s.steps]
    half = len(decided) // 2
    assert sum(decided[half:]) < sum(decided[:half])  # fewer own decisions pass a 75 % quorum
    with pytest.raises(api.InputError, match="quorum"):
        fly(world, Algorithm(2, quorum=1.0), 6)


def _point(sender: int, indicator: int, at, origin) -> RefPoint:
    lat, lon = to_geo(origin, at)
    return RefPoint(run="r", step=1, sender=sender, seq=indicator + 1, lat=lat, lon=lon, indicator=indicator, index=0,
                    count=1)


@pytest.mark.fast
def test_algorithm_3_updates_n_prime_and_i_prime_from_what_it_observed():
    world = generate(1, 6, 3, default_indicators(3))
    clues, circle = world.clues(), world.steps[0].circle
    on = [circle.along((math.cos(a), math.sin(a))) for a in (0.1, 1.2, 2.3, 3.4, 4.5, 5.6)]
    off = (circle.centre[0] + 3 * circle.radius, circle.centre[1])
    # MAVs 0-3 replied from indicators 0 and 1 on the adopted circle; MAV 4's points missed it; indicator 2
    # replied to one MAV of five; MAV 5 shared nothing
    points = [_point(u, i, on[u], clues.origin) for u in range(4) for i in (0, 1)]
    points += [_point(4, 0, off, clues.origin), _point(4, 1, off, clues.origin), _point(0, 2, on[0], clues.origin)]
    alg = Algorithm(3, adapt=0.5)
    nxt = adapted(alg, alg, points, circle, clues, 6, 3)
    assert nxt.members == (0, 1, 2, 3, 5) and nxt.indicators == (0, 1)
    # at the waypoint after, the excluded sat out and gave no evidence: they are back
    after = adapted(nxt, alg, [p for p in points if p.sender != 4 and p.indicator != 2], circle, clues, 6, 3)
    assert after.members is None and after.indicators is None
    # nothing adopted, no evidence: the sets stay; without adapt, nothing changes
    assert adapted(nxt, alg, points, None, clues, 6, 3) == nxt
    assert adapted(Algorithm(3), Algorithm(3), points, circle, clues, 6, 3) == Algorithm(3)
    # the run's own N' and I' bound the update
    start = Algorithm(3, adapt=0.5, members=(0, 1, 2, 4), indicators=(0, 2))
    bounded = adapted(start, start, points, circle, clues, 6, 3)
    assert bounded.members == (0, 1, 2) and bounded.indicators == (0,)


@pytest.mark.fast
def test_reply_probabilities_follow_each_waypoints_conditions():
    world = generate(4, 10, 5, default_indicators(3, p=0.0, q=1.0), conditions="wind,night,calm")
    assert [s.condition for s in world.steps] == ["wind", "night", "calm", "wind"]
    assert world.reply_probabilities(1) == [1.0, 1.0, pytest.approx(0.1)]  # sound, indicator 2, in wind
    assert world.reply_probabilities(2) == [1.0, pytest.approx(0.2), 1.0] and world.steps[2].q is None
    replies = [r for seed in range(200) for _, r in sense(world, seed, 1, range(10), [world.search_area(1)] * 10, [2])]
    assert 0.07 < sum(map(len, replies)) / len(replies) < 0.13
    assert generate(4, 10, 5, default_indicators(3), conditions="changing") == \
        generate(4, 10, 5, default_indicators(3), conditions="changing")
    with pytest.raises(api.InputError, match="unknown conditions"):
        generate(4, 10, 5, default_indicators(3), conditions="monsoon")
