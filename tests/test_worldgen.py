import math

import msgspec
import numpy as np
import pytest
from conftest import cli

from geomav.core.recognition import sense
from geomav.worldgen import (
    LAYOUTS,
    WorldError,
    default_indicators,
    generate,
    load_world,
    portable,
    save_world,
)
from geomav.worldgen.frame import to_geo, to_local
from geomav.worldgen.model import decode_world

pytestmark = pytest.mark.fast


def _off(point, circle):
    return abs(math.dist(point, circle.centre) - circle.radius)


@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("n", [3, 8, 30, 90])
def test_world_invariants(layout, n):
    world = generate(seed=n, n=n, k=5, indicators=default_indicators(3), layout=layout)
    assert world.n == n and world.k == 5 and len(world.steps) == 4 and world.waypoints[0] == (0.0, 0.0)
    margin = max(8 * world.sigma, 10.0)
    for step in world.steps:
        s = step.circle
        assert all(_off(p.position, s) < 1e-6 for p in step.places)
        p_i = world.waypoints[step.index]
        assert math.dist(p_i, (s.centre[0] + s.radius * step.v[0], s.centre[1] + s.radius * step.v[1])) < 1e-9
        assert math.isclose(math.hypot(*step.v), 1) and math.isclose(math.hypot(*step.d), 1)
        # d_i points from p_{i-1} towards the search area around S_i
        prev = world.waypoints[step.index - 1]
        to_area = (s.centre[0] - prev[0], s.centre[1] - prev[1])
        assert math.isclose((to_area[0] * step.d[0] + to_area[1] * step.d[1]) / math.hypot(*to_area), 1)
        decoys = [q for p in step.places for q in p.decoys]
        assert all(_off(q, s) > margin for q in decoys)
        if layout == "scattered":
            assert step.decoy_circle is None and all(len(p.decoys) == 3 for p in step.places)
            continue
        s2 = step.decoy_circle
        assert all(_off(q, s2) < 1e-6 for q in decoys)
        on_both = [j for j, p in enumerate(step.places) if _off(p.position, s2) < 1e-6]
        assert len(on_both) == (2 if layout == "fig3" else 0)
        assert all(_off(p.position, s2) > margin for j, p in enumerate(step.places) if j not in on_both)


def test_same_seed_same_world_other_seed_other_world():
    a = generate(5, 10, 6, default_indicators(5))
    assert msgspec.json.encode(a) == msgspec.json.encode(generate(5, 10, 6, default_indicators(5)))
    assert a.waypoints != generate(6, 10, 6, default_indicators(5)).waypoints


def test_world_file_round_trip(tmp_path):
    world = generate(1, 5, 3, default_indicators(2, p=0.25, q=0.9), "fig3")
    save_world(world, tmp_path / "w.json")
    assert load_world(tmp_path / "w.json") == world
    assert all(i.p == 0.25 and i.q == 0.9 for i in world.indicators)


@pytest.mark.parametrize("args", [
    dict(n=2, k=3), dict(n=5, k=1), dict(n=5, k=3, layout="spiral"),
])
def test_invalid_parameters_raise(args):
    with pytest.raises(WorldError):
        generate(1, indicators=default_indicators(2), **args)


def test_invalid_indicator_parameters_raise():
    for kwargs in (dict(m=0), dict(m=2, p=1.5), dict(m=2, q=-0.1)):
        with pytest.raises(WorldError):
            default_indicators(**kwargs)


def test_tampered_world_is_rejected():
    world = generate(1, 5, 3, default_indicators(2))
    data = msgspec.json.decode(msgspec.json.encode(world))
    data["steps"][0]["places"][0]["position"] = [0.0, 0.0]
    with pytest.raises(WorldError, match="not on its circle"):
        decode_world(msgspec.json.encode(data))


def test_frame_round_trip_and_scale():
    origin = (43.6, 1.44)
    lat, lon = to_geo(origin, (1000.0, 2000.0))
    assert to_local(origin, (lat, lon)) == pytest.approx((1000.0, 2000.0), abs=1e-6)
    assert (lat - origin[0]) * 111_195 == pytest.approx(2000.0, rel=1e-3)


def test_recognition_error_rates_in_the_true_area():
    world = generate(2, 10, 2, default_indicators(1, p=0.3, q=0.8))
    step, area = world.steps[0], world.search_area(1)
    replies = [r for seed in range(300) for _, r in sense(world, seed, 1, range(10), [area] * 10, [0])]
    answered = [r[0] for r in replies if r]
    assert 0.75 < len(answered) / len(replies) < 0.85
    wrong = 0
    for seed in range(300):
        for u, (_, r) in enumerate(sense(world, seed, 1, range(10), [area] * 10, [0])):
            if r:
                wrong += math.dist(r[0].point, step.places[u].position) > 20
    assert 0.25 < wrong / len(answered) < 0.35
    assert sense(world, 1, 1, [0], [area], [0]) == sense(world, 1, 1, [0], [area], [0])



def test_world_and_sensed_points_are_pinned():
    """The same seed gives the same world and the same GPS fixes on any machine (values computed once)."""
    world = generate(7, 4, 3, default_indicators(3))
    np.testing.assert_allclose(world.waypoints, [(0.0, 0.0), (-12.493945236784754, -512.3631853748045),
                                                 (493.1573282918057, -834.9402822120801)], rtol=0, atol=1e-9)
    fixes = [[(r.indicator, r.point) for r in replies]
             for _, replies in sense(world, 7, 1, [0, 1, 2, 3], [world.search_area(1)] * 4, [0, 1, 2])]
    expected = [
        [(0, (170.86740756890038, -617.0308536518927)), (1, (166.87063002978286, -618.1392810321836))],
        [(0, (184.61722432466254, -478.3073455917841)), (1, (184.46816854749207, -478.7647175879096)),
         (2, (187.1406013333808, -476.6237525209422))],
        [(0, (67.86148041002146, -431.35391416025175)), (1, (182.01479631457818, -260.1712554447926))],
        [(0, (-8.94087994387425, -573.188240354681)), (1, (-11.427483335406565, -572.2938993228435)),
         (2, (-15.8763208744848, -569.8392432931918))],
    ]
    assert [[i for i, _ in mav] for mav in fixes] == [[i for i, _ in mav] for mav in expected]
    for got, want in zip(fixes, expected, strict=True):
        np.testing.assert_allclose([p for _, p in got], [p for _, p in want], rtol=0, atol=1e-9)


@pytest.mark.parametrize("x", [1e-300, 2.0 ** -53, 1e-6, 0.1, 0.5, 0.7, 0.7071067811865476, 1.0 - 2.0 ** -53, 1.0,
                               2.0, 1e10])
def test_portable_log_is_accurate(x):
    assert float(portable.log(x)) == pytest.approx(math.log(x), rel=4e-16, abs=4e-16)


def test_portable_cos_sin_are_accurate():
    angles = np.linspace(-50.0, 50.0, 20001)
    cos, sin = portable.cos_sin(angles)
    assert np.max(np.abs(cos - [math.cos(a) for a in angles])) < 4e-16
    assert np.max(np.abs(sin - [math.sin(a) for a in angles])) < 4e-16
    assert portable.unit(0.0) == (1.0, 0.0) and portable.unit(math.pi / 2) == pytest.approx((0.0, 1.0), abs=1e-16)


@pytest.mark.parametrize("args", [
    ["world", "--n", "2"], ["world", "--k", "1"], ["world", "--m", "0"], ["world", "--p", "1.2"],
    ["world", "--decoys", "spiral"], ["world", "--bogus"], ["swarm", "--world", "/nonexistent.json"],
    ["swarm", "--algorithm", "7"], ["swarm", "--deadline", "-1"], ["swarm", "--q", "2"],
    ["swarm", "--zenoh-config", "/nonexistent.json5"], ["model", "--m", "2", "--p", "0.1,0.2,0.3"],
    ["montecarlo", "--n", "2"], ["sweep", "--loss", "1.5"], ["audit", "/nonexistent.mcap"],
    ["agent", "--mission", "/nonexistent.json", "--id", "0"], ["swarm", "--algorithm", "no_such_module:rule"],
    ["swarm", "--algorithm", "json:no_such_function"], ["swarm", "--run", "a/b"], ["whatif"],
])
def test_cli_bad_input_exits_2_with_one_line(capsys, args):
    code, _, err = cli(capsys, *args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("geomav: error: ")


def test_cli_malformed_world_file(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"seed": 1}')
    code, _, err = cli(capsys, "swarm", "--world", bad)
    assert code == 2 and "malformed world" in err


def test_cli_world_writes_a_loadable_file(tmp_path, capsys):
    out = tmp_path / "w.json"
    code, _, _ = cli(capsys, "world", "--seed", "3", "--mavs", "6", "--waypoints", "3", "--indicators", "2",
                     "--decoys", "fig3", "-o", out)
    assert code == 0
    world = load_world(out)
    assert (world.n, world.k, world.m, world.layout) == (6, 3, 2, "fig3")
