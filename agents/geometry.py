"""Robust circle finding: which circle do most of the received points lie on?

Candidates are the circles through triples of points: all triples when there are few, otherwise
RANSAC batches drawn from a generator seeded by the points themselves (so the answer depends on
the input alone), until enough triples were drawn to have hit one all-inlier triple of the best
circle with probability 1 - 1e-9 given the best support seen. A candidate's support is its inlier
count; the best inlier sets are refined by least squares, and ties in support go to the tighter
fit (lower RMS residual), then to the smaller centre (x, then y).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from itertools import combinations

import msgspec
import numpy as np

from worldgen import Circle, Vec

EXHAUSTIVE = 512  # up to 15 points every triple is tried
BATCH = 64
MAX_TRIPLES = 4096
MISS = 1e-9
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


def _needed(support: int, count: int) -> float:
    """Triples to draw so that one is all inliers of a circle of this support, but for MISS."""
    w3 = (support / count) ** 3
    return math.inf if w3 <= 0 else (1.0 if w3 >= 1 else math.log(MISS) / math.log1p(-w3))


def _batches(count: int, points: np.ndarray):
    """Index triples: all at once when few, else seeded RANSAC batches."""
    if math.comb(count, 3) <= EXHAUSTIVE:
        yield np.array(list(combinations(range(count), 3)), dtype=np.intp)
        return
    seed = int.from_bytes(hashlib.blake2b(np.round(points, 6).tobytes(), digest_size=8).digest(), "little")
    rng = np.random.default_rng(seed)
    for _ in range(MAX_TRIPLES // BATCH):
        picks = rng.integers(0, count, size=(BATCH, 3))
        yield picks[(picks[:, 0] != picks[:, 1]) & (picks[:, 1] != picks[:, 2]) & (picks[:, 0] != picks[:, 2])]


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
    mean = points.mean(axis=0)
    x, y = (points - mean).T
    A = np.column_stack([x, y, np.ones_like(x)])
    try:
        sol = np.linalg.solve(A.T @ A, A.T @ (x * x + y * y))
    except np.linalg.LinAlgError:
        return None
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
        try:
            step = np.linalg.solve(J.T @ J, -(J.T @ (dist - radius)))
        except np.linalg.LinAlgError:
            break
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
    masks, drawn, top = [], 0, 0
    for tri in _batches(count, pts):
        centres, radii, ok = circumcircles(pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]])
        drawn += len(tri)
        if ok.any():
            dist = np.hypot(pts[None, :, 0] - centres[ok, None, 0], pts[None, :, 1] - centres[ok, None, 1])
            masks.append(np.abs(dist - radii[ok, None]) <= tol)
            top = max(top, int(masks[-1].sum(axis=1).max()))
        if drawn >= _needed(top, count):
            break
    if not masks:
        return None
    members = np.concatenate(masks)
    support = members.sum(axis=1)
    order = np.flatnonzero(support >= top - 1)
    order = order[np.argsort(-support[order], kind="stable")]
    scored, settled = [], []
    for i in order:
        mask = members[i]
        if any(not (mask & ~done).any() for done in settled):  # refining a subset finds the same circle
            continue
        refined = _refine(pts, np.flatnonzero(mask), tol)
        if refined is None:
            continue
        centre, radius, inl = refined
        done = np.zeros(count, dtype=bool)
        done[inl] = True
        settled.append(done | mask)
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
    if len(points) < 16:  # a MAV's own few replies: plain Python is faster than numpy here
        near_lists = [[j for j, b in enumerate(points) if math.dist(a, b) <= radius] for a in points]
        return max(near_lists, key=len, default=[])
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    near = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1]) <= radius
    seed = int(np.argmax(near.sum(axis=1)))
    return [int(i) for i in np.flatnonzero(near[seed])]
