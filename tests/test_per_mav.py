"""Each MAV its own p (the paper's §4.1), and algorithm 4's t picked by Eq. 5."""

import json
import math

import msgspec
import numpy as np
import pytest
from conftest import cli, faithfully, geomav

from geomav.analysis.history import load
from geomav.analysis.theory import binomial_pmf, chernoff_threshold, eq5, exact_error
from geomav.core.algorithms import algorithm
from geomav.core.recognition import sense
from geomav.sim.engine import fly
from geomav.worldgen import WorldError, default_indicators, generate, load_world, save_world
from geomav.worldgen.model import WORLD_VERSION, decode_world, encode_world


@pytest.mark.fast
def test_a_spread_gives_each_mav_its_own_p_around_the_indicator_s_seeded():
    world = generate(3, 40, 3, default_indicators(3, p=0.3), p_spread=0.1)
    p = np.array(world.p_by_mav)
    assert p.shape == (40, 3) and np.all(np.abs(p - 0.3) <= 0.1) and len(np.unique(p)) == p.size
    assert abs(p.mean() - 0.3) < 0.02 and world.mean_p() == pytest.approx(p.mean(axis=0).tolist())
    assert generate(3, 40, 3, default_indicators(3, p=0.3), p_spread=0.1) == world
    assert generate(4, 40, 3, default_indicators(3, p=0.3), p_spread=0.1).p_by_mav != world.p_by_mav
    same = generate(3, 40, 3, default_indicators(3, p=0.3))
    assert same.p_by_mav is None and same.waypoints == world.waypoints  # the spread moves no geometry
    clipped = np.array(generate(3, 40, 3, default_indicators(3, p=0.05), p_spread=0.2).p_by_mav)
    assert clipped.min() == 0.0 and clipped.max() <= 0.25


@pytest.mark.fast
def test_a_world_file_holds_the_matrix_and_refuses_a_malformed_one(tmp_path):
    world = generate(3, 4, 2, default_indicators(2, p=0.2), p_spread=0.1)
    save_world(world, tmp_path / "w.json")
    assert load_world(tmp_path / "w.json") == world and world.version == WORLD_VERSION == 3
    raw = msgspec.json.decode(encode_world(world))
    for bad in ([[0.1, 0.2]] * 3, [[0.1]] * 4, [[0.1, 1.5]] * 4):
        with pytest.raises(WorldError, match="p_by_mav needs 4 rows"):
            decode_world(msgspec.json.encode({**raw, "p_by_mav": bad}))
    older = {key: value for key, value in raw.items() if key != "p_by_mav"} | {"version": 2}
    assert decode_world(msgspec.json.encode(older)).p_by_mav is None  # a version-2 world reads as before


@pytest.mark.fast
def test_recognition_takes_each_mav_s_own_p():
    world = generate(2, 6, 2, default_indicators(3, p=0.5, q=1.0))
    world = msgspec.structs.replace(world, p_by_mav=[[0.0] * 3, [1.0] * 3] * 3)
    places = world.steps[0].places
    for seed in range(20):
        for u, (_, replies) in enumerate(sense(world, seed, 1, range(6), [world.search_area(1)] * 6, [0, 1, 2])):
            right = [math.dist(r.point, places[u].position) < 20 for r in replies]
            assert len(right) == 3 and all(right) == (u % 2 == 0) and any(right) == (u % 2 == 0)


@pytest.mark.fast
def test_the_exact_model_over_each_mav_s_p():
    rows = [[0.1, 0.2, 0.3]] * 9
    for number in (1, 2, 3, 4):
        assert exact_error(number, 9, rows[0], 0.9, by_mav=rows) == pytest.approx(exact_error(number, 9, rows[0], 0.9))
    # half the swarm never wrong, half always: algorithm 1 is right iff the right half wins the circle
    split = [[0.0]] * 5 + [[1.0]] * 4
    assert exact_error(1, 9, [0.5], by_mav=split) == 0.0  # 5 right points against 4
    assert exact_error(1, 9, [0.5], by_mav=split[::-1][:4] + [[1.0]] + split[:4]) == 1.0  # 4 against 5


@pytest.mark.fast
def test_a_per_mav_world_flies_on_the_engine_as_its_exact_model_says():
    """Step 1 of fresh missions of a world whose MAVs differ: the engine's error against the exact
    model over the very matrix (99 % interval)."""
    wrong = 0
    missions = 400
    for seed in range(missions):
        world = generate(seed, 9, 2, default_indicators(3, p=0.25), p_spread=0.2)
        wrong += not fly(world, algorithm(2), seed).success
    expected = np.mean([exact_error(2, 9, [0.25] * 3, by_mav=generate(s, 9, 2, default_indicators(3, p=0.25),
                                                                      p_spread=0.2).p_by_mav)
                        for s in range(0, missions, 20)])
    assert abs(wrong / missions - expected) < 2.58 * math.sqrt(expected * (1 - expected) / missions) + 0.01


@pytest.mark.fast
def test_chernoff_picks_the_largest_t_whose_bound_on_the_left_out_holds():
    t = chernoff_threshold(10, 0.9, 0.05)
    assert t == 4 and eq5(10, 0.1, 10 - 1 - t) <= 0.05 < eq5(10, 0.1, 10 - 1 - (t + 1))
    assert binomial_pmf(10, 0.9)[:t + 1].sum() <= 0.05  # the bound holds: few are left out
    assert chernoff_threshold(10, 0.5, 0.05) is None and chernoff_threshold(10, 0.5, 0.3) == 0
    assert chernoff_threshold(10, 1.0, 0.05) == 8  # Eq. 5 needs m - 1 - t > lambda = 0


@pytest.mark.fast
def test_model_prints_the_t_it_picks_and_the_model_of_a_world(tmp_path, capsys):
    code, text, err = cli(capsys, "model", "--algorithm", "4", "--m", "10", "--q", "0.9", "--t", "chernoff:0.05",
                          "--json")
    out = json.loads(text)
    assert code == 0 and out["t"] == 4 and out["chernoff"] == 0.05 and "t = 4, picked by Eq. 5" in err
    code, _, err = cli(capsys, "model", "--algorithm", "4", "--m", "10", "--q", "0.5", "--t", "chernoff:0.05")
    assert code == 2 and err.startswith("geomav: error: Eq. 5 bounds no t") and len(err.strip().splitlines()) == 1
    world = generate(3, 9, 3, default_indicators(3, p=0.3), p_spread=0.15)
    save_world(world, tmp_path / "w.json")
    code, text, _ = cli(capsys, "model", "--world", tmp_path / "w.json", "--algorithm", "2", "--json")
    out = json.loads(text)
    assert code == 0 and out["by_mav"] and out["n"] == 9 and out["p"] == pytest.approx(world.mean_p())
    assert out["exact"] == pytest.approx(exact_error(2, 9, world.mean_p(), out["q"], by_mav=world.p_by_mav))
    code, _, err = cli(capsys, "model", "--world", tmp_path / "w.json", "--n", "5")
    assert code == 2 and "--n cannot be combined with --world" in err


@pytest.mark.swarm
def test_a_per_mav_world_flies_in_the_swarm_as_on_the_engine_with_its_t_picked_and_recorded(tmp_path):
    world = generate(5, 6, 4, default_indicators(5, p=0.25, q=0.9), p_spread=0.2)
    save_world(world, tmp_path / "w.json")
    out = tmp_path / "run.mcap"
    flown = faithfully(lambda more: geomav("swarm", "--world", tmp_path / "w.json", "--algorithm", "4", "--threshold",
                                           "chernoff:0.3", "--loss", "0.2", "--deadline", "0.5", "--seed", "5",
                                           "--out", out, "--json", *more))
    assert flown.returncode == 0, flown.stderr
    picked = chernoff_threshold(5, 0.9, 0.3)
    assert f"algorithm 4's t = {picked}, picked by Eq. 5 at eps 0.3 (m = 5, q = 0.9)" in flown.stderr
    history = load(out)
    assert history.world.p_by_mav == world.p_by_mav
    assert (history.params.algorithm.threshold, history.params.algorithm.chernoff) == (picked, 0.3)
    checked = json.loads(geomav("check", out, "--engine", "--json").stdout)
    assert checked["ok"] and checked["engine"]["compared"] == 6 * 3 and checked["engine"]["differences"] == []
    assert "each MAV its own p" in geomav("info", out).stdout
