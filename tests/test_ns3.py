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
