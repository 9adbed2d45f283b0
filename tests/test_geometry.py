import math

import numpy as np
import pytest

from agents.geometry import best_circle, inlier_tolerance, largest_cluster, least_squares_circle
from conftest import ring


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
