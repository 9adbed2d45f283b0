"""A swarm beside a deliberate CPU hog: its verdict is honest. Run faithful, it took the decisions
the unloaded run took; where the host's slowness changed one, the run says it was degraded. And
what keeps faithful runs cheap: an agent process's threads."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import agents_of, busy_neighbours, command, geomav, wait_for

import geomav as api

pytestmark = pytest.mark.swarm

# 20 % loss (rounds ended at their deadline by the model's doing) and up to 0.1 s of latency against a
# 0.5 s deadline: a host that keeps up has all the room it needs
ARGS = ("--n", "8", "--k", "3", "--m", "3", "--algorithm", "2", "--seed", "4", "--loss", "0.2", "--latency", "50ms",
        "--jitter", "50ms", "--distribution", "uniform", "--deadline", "0.5")
HOG = "import time\nend = time.monotonic() + 120\nwhile time.monotonic() < end:\n    pass"  # bounded, if left behind


def fly(out: Path) -> tuple[dict, dict]:
    """The run's result, and each (agent, step)'s decision: the messages it took, where it went."""
    result = geomav("swarm", "--out", out, "--json", *ARGS, timeout=180)
    assert result.returncode == 0, result.stderr
    decisions = {(d.agent, d.step): (sorted(map(tuple, d.points)), sorted(map(tuple, d.votes)),
                                     None if d.adopted is None else tuple(round(x, 7) for x in d.adopted))
                 for _, d in api.load(out).decisions}
    return json.loads(result.stdout), decisions


@pytest.mark.alone  # its quiet run must be quiet, and its hogs would load the other case
def test_a_swarm_beside_a_cpu_hog_says_whether_the_host_kept_up(tmp_path):
    quiet, reference = fly(tmp_path / "quiet.mcap")
    assert quiet["fidelity"]["verdict"] == "faithful", (quiet["fidelity"]["findings"], busy_neighbours())
    assert quiet["fidelity"]["model_deadline_rounds"] > 0 and quiet["fidelity"]["host_late"] == 0
    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(3 * (os.cpu_count() or 1))]
    try:
        loaded, decisions = fly(tmp_path / "loaded.mcap")
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait(timeout=10)
    fidelity = loaded["fidelity"]
    if fidelity["verdict"] == "faithful":
        assert decisions == reference
    else:
        assert fidelity["verdict"] == "degraded" and fidelity["findings"] and fidelity["at_risk"]
        assert fidelity["host_late"] + fidelity["host_deadline_rounds"] + fidelity["host_skips"] \
            + fidelity["host_admitted"] > 0
        changed = [step for (agent, step) in reference if decisions.get((agent, step)) != reference[(agent, step)]]
        assert min(changed, default=99) >= min(step for _, step in fidelity["at_risk"])  # nothing changed earlier


def threads_while_flying(tmp_path: Path) -> int:
    """The most threads an agent process of a small swarm ran, ZENOH_RUNTIME unset."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    out = tmp_path / "threads.mcap"
    flying = subprocess.Popen(command("swarm", "--n", "3", "--k", "3", "--loss", "1", "--deadline", "1",
                                      "--dilation", "1", "--out", out), env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        work = out.parent / f".{out.stem}.parts"
        wait_for(lambda: len(agents_of(work)) == 3, 60, "three agent processes")
        most = 0
        for _ in range(10):
            most = max([most] + [len(list(Path(f"/proc/{p}/task").glob("*"))) for p in agents_of(work)
                                 if Path(f"/proc/{p}/task").exists()])
            time.sleep(0.2)
        return most
    finally:
        assert flying.wait(timeout=120) == 0


def test_an_agent_process_runs_zenoh_on_one_runtime_thread(tmp_path):
    # 8 and the flusher; with Zenoh's own runtimes (ZENOH_RUNTIME), five workers more: 13 to 14 (docs/performance.md)
    assert 0 < threads_while_flying(tmp_path) <= 10
