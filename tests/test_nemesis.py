"""The nemesis: killed, frozen, restarted, lying and spoofing MAVs over real processes, the defences,
and the history checker that judges what came of them."""

import json
import threading
import time
from collections import Counter

import msgspec
import pytest
import zenoh
from conftest import cli, geomav, swarm, wait_for

import geomav as api
from geomav.analysis.check import check
from geomav.analysis.history import load
from geomav.bus import keys
from geomav.bus.io import recording
from geomav.bus.io.topology import circulant_links, reach, survivable
from geomav.bus.links import Faults
from geomav.bus.messages import RefPoint, encode
from geomav.bus.nemesis import Action, NemesisError, count, parse, plan
from geomav.bus.records import TOPIC_DECISION
from geomav.core.inbox import DELIVERED, REFUSED, Inbox
from geomav.core.liars import FORGED, STUFF, fake_circle
from geomav.mission import load_mission
from geomav.sim.engine import fly


# -- the schedule ---------------------------------------------------------------------------------
@pytest.mark.fast
def test_flags_parse_to_actions_and_bad_ones_say_why():
    assert parse("kill", "2,3@4") == Action("kill", [2, 3], step=4)
    assert parse("kill", "minority@2.5s") == Action("kill", "minority", at_s=2.5)
    assert parse("pause", "1@3:6") == Action("pause", [1], step=3, duration_s=6.0)
    assert parse("liar", "30%:stuff") == Action("liar", "30%", strategy="stuff")
    for kind, text in (("kill", "2"), ("kill", "x@3"), ("pause", "1@3"), ("liar", "1:lies"), ("kill", "1@three")):
        with pytest.raises(NemesisError):
            parse(kind, text).check(9, 5)
    with pytest.raises(NemesisError, match="steps 1..5"):
        Action("kill", [1], step=9).check(9, 5)


@pytest.mark.fast
def test_a_router_kill_names_routers_of_a_hub():
    assert parse("kill-router", "1@3") == Action("kill-router", [1], step=3)
    Action("kill-router", [1], step=3).check(9, 5, routers=2)
    for action, routers, why in ((Action("kill-router", [2], step=3), 2, "routers 0..1"),
                                 (Action("kill-router", "one", step=3), 2, "by their index"),
                                 (Action("kill-router", [0], step=3), 0, "no routers of its own"),
                                 (Action("kill-router", [0]), 2, "a step or a time")):
        with pytest.raises(NemesisError, match=why):
            action.check(9, 5, routers)
    world = api.generate(1, 9, 5, api.default_indicators(3))
    with pytest.raises(NemesisError, match="routers 0..1"):
        api.RunParams("r", 1, api.algorithm(2), Faults(nemesis=[Action("kill-router", [3], step=2)])).check(world)


@pytest.mark.fast
def test_selectors_strike_as_many_agents_as_they_say_the_same_for_a_seed():
    assert [count(s, 9) for s in ("one", "minority", "majority", "all", "30%")] == [1, 4, 5, 9, 3]
    actions = [Action("kill", "minority", step=2), Action("liar", "one", strategy="random")]
    first, again = plan(actions, 9, 7), plan(actions, 9, 7)
    assert first == again and len(first) == 5 and len({s.agent for s in first[:4]}) == 4
    drawn = {tuple(s.agent for s in plan(actions, 9, seed)) for seed in range(20)}
    assert len(drawn) > 10  # the seed chooses which agents, not their ids' order


@pytest.mark.fast
def test_the_topology_survives_any_minority_of_deaths():
    for n in (3, 4, 9, 10, 30):
        survive = survivable(n)
        edges = {(u, j) for u in range(n) for j in circulant_links(u, n, survive)}
        assert all(j < u for u, j in edges)  # each link opened by the later agent
        # every set of `survive` dead agents of a circulant leaves the rest connected: check the worst
        # cases cheaply, as connectivity 2r >= survive + 1 promises, by removing consecutive runs and spreads
        for dead in ({*range(s, s + survive)} for s in range(n)):
            dead = {d % n for d in dead}
            alive = [u for u in range(n) if u not in dead]
            seen, frontier = {alive[0]}, [alive[0]]
            while frontier:
                u = frontier.pop()
                for a, b in edges:
                    for x, y in ((a, b), (b, a)):
                        if x == u and y not in dead and y not in seen:
                            seen.add(y)
                            frontier.append(y)
            assert seen == set(alive), (n, dead)
        assert 2 * reach(n, survive) >= survive + 1 or reach(n, survive) == n // 2


# -- caps and liars, pure ---------------------------------------------------------------------------
def _point(sender, seq, index, count=1, step=1):
    return RefPoint(run="r", step=step, sender=sender, seq=seq, lat=43.6, lon=1.44, indicator=-1, index=index,
                    count=count)


@pytest.mark.fast
def test_caps_take_a_stuffers_points_as_one_and_say_why_the_rest_are_refused():
    inbox = Inbox("r", 5, 3, cap=1)
    fates = [inbox.offer(_point(2, i + 1, i, count=STUFF)) for i in range(STUFF)]
    assert fates[0] == (DELIVERED, "") and all(f == REFUSED and "at most 1 point" in why for f, why in fates[1:])
    assert inbox.has_shared(2) and len(inbox.points()) == 1
    assert inbox.announced()[2] == (1, True)  # what the quorum expects of it: one point
    uncapped = Inbox("r", 5, 3)
    assert all(uncapped.offer(_point(2, i + 1, i, count=STUFF))[0] == DELIVERED for i in range(STUFF))
    assert len(uncapped.points()) == STUFF


@pytest.mark.fast
def test_a_restarted_senders_fresh_numbers_are_not_duplicates():
    inbox = Inbox("r", 5, 3, cap=1)
    assert inbox.offer(_point(1, 1, 0))[0] == DELIVERED
    again = msgspec.structs.replace(_point(1, 1, 0, step=2), incarnation=1)
    inbox.next_step()
    assert inbox.offer(again)[0] == DELIVERED


@pytest.mark.fast
def test_colluding_liars_share_one_circle_that_crosses_the_true_one():
    world = api.generate(3, 10, 5, api.default_indicators(3, 0.1))
    for step in (1, 2):
        fake, true = fake_circle(world, 3, step), world.steps[step - 1].circle
        assert fake == fake_circle(world, 3, step) and fake != true
        assert abs(fake.radius - true.radius) < 1e-9
        assert 0 < ((fake.centre[0] - true.centre[0]) ** 2
                    + (fake.centre[1] - true.centre[1]) ** 2) ** 0.5 < 2 * true.radius


@pytest.mark.fast
def test_on_the_engine_the_caps_stop_two_stuffing_liars_that_win_without_them():
    world = api.generate(3, 10, 6, api.default_indicators(3, 0.05))
    stuffers = Faults(nemesis=[Action("liar", [0, 1], strategy="stuff")])
    assert fly(world, api.algorithm(3), 3, stuffers).success
    assert not fly(world, api.algorithm(3, caps=False), 3, stuffers).success


@pytest.mark.fast
def test_the_engine_loses_the_mission_to_a_colluding_majority_not_to_one_liar():
    world = api.generate(3, 10, 6, api.default_indicators(3, 0.05))
    honest = fly(world, api.algorithm(3), 3)
    one = fly(world, api.algorithm(3), 3, Faults(nemesis=[Action("liar", [0], strategy="fake-circle")]))
    most = fly(world, api.algorithm(3), 3, Faults(nemesis=[Action("liar", "majority", strategy="fake-circle")]))
    assert honest.success and one.success and not most.success
    with pytest.raises(api.InputError, match="no processes"):
        fly(world, api.algorithm(2), 3, Faults(nemesis=[Action("kill", [1], step=2)]))


# -- real processes ---------------------------------------------------------------------------------
@pytest.mark.swarm
def test_killing_two_of_nine_mid_mission_goes_as_scheduled(tmp_path, capsys):
    result, history = swarm(tmp_path, "kill", "--n", "9", "--k", "16", "--deadline", "1", "--kill", "2,3@3")
    assert result["killed"] == [2, 3] and result["failed"] == [] and result["survivors"] == 7
    assert result["success"] and result["failure"] is None
    survivors = {d.agent for _, d in history.decisions if d.step == 15}
    assert survivors == {0, 1, 4, 5, 6, 7, 8}  # the others, on both sides of the dead, went on together
    assert all(set(d.alive) == survivors for _, d in history.decisions if d.step >= 5)
    report = check(history)
    assert report.ok, report.findings
    assert report.invariants["nemesis"].checked >= 2 and report.invariants["fates"].checked > 0
    code, out, _ = cli(capsys, "check", history.path, "--json")
    assert code == 0 and json.loads(out)["ok"]


@pytest.mark.swarm
def test_a_router_killed_mid_mission_leaves_its_clients_to_the_other_and_the_run_checks_out(tmp_path):
    # slower flights (--time-scale 100): the steps after the kill outlast what the check excuses around it
    result, history = swarm(tmp_path, "killrouter", "--n", "8", "--k", "8", "--deadline", "1", "--time-scale",
                            "100", "--kill-router", "0@3")
    assert result["success"] and result["failure"] is None and result["agents_finished"] == 8
    assert all(step["correct"] == 8 for step in result["steps"])  # the swarm went on, every MAV in it
    [(killed_at, struck)] = [(t, n) for t, n in history.nemesis if n.action == "kill-router"]
    assert struck.agent == 0 and struck.carried_out
    downs = {r.router: r for _, r in history.routers if r.event == "down"}
    assert downs[0].scheduled and downs[0].code == -9 and not downs[1].scheduled and downs[1].code == 0
    after = {(d.agent, d.step) for t, d in history.decisions if t > killed_at}
    assert {agent for agent, _ in after} == set(range(8))  # the dead router's clients too decided after it
    report = check(history)
    assert report.ok, report.findings
    assert report.invariants["fates"].checked > 100 and report.invariants["nemesis"].checked == 1


def _steps_of(history, agent):
    """The steps an agent decided, and those it skipped."""
    skipped = {e.step for _, e in history.lifecycle if e.agent == agent and e.event == "skipped"}
    return {d.step for _, d in history.decisions if d.agent == agent}, skipped


@pytest.mark.swarm
def test_an_agent_frozen_for_two_deadlines_reconnects_and_the_others_do_not_wait_for_it(tmp_path):
    result, history = swarm(tmp_path, "pause", "--n", "7", "--k", "10", "--p", "0.05", "--deadline", "2",
                            "--pause", "4@3:4")  # longer than the lease (3 s): its links are gone
    assert result["paused"] == [4] and result["failure"] is None and result["success"]
    assert [n.action for _, n in history.nemesis] == ["pause", "resume"]
    assert [e.event for _, e in history.lifecycle if e.agent == 4 and e.event == "reconnected"] == ["reconnected"]
    decided, skipped = _steps_of(history, 4)
    assert not decided & skipped and decided | skipped == set(range(1, 10)) and 9 in decided
    assert check(history).invariants["termination"].violated == 0  # nobody waited past a deadline


@pytest.mark.swarm
def test_an_agent_frozen_past_its_step_skips_what_the_swarm_did_without_it(tmp_path):
    result, history = swarm(tmp_path, "frozen", "--n", "7", "--k", "30", "--p", "0.05", "--deadline", "1",
                            "--pause", "4@3:7")
    assert result["paused"] == [4] and result["failure"] is None and result["success"]
    paused_at, woke_at = (t for t, _ in history.nemesis)
    # the others went on without it once its lease ran out
    while_frozen = [d for t, d in history.decisions if paused_at < t < woke_at and d.agent != 4]
    assert any(d.step >= 3 and 4 not in d.alive for d in while_frozen)
    # on waking it skips the steps the swarm is past, by the rule, and takes part again
    decided, skipped = _steps_of(history, 4)
    assert skipped and min(skipped) >= 3 and {1, 2, 29} <= decided
    assert not decided & skipped and decided | skipped == set(range(1, 30))
    assert all("the swarm was past it" in e.detail or "round was over" in e.detail
               for _, e in history.lifecycle if e.event == "skipped")
    assert check(history).invariants["termination"].violated == 0


@pytest.mark.swarm
def test_a_crashed_agent_restarts_in_its_next_incarnation(tmp_path):
    result, history = swarm(tmp_path, "restart", "--n", "5", "--k", "30", "--p", "0.1", "--deadline", "1",
                            "--crash-restart", "2@3")
    assert result["restarted"] == [2] and result["failure"] is None
    incarnations = {s.message.incarnation for _, s in history.sent if s.agent == 2}
    assert incarnations == {0, 1}
    fresh = [s.message for _, s in history.sent if s.agent == 2 and s.message.incarnation == 1]
    assert min(m.seq for m in fresh) == 1  # numbered afresh, and taken: not duplicates of incarnation 0's
    fates: dict = {}
    for _, r in history.received:
        if r.message and r.message.sender == 2 and r.message.incarnation == 1:
            fates.setdefault((r.agent, r.message.seq), []).append(r.fate)
    assert fates and any("delivered" in f for f in fates.values())
    # never taken for a duplicate of incarnation 0's message of the same seq: a duplicate only
    # follows its own delivery (Zenoh may carry a sample twice while routes settle)
    assert all(f[0] != "duplicate" for f in fates.values())
    assert {d.step for _, d in history.decisions if d.agent == 2} >= {1, 2, 29}
    report = check(history)
    assert report.ok, report.findings
    assert api.audit(history).ok


@pytest.mark.swarm
def test_a_stuffing_liars_hundred_points_count_as_one(tmp_path):
    _, history = swarm(tmp_path, "stuff", "--n", "5", "--k", "3", "--deadline", "1", "--liar", "1:stuff")
    stuffed = [s.message for _, s in history.sent if s.agent == 1 and isinstance(s.message, RefPoint)]
    assert len(stuffed) == 2 * STUFF  # two steps
    for _, d in history.decisions:
        if d.agent != 1:
            assert sum(1 for ref in d.points if ref[0] == 1) <= 1
            assert sum(1 for ref in d.votes if ref[0] == 1) <= 1
    taken = Counter((r.agent, r.message.step) for _, r in history.received
                    if r.fate == "delivered" and isinstance(r.message, RefPoint) and r.message.sender == 1)
    assert set(taken.values()) == {1}  # one point from it, at each receiver and step
    others = [r for _, r in history.received
              if r.fate != "delivered" and r.message is not None and r.message.sender == 1]
    assert all(r.fate in ("refused", "late") for r in others)  # over the caps, or after the round they stuffed
    assert api.audit(history).ok and check(history).ok


@pytest.mark.parametrize("secure", [False, True])
@pytest.mark.swarm
def test_a_mimic_is_refused_where_key_payload_or_signature_give_it_away(tmp_path, secure):
    _, history = swarm(tmp_path, f"mimic-{secure}", "--n", "4", "--k", "3", "--deadline", "1", "--liar", "0:mimic",
                       *(["--secure"] if secure else []))
    forged = [r for _, r in history.received if r.message is not None and r.message.incarnation == FORGED]
    assert forged
    on_own_key = [r for r in forged if keys.sender_of(r.key) == 0]
    assert on_own_key and all(r.fate == "refused" and "in the payload, 0 in the key" in r.reason for r in on_own_key)
    on_victims = [r for r in forged if keys.sender_of(r.key) == 1]
    assert all(r.fate == "refused" and r.reason == "sender 1 is this MAV" for r in on_victims if r.agent == 1)
    others = [r for r in on_victims if r.agent != 1]
    if secure:  # signed with the mimic's own key, not the victim's
        assert others and all(r.fate == "refused" and r.reason == "bad signature" for r in others)
    else:  # the one forgery nothing but signatures can tell: taken, unless the victim's own or the round's end
        # came first
        assert others and all(r.fate in ("delivered", "late") or r.reason.startswith("a second") for r in others)
    assert check(history).ok


@pytest.mark.swarm
def test_an_outside_session_without_credentials_publishes_nothing_into_a_secure_swarm(tmp_path):
    out = tmp_path / "secure.mcap"
    done: dict = {}

    def fly_it() -> None:
        done["result"] = geomav("swarm", "--n", "3", "--k", "40", "--deadline", "0.5", "--secure", "--run", "secure",
                                "--out", out, "--json", timeout=180)

    flight = threading.Thread(target=fly_it)
    flight.start()
    mission_file = tmp_path / ".secure.parts" / "mission.json"
    wait_for(lambda: mission_file.exists() and (tmp_path / ".secure.parts" / "mav0.mcap").exists(), 60, "the swarm")
    mission = load_mission(mission_file)
    forged = encode(RefPoint(run="secure", step=3, sender=0, seq=99, lat=0.0, lon=0.0, indicator=0, index=0, count=1))
    config = zenoh.Config.from_json5(json.dumps({
        "mode": "client", "connect": {"endpoints": mission.agents[0].listen, "timeout_ms": 2000},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}))
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        session = None  # refused outright: authentication failed
    if session is not None:
        try:
            for _ in range(20):
                session.put(keys.message("secure", "refpoint", 3, 0), forged)
                time.sleep(0.05)
        finally:
            session.close()
    flight.join(200)
    result = done["result"]
    assert result.returncode == 0, result.stderr
    history = load(out)
    assert not [r for _, r in history.received if r.message is not None and r.message.seq == 99]
    assert json.loads(result.stdout)["refused"] == 0


@pytest.mark.swarm
def test_the_chaos_run_at_30_percent_loss_with_a_kill_a_pause_and_a_liar_checks_out(tmp_path):
    result, history = swarm(tmp_path, "chaos", "--n", "9", "--k", "6", "--deadline", "1", "--loss", "0.3",
                            "--latency", "20ms", "--jitter", "10ms", "--duplicate", "0.05", "--reorder", "0.05",
                            "--recovery", "pull", "--kill", "6@3", "--pause", "3@2:2", "--liar", "8:fake-circle")
    assert result["failure"] is None and result["killed"] == [6] and result["paused"] == [3]
    assert result["liars"] == {"8": "fake-circle"}
    report = check(history)
    assert report.ok, report.findings[:5]
    assert api.audit(history).ok


# -- the checker ------------------------------------------------------------------------------------
def _rewrite(source, target, keep):
    """source's records, those keep(topic, record) returns (None: dropped), written to target."""
    contents = recording.read(source)
    rec = recording.Recorder(target, chunked=True)
    try:
        for name, data in contents.metadata.items():
            rec.metadata(name, data)
        for name, data in contents.attachments.items():
            rec.attach(name, data, 0)
        for raw in contents.records:
            record = keep(raw.topic, recording.decode(raw))
            if record is not None:
                rec.write(raw.topic, record, raw.log_time)
    finally:
        rec.close()


@pytest.fixture(scope="module")
def lossy(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lossy")
    _, history = swarm(tmp, "lossy", "--n", "4", "--k", "4", "--deadline", "0.5", "--loss", "0.2")
    assert check(history).ok
    return history


@pytest.mark.swarm
def test_check_finds_a_fate_removed(lossy, tmp_path):
    gone = next(r for _, r in lossy.received if r.fate == "dropped")
    on_record = msgspec.structs.replace(gone, message=None)  # records version 7 name the message by id
    _rewrite(lossy.path, tmp_path / "t.mcap", lambda topic, r: None if r == on_record else r)
    report = check(load(tmp_path / "t.mcap"))
    assert not report.ok and [f.invariant for f in report.findings] == ["fates"]


@pytest.mark.swarm
def test_check_finds_a_decision_that_used_an_undelivered_message(lossy, tmp_path):
    victim = next(r for _, r in lossy.received if r.fate == "dropped" and isinstance(r.message, RefPoint))
    ref = [victim.message.sender, victim.message.seq]

    def use(topic, r):
        if topic == TOPIC_DECISION and r.agent == victim.agent and r.step == victim.message.step:
            return msgspec.structs.replace(r, points=[*r.points, ref])
        return r

    _rewrite(lossy.path, tmp_path / "t.mcap", use)
    report = check(load(tmp_path / "t.mcap"))
    assert any(f.invariant == "used" and "never delivered" in f.what for f in report.findings)


@pytest.mark.swarm
def test_check_finds_an_adopted_waypoint_nobody_proposed(lossy, tmp_path):
    def move(topic, r):
        if topic == TOPIC_DECISION and r.agent == 0 and r.step == 2 and r.adopted is not None:
            return msgspec.structs.replace(r, adopted=(r.adopted[0] + 0.001, r.adopted[1]))
        return r

    _rewrite(lossy.path, tmp_path / "t.mcap", move)
    assert [f.invariant for f in check(load(tmp_path / "t.mcap")).findings] == ["validity"]


@pytest.mark.fast
def test_check_of_a_recording_that_is_not_one_is_an_input_error(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    code, _, err = cli(capsys, "check", bad)
    assert code == 2 and err.startswith("geomav: error:")
