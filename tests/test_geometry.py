import math

import numpy as np
import pytest
from conftest import RECORDINGS, ring

import geomav as api
from geomav.core.geometry import (
    best_circle,
    counter_triples,
    inlier_tolerance,
    largest_cluster,
    least_squares_circle,
    pcg64_triples,
)

pytestmark = pytest.mark.fast


def test_fit_recovers_circle_under_gps_noise():
    rng = np.random.default_rng(3)
    true = ring((120.0, -40.0), 90.0, rng.uniform(0, 360, 12))
    noisy = [(x + rng.normal(0, 2.0), y + rng.normal(0, 2.0)) for x, y in true]
    fit = best_circle(noisy, sigma=2.0)
    assert fit is not None and len(fit.inliers) == 12
    assert math.dist(fit.circle.centre, (120.0, -40.0)) < 3.0
    assert abs(fit.circle.radius - 90.0) < 3.0


def test_outliers_do_not_pull_the_fit():
    points = ring((0, 0), 100, range(0, 360, 45)) + [(250, 0), (-300, 40), (10, 400)]
    fit = best_circle(points, sigma=1.0)
    assert fit.inliers == tuple(range(8))
    assert math.dist(fit.circle.centre, (0, 0)) < 1e-6 and abs(fit.circle.radius - 100) < 1e-6


def test_collinear_and_duplicate_points_give_no_circle():
    assert best_circle([(0, 0), (1, 1), (2, 2), (5, 5)], sigma=0.5) is None
    assert best_circle([(3, 4), (3, 4), (3, 4)], sigma=0.5) is None
    assert best_circle([(0, 0), (10, 0)], sigma=0.5) is None


def test_duplicates_among_good_points_still_fit():
    points = ring((0, 0), 50, [0, 90, 180]) + ring((0, 0), 50, [0, 90])
    fit = best_circle(points, sigma=0.5)
    assert len(fit.inliers) == 5 and abs(fit.circle.radius - 50) < 1e-6


def test_inlier_tolerance_decides_membership():
    sigma = 2.0
    tol = inlier_tolerance(sigma)
    base = ring((0, 0), 100, [0, 60, 120, 180, 240])

    def at(radius):
        return (radius * math.cos(math.radians(300)), radius * math.sin(math.radians(300)))

    assert len(best_circle(base + [at(100 + 0.9 * tol)], sigma).inliers) == 6
    assert best_circle(base + [at(100 + 3 * tol)], sigma).inliers == (0, 1, 2, 3, 4)
    assert tol == pytest.approx(4 * sigma, abs=0.01)


def test_fit_is_deterministic_for_large_inputs():
    rng = np.random.default_rng(0)
    points = [tuple(p) for p in rng.normal(0, 50, (200, 2))] + ring((500, 500), 80, rng.uniform(0, 360, 120))
    first, second = best_circle(points, 1.0), best_circle(list(points), 1.0)
    assert first == second and len(first.inliers) == 120


def test_least_squares_exact_on_clean_points():
    centre, radius = least_squares_circle(np.array(ring((5, 7), 30, [10, 100, 200, 300])))
    assert np.allclose(centre, (5, 7)) and math.isclose(radius, 30)


def test_largest_cluster_prefers_earliest_on_ties():
    assert largest_cluster([(0, 0), (100, 0), (0.5, 0), (100.5, 0)], 1.0) == [0, 2]
    assert largest_cluster([(100, 0), (0, 0), (0.5, 0), (0.2, 0)], 1.0) == [1, 2, 3]
    assert largest_cluster([], 1.0) == []


# Fixed point sets, with their fits pinned: the inliers and the tie flag exactly, the circle to 1e-9 m.
# The values were computed once; the same inputs must give them on any CPU, numpy and BLAS.
NOISY_WITH_OUTLIERS = [(111.36372, -129.129058), (24.121171, -18.267807), (152.004503, -111.955833),
                       (76.278339, -124.730297), (164.679403, -4.638434), (177.145635, -60.448785),
                       (105.495002, -130.173845), (300.0, 10.0), (-40.5, 200.25)]
CIRCLE_AND_DECOY_CIRCLE = [(-56.771797, 78.384871), (97.285477, -19.934685), (79.518413, -59.961273),
                           (17.511599, -100.094287), (32.438328, 95.312124), (163.446841, 19.768304),
                           (335.281694, 24.923224), (301.152677, 74.648052), (214.989708, -81.70636)]
RANSAC_SIZED = [(-264.53501, 513.77049), (-179.965615, 406.135263), (-271.697529, 284.008403),
                (-361.53046, 296.305893), (-332.501197, 284.538728), (-278.250226, 281.096478),
                (-416.943436, 431.131052), (-408.837534, 350.457345), (-223.818502, 492.52249),
                (-209.12716, 478.781955), (-358.405932, 294.766655), (-418.389601, 421.291613),
                (-166.58439, -322.873662), (-503.236933, -299.373135), (-508.612738, -182.207775),
                (-332.306235, -371.387264), (-419.092747, -221.830444), (-382.912434, -547.410048),
                (-529.196459, -22.861401), (-54.851586, -180.17572)]
TWO_TRIANGLES = [(100.0, 0.0), (-50.0, 86.60254), (-50.0, -86.60254),
                 (1093.969262, 34.202014), (917.364818, 76.604444), (940.0, -85.0)]


@pytest.mark.parametrize("points, sigma, inliers, tied, centre, radius", [
    (NOISY_WITH_OUTLIERS, 2.0, tuple(range(7)), False, (98.6339470236782, -49.70706531246794), 80.22112496016865),
    (CIRCLE_AND_DECOY_CIRCLE, 2.0, (0, 1, 2, 3, 4), False, (0.8116774062166834, -0.8065988016755028),
     99.31891261629474),
    (RANSAC_SIZED, 1.0, tuple(range(12)), False, (-300.1768480776543, 399.8911958738555), 120.09150888455454),
    (TWO_TRIANGLES, 1.0, (0, 1, 2), True, (2.1849466332544885e-07, 0.0), 99.99999978150534),
])
def test_best_circle_is_pinned(points, sigma, inliers, tied, centre, radius):
    fit = best_circle(points, sigma)
    assert fit.inliers == inliers and fit.tied is tied
    assert fit.circle.centre == pytest.approx(centre, abs=1e-9) and fit.circle.radius == pytest.approx(radius, abs=1e-9)



# 22 points at random in a 200 m square: many near-equal circles, so which triples RANSAC draws matters
SCATTER = [(190.093, 28.832), (189.73, 62.366), (84.665, 165.541), (81.84, 109.919), (5.512, 150.703),
           (107.629, 65.946), (157.686, 60.639), (90.7, 26.808), (80.623, 40.691), (52.463, 150.073),
           (56.082, 97.038), (196.147, 192.331), (144.958, 108.245), (55.378, 32.13), (193.985, 103.214),
           (23.173, 124.698), (155.337, 122.601), (183.46, 7.919), (105.718, 91.867), (12.47, 128.266),
           (170.527, 118.588), (52.019, 167.976)]


def test_recordings_of_versions_1_and_2_are_re_decided_with_their_own_ransac_draws():
    legacy = best_circle(SCATTER, 2.0, pcg64_triples)
    assert legacy.inliers == (0, 1, 2, 4, 16, 17, 20, 21) and legacy.tied  # what geomav 0.1.0 decided
    assert legacy.circle.radius == pytest.approx(123.340247, abs=1e-6)
    assert best_circle(SCATTER, 2.0).inliers == (4, 10, 11, 12, 15, 16, 18, 19, 20)  # the draws of version 3 on
    samplers = [api.load(RECORDINGS / f"golden-v{v}.mcap").sampler for v in (1, 2, 3)]
    assert samplers == [pcg64_triples, pcg64_triples, counter_triples]  # the audit re-decides with these
