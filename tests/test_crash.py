"""Nothing lost, flown for real: a spawner SIGKILLed midway, every process SIGKILLed at once, a full
disk, SIGTERM and SIGHUP; each run is recovered or merged, and audits and checks."""

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import agents_of, command, decided, geomav, wait_for

import geomav as api
from geomav.bus.messages import msg_id
from geomav.runtime.recover import parts_folder

pytestmark = pytest.mark.swarm

N = 5
FLIGHT = ("--n", str(N), "--k", "30", "--m", "3", "--seed", "3", "--latency", "150ms", "--dilation", "1")


def _spawn(out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(command("swarm", *FLIGHT, "--run", out.stem, "--out", out, "--json", *args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _decided(work: Path) -> dict[int, int]:
    """The steps each agent's part holds decided, as far as it reached the disk."""
    return {u: decided(work / f"mav{u}.mcap") for u in range(N)}


def _midway(out: Path, steps: int = 4) -> dict[int, int]:
    """Wait until every agent's part holds steps decisions; what each holds then."""
    work = parts_folder(out)
    wait_for(lambda: min(_decided(work).values()) >= steps, 60, f"{steps} steps decided by every agent")
    return _decided(work)


def _descendants(pid: int) -> list[int]:
    """pid and its processes and theirs (the fork server, the routers and agents it forked), from /proc,
    each before its children."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        p = todo.pop()
        found.append(p)
        todo += children.get(p, [])
    return found


def _recovered(out: Path) -> tuple[api.History, str]:
    result = geomav("recover", out, "--json")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["kind"] == "run"
    history = api.load(out)
    assert geomav("audit", out).returncode == 0
    checked = geomav("check", out)
    assert checked.returncode == 0, checked.stdout
    return history, result.stderr


def test_a_spawner_killed_midway_is_recovered_with_every_step_it_finished(tmp_path):
    out = tmp_path / "killed.mcap"
    spawner = _spawn(out)
    before = _midway(out)
    spawner.kill()
    _, err = spawner.communicate(timeout=30)
    assert f"geomav swarm: recording the parts in {parts_folder(out)}/ (if this spawner dies: geomav recover {out})" \
        in err
    wait_for(lambda: not agents_of(parts_folder(out)), 15, "the agents to stop with their spawner")
    assert not out.exists()
    history, said = _recovered(out)
    assert history.agents is None and {d.agent for _, d in history.decisions} == set(range(N))
    decided = {u: sum(d.agent == u for _, d in history.decisions) for u in range(N)}
    assert all(decided[u] >= before[u] for u in range(N))  # every step finished before the kill, and after
    assert history.recovered["cut"] == ""  # each agent ended its part: the fork server stopped them as it would
    assert {e.event for _, e in history.lifecycle if e.event not in ("started", "ready")} == {"interrupted"}
    assert "unknown: how each agent process exited" in said
    info = json.loads(geomav("info", out, "--json").stdout)
    assert info["recovered"]["unknown"] == "how each agent process exited" and not info["part"]


def _ended(pids: list[int]) -> list[int]:
    """Those of pids that have exited (zombies not yet reaped, or gone)."""
    def state(pid: int) -> str:
        try:
            return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return "gone"
    return [pid for pid in pids if state(pid) in ("Z", "X", "gone")]


def test_every_process_killed_at_once_loses_at_most_its_flush_interval(tmp_path):
    out, flush_s, slack_s = tmp_path / "all.mcap", 0.5, 0.5
    # a mission long enough (about a minute) that no agent ends its own flight before the kill, however
    # slow the host is to see step 8 decided: an agent that had (its part whole) would not be cut
    spawner = _spawn(out, "--flush-s", str(flush_s), "--k", "150")
    _midway(out, steps=8)
    everyone = _descendants(spawner.pid)
    assert len(everyone) >= N + 2  # the spawner, its fork server, its agents
    assert not _ended(everyone), "a process of the run had exited before the kill"
    killed_ns = time.time_ns()
    for pid in reversed(everyone):  # the agents before their parents, whose death would SIGTERM them (PDEATHSIG):
        os.kill(pid, signal.SIGKILL)  # given the CPU in between, they would end their parts, not be cut
    spawner.communicate(timeout=30)
    history, _ = _recovered(out)
    assert history.recovered["cut"] == f"0-{N - 1}"  # none ended its part
    # every message another sent (its Sent record on disk before it went) that reached an agent before
    # the flush interval (and the link's 150 ms) preceding the kill is on that agent's record
    before = killed_ns - int((flush_s + 0.15 + slack_s) * 1e9)
    heard = {(r.agent, msg_id(r.message), r.message.copy) for _, r in history.received if r.message is not None}
    due = [(u, msg_id(s.message), s.message.copy) for t, s in history.sent if t < before
           for u in range(N) if u != s.agent]
    assert len(due) > 100 and [x for x in due if x not in heard] == []


def _mounted(tmp_path: Path, size: str) -> Path:
    where = tmp_path / "small"
    where.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", where], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    return where


def test_a_full_disk_is_one_line_exit_1_and_the_json_error_and_its_parts_recover(tmp_path):
    # (a read-only remount mid-run cannot be made here: Linux refuses it while the parts are open for
    # writing; its EROFS takes the same path as this ENOSPC)
    disk = _mounted(tmp_path, "600k")
    try:
        out = disk / "disk.mcap"
        spawner = _spawn(out)
        text, err = spawner.communicate(timeout=180)
        assert spawner.returncode == 1 and "Traceback" not in err
        said = f"cannot write {out}: No space left on device; the parts are kept in {parts_folder(out)}"
        assert err.strip().splitlines()[-1].startswith(f"geomav: {said}")
        error = json.loads(text)
        assert error["kind"] == "error" and error["exit_code"] == 1 and error["error"].startswith(said)
        assert not any("Traceback" in log.read_text() for log in parts_folder(out).glob("*.log"))
        subprocess.run(["mount", "-o", "remount,rw,size=8m", disk], check=True)  # room again
        history, _ = _recovered(out)
        assert history.decisions and history.recovered["cut"]  # each part as far as the disk took it
    finally:
        subprocess.run(["umount", "-l", disk])


def test_a_parts_folder_removed_as_the_run_flies_fails_the_run_saying_what_it_lost(tmp_path):
    out = tmp_path / "vanished.mcap"
    spawner = _spawn(out, "--k", "8")  # flown to its end
    _midway(out, steps=2)
    shutil.rmtree(parts_folder(out))
    text, err = spawner.communicate(timeout=180)
    assert spawner.returncode == 1 and "Traceback" not in err
    result = json.loads(text)
    assert result["failure"].startswith(f"{parts_folder(out)} lost spawner.mcap, mav0.mcap")
    assert "as the run flew" in err.strip().splitlines()[-1]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_a_swarm_as_ctrl_c_does(tmp_path, sig):
    out = tmp_path / "stopped.mcap"
    spawner = _spawn(out)
    _midway(out, steps=2)
    spawner.send_signal(sig)
    text, err = spawner.communicate(timeout=60)
    assert spawner.returncode == 1 and "Traceback" not in err
    result = json.loads(text)
    assert result["failure"].startswith(f"interrupted by {sig.name}")
    history = api.load(out)
    assert history.outcome.startswith(f"interrupted by {sig.name}") and api.audit(history).ok and api.check(history).ok
