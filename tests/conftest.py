import math

import pytest

from geomav.worldgen import default_indicators, generate


def ring(centre, radius, angles_deg):
    return [(centre[0] + radius * math.cos(math.radians(a)), centre[1] + radius * math.sin(math.radians(a))) for a in angles_deg]


@pytest.fixture
def world():
    return generate(seed=7, n=10, k=4, indicators=default_indicators(5), layout="coherent")
