"""Robust circle finding: which circle do most of the received points lie on?

Candidates are the circles through triples of points (all triples when there are few, otherwise a
sample seeded by the points themselves, so the answer depends on the input alone). A candidate's
support is its inlier count; the best inlier sets are refined by least squares, and ties in support
go to the tighter fit (lower RMS residual), then to the smaller centre (x, then y).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from itertools import combinations

import msgspec
import numpy as np

from worldgen import Circle, Vec

MAX_TRIPLES = 3000
REFINE_ROUNDS = 3


class Fit(msgspec.Struct, frozen=True):
    """The winning circle, the indices of the points on it, and whether another circle had equal support."""

    circle: Circle
    inliers: tuple[int, ...]
    rms: float
    tied: bool


def inlier_tolerance(sigma: float) -> float:
    """A point with isotropic GPS noise sigma lies within 4 sigma of its circle 99.99 % of the time."""
    return 4.0 * sigma + 1e-3


def _triples(count: int, points: np.ndarray) -> np.ndarray:
    if math.comb(count, 3) <= MAX_TRIPLES:
        return np.array(list(combinations(range(count), 3)), dtype=np.intp)
    seed = int.from_bytes(hashlib.blake2b(np.round(points, 6).tobytes(), digest_size=8).digest(), "little")
    picks = np.random.default_rng(seed).integers(0, count, size=(MAX_TRIPLES, 3))
    return picks[(picks[:, 0] != picks[:, 1]) & (picks[:, 1] != picks[:, 2]) & (picks[:, 0] != picks[:, 2])]


def circumcircles(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres and radii of the circles through rows of a, b, c; ok is False for (near-)collinear triples."""
    bx, by = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    cx, cy = c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
    det = 2.0 * (bx * cy - by * cx)
    scale = np.maximum.reduce([bx * bx + by * by, cx * cx + cy * cy, np.full_like(bx, 1e-12)])
    ok = np.abs(det) > 1e-9 * scale
    safe = np.where(ok, det, 1.0)
    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
    ux = (cy * b2 - by * c2) / safe
    uy = (bx * c2 - cx * b2) / safe
    centres = np.stack([a[:, 0] + ux, a[:, 1] + uy], axis=1)
    return centres, np.hypot(ux, uy), ok


def least_squares_circle(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Algebraic (Kasa) fit, then Gauss-Newton on the geometric distances; None if degenerate."""
    x, y = points[:, 0], points[:, 1]
    mean = points.mean(axis=0)
    A = np.column_stack([x - mean[0], y - mean[1], np.ones_like(x)])
    rhs = (x - mean[0]) ** 2 + (y - mean[1]) ** 2
    sol, *_ = np.linalg.lstsq(A, rhs, rcond=None)
    centre = mean + sol[:2] / 2.0
    r2 = sol[2] + (sol[0] ** 2 + sol[1] ** 2) / 4.0
    if not np.isfinite(r2) or r2 <= 0:
        return None
    radius = math.sqrt(r2)
    for _ in range(5):
        delta = points - centre
        dist = np.hypot(delta[:, 0], delta[:, 1])
        if np.any(dist < 1e-12):
            break
        J = np.column_stack([-delta[:, 0] / dist, -delta[:, 1] / dist, -np.ones_like(dist)])
        step, *_ = np.linalg.lstsq(J, -(dist - radius), rcond=None)
        centre, radius = centre + step[:2], radius + step[2]
        if np.abs(step).max() < 1e-9:
            break
    if not (np.all(np.isfinite(centre)) and np.isfinite(radius)) or radius <= 0:
        return None
    return centre, float(radius)


def _refine(points: np.ndarray, inliers: np.ndarray, tol: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Least squares on the inliers, re-select the inliers, repeat until they settle."""
    centre = radius = None
    for _ in range(REFINE_ROUNDS):
        fit = least_squares_circle(points[inliers])
        if fit is None:
            return None
        centre, radius = fit
        residual = np.abs(np.hypot(*(points - centre).T) - radius)
        new = np.flatnonzero(residual <= tol)
        if new.size < 3 or np.array_equal(new, inliers):
            break
        inliers = new
    return centre, radius, inliers


def best_circle(points: Sequence[Vec], sigma: float) -> Fit | None:
    """The circle with the most support among points, or None if no three points define one."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    count = len(pts)
    if count < 3:
        return None
    tol = inlier_tolerance(sigma)
    tri = _triples(count, pts)
    centres, radii, ok = circumcircles(pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]])
    if not ok.any():
        return None
    centres, radii = centres[ok], radii[ok]
    dist = np.hypot(pts[None, :, 0] - centres[:, None, 0], pts[None, :, 1] - centres[:, None, 1])
    members = np.abs(dist - radii[:, None]) <= tol
    support = members.sum(axis=1)
    top = support.max()
    candidates = {members[i].tobytes(): members[i] for i in np.flatnonzero(support >= top - 1)}
    scored = []
    for mask in candidates.values():
        refined = _refine(pts, np.flatnonzero(mask), tol)
        if refined is None:
            continue
        centre, radius, inl = refined
        rms = float(np.sqrt(np.mean((np.hypot(*(pts[inl] - centre).T) - radius) ** 2)))
        scored.append((-len(inl), rms, float(centre[0]), float(centre[1]), radius, tuple(int(i) for i in inl)))
    if not scored:
        return None
    scored.sort()
    best = scored[0]
    distinct = {s[5] for s in scored if s[0] == best[0]}
    return Fit(Circle((best[2], best[3]), best[4]), best[5], best[1], tied=len(distinct) > 1)


def largest_cluster(points: Sequence[Vec], radius: float) -> list[int]:
    """Indices of the points within radius of the point with the most such neighbours.

    Ties go to the earliest point, so callers order points by preference (indicator, sender).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return []
    near = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1]) <= radius
    seed = int(np.argmax(near.sum(axis=1)))
    return [int(i) for i in np.flatnonzero(near[seed])]
