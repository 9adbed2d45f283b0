"""End to end: real agent processes over real Zenoh, recorded to real MCAP."""

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from geomav.analysis.history import load
from geomav.analysis.results import summarize
from geomav.bus import recording


def swarm(tmp_path: Path, *args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, Path]:
    out = tmp_path / "run.mcap"
    result = subprocess.run(
        [sys.executable, "-m", "geomav.cli", "swarm", "--out", str(out), "--json", *args],
        capture_output=True, text=True, timeout=timeout,
    )
    return result, out


def agents_of(run: str) -> list[int]:
    found = subprocess.run(["pgrep", "-f", "--", f"geomav.cli agent .*--run {run} "], capture_output=True,
                           text=True).stdout.split()
    return [int(p) for p in found]


@pytest.mark.parametrize("algorithm", [1, 2, 3, 4])
def test_error_free_swarm_is_correct_and_recorded(tmp_path, algorithm):
    result, out = swarm(tmp_path, "--n", "5", "--k", "3", "--m", "3", "--p", "0", "--q", "1",
                        "--algorithm", str(algorithm), "--seed", "11", "--run", f"e2e{algorithm}")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["algorithm"] == algorithm and summary["n"] == 5 and summary["recording"] == str(out)
    assert summary["success"] and summary["reached"] == 5
    for step in summary["steps"]:
        assert step["correct"] == 5 and step["agreement"] == 1.0
    history = load(out)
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
    # positions for Foxglove's Map panel, one topic per MAV
    assert sorted(history.fixes) == list(range(5)) and all(len(f) == 3 for f in history.fixes.values())
    assert [s.correct for s in summarize(history).steps] == [step["correct"] for step in summary["steps"]]


def test_recording_is_one_self_contained_mcap(tmp_path):
    result, out = swarm(tmp_path, "--n", "3", "--k", "2", "--run", "selfcontained")
    assert result.returncode == 0, result.stderr
    contents = recording.read(out)
    assert contents.warning is None
    meta = recording.run_metadata(contents, out)
    assert json.loads(meta["run"]) == "selfcontained" and json.loads(meta["n"]) == 3
    assert recording.WORLD_ATTACHMENT in contents.attachments
    schemas = {r.topic: r.schema for r in contents.records}
    assert schemas["/geomav/sent"] == "geomav.Sent" and schemas["/mav/0/fix"] == "foxglove.LocationFix"
    assert not (tmp_path / ".run.parts").exists()


def test_killed_agent_leaves_a_readable_recording(tmp_path):
    run = f"kill{os.getpid()}"
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "geomav.cli", "swarm", "--n", "4", "--k", "80", "--run", run, "--out", str(out),
         "--json", "--deadline", "1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    part = tmp_path / ".run.parts" / "mav2.mcap"
    end = time.monotonic() + 60
    while time.monotonic() < end and (not part.exists() or part.stat().st_size < 5_000):
        time.sleep(0.1)
    victims = [p for p in agents_of(run) if "--id 2 " in Path(f"/proc/{p}/cmdline").read_text().replace("\0", " ")]
    assert victims
    os.kill(victims[0], signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "agent(s) failed" in stderr
    history = load(out)
    survivors = {d.agent for _, d in history.decisions if d.step == 79}
    assert survivors == {0, 1, 3}  # the others went on without agent 2
    assert agents_of(run) == []


def test_ctrl_c_stops_every_agent_and_leaves_a_readable_recording(tmp_path):
    run = f"sigint{os.getpid()}"
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "geomav.cli", "swarm", "--n", "4", "--k", "60", "--run", run, "--out", str(out), "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    part = tmp_path / ".run.parts" / "mav0.mcap"
    end = time.monotonic() + 60
    while time.monotonic() < end and (not part.exists() or part.stat().st_size < 20_000):
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "interrupted" in stderr
    history = load(out)
    assert history.decisions and {e.event for _, e in history.lifecycle} >= {"started", "ready", "interrupted"}
    assert agents_of(run) == []


def test_startup_timeout_is_a_clear_failure(tmp_path):
    # an agent alone cannot see its 2 peers: it gives up at the startup timeout, cleanly
    world = tmp_path / "w.json"
    subprocess.run([sys.executable, "-m", "geomav.cli", "world", "--n", "3", "--k", "2", "-o", str(world)], check=True)
    result = subprocess.run(
        [sys.executable, "-m", "geomav.cli", "agent", "--world", str(world), "--id", "0", "--run", "lonely",
         "--startup-timeout", "1", "--record", str(tmp_path / "a.mcap"), "--listen", "tcp/127.0.0.1:0"],
        capture_output=True, text=True, timeout=30,
    )
    assert result.returncode == 3 and "2 of 3 agents not present" in result.stderr
    contents = recording.read(tmp_path / "a.mcap")
    assert contents.warning is None and contents.records


def test_agents_die_with_a_killed_spawner(tmp_path):
    run = f"orphan{os.getpid()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "geomav.cli", "swarm", "--n", "3", "--k", "80", "--run", run, "--out",
         str(tmp_path / "run.mcap"), "--json"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )
    end = time.monotonic() + 30
    while time.monotonic() < end and len(agents_of(run)) < 3:
        time.sleep(0.1)
    assert len(agents_of(run)) == 3
    proc.kill()
    proc.wait()
    end = time.monotonic() + 15
    while time.monotonic() < end and agents_of(run):
        time.sleep(0.1)
    assert agents_of(run) == []


def test_result_table_is_printed_whole_through_a_pipe(tmp_path):
    out = tmp_path / "piped.mcap"
    result = subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", "3", "--k", "2", "--out", str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    header = next(line for line in result.stdout.splitlines() if "true waypoint" in line)
    for word in ("step", "adopted", "correct", "agree", "sent", "recv", "deliv", "drop", "late", "dup"):
        assert word in header
    summary = summarize(load(out))
    assert f"{summary.steps[0].true_lat:.5f},{summary.steps[0].true_lon:.5f}" in result.stdout
    assert "…" not in result.stdout and "\x1b[" not in result.stdout


@pytest.mark.parametrize("target", ["/proc/nope.mcap", "/root", "{tmp}/file/run.mcap"])
def test_unwritable_out_is_an_input_error_before_anything_starts(tmp_path, capsys, target):
    from geomav.cli import main

    (tmp_path / "file").write_text("a file, not a folder")
    out = target.format(tmp=tmp_path)
    assert main(["swarm", "--n", "3", "--k", "2", "--out", out, "--run", "unwritable"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("geomav: error: cannot ") and out in err and len(err.splitlines()) == 1
    assert agents_of("unwritable") == [] and not list(tmp_path.glob(".*.parts"))
