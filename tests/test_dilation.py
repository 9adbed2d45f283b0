"""Time dilation: the mission's clock D times slower than the host's, everything on it scaling, and
the factor --dilation auto picks."""

from __future__ import annotations

import json

import pytest
from conftest import cli, geomav

import geomav as api
from geomav.analysis.check import check
from geomav.core.algorithms import algorithm
from geomav.mission import RunParams
from geomav.runtime import clock as clocks
from geomav.runtime.dilation import needed, receptions
from geomav.worldgen import default_indicators, generate


class Host:
    """The host's clocks, moved by hand."""

    def __init__(self) -> None:
        self.now, self.slept = 100.0, 0.0

    def monotonic(self) -> float:
        return self.now

    def time_ns(self) -> int:
        return round(self.now * 1e9)

    def sleep(self, seconds: float) -> None:
        self.slept += seconds


@pytest.mark.fast
def test_a_dilated_clock_runs_d_times_slower_from_the_runs_epoch(monkeypatch):
    host = Host()
    for name in ("monotonic", "time_ns", "sleep"):
        monkeypatch.setattr(clocks.time, name, getattr(host, name))
    clock = clocks.clock_of(4.0, epoch_ns=round(90 * 1e9))
    start, stamped = clock.monotonic(), clock.time_ns()
    assert stamped == round(92.5 * 1e9)  # 10 s of the host's since the epoch: 2.5 of the mission's
    host.now += 8.0
    assert clock.monotonic() - start == pytest.approx(2.0) and clock.time_ns() - stamped == round(2e9)
    clock.sleep(0.5)
    assert host.slept == pytest.approx(2.0) and clock.wall_s(3.0) == 12.0
    assert clocks.clock_of(1.0, 0) is clocks.SYSTEM


@pytest.mark.fast
def test_auto_dilation_grows_with_the_load_and_shrinks_with_the_deadline():
    def factor(n: int, per_process: int = 1, deadline: float = 3.0, alg: int = 2, speed: float = 1.0,
               routers: int | None = None) -> float:
        world = generate(seed=1, n=n, k=3, indicators=default_indicators(5))
        hub = {} if routers is None else {"routers": routers}
        params = RunParams("auto", 1, algorithm(alg), deadline=deadline, **hub).check(world)
        return needed(world, params, per_process, 2, speed)

    assert factor(5) == factor(30) == 1.0  # a light run needs none
    assert factor(300, 10) > 1 and factor(300, 10) % 0.5 == 0
    assert factor(300, 10, routers=0) < factor(300, 1, routers=0)  # through agent routers, inside a process is cheaper
    assert factor(300, 10) == factor(300, 1) < factor(300, 1, routers=0)  # the hub: as cheap either way
    assert factor(90, alg=3) > factor(90, alg=2)  # five points a MAV, not one
    assert factor(300, 10, deadline=12.0) < factor(300, 10) and factor(300, 10, speed=2.0) > factor(300, 10)
    world = generate(seed=1, n=10, k=3, indicators=default_indicators(5))
    assert receptions(world, RunParams("r", 1, algorithm(3)).check(world)) == 10 * 9 * 5


@pytest.mark.fast
@pytest.mark.parametrize("flag", ["0.5", "fast", "inf"])
def test_a_bad_dilation_is_a_usage_error(capsys, flag):
    code, _, err = cli(capsys, "swarm", "--n", "3", "--dilation", flag)
    assert code == 2 and "--dilation" in err and len(err.strip().splitlines()) == 1


@pytest.mark.swarm
@pytest.mark.alone  # it asserts the host kept up
def test_a_dilated_run_speaks_modelled_seconds_and_keeps_its_factor(tmp_path):
    out = tmp_path / "slow.mcap"
    result = geomav("swarm", "--n", "4", "--k", "3", "--seed", "2", "--loss", "1", "--deadline", "0.4",
                    "--dilation", "3", "--out", out, "--json", timeout=120)
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["fidelity"]["dilation"] == 3.0 and summary["fidelity"]["verdict"] == "faithful"
    history = api.load(out)
    assert history.params.dilation == 3.0 and check(history).ok  # deadlines met on the mission's clock
    ready = min(t for t, e in history.lifecycle if e.event == "ready")
    last = max(t for t, d in history.decisions)
    modelled = (last - ready) / 1e9
    sched = history.schedule(history.params.deadline)
    assert sched.vote_end(2) - 0.3 <= modelled <= sched.vote_end(2) + 0.3  # every round waited out its deadline
    assert summary["wall_s"] > 2 * modelled  # on the host's clock, three times as long
