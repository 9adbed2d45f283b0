"""geomav's shared medium against ns-3 itself on the same scenarios (the ns3 tier: it runs only where
an interpreter has the ns3 wheel, see tests/benchmarks/_ns3.py; bench_ns3 prints the whole table)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).with_name("benchmarks")))
from _ns3 import as_run, ns3_python, run  # noqa: E402

from geomav.bus.channel.settings import channel_of  # noqa: E402
from geomav.bus.channel.wifi import WifiMedium  # noqa: E402
from geomav.bus.medium import Listener, Transmission  # noqa: E402
from geomav.sim.probe import burst  # noqa: E402

PYTHON = ns3_python()
pytestmark = [pytest.mark.ns3, pytest.mark.alone,  # ns-3 loads the host
              pytest.mark.skipif(PYTHON is None, reason="no interpreter with the ns3 wheel")]


# at 1 ms every station defers: the cells that hang on ns-3 sensing a frame only 4 us after it starts
# (reception.py); n = 20 is left out: its first 30 bursts are 0.055 apart, 260 bursts 0.002
@pytest.mark.parametrize(("n", "jitter_ms"), [(5, 1.0), (10, 1.0), (30, 1.0), (60, 1.0), (10, 5.0), (30, 5.0),
                                              (30, 10.0)])
def test_jittered_bursts_agree_with_ns3_on_the_same_positions_and_instants(n, jitter_ms):
    medium = WifiMedium(channel_of({}), 1)
    scenarios = [burst(n, 200, jitter_ms / 1e3, 10.0, 1, b) for b in range(30)]
    ours = np.mean([medium.air(sent, to).pdr() for sent, to in scenarios])
    theirs = np.mean(run(PYTHON, {}, [as_run(sent, to, b + 1) for b, (sent, to) in enumerate(scenarios)]))
    assert ours == pytest.approx(theirs, abs=0.04)


# discs where most frames arrive between CcaSensitivity (-82 dBm) and the energy threshold (-62 dBm):
# ns-3 senses them busy once their 4 us window ends, sensing "energy" never. ns-3's channel: -82 dBm
# at 51 m, -62 at 11 m; uav's path loss (exponent 2, no fading): -82 dBm at 369 m, -62 at 37 m
@pytest.mark.parametrize(("preset", "exponent", "radii_m", "ns", "jitters_ms"), [
    pytest.param("ns3", 3.0, (30.0, 45.0, 60.0), (10, 20, 30), (1.0, 5.0), id="ns3"),
    pytest.param("uav", 2.0, (150.0, 300.0), (20, 30), (10.0,), id="uav")])
def test_wide_discs_sensed_down_to_cca_sensitivity_agree_with_ns3(preset, exponent, radii_m, ns, jitters_ms):
    cells = [[burst(n, 200, jitter_ms / 1e3, r, 1, b) for b in range(30)]
             for r in radii_m for n in ns for jitter_ms in jitters_ms]
    theirs = np.reshape(run(PYTHON, {"exponent": exponent}, [as_run(sent, to, b + 1) for scenarios in cells
                                                              for b, (sent, to) in enumerate(scenarios)]),
                        (len(cells), 30)).mean(axis=1)
    gaps = {}
    for sensing in ("ns3", "energy"):
        medium = WifiMedium(channel_of({"preset": preset, "fading": "none", "sensing": sensing}), 1)
        ours = [np.mean([medium.air(sent, to).pdr() for sent, to in scenarios]) for scenarios in cells]
        gaps[sensing] = np.abs(np.asarray(ours) - theirs)
    assert gaps["ns3"].max() <= 0.05 and gaps["ns3"].mean() <= 0.02, gaps["ns3"]
    assert gaps["energy"].mean() >= 0.04, gaps["energy"]  # the regime tells the two sensings apart


def test_the_distance_step_and_the_faded_curve_agree_with_ns3():
    distances = [44.0, 48.0, 51.0, 52.0, 56.0]
    for fading, tolerance in (("none", 0.01), ("nakagami", 0.06)):
        medium = WifiMedium(channel_of({"fading": fading}), 1)
        ours, runs = [], []
        for i, d in enumerate(distances):
            sent = [Transmission(0, i, (k,), 1.0 + 0.01 * k, (0.0, 0.0), 200) for k in range(400)]
            to = [Listener(0, (0.0, 0.0)), Listener(1, (d, 0.0))]
            ours.append(medium.air(sent, to).pdr())
            runs.append(as_run(sent, to, i + 1))
        assert ours == pytest.approx(run(PYTHON, {"fading": fading}, runs), abs=tolerance)
