"""The plug-in point: a researcher's own sharing rule in the engine, the swarm, the audit and what-if."""

import json
from pathlib import Path

import pytest
from conftest import cli, geomav

import geomav as api
from geomav.bus.messages import Abstain, RefPoint

HERE = Path(__file__).parent
RULE = "rules:unanimous"


@pytest.mark.fast
def test_a_rule_that_agrees_with_algorithm_2_decides_as_it_does_on_the_engine():
    # without wrong replies every MAV's replies agree, so the rule shares what algorithm 2 shares
    world = api.generate(5, 7, 4, api.default_indicators(3, p=0.0, q=1.0))
    plugged = api.fly(world, api.algorithm(RULE), seed=5)
    assert plugged.steps == api.fly(world, api.algorithm(2), seed=5).steps and plugged.success


@pytest.mark.swarm
def test_a_rule_runs_in_a_process_swarm_and_its_recording_audits(tmp_path, monkeypatch, capsys):
    out = tmp_path / "plugged.mcap"
    result = geomav("swarm", "--n", "5", "--k", "3", "--m", "3", "--p", "0.5", "--seed", "2", "--algorithm", RULE,
                    "--deadline", "0.5", "--out", out, "--json", cwd=HERE)  # rules.py is found in the working folder
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["algorithm"] == RULE
    history = api.load(out)
    assert history.params.algorithm.rule == RULE
    shares = [s.message for _, s in history.sent if isinstance(s.message, (RefPoint, Abstain))]
    # with p = 0.5 most MAVs get disagreeing replies, and abstain as the rule says; the others share one point
    assert any(isinstance(m, Abstain) and m.reason == "the replies disagree" for m in shares)
    assert all(m.indicator == -1 and m.count == 1 for m in shares if isinstance(m, RefPoint))
    assert api.audit(history).ok
    monkeypatch.chdir(HERE)
    code, text, _ = cli(capsys, "whatif", out, "--loss", "0.3", "--json")
    assert code == 0 and json.loads(text)["algorithm"] == RULE


@pytest.mark.parametrize("spec, message", [
    ("rules:missing", "rules has no function missing"), ("no_such_rules:f", "cannot import no_such_rules"),
    (":f", "module:function"),
])
@pytest.mark.fast
def test_a_rule_that_cannot_be_had_is_an_input_error(tmp_path, monkeypatch, capsys, spec, message):
    monkeypatch.chdir(HERE)
    code, _, err = cli(capsys, "swarm", "--n", "3", "--k", "2", "--algorithm", spec, "--out", tmp_path / "x.mcap")
    assert code == 2 and message in err and not list(tmp_path.iterdir())
