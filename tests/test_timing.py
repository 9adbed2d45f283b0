"""The model's clock an agent keeps (geomav.core.timing), and the verdict read from what it measured
(geomav.analysis.fidelity): a late fate or a deadline the host caused is told from the model's."""

from __future__ import annotations

import msgspec
import pytest
from conftest import RECORDINGS

from geomav.analysis.check import check
from geomav.analysis.fidelity import fidelity
from geomav.analysis.history import History, load
from geomav.analysis.results import summarize
from geomav.bus.records import LATE, Nemesis
from geomav.core.timing import ModelClock

pytestmark = pytest.mark.fast

GOLDEN = RECORDINGS / "golden-v10.mcap"


def clock() -> ModelClock:
    ends = {"share": lambda step: 10.0 * step, "vote": lambda step: 10.0 * step + 5}
    return ModelClock(lambda step, kind: ends[kind](step), slack=1.0)


def test_the_model_clock_runs_with_the_hosts_between_boundaries_and_keeps_the_lag():
    c = clock()
    c.sync(2.0, 2.5)  # the host got to the round half a second after the model
    assert c.now(3.5) == 3.0


def test_a_complete_round_ends_in_the_model_when_its_last_message_arrived_there():
    c = clock()
    c.sync(2.0, 2.5)
    c.counted((1, "share"), 2.4)
    c.counted((1, "share"), 2.2)
    c.close((1, "share"), complete=True, real_s=3.9)
    assert c.ends[(1, "share")] == 2.4 and c.now(3.9) == 2.4 and c.now(4.0) == pytest.approx(2.5)
    assert not c.late((1, "share"), 2.4) and c.late((1, "share"), 2.41)


def test_a_round_at_its_deadline_ends_at_the_models_deadline_and_an_open_round_judges_by_the_schedule():
    c = clock()
    c.sync(9.5, 9.6)  # a quarter deadline at least, in the model as on the host
    c.close((1, "share"), complete=False, real_s=10.6)
    assert c.ends[(1, "share")] == 10.5
    assert c.late((1, "vote"), 15.01) and not c.late((1, "vote"), 14.9)  # not closed yet: its deadline


def test_the_golden_run_was_faithful_and_its_late_fates_are_the_models():
    history = load(GOLDEN)
    judged = fidelity(history)
    assert judged.verdict == "faithful" and judged.host_late == 0 and judged.model_late > 0
    assert judged.model_deadline_rounds > 0 and judged.measured > 0 and 0 <= judged.lag_p50_ms <= judged.lag_max_ms
    assert summarize(history).fidelity == judged and check(history).ok


def held_back(history: History) -> History:
    """The history as a host that held back the model's on-time messages would have left it: every
    late fate the host's."""
    received = [(t, msgspec.structs.replace(r, model_late=False) if r.fate == LATE else r) for t, r in history.received]
    return msgspec.structs.replace(history, received=received)


def test_late_fates_the_model_does_not_have_degrade_the_run_and_fail_the_check():
    history = held_back(load(GOLDEN))
    judged = fidelity(history)
    late = sum(r.fate == LATE for _, r in history.received)
    assert judged.verdict == "degraded" and judged.host_late == late and judged.model_late == 0
    deadline_rounds = sum(r.end == "deadline" for _, r in history.rounds)
    assert 0 < judged.host_deadline_rounds <= deadline_rounds and judged.at_risk
    assert judged.findings[0] == f"{late} deliveries late because of the host"
    report = check(history)
    assert not report.ok and report.invariants["fidelity"].violated == 1
    assert report.findings[0].invariant == "fidelity" and report.findings[0].what.startswith(f"host lag: {late} ")
    assert "DEGRADED by the host" in judged.line()


def test_what_a_paused_agent_saw_counts_as_the_models():
    history = held_back(load(GOLDEN))
    paused = [(0, Nemesis(u, "pause", "step 1", 1, 0.0)) for u in range(history.world.n)]
    judged = fidelity(msgspec.structs.replace(history, nemesis=paused))
    assert judged.verdict == "faithful" and judged.host_late == 0 and judged.model_late > 0


@pytest.mark.parametrize("version", range(1, 10))
def test_a_recording_before_version_10_has_an_unknown_fidelity_and_still_checks(version):
    history = load(RECORDINGS / f"golden-v{version}.mcap")
    assert fidelity(history).verdict == "unknown"
    report = check(history)
    assert report.ok and any(n.startswith("fidelity:") for n in report.not_checked)
