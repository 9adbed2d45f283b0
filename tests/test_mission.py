"""The mission file and the run parameters: checked once, before anything starts; read back from
recordings of every version."""

import json

import msgspec
import pytest
from conftest import RECORDINGS, cli

import geomav as api
from geomav.bus.channel.settings import channel_of
from geomav.errors import InputError
from geomav.mission import AgentSetup, Mission, RunParams, load_mission, save_mission

pytestmark = pytest.mark.fast


@pytest.fixture
def mission(tmp_path):
    world = api.generate(1, 3, 2, api.default_indicators(4))
    setups = [AgentSetup([f"tcp/127.0.0.1:{7000 + u}"], [], str(tmp_path / f"mav{u}.mcap")) for u in range(3)]
    return Mission(world, RunParams("m", 1, api.algorithm(4)), setups).check()


def test_a_mission_file_reads_back_as_it_was_written(tmp_path, mission):
    save_mission(mission, tmp_path / "mission.json")
    assert load_mission(tmp_path / "mission.json") == mission
    assert mission.params.algorithm.threshold == 2  # floor(m / 2) for the world's 4 indicators
    assert api.Algorithm(4).check(3, 5).threshold == 2 and api.Algorithm(4, threshold=0).check(3, 5).threshold == 0


@pytest.mark.parametrize("change, message", [
    ({"run": "a*b"}, "run id"), ({"deadline": 0.0}, "deadline must be a positive"),
    ({"algorithm": api.Algorithm(3, members=(0, 7))}, "MAV subset"),
    ({"faults": api.Faults(api.Link(loss=2.0))}, "loss must lie in [0, 1]"),
])
def test_run_parameters_are_checked_against_the_world(mission, change, message):
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("]", r"\]")):
        msgspec.structs.replace(mission.params, **change).check(mission.world)


@pytest.mark.parametrize("edit, message", [
    (lambda m: {**m, "version": 9}, "mission version 9"),
    (lambda m: {**m, "agents": m["agents"][:2]}, "sets up 2 agents for a world of 3 MAVs"),
    (lambda m: {**m, "params": {**m["params"], "loss": 0.1}}, "malformed mission"),
    (lambda m: "not a mission", "malformed mission"),
])
def test_a_bad_mission_file_is_an_input_error_of_the_agent(tmp_path, capsys, mission, edit, message):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(edit(msgspec.to_builtins(mission))))
    code, _, err = cli(capsys, "agent", "--mission", bad, "--id", "0")
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("ids", ["3", "0,3", "1,1", ","])
def test_an_agent_id_outside_the_swarm_is_an_input_error(tmp_path, capsys, mission, ids):
    save_mission(mission, tmp_path / "mission.json")
    code, _, err = cli(capsys, "agent", "--mission", tmp_path / "mission.json", "--id", ids)
    assert code == 2 and "--id takes distinct ids in 0..2" in err


_UAV = channel_of({"preset": "uav"})  # golden v14 and v15's channel


@pytest.mark.parametrize("name, expected", [
    # the commands in recordings/README.md that made them
    ("golden-v1.mcap", RunParams("golden", 5, api.Algorithm(2, 0, 1, vote="all"), api.Faults(api.Link(loss=0.2)), 0.5)),
    ("golden-v2.mcap", RunParams("golden-v2", 5, api.Algorithm(3, 0, 1, vote="all"), api.Faults(api.Link(loss=0.2)),
                                 0.5)),
    ("golden-v3.mcap", RunParams("golden-v3", 5, api.Algorithm(3, 0, 1, vote="all"), api.Faults(api.Link(loss=0.2)),
                                 0.5)),
    ("golden-v4.mcap", RunParams("golden-v4", 5, api.Algorithm(4, 0, 1, quorum=0.5), api.Faults(api.Link(loss=0.2)),
                                 0.5)),
    ("golden-v5.mcap", RunParams("golden-v5", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(loss=0.3)), 0.5,
                                 recovery=api.recovery("pull"))),
    ("golden-v6.mcap", RunParams("golden-v6", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(loss=0.2), nemesis=[
        api.Action("liar", [1], strategy="mimic"), api.Action("kill", [3], step=5),
        api.Action("crash-restart", [2], step=2)]), 0.5, recovery=api.recovery("pull"), survive=2, secure=True)),
    ("golden-v7.mcap", RunParams("golden-v7", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(loss=0.2), nemesis=[
        api.Action("crash-restart", [2], step=2)]), 0.5, recovery=api.recovery("repeat:2"), survive=2)),
    ("golden-v8.mcap", RunParams("golden-v8", 5, api.Algorithm(3, 0, 1), api.Faults(api.Link(loss=0.2)), 0.5,
                                 recovery=api.recovery("repeat:2"), survive=2, batch=True)),
    ("golden-v9.mcap", RunParams("golden-v9", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(loss=0.2)), 0.5,
                                 survive=2)),
    ("golden-v10.mcap", RunParams("golden-v10", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(
        loss=0.2, latency_ms=400.0, jitter_ms=200.0, distribution="uniform")), 0.5, survive=2, dilation=2.0)),
    ("golden-v11.mcap", RunParams("golden-v11", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(
        loss=0.2, latency_ms=100.0), nemesis=[api.Action("kill", [3], step=10)]), 0.5, survive=2)),
    ("golden-v12.mcap", RunParams("golden-v12", 5, api.Algorithm(4, 0, 1, chernoff=0.1), api.Faults(api.Link(loss=0.2)),
                                  0.5, survive=2)),
    ("golden-v13.mcap", RunParams("golden-v13", 5, api.Algorithm(2, 0, 1), api.Faults(api.Link(loss=0.2), nemesis=[
        api.Action("kill-router", [0], step=3)]), 0.5, time_scale=100.0, routers=2)),
    ("golden-v14.mcap", RunParams("golden-v14", 5, api.Algorithm(3, 0, 1), api.Faults(), 1.0,
                                  recovery=api.Recovery("repeat", 2), routers=2,
                                  channel=msgspec.structs.replace(_UAV, sensing="energy"))),  # as before v15
    ("golden-v15.mcap", RunParams("golden-v15", 5, api.Algorithm(2, 0, 1), api.Faults(), 1.0, routers=2,
                                  channel=msgspec.structs.replace(_UAV, access="ac_vo", send_jitter_ms=5.0))),
])
def test_the_run_parameters_of_every_records_version_read_as_run_params(name, expected):
    history = api.load(RECORDINGS / name)
    recovered = name == "golden-v11.mcap"  # its spawner was killed midway
    # before records version 13 every agent was a router, in the circulant: no routers of the swarm's own
    assert history.params == (expected if expected.routers else msgspec.structs.replace(expected, routers=0))
    assert history.outcome == ("recovered from its parts: the spawner stopped before it merged them" if recovered
                               else "completed")
