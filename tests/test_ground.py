"""The engine as ground truth: `check --engine` flies a recorded mission again on the in-process
engine and compares the decisions one by one (geomav.sim.ground)."""

from __future__ import annotations

import json

import msgspec
import pytest
from conftest import RECORDINGS, cli, geomav

import geomav as api
from geomav.sim.ground import against_engine


def golden(version: int) -> api.History:
    return api.load(RECORDINGS / f"golden-v{version}.mcap")


@pytest.mark.fast
@pytest.mark.parametrize("version", [4, 5, 9])
def test_a_faithful_golden_took_the_engines_decisions(version):
    history = golden(version)
    engine = against_engine(history)
    assert engine.ok and engine.compared == len(history.decisions) and not engine.not_modelled


@pytest.mark.fast
@pytest.mark.parametrize(("version", "why"), [(6, "no processes to crash-restart, kill"), (8, "batches"),
                                              (10, "latency"), (3, "did not fly")])
def test_a_run_the_engine_cannot_model_is_said_so_and_not_compared(version, why):
    engine = against_engine(golden(version))
    assert why in engine.not_modelled and engine.compared == 0 and engine.ok


@pytest.mark.fast
def test_a_decision_the_engine_did_not_take_is_a_difference(capsys):
    history = golden(9)
    t, first = history.decisions[0]
    moved = msgspec.structs.replace(first, adopted=(first.adopted[0] + 1e-3, first.adopted[1]))
    engine = against_engine(msgspec.structs.replace(history, decisions=[(t, moved), *history.decisions[1:]]))
    assert not engine.ok and [(d.agent, d.step) for d in engine.differences] == [(first.agent, first.step)]
    assert engine.differences[0].recorded != engine.differences[0].engine
    code, out, _ = cli(capsys, "check", RECORDINGS / "golden-v10.mcap", "--engine")
    assert code == 0 and "not checked: engine: the engine cannot fly this run alike: latency" in out
    code, out, _ = cli(capsys, "check", RECORDINGS / "golden-v9.mcap", "--engine", "--json")
    assert code == 0 and json.loads(out)["engine"]["compared"] == 15


@pytest.mark.swarm
@pytest.mark.alone  # it asserts the host kept up
def test_a_faithful_swarm_at_20_percent_loss_takes_the_engines_decisions(tmp_path):
    out = tmp_path / "lossy.mcap"
    result = geomav("swarm", "--n", "30", "--k", "4", "--seed", "4", "--loss", "0.2", "--deadline", "1", "--out", out,
                    "--json", timeout=300)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["fidelity"]["verdict"] == "faithful"
    checked = geomav("check", out, "--engine", "--json", timeout=120)
    report = json.loads(checked.stdout)
    assert checked.returncode == 0 and report["engine"]["compared"] == 30 * 3 and report["engine"]["differences"] == []
