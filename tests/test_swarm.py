"""End to end: real agent processes over real Zenoh, recorded to real MCAP."""

import json
import os
import shutil
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from conftest import agents_of, as_from_a_terminal, cli, command, decided, faithfully, geomav, wait_for

import geomav as api
from geomav.analysis.history import load
from geomav.bus.io import recording
from geomav.bus.io.topology import free_ports, release_ports
from geomav.bus.records import RECORDS_VERSION
from geomav.mission import AgentSetup, Mission, RunParams, save_mission
from geomav.worldgen.frame import to_geo

pytestmark = pytest.mark.skipif(shutil.which("pgrep") is None, reason="needs pgrep to find the agent processes")


def swarm(tmp_path: Path, *args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "run.mcap"
    return geomav("swarm", "--out", out, "--json", *args, timeout=timeout), out


def faithful(tmp_path: Path, *args: str) -> tuple[subprocess.CompletedProcess, Path]:
    """A swarm whose decisions the host did not change (see conftest.faithfully)."""
    out = tmp_path / "run.mcap"
    return faithfully(lambda more: geomav("swarm", "--out", out, "--json", *args, *more)), out


def spawn(tmp_path: Path, *args: str, **popen) -> subprocess.Popen:
    return subprocess.Popen(command("swarm", "--out", tmp_path / "run.mcap", *args),
                            text=True, **popen)


@pytest.mark.parametrize("algorithm", [1, 2, 3, 4])
@pytest.mark.swarm
def test_error_free_swarm_is_correct_and_recorded(tmp_path, algorithm):
    result, out = faithful(tmp_path, "--n", "5", "--k", "3", "--m", "3", "--p", "0", "--q", "1",
                           "--algorithm", str(algorithm), "--seed", "11", "--run", f"e2e{algorithm}")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["kind"] == "run" and summary["version"] == 1 and summary["failure"] is None
    assert summary["algorithm"] == algorithm and summary["n"] == 5 and summary["recording"] == str(out)
    assert summary["success"] and summary["reached"] == 5
    for step in summary["steps"]:
        assert step["correct"] == 5 and step["agreement"] == 1.0
    history = api.load(out)
    assert history.warning is None
    # every sent message once per sender, numbered 1.. without gaps
    ids = Counter((s.message.sender, s.message.seq) for _, s in history.sent)
    assert set(ids.values()) == {1}
    for sender in range(5):
        seqs = sorted(seq for (u, seq) in ids if u == sender)
        assert seqs == list(range(1, len(seqs) + 1))
    # every other agent received each of them exactly once, and used it
    got = Counter((r.agent, r.message.sender, r.message.seq) for _, r in history.received if r.fate == "delivered")
    assert set(got.values()) == {1} and len(got) == 4 * len(ids)
    # every agent's decision for every step, each round ended because everyone was heard
    decisions = {(d.agent, d.step): d for _, d in history.decisions}
    assert set(decisions) == {(u, i) for u in range(5) for i in (1, 2)}
    assert all(d.share_end == d.vote_end == "complete" and len(d.votes) == 5 for d in decisions.values())
    per_sender = 3 if algorithm == 3 else 1
    assert all(len(d.points) == 5 * per_sender for d in decisions.values())
    # positions for Foxglove's Map panel, one topic per MAV: the start; the search area and the place of
    # step 1; the waypoint, the search area and the place of step 2; the destination, where all ended
    assert sorted(history.fixes) == list(range(5)) and all(len(f) == 7 for f in history.fixes.values())
    assert history.reached() == set(range(5))


@pytest.mark.swarm
def test_recording_is_one_self_contained_mcap(tmp_path):
    result, out = swarm(tmp_path, "--n", "3", "--k", "2", "--run", "selfcontained", "--loss", "0.1")
    assert result.returncode == 0, result.stderr
    contents = recording.read(out)
    assert contents.warning is None
    meta = {k: json.loads(v) for k, v in recording.run_metadata(contents, out).items()}
    assert (meta["run"] == "selfcontained" and meta["records_version"] == RECORDS_VERSION
            and meta["outcome"] == "completed")
    assert meta["algorithm"]["number"] == 2 and meta["faults"]["link"] == {"loss": 0.1} and meta["seed"] == 1
    assert meta["recovery"] == {"strategy": "none", "copies": 1}
    assert recording.WORLD_ATTACHMENT in contents.attachments
    schemas = {r.topic: r.schema for r in contents.records}
    assert schemas["/geomav/sent"] == "geomav.Sent" and schemas["/mav/0/fix"] == "foxglove.LocationFix"
    assert not (tmp_path / ".run.parts").exists()


@pytest.mark.swarm
def test_keep_parts_keeps_every_part_readable_beside_the_merged_recording(tmp_path):
    result, out = swarm(tmp_path, "--n", "3", "--k", "2", "--run", "kept", "--keep-parts")
    assert result.returncode == 0, result.stderr
    folder = tmp_path / ".run.parts"
    assert f"the parts are kept in {folder}/" in result.stderr
    parts = sorted(p.name for p in folder.glob("*.mcap"))
    assert parts == ["mav0.mcap", "mav1.mcap", "mav2.mcap", "spawner.mcap"]
    whole = load(out)
    sent = 0
    for part in parts:
        contents = recording.read(folder / part)
        assert contents.warning is None  # each closed whole
        sent += sum(r.topic == "/geomav/sent" for r in contents.records)
    assert sent == len(whole.sent) > 0  # the merge took every part's records


@pytest.mark.swarm
def test_killed_agent_leaves_a_readable_recording(tmp_path):
    proc = spawn(tmp_path, "--n", "4", "--k", "80", "--json", "--deadline", "1",
                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    work = tmp_path / ".run.parts"
    part = work / "mav2.mcap"
    wait_for(lambda: decided(part) >= 3, 60, "agent 2 to record a few steps")
    victims = [p for p in agents_of(work) if Path(f"/proc/{p}/cmdline").read_text().replace("\0", " ").split()[-2:]
               == ["--id", "2"]]
    assert victims, "agent 2's process"
    os.kill(victims[0], signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "agent(s) failed" in stderr
    assert "agent(s) failed" in json.loads(stdout)["failure"]  # the result is printed all the same
    history = api.load(tmp_path / "run.mcap")
    survivors = {d.agent for _, d in history.decisions if d.step == 79}
    assert survivors == {0, 1, 3}  # the others went on without agent 2
    assert agents_of(work) == []


@pytest.mark.swarm
def test_ctrl_c_stops_every_agent_and_leaves_a_readable_recording(tmp_path):
    proc = spawn(tmp_path, "--n", "4", "--k", "60", "--json", stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                 preexec_fn=as_from_a_terminal)
    work = tmp_path / ".run.parts"
    part = work / "mav0.mcap"
    wait_for(lambda: decided(part) >= 3, 60, "agent 0 to record a few steps")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "interrupted" in stderr
    history = api.load(tmp_path / "run.mcap")
    assert history.decisions and {e.event for _, e in history.lifecycle} >= {"started", "ready", "interrupted"}
    assert history.outcome == "interrupted"
    assert agents_of(work) == []


@pytest.mark.swarm
def test_a_client_that_reaches_none_of_its_routers_says_so(tmp_path):
    world = api.generate(1, 3, 2, api.default_indicators(2))
    params = RunParams("unreached", 1, api.algorithm(2), startup_timeout=1)  # the hub: every agent a client
    ports = free_ports(2)  # claimed, so nothing listens there
    setups = [AgentSetup([], [f"tcp/127.0.0.1:{port}" for port in ports], str(tmp_path / f"a{u}.mcap"))
              for u in range(3)]
    save_mission(Mission(world, params, setups), tmp_path / "mission.json")
    result = geomav("agent", "--mission", tmp_path / "mission.json", "--id", "0", timeout=30)
    release_ports(ports)
    assert result.returncode == 3 and "reached none of its routers within 1 s" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert recording.read(tmp_path / "a0.mcap").records  # its part says why


@pytest.mark.swarm
def test_an_exhausted_port_range_is_a_one_line_failure_before_anything_starts(tmp_path, capsys, monkeypatch):
    from geomav.bus.io import topology

    monkeypatch.setattr(topology, "_free", lambda port: False)  # every port taken
    held = dict(topology._held)  # what tests before this one in this process hold
    code, out, err = cli(capsys, "swarm", "--n", "3", "--k", "2", "--dilation", "1", "--out", tmp_path / "r.mcap",
                         "--json")
    assert code == 1 and "could not find" in err and "free loopback ports" in err
    assert len(err.strip().splitlines()) == 1 and json.loads(out)["exit_code"] == 1
    assert topology._held == held and not list(tmp_path.iterdir())  # nothing claimed is kept, nothing written


@pytest.mark.swarm
def test_startup_timeout_is_a_clear_failure(tmp_path):
    # an agent alone cannot see its 2 peers: it gives up at the startup timeout, cleanly
    world = api.generate(1, 3, 2, api.default_indicators(2))
    params = RunParams("lonely", 1, api.algorithm(2), startup_timeout=1, routers=0)
    setups = [AgentSetup(["tcp/127.0.0.1:0"], [], str(tmp_path / f"a{u}.mcap")) for u in range(3)]
    save_mission(Mission(world, params, setups), tmp_path / "mission.json")
    result = geomav("agent", "--mission", tmp_path / "mission.json", "--id", "0", timeout=30)
    assert result.returncode == 3 and "2 of 3 agents not present" in result.stderr
    contents = recording.read(tmp_path / "a0.mcap")
    assert contents.warning is None and contents.records


@pytest.mark.skipif(sys.platform != "linux", reason="agents die with their spawner through Linux's PR_SET_PDEATHSIG")
@pytest.mark.swarm
def test_agents_die_with_a_killed_spawner(tmp_path):
    proc = spawn(tmp_path, "--n", "3", "--k", "80", "--json", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    work = tmp_path / ".run.parts"
    wait_for(lambda: len(agents_of(work)) == 3, 30, "3 agent processes")
    proc.kill()
    proc.wait()
    wait_for(lambda: agents_of(work) == [], 15, "the agents of the killed spawner to exit")


@pytest.mark.swarm
def test_result_table_is_printed_whole_through_a_pipe(tmp_path):
    out = tmp_path / "piped.mcap"
    result = geomav("swarm", "--n", "3", "--k", "2", "--out", out)
    assert result.returncode == 0, result.stderr
    header = next(line for line in result.stdout.splitlines() if "true waypoint" in line)
    for word in ("step", "adopted", "correct", "agree", "sent", "recv", "deliv", "drop", "late", "dup"):
        assert word in header
    world = api.load(out).world
    lat, lon = to_geo(world.origin, world.waypoints[1])
    assert f"{lat:.5f},{lon:.5f}" in result.stdout
    assert "…" not in result.stdout and "\x1b[" not in result.stdout


@pytest.mark.parametrize("target", ["/proc/nope.mcap", "/root", "{tmp}/file/run.mcap"])
@pytest.mark.fast
def test_unwritable_out_is_an_input_error_before_anything_starts(tmp_path, capsys, target):
    (tmp_path / "file").write_text("a file, not a folder")
    out = target.format(tmp=tmp_path)
    code, _, err = cli(capsys, "swarm", "--n", "3", "--k", "2", "--out", out, "--run", "unwritable")
    assert code == 2 and err.strip().startswith("geomav: error: cannot ") and out in err
    assert len(err.strip().splitlines()) == 1 and not list(tmp_path.glob(".*.parts"))


@pytest.mark.swarm
def test_the_api_flies_a_swarm_and_audits_it(tmp_path):
    world = api.generate(3, 4, 3, api.default_indicators(3, p=0.0, q=1.0))
    params = RunParams("api", 3, api.algorithm(4), api.Faults(api.Link(loss=0.2)), deadline=0.5)
    result = api.run_swarm(world, params, tmp_path / "api.mcap")
    assert result.failure is None and result.run == "api" and len(result.steps) == 2
    history = api.load(tmp_path / "api.mcap")
    assert history.params == params.check(world) and history.params.algorithm.threshold == 1  # floor(3 / 2)
    report = api.audit(history)
    assert report.ok and report.decisions == 8 == report.reproduced


# -- several agents per process --------------------------------------------------------------------
def _decisions(out: Path) -> dict[tuple[int, int], tuple]:
    """What each agent decided at each step, from which points and votes, positions to the millimetre."""
    return {(d.agent, d.step): (sorted(d.points), sorted(d.inliers), sorted(d.votes), d.tied, d.source,
                                 None if d.adopted is None else tuple(round(x, 8) for x in d.adopted))
            for _, d in api.load(out).decisions}


def _delivered(history: api.History) -> Counter:
    """(agent, sender, step) of every delivery. While its routes settle, Zenoh may carry a sample twice,
    even back to its sender: a duplicate is a copy of a message delivered to the same agent, an agent's
    own message is refused as its own, never taken, and nothing else befalls a message."""
    received = [r for _, r in history.received]
    own = [r for r in received if r.message.sender == r.agent]
    assert all(r.fate == "refused" and r.reason == f"sender {r.agent} is this MAV" for r in own)
    assert {r.fate for r in received if r.message.sender != r.agent} <= {"delivered", "duplicate"}
    delivered = {(r.agent, r.message.sender, r.message.seq) for r in received if r.fate == "delivered"}
    assert all((r.agent, r.message.sender, r.message.seq) in delivered for r in received if r.fate == "duplicate")
    return Counter((r.agent, r.message.sender, r.message.step) for r in received if r.fate == "delivered")


@pytest.mark.swarm
def test_agents_sharing_processes_take_the_decisions_of_agents_alone(tmp_path):
    flags = ("--n", "20", "--k", "3", "--m", "3", "--algorithm", "3", "--seed", "5", "--run", "shared")
    alone, out_alone = faithful(tmp_path / "alone", *flags)
    together, out_together = faithful(tmp_path / "together", *flags, "--agents-per-process", "5")
    assert alone.returncode == 0 and together.returncode == 0, together.stderr
    decisions = _decisions(out_together)
    assert set(decisions) == {(u, i) for u in range(20) for i in (1, 2)}
    assert decisions == _decisions(out_alone)
    history = api.load(out_together)
    assert history.topology.startswith("5 agents to a process") and "each of the 4 agent processes" in history.topology
    # each got what it gets alone, through Zenoh, and never took its own messages
    assert _delivered(history) == _delivered(api.load(out_alone))
    assert {e.agent for _, e in history.exits} == set(range(20)) and all(e.code == 0 for _, e in history.exits)


@pytest.mark.swarm
def test_ctrl_c_stops_every_agent_of_a_shared_process(tmp_path):
    proc = spawn(tmp_path, "--n", "4", "--k", "60", "--agents-per-process", "2", "--json", stdout=subprocess.PIPE,
                 stderr=subprocess.PIPE, preexec_fn=as_from_a_terminal)
    work = tmp_path / ".run.parts"
    wait_for(lambda: len(agents_of(work)) == 2, 30, "2 agent processes")
    parts = [work / f"mav{u}.mcap" for u in range(4)]
    wait_for(lambda: all(decided(p) >= 3 for p in parts), 60,
             "every agent to record a few steps")
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "interrupted" in stderr
    history = api.load(tmp_path / "run.mcap")
    assert {e.agent for _, e in history.lifecycle if e.event == "interrupted"} == set(range(4))
    assert {e.agent: e.code for _, e in history.exits} == dict.fromkeys(range(4), 130)
    assert agents_of(work) == []


@pytest.mark.parametrize("flags", [("--agents-per-process", "0"), ("--agents-per-process", "4"),
                                   ("--agents-per-process", "2", "--secure"),
                                   ("--agents-per-process", "2", "--kill", "1@2"),
                                   ("--agents-per-process", "2", "--survive", "1"),
                                   ("--agents-per-process", "2", "--loss-layer", "transport")])
@pytest.mark.swarm  # most are refused by the spawner, run_swarm, which flies what it does not refuse
def test_what_a_shared_process_cannot_do_is_an_input_error(tmp_path, capsys, flags):
    code, _, err = cli(capsys, "swarm", "--n", "3", "--k", "2", "--out", str(tmp_path / "r.mcap"), *flags)
    assert code == 2 and err.startswith("geomav: error: ") and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.glob(".*.parts"))


# -- a step's points in one message ---------------------------------------------------------------
@pytest.mark.swarm
def test_a_batch_carries_a_step_s_points_in_one_message_and_decides_the_same(tmp_path):
    flags = ("--n", "5", "--k", "3", "--m", "3", "--algorithm", "3", "--seed", "11", "--run", "batched")
    alone, out_alone = faithful(tmp_path / "points", *flags)
    batched, out_batched = faithful(tmp_path / "batch", *flags, "--batch")
    assert alone.returncode == 0 and batched.returncode == 0, batched.stderr
    def by_sender(decisions: dict) -> dict:  # a batch takes a seq of its own, so later seqs move on: by sender
        return {key: ([p[0] for p in points], [p[0] for p in inliers], [v[0] for v in votes], *rest)
                for key, (points, inliers, votes, *rest) in decisions.items()}
    assert by_sender(_decisions(out_batched)) == by_sender(_decisions(out_alone))
    steps = [(s["sent"], s["delivered"]) for s in json.loads(batched.stdout)["steps"]]
    assert steps == [(5 + 5, 5 * 4 * 2)] * 2  # a batch and a vote from each, to the 4 others
    assert sum(s["bytes_sent"] for s in json.loads(batched.stdout)["steps"]) < \
        sum(s["bytes_sent"] for s in json.loads(alone.stdout)["steps"])  # the header once
    history = api.load(out_batched)
    assert {type(s.message).__name__ for _, s in history.sent} == {"Points", "Vote"}
    assert api.audit(history).ok and api.check(history).ok
    refused = geomav("whatif", out_batched, "--loss", "0.2")  # the engine sends one message a point
    assert refused.returncode == 2 and "--batch" in refused.stderr


@pytest.mark.swarm
def test_a_lost_batch_loses_all_its_points_and_only_them(tmp_path):
    result, out = swarm(tmp_path, "--n", "6", "--k", "4", "--m", "3", "--algorithm", "3", "--seed", "3",
                        "--loss", "0.4", "--deadline", "0.5", "--batch", "--run", "lossy-batch")
    assert result.returncode == 0, result.stderr
    history = api.load(out)
    assert sum(s["dropped"] for s in json.loads(result.stdout)["steps"]) > 0
    shared = {(s.message.sender, s.message.step): len(s.message.points) for _, s in history.sent
              if type(s.message).__name__ == "Points"}
    for _, d in history.decisions:  # of each other sender, a MAV holds every point of its share or none
        held = Counter(ref[0] for ref in d.points if ref[0] != d.agent)
        assert all(count == shared[(sender, d.step)] for sender, count in held.items()), (d.agent, d.step, held)
    assert api.audit(history).ok and api.check(history).ok


@pytest.mark.fast
def test_a_batch_cannot_be_pulled(tmp_path, capsys):
    code, _, err = cli(capsys, "swarm", "--n", "3", "--k", "2", "--batch", "--recovery", "pull", "--out",
                       tmp_path / "r.mcap")
    assert code == 2 and "--batch cannot go with --recovery pull" in err
