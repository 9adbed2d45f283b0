"""The paper's Figure 7 as its authors simulated it: their error tables, their p draw, their boxes."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import cli

from geomav.analysis.theory import binomial_pmf, paper_error, voting_q
from geomav.studies.authors import MS, P_VALUES, AuthorsSetup, Box, model_rates, step_draws

pytestmark = pytest.mark.fast
TABLES = json.loads((Path(__file__).parent / "data" / "authors-error-tables.json").read_text())
SLIP = ("1", "70", 0.5)  # the table has 0.452481; its twin, algorithm 3 at n = 10, m = 7 (70 points too), 0.452487


def test_the_model_is_the_authors_tables_to_their_six_decimals():
    assert TABLES["p"] == list(P_VALUES)
    checked = 0
    for number, table in TABLES["algorithms"].items():
        assert table["m"] == MS[int(number)]
        for n, row in table["rows"].items():
            for p, value in zip(TABLES["p"], row, strict=True):
                error = paper_error(int(number), int(n), table["m"], p)
                if (number, n, p) == SLIP:
                    assert value == 0.452481 and TABLES["algorithms"]["3"]["rows"]["10"][-1] == round(error, 6)
                else:
                    assert error == pytest.approx(value, abs=5.1e-7), (number, n, p)
                checked += 1
    assert checked == 4 * 9 * 11


def test_each_step_draws_its_p_uniformly_from_the_eleven_values_and_the_same_on_every_call():
    setup = AuthorsSetup(repetitions=40, iterations=1000)
    index, u = step_draws(setup, 2, 30, setup.repetitions)
    assert index.shape == u.shape == (40, 1000) and index.min() == 0 and index.max() == len(P_VALUES) - 1
    counts = np.bincount(index.ravel(), minlength=len(P_VALUES))
    assert np.all(np.abs(counts / index.size - 1 / 11) < 0.005)  # 40 000 draws: 5 sigma is 0.0075 of 1/11's share
    again, _ = step_draws(setup, 2, 30, 3)
    assert np.array_equal(again, index[:3])  # a step's p depends on the step alone
    assert not np.array_equal(step_draws(setup, 3, 30, 3)[0], index[:3])  # each algorithm draws its own


# medians read off the published figure (figures/Montecarlo-results.png), to the 0.002 its grid allows
PUBLISHED = {(1, 10): 0.914, (1, 90): 0.943, (2, 10): 0.943, (2, 90): 0.957, (3, 10): 0.940, (3, 90): 0.956,
             (4, 10): 0.960, (4, 20): 0.985, (4, 30): 0.984, (4, 90): 0.996}


def test_the_model_series_has_the_published_medians():
    setup = AuthorsSetup()
    for (number, n), median in PUBLISHED.items():
        rates = model_rates(setup, number, n)
        assert rates.shape == (100,) and Box.of(rates).median == pytest.approx(median, abs=0.004), (number, n)
    # and it is what the tables say on average: 1 - the mean error over the eleven p
    mean = 1 - np.mean([paper_error(1, 10, 1, p) for p in P_VALUES])
    assert model_rates(setup, 1, 10).mean() == pytest.approx(mean, abs=3 * np.sqrt(mean * (1 - mean) / 100_000))


def test_algorithm_4_flies_where_half_its_mavs_vote():
    for m in (3, 5, 10):
        q = voting_q(m, m // 2)
        assert binomial_pmf(m, q)[m // 2 + 1:].sum() == pytest.approx(0.5, abs=1e-9) and 0 < q < 1


def test_the_figure_and_its_json_from_the_command_line(tmp_path, capsys):
    args = ["montecarlo", "--figure", "7", "--p-draw", "authors", "--n", "10,20", "--repetitions", "8",
            "--iterations", "12", "--emulated", "5", "--json"]
    code, text, _ = cli(capsys, *args, "--jobs", "1", "-o", tmp_path / "one.png")
    report = json.loads(text)
    assert code == 0 and report["kind"] == "figure7-authors" and (tmp_path / "one.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "one.json").read_text()) == report
    points = report["points"]
    assert [(pt["algorithm"], pt["n"], pt["m"]) for pt in points] == [(a, n, MS[a]) for a in MS for n in (10, 20)]
    for pt in points:
        assert len(pt["model_rates"]) == 8 and pt["model"]["q1"] <= pt["model"]["median"] <= pt["model"]["q3"]
        assert len(pt["emulation_rates"]) == 5 and pt["steps"] == 60
        assert pt["low"] <= pt["success"] <= pt["high"] and pt["successes"] == round(pt["success"] * 60)
        assert pt["success"] == pytest.approx(np.mean(pt["emulation_rates"]))
        if pt["algorithm"] == 4:  # about half vote
            assert pt["q"] == pytest.approx(voting_q(10, 5)) and 0.3 * pt["n"] < pt["voters"] < 0.7 * pt["n"]
        else:
            assert pt["q"] == 1.0
    # the same on two processes: the result does not depend on who flew what
    code, text, _ = cli(capsys, *args, "--jobs", "2", "-o", tmp_path / "two.png")
    assert code == 0 and {**json.loads(text), "wall_s": 0} == {**report, "wall_s": 0}


@pytest.mark.parametrize("flags", [["--p-draw", "authors"], ["--figure", "7", "--p-draw", "authors", "--loss", "0.2"],
                                   ["--figure", "7", "--p-draw", "authors", "--m", "4"],
                                   ["--figure", "7", "--p-draw", "authors", "--emulated", "5", "--repetitions", "3"],
                                   ["--figure", "7", "--p-draw", "authors", "--n", "2"],
                                   ["--figure", "7", "--p-draw", "authors", "--iterations", "0"],
                                   ["--figure", "7", "--emulated", "3"]])
def test_what_the_authors_draw_cannot_fly_is_an_input_error(tmp_path, capsys, flags):
    code, _, err = cli(capsys, "montecarlo", *flags, "-o", tmp_path / "x.png")
    assert code == 2 and err.startswith("geomav: error: ") and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.iterdir())
