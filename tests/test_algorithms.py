"""The four algorithms, voting, and the paper's Figure 3 on hand-built points."""

import json
import math

import pytest
from conftest import cli

from geomav.analysis.figure3 import arrangement, figure3
from geomav.core.algorithms import Algorithm, decide, own_majority, queried, share
from geomav.core.recognition import Reply
from geomav.core.voting import adopt
from geomav.errors import InputError

pytestmark = pytest.mark.fast

S = ((0.0, 0.0), 100.0)
V = (1.0, 0.0)  # waypoint on S: (100, 0)


def fig3(n: int, faulty: int, jitter: float = 0.0):
    """The paper's arrangement: n MAVs, faulty of them on S' (pushed jitter metres off it), which
    crosses S at two correct places."""
    reliable, wrong_points, wrong = arrangement(n, faulty)
    scale = (wrong.radius + jitter) / wrong.radius
    pushed = [(wrong.centre[0] + (x - wrong.centre[0]) * scale, wrong.centre[1] + (y - wrong.centre[1]) * scale)
              for x, y in wrong_points]
    return reliable + pushed, (wrong.centre, wrong.radius)


def test_figure_3a_the_swarm_picks_S():
    points, _ = fig3(11, 3)
    decision = decide(points, V, sigma=0.5)
    assert decision.support == 8 and not decision.tied
    assert math.dist(decision.waypoint, (100.0, 0.0)) < 1e-6


@pytest.mark.parametrize("reading, outcomes, counts", [
    ("points", ["S", "S"], [(8, 5), (5, 5)]),  # (b): a tie of points, won here by S on the tie-break
    ("paper", ["S", "S'"], [(6, 5), (3, 5)]),  # "majority rule (six MAVs)", "majority rule (five MAVs)"
])
def test_figure_3_under_both_readings(capsys, reading, outcomes, counts):
    figure = figure3(reading)
    assert [p.outcome for p in figure.panels] == outcomes
    assert [(p.for_s, p.for_s_prime) for p in figure.panels] == counts
    assert [p.tied for p in figure.panels] == [False, reading == "points"]
    code, out, _ = cli(capsys, "model", "--figure", "3", "--reading", reading, "--json")
    assert code == 0 and [p["outcome"] for p in json.loads(out)["panels"]] == outcomes


def test_figure_3b_is_a_tie_broken_by_the_tighter_fit():
    points, (centre, radius) = fig3(8, 3)
    decision = decide(points, V, sigma=0.5)
    assert decision.support == 5 and decision.tied
    # decoys pushed 0.3 m off S': S is now the tighter fit and wins the tie
    points, _ = fig3(8, 3, jitter=0.3)
    points = points[:5] + [(x + 0.3 * ((-1) ** i), y) for i, (x, y) in enumerate(points[5:])]
    decision = decide(points, V, sigma=0.5)
    assert decision.tied and math.dist(decision.circle.centre, S[0]) < 0.5


def test_too_few_points_decide_nothing():
    assert decide([(0, 0), (1, 0)], V, 1.0) is None


def _replies(*points):
    return [Reply(i, p) for i, p in enumerate(points)]


def test_algorithm_1_shares_its_one_indicator():
    alg = Algorithm(1, indicator=2)
    assert queried(alg, 5) == [2]
    assert share(alg, 0, [Reply(2, (1.0, 2.0))], 1.0).points == [Reply(2, (1.0, 2.0))]
    assert share(alg, 0, [], 1.0).reason == "no reply"


def test_algorithm_2_shares_the_own_majority():
    alg = Algorithm(2)
    replies = _replies((0, 0), (50, 50), (0.5, 0), (0, 0.5))
    shared = share(alg, 3, replies, sigma=1.0).points
    assert len(shared) == 1 and shared[0].indicator == -1
    assert math.dist(shared[0].point, (0.5 / 3, 0.5 / 3)) < 1e-9


def test_own_majority_tie_goes_to_the_lowest_indicator():
    replies = [Reply(1, (50, 50)), Reply(0, (0, 0))]
    assert own_majority(replies, 1.0) == ((0.0, 0.0), 1)


def test_algorithm_3_shares_everything_from_n_prime_and_i_prime():
    alg = Algorithm(3, members=(0, 2), indicators=(1, 3))
    assert queried(alg, 5) == [1, 3]
    replies = [Reply(3, (1, 1)), Reply(1, (2, 2))]
    assert [r.indicator for r in share(alg, 2, replies, 1.0).points] == [1, 3]
    assert share(alg, 1, replies, 1.0).reason == "not in N'"


def test_algorithm_4_abstains_at_or_below_the_threshold():
    alg = Algorithm(4, threshold=2)
    assert share(alg, 0, _replies((0, 0), (0, 0.1)), 1.0).points == []
    assert "not more than t=2" in share(alg, 0, _replies((0, 0), (0, 0.1)), 1.0).reason
    assert len(share(alg, 0, _replies((0, 0), (0, 0.1), (9, 9)), 1.0).points) == 1


def test_algorithm_parameters_are_checked():
    with pytest.raises(InputError):
        Algorithm(5).check(5, 3)
    with pytest.raises(InputError):
        Algorithm(1, indicator=3).check(5, 3)
    with pytest.raises(InputError):
        Algorithm(3, members=(7,)).check(5, 3)
    with pytest.raises(InputError, match="distinct"):
        Algorithm(3, indicators=(1, 1)).check(5, 3)


def test_adopt_takes_the_largest_group_and_ties_go_to_the_lowest_sender():
    votes = {0: (0.0, 0.0), 1: (100.0, 0.0), 2: (100.5, 0.0), 3: None}
    adoption = adopt(votes, tolerance=5.0)
    assert adoption.waypoint == (100.0, 0.0) and adoption.support == 2 and adoption.votes == 3
    assert adopt({4: (0.0, 0.0), 2: (50.0, 0.0)}, 5.0).waypoint == (50.0, 0.0)
    assert adopt({0: None}, 5.0).waypoint is None
