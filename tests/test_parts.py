"""Nothing lost: every part of a run is a recording from its first bytes, reaches the OS within its
flush interval, and is joined by `geomav recover` after the spawner died; a write that fails is a
one-line error (exit 1), never a traceback. The swarms that test it whole are in test_crash."""

import json
from pathlib import Path

import msgspec
import pytest
from conftest import RECORDINGS, cli, wait_for

import geomav as api
from geomav.analysis.check import check
from geomav.bus.io import recording
from geomav.bus.records import TOPIC_LIFECYCLE, Lifecycle
from geomav.errors import WriteError
from geomav.mission import AgentSetup, Mission, RunParams
from geomav.runtime.process import Flusher
from geomav.runtime.recover import begin_part, parts_folder

pytestmark = pytest.mark.fast

FULL = Path("/dev/full")  # every write to it fails with ENOSPC, as on a full disk


@pytest.fixture
def folder(tmp_path):
    """A run's parts folder, as its spawner makes it beside run.mcap, and the run's mission."""
    out = tmp_path / "run.mcap"
    work = parts_folder(out)
    work.mkdir()
    world = api.generate(1, 3, 2, api.default_indicators(4))
    setups = [AgentSetup([f"tcp/127.0.0.1:{7000 + u}"], [], str(work / f"mav{u}.mcap")) for u in range(3)]
    mission = Mission(world, RunParams("lost", 1, api.algorithm(2)), setups, recording=str(out)).check()
    return out, work, mission


def _part(work: Path, mission: Mission, agent: int, records: int = 0) -> recording.Recorder:
    """An agent's part begun, with records lifecycle records after its header; flushed, not closed
    (as a SIGKILL leaves it)."""
    recorder = recording.Recorder(work / f"mav{agent}.mcap")
    begin_part(recorder, mission, [agent], 0)
    for i in range(records):
        recorder.write(TOPIC_LIFECYCLE, Lifecycle(agent, "started" if i == 0 else "ready"), 1_000 + i)
    recorder.flush()
    return recorder


def test_an_agents_part_is_a_recording_from_its_first_bytes(folder, capsys):
    out, work, mission = folder
    _part(work, mission, 1)  # killed before it recorded a thing
    history = api.load(work / "mav1.mcap")
    assert history.params == mission.params and history.world == mission.world and history.agents == [1]
    assert history.part == {"kind": "agent", "agents": "1", "incarnation": "0", "recording": str(out),
                            "epoch_ns": "0"}
    assert "no footer" in (history.warning or "")
    code, text, _ = cli(capsys, "info", work / "mav1.mcap")
    assert code == 0 and f"part: agent 1's part of run lost, not merged: geomav recover {out}" in text
    for verb in ("audit", "check"):  # its decisions used what the others' parts hold
        code, _, err = cli(capsys, verb, work / "mav1.mcap")
        assert code == 2 and err.strip().endswith("joins its parts folder into the run") and "Traceback" not in err
    _part(work, mission, 2)
    code, _, err = cli(capsys, "merge", work / "mav1.mcap", work / "mav2.mcap", "-o", work / "m.mcap")
    assert code == 2 and f"is one file of a run's parts folder, not a host's part: geomav recover {out}" in err


def test_the_flusher_hands_what_an_agent_recorded_to_the_os_within_its_interval(folder):
    _, work, mission = folder
    recorder = _part(work, mission, 0)
    recorder.write(TOPIC_LIFECYCLE, Lifecycle(0, "started"), 5)  # in the buffer: no flush of its own
    assert recording.read(work / "mav0.mcap").records == []
    flusher = Flusher([recorder], 0.05)
    try:
        wait_for(lambda: len(recording.read(work / "mav0.mcap").records) == 1, 2.0, "the flusher's flush")
    finally:
        flusher.stop()
        recorder.close()
    assert recording.read(work / "mav0.mcap").warning is None


def test_a_write_that_fails_is_one_error_naming_the_path_raised_by_each_write_after():
    recorder = recording.Recorder(FULL)
    with pytest.raises(WriteError, match=r"^cannot write /dev/full: No space left on device$"):
        for i in range(10_000):  # until the buffer goes to the file
            recorder.write(TOPIC_LIFECYCLE, Lifecycle(0, "ready"), i)
    with pytest.raises(WriteError):
        recorder.write(TOPIC_LIFECYCLE, Lifecycle(0, "ready"), 0)
    recorder.flush()  # nothing more: the write that failed said so
    recorder.close()
    lenient = recording.Recorder(FULL, lenient=True)  # the spawner's: it must still stop, reap and report
    for i in range(10_000):
        lenient.write(TOPIC_LIFECYCLE, Lifecycle(0, "ready"), i)
    lenient.close()
    assert str(lenient.error) == "cannot write /dev/full: No space left on device"


def test_a_recording_that_cannot_be_written_is_exit_1_with_the_json_error_object(folder, capsys):
    out, work, mission = folder
    for u in range(3):
        _part(work, mission, u, records=2).close()
    out.symlink_to(FULL)
    code, text, err = cli(capsys, "recover", out, "--json")
    assert code == 1 and "Traceback" not in err
    assert err.strip() == f"geomav: cannot write {out}: No space left on device"
    assert json.loads(text) == {"kind": "error", "version": 1, "exit_code": 1,
                                "error": f"cannot write {out}: No space left on device"}
    assert sorted(p.name for p in work.glob("*.mcap")) == ["mav0.mcap", "mav1.mcap", "mav2.mcap"]  # kept


def test_recover_joins_the_parts_as_far_as_each_goes_and_says_what_is_unknown(folder, capsys):
    out, work, mission = folder
    _part(work, mission, 0, records=2).close()
    _part(work, mission, 1, records=2)  # cut: SIGKILLed
    _part(work, mission, 2, records=2).close()
    (work / "mav2.1.mcap").write_bytes(b"")  # a restart killed before its first bytes
    code, text, err = cli(capsys, "recover", out, "--json")
    assert code == 0, err
    assert "mav2.1.mcap is not an MCAP file: left out" in err and "mav1.mcap is truncated or damaged" in err
    assert "recovered 3 agent part(s) of 3 agent(s), agents 1 cut short; unknown: everything the spawner " in err
    assert json.loads(text)["kind"] == "run"
    history = api.load(out)
    assert history.agents is None and not history.part and history.recovered["cut"] == "1"
    assert history.outcome == "recovered from its parts: the spawner stopped before it merged them"
    assert sorted(e.agent for _, e in history.lifecycle) == [0, 0, 1, 1, 2, 2]
    code, _, err = cli(capsys, "recover", work.parent / "other.mcap")
    assert code == 2 and "no parts folder" in err and not (work.parent / "other.mcap").exists()


def test_the_checker_excuses_what_the_cut_explains_and_nothing_else():
    golden = api.load(RECORDINGS / "golden-v11.mcap")  # recovered: its spawner was SIGKILLed at step 7
    report = check(golden)
    assert report.ok and report.invariants["termination"].checked == 30
    assert any(n.startswith("termination of 25 step(s) due after their agent's recording ended") for n in
               report.not_checked)
    assert any("nemesis: the strikes on agent(s) 3, which the spawner died before it recorded" in n
               for n in report.not_checked)
    # an agent's decision dropped before its recording ended is still missed
    first = next(i for i, (_, r) in enumerate(golden.decisions) if r.step == 2)
    dropped = msgspec.structs.replace(golden, decisions=golden.decisions[:first] + golden.decisions[first + 1:])
    assert [(f.invariant, f.what) for f in check(dropped).findings] == [("termination", "recorded no decision")]
    # not recovered, a strike the spawner never recorded is a finding
    assert any(f.invariant == "nemesis" for f in check(msgspec.structs.replace(golden, recovered={})).findings)



def test_a_recovered_runs_metadata_that_does_not_parse_is_exit_2(tmp_path, capsys):
    contents = recording.read(RECORDINGS / "golden-v11.mcap")
    bad = tmp_path / "bad.mcap"
    rec = recording.Recorder(bad, chunked=True)
    rec.metadata(recording.RUN_METADATA, contents.metadata[recording.RUN_METADATA])
    rec.metadata(recording.RECOVERED_METADATA, {"cut": "three"})
    rec.attach(recording.WORLD_ATTACHMENT, contents.attachments[recording.WORLD_ATTACHMENT], 0)
    rec.close()
    code, _, err = cli(capsys, "check", bad)
    assert code == 2 and err.strip() == f"geomav: error: {bad}: bad geomav.recovered metadata: agents cut short 'three'"
