"""The tiers hold: every case has exactly one, and only a swarm or netns case flies agent processes, so
that `pytest -m fast` stays fast however the suite grows."""

import tomllib
from pathlib import Path

import conftest
import pytest
from conftest import cli, swarm

import geomav as api
from geomav.mission import RunParams, save_mission
from geomav.runtime.layout import SwarmOptions, mission_of

pytestmark = pytest.mark.fast
pytest_plugins = ["pytester"]

PYPROJECT = Path(__file__).parent.parent / "pyproject.toml"


def _tiered(pytester: pytest.Pytester) -> None:
    """A project of its own with this suite's tier hooks and the markers pyproject.toml registers."""
    options = tomllib.loads(PYPROJECT.read_text())["tool"]["pytest"]["ini_options"]
    markers = ", ".join(f'"{m}"' for m in options["markers"])
    pytester.makepyprojecttoml(f'[tool.pytest.ini_options]\naddopts = "--strict-markers"\nmarkers = [{markers}]\n')


def test_a_case_with_no_tier_or_two_fails_the_session_naming_it(pytester):
    _tiered(pytester)
    pytester.makepyfile(test_some="""
        import pytest

        def test_untiered():
            pass

        @pytest.mark.fast
        @pytest.mark.swarm
        def test_twice():
            pass

        @pytest.mark.fast
        @pytest.mark.parametrize("x", [1, pytest.param(2, marks=pytest.mark.swarm)])
        def test_fine_and_not(x):
            pass
    """)
    result = pytester.runpytest("-m", "fast", plugins=[conftest])  # deselecting does not hide them
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    result.stderr.fnmatch_lines(["*exactly one tier marker of fast, swarm, netns, packaging*none or several:",
                                 "*test_some.py::test_untiered: none", "*test_some.py::test_twice: fast, swarm",
                                 "*test_some.py::test_fine_and_not[[]2[]]: fast, swarm"])
    assert "test_fine_and_not[1]" not in result.stderr.str()
    pytester.makepyfile(test_some="import pytest\npytestmark = pytest.mark.fsat\ndef test_typo():\n    pass\n")
    result = pytester.runpytest(plugins=[conftest])
    assert result.ret == pytest.ExitCode.INTERRUPTED and "'fsat' not found in `markers`" in result.stdout.str()


def test_only_a_swarm_or_netns_case_may_fly(pytester):
    _tiered(pytester)
    pytester.makepyfile(test_fly="""
        import pytest
        from conftest import command

        @pytest.mark.fast
        def test_fast():
            command("swarm", "--n", "3")

        @pytest.mark.packaging
        def test_packaging():
            command("router")

        @pytest.mark.swarm
        def test_swarm():
            assert command("sweep", "--n", "3")[-3:] == ["sweep", "--n", "3"]

        @pytest.mark.netns
        def test_netns():
            assert command("agent")[-1] == "agent"

        @pytest.mark.fast
        def test_not_flying():
            assert command("audit", "x.mcap")[-2:] == ["audit", "x.mcap"]
    """)
    result = pytester.runpytest(plugins=[conftest])
    result.assert_outcomes(passed=3, failed=2)
    result.stdout.fnmatch_lines([
        ("*`geomav swarm` flies agent processes in test_fly.py::test_fast, marked fast: only a case marked swarm or "
         "netns may (see the markers in pyproject.toml)"),
        "*`geomav router` opens a Zenoh router in test_fly.py::test_packaging, marked packaging: *"])


def test_a_fast_case_that_flies_fails_before_anything_flies(tmp_path, capsys):
    from geomav.studies import sweep

    world = api.generate(1, 3, 2, api.default_indicators(2))
    params = RunParams("grounded", 1, api.algorithm(2))
    mission_file = tmp_path / "mission.json"  # a mission the agent verb takes, as the spawner writes it
    save_mission(mission_of(world, params.check(world), tmp_path, [(0,), (1,), (2,)], [1, 2, 3], SwarmOptions()),
                 mission_file)
    attempts = [  # the conftest helper, the API, the CLI in this process, the sweep's process path, the sweep
        ("`geomav swarm`", lambda: swarm(tmp_path, "grounded", "--n", "3", "--k", "2")),
        ("run_swarm", lambda: api.run_swarm(world, params, tmp_path / "api.mcap")),
        ("run_swarm", lambda: cli(capsys, "swarm", "--n", "3", "--k", "2", "--out", tmp_path / "cli.mcap")),
        ("run_swarm", lambda: sweep.run_swarm(world, params, tmp_path / "sweep.mcap")),
        ("run_swarm", lambda: cli(capsys, "sweep", "--algorithms", "2", "--loss", "0", "--runs", "1", "--n", "3",
                                  "--k", "2", "-o", tmp_path / "sweep")),
        ("an agent's flight", lambda: cli(capsys, "agent", "--mission", mission_file, "--id", "0")),
    ]
    for what, attempt in attempts:
        with pytest.raises(pytest.fail.Exception, match=f"^{what} .*marked fast: only a case marked swarm"):
            attempt()
    assert not list(tmp_path.rglob("*.mcap")) and not list(tmp_path.glob(".*.parts"))  # nothing flew
