"""The error models, and the in-process engine held against them and against the process swarm."""

import itertools
import json
import math
import subprocess

import pytest
from conftest import command, faithfully

import geomav
from geomav.analysis.history import load
from geomav.analysis.stats import Z99, wilson
from geomav.analysis.theory import (
    binomial_pmf,
    circle_right,
    eq5,
    exact_error,
    lower_reply_bound,
    mav_share,
    model,
    paper_error,
    propose_threshold,
)
from geomav.bus.messages import Vote
from geomav.core.algorithms import Algorithm
from geomav.sim.engine import fly
from geomav.worldgen import default_indicators, generate
from geomav.worldgen.frame import to_local


def at_least(n, k, p):
    return sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k, n + 1))


@pytest.mark.fast
def test_paper_equations_as_written():
    n, m, p = 5, 3, 0.2
    mav = at_least(m, 2, 1 - p)
    assert paper_error(1, n, m, p) == pytest.approx(1 - at_least(n, 3, 1 - p))
    assert paper_error(2, n, m, p) == pytest.approx(1 - at_least(n, 3, mav))
    assert paper_error(3, n, m, p) == pytest.approx(1 - at_least(n * m, 8, 1 - p))
    assert paper_error(4, n, m, p) == pytest.approx(1 - at_least(3, 2, mav))  # MATLAB's round(5/2) = 3 voters


@pytest.mark.fast
def test_exact_equals_paper_where_the_rules_coincide():
    # odd n >= 7, every indicator replies: no ties, no three-point ambiguity
    for alg, n, m, p in [(1, 7, 3, 0.3), (2, 9, 3, 0.25), (3, 7, 3, 0.4), (1, 21, 1, 0.45)]:
        assert exact_error(alg, n, [p] * m) == pytest.approx(paper_error(alg, n, m, p), rel=1e-9)


@pytest.mark.fast
def test_a_tie_is_a_coin_flip_not_a_success():
    n, p = 8, 0.3
    tie = math.comb(8, 4) * 0.7**4 * 0.3**4
    assert exact_error(1, n, [p]) == pytest.approx(paper_error(1, n, 1, p) + tie / 2)


@pytest.mark.fast
def test_circle_rule_table():
    assert circle_right(5, 2) == 1 and circle_right(2, 5) == 0 and circle_right(4, 4) == 0.5
    assert circle_right(3, 2) == pytest.approx(1 / 10) and circle_right(3, 0) == 1 and circle_right(2, 0) == 0


@pytest.mark.fast
def test_mav_share_against_brute_force():
    ps, qs, t = [0.1, 0.3, 0.2, 0.4], [0.9, 0.8, 1.0, 0.7], 1
    right = wrong = 0.0
    for outcome in itertools.product((None, True, False), repeat=4):
        prob = math.prod((1 - q) if o is None else q * (1 - p if o else p)
                         for o, p, q in zip(outcome, ps, qs, strict=True))
        replies = [o for o in outcome if o is not None]
        if len(replies) <= t:
            continue
        c, w = replies.count(True), replies.count(False)
        if c > w or (c == w and replies[0]):
            right += prob
        else:
            wrong += prob
    assert mav_share(ps, qs, t) == pytest.approx((right, wrong))


@pytest.mark.fast
def test_algorithm_4_without_voters_is_an_error():
    # nobody has more than t = 2 of 3 replies when q is tiny: no voter, no circle
    assert exact_error(4, 5, [0.0] * 3, 0.05, threshold=2) > 0.99
    assert exact_error(4, 30, [0.0] * 3, 1.0, threshold=2) == 0.0


@pytest.mark.fast
def test_heterogeneous_indicators():
    ps = [0.05, 0.3, 0.45]
    assert exact_error(1, 9, ps, indicator=1) == pytest.approx(exact_error(1, 9, [0.3]))
    mixed = exact_error(3, 9, ps)
    assert exact_error(3, 9, [0.05] * 3) < mixed < exact_error(3, 9, [0.45] * 3)


@pytest.mark.fast
def test_stable_up_to_a_thousand_points():
    for p in (0.01, 0.3, 0.49):
        e = exact_error(3, 200, [p] * 5)
        assert 0 <= e <= 1 and math.isfinite(e)
    tiny = exact_error(3, 200, [0.3] * 5)
    assert 0 < tiny < 1e-30 and tiny >= paper_error(3, 200, 5, 0.3)  # not lost to 1 - (1 - e)
    assert paper_error(1, 1000, 1, 0.45) == pytest.approx(exact_error(1, 1000, [0.45]), rel=0.25)
    assert binomial_pmf(1000, 0.5).sum() == pytest.approx(1.0)


@pytest.mark.fast
def test_lower_bound_is_a_lower_bound_and_proposes_t():
    for m, q, t in [(5, 0.9, 2), (10, 0.7, 4), (20, 0.5, 6), (3, 1.0, 0)]:
        true = sum(math.comb(m, j) * q**j * (1 - q) ** (m - j) for j in range(t + 1, m + 1))
        assert lower_reply_bound(m, q, t) <= true
    t = propose_threshold(20, 0.9, 0.95)
    assert t is not None and lower_reply_bound(20, 0.9, t) >= 0.95 > lower_reply_bound(20, 0.9, t + 1)


@pytest.mark.fast
def test_eq5_is_the_papers_upper_bound():
    # by hand: lambda = 10 * 0.3 = 3, (3e/5)^5 e^-3 = 0.574573...
    assert eq5(10, 0.3, 5) == pytest.approx((3 * math.e / 5) ** 5 * math.exp(-3), rel=1e-12)
    assert eq5(10, 0.3, 5) == pytest.approx(0.57457, abs=5e-6)
    assert eq5(10, 0.3, 3) is None and eq5(10, 0.3, 2) is None  # only for t > lambda
    for m, q, t in [(10, 0.3, 5), (20, 0.2, 8), (6, 0.5, 4)]:
        true = sum(math.comb(m, j) * q**j * (1 - q) ** (m - j) for j in range(t + 1, m + 1))
        assert true <= eq5(m, q, t)
    assert model(4, 5, [0.3] * 10, 0.3, 5).eq5 == pytest.approx(0.57457, abs=5e-6)


@pytest.mark.fast
def test_algorithm_4_rounds_its_voters_half_up_as_matlab_does():
    # n = 5, m = 3, p = 0.3: a MAV errs with 0.216, three voters err with 3 * 0.216^2 * 0.784 + 0.216^3
    assert paper_error(4, 5, 3, 0.3) == pytest.approx(0.11981, abs=5e-6)
    assert paper_error(4, 9, 3, 0.3) == pytest.approx(1 - at_least(5, 3, 1 - 0.216), rel=1e-12)


@pytest.mark.parametrize("algorithm", [1, 2, 3, 4])
@pytest.mark.fast
def test_emulated_step_error_inside_99_percent_interval_of_the_exact_model(algorithm):
    n, m, p, runs = 9, 3, 0.3, 1500
    alg = Algorithm(algorithm, threshold=1)
    errors = 0
    for seed in range(runs):
        world = generate(seed, n, 2, default_indicators(m, p, 1.0), "coherent")
        errors += fly(world, alg, seed).steps[0].correct <= n / 2
    low, high = wilson(errors, runs, Z99)
    assert low <= exact_error(algorithm, n, [p] * m, 1.0, threshold=1) <= high


@pytest.mark.parametrize("algorithm, vote, quorum, adapt, loss, recovery", [
    ("2", "paper", None, None, "0", "none"), ("2", "paper", None, None, "0.3", "none"),
    ("4", "paper", "0.5", None, "0.3", "none"), ("3", "none", None, None, "0.3", "none"),
    ("1", "all", "0.6", None, "0.2", "none"), ("3", "paper", None, "0.5", "0.2", "none"),
    ("2", "paper", None, None, "0.4", "repeat:2"), ("4", "paper", "0.5", None, "0.3", "pull"),
    ("3", "paper", None, None, "0.4", "pull"),
])
@pytest.mark.swarm
def test_engine_and_process_swarm_make_the_same_decisions(tmp_path, algorithm, vote, quorum, adapt, loss, recovery):
    out = tmp_path / "run.mcap"
    extra = (["--quorum", quorum] if quorum else []) + (["--adapt", adapt, "--conditions", "changing"] if adapt else [])
    result = faithfully(lambda more: subprocess.run(
        command("swarm", "--n", "5", "--k", "4", "--m", "3", "--p", "0.3", "--seed", "21", "--algorithm", algorithm,
                "--vote", vote, *extra, "--loss", loss, "--recovery", recovery, "--deadline", "1", "--out", out,
                "--json", *more),
        capture_output=True, text=True, timeout=120,
    ))
    assert result.returncode == 0, result.stderr
    history = load(out)
    world = history.world
    alg = geomav.algorithm(algorithm, vote=vote, quorum=None if quorum is None else float(quorum),
                           adapt=None if adapt is None else float(adapt))
    mission = geomav.fly(world, alg, 21, geomav.Faults(geomav.Link(loss=float(loss))),
                         recovery=geomav.recovery(recovery))
    swarm = {(d.agent, d.step): d for _, d in history.decisions}
    assert all(d.share_end == "complete" or float(loss) for d in swarm.values())
    sent_from = {(s.message.sender, s.message.step): s.message.pos for _, s in history.sent}
    delivered = [sum(1 for _, r in history.received if r.fate == "delivered" and r.message.step == s.step)
                 for s in mission.steps]
    assert delivered == [s.delivered for s in mission.steps]  # the same messages reached the same receivers
    voted = {(s.message.sender, s.message.step) for _, s in history.sent if isinstance(s.message, Vote)}
    for step in mission.steps:
        for agent, adopted in enumerate(step.adopted):
            recorded = swarm[(agent, step.step)]
            assert math.dist(to_local(world.origin, sent_from[(agent, step.step)]), step.places[agent]) < 1e-6
            assert recorded.voter == ((agent, step.step) in voted)
            if adopted is None:
                assert recorded.adopted is None
            else:
                assert math.dist(to_local(world.origin, recorded.adopted), adopted) < 1e-6
        assert step.voters == sum(swarm[(a, step.step)].voter for a in range(world.n))
    assert json.loads(result.stdout)["reached"] == mission.reached
    assert geomav.audit(history).ok
