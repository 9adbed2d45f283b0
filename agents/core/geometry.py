"""Robust circle finding: which circle do most of the received points lie on?

Candidates are the circles through triples of points: all triples when there are few, otherwise
RANSAC batches of counter-based draws (`geomav.draws`) keyed by the points themselves (so the
answer depends on the input alone), until enough triples were drawn to have hit one all-inlier
triple of the best circle with probability 1 - 1e-9 given the best support seen. A candidate's support is its inlier
count; the best inlier sets are refined by least squares, and ties in support go to the tighter
fit (lower RMS residual, in micrometres), then to the smaller centre (x, then y).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Iterator, Sequence
from itertools import combinations

import msgspec
import numpy as np

from geomav import draws
from geomav.worldgen import Circle, Vec
from geomav.worldgen.portable import log

EXHAUSTIVE = 512  # up to 15 points every triple is tried
BATCH = 64
MAX_TRIPLES = 4096
MISS = 1e-9
REFINE_ROUNDS = 3
RMS_RESOLUTION = 1e-6  # fits this close are equally tight: the difference is rounding (3 points fit exactly)
_LOG_MISS = float(log(MISS))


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
    return math.inf if w3 <= 0 else (1.0 if w3 >= 1 else _LOG_MISS / float(log(1.0 - w3)))


Sampler = Callable[[np.ndarray], Iterator[np.ndarray]]  # points -> batches of (BATCH, 3) index triples


def counter_triples(points: np.ndarray) -> Iterator[np.ndarray]:
    """RANSAC's triples as counter-based draws keyed by the points to 1 µm (records version 3 on)."""
    count = len(points)
    micro = np.rint(points * 1e6).astype(np.int64).view(np.uint64)  # the input to 1 µm, as integers
    seed = int(np.bitwise_xor.reduce(draws.hash64(0, draws.RANSAC, draws.words(range(count)),
                                                  micro[:, 0], micro[:, 1])))
    slots = draws.words(range(BATCH))[:, None], draws.words(range(3))[None, :]
    for batch in range(MAX_TRIPLES // BATCH):
        yield np.minimum((draws.uniform(seed, draws.RANSAC, batch, *slots) * count).astype(np.intp), count - 1)


def pcg64_triples(points: np.ndarray) -> Iterator[np.ndarray]:
    """RANSAC's triples as records versions 1 and 2 drew them (PCG64 seeded by a blake2b hash of the
    points to 1 µm), kept so that those recordings' decisions still audit: with few points on any
    circle, which triples were drawn can decide between near-equal circles."""
    rng = np.random.default_rng(int.from_bytes(
        hashlib.blake2b(np.round(points, 6).tobytes(), digest_size=8).digest(), "little"))
    for _ in range(MAX_TRIPLES // BATCH):
        yield rng.integers(0, len(points), size=(BATCH, 3))


def _batches(points: np.ndarray, sampler: Sampler) -> Iterator[np.ndarray]:
    """Index triples of distinct points: all at once when few, else the sampler's RANSAC batches."""
    if math.comb(len(points), 3) <= EXHAUSTIVE:
        yield np.array(list(combinations(range(len(points)), 3)), dtype=np.intp)
        return
    for picks in sampler(points):
        yield picks[(picks[:, 0] != picks[:, 1]) & (picks[:, 1] != picks[:, 2]) & (picks[:, 0] != picks[:, 2])]


def _norm(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """sqrt(dx^2 + dy^2), elementwise: IEEE-rounded operations only (np.hypot may go through libm)."""
    return np.sqrt(dx * dx + dy * dy)


def _sum(values: np.ndarray) -> float:
    """The exactly rounded sum: the same whatever the order, the vector width or the machine."""
    return math.fsum(values.tolist())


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
    return centres, _norm(ux, uy), ok


def _kasa(points: np.ndarray) -> tuple[tuple[float, float], float] | None:
    """The algebraic (Kasa) fit in closed form: about the centroid, the centre solves a 2x2 system
    of moments; None if the points are (near-)collinear."""
    count = len(points)
    mx, my = _sum(points[:, 0]) / count, _sum(points[:, 1]) / count
    u, v = points[:, 0] - mx, points[:, 1] - my
    uu, vv, uv = _sum(u * u), _sum(v * v), _sum(u * v)
    b0 = 0.5 * (_sum(u * u * u) + _sum(u * v * v))
    b1 = 0.5 * (_sum(v * v * v) + _sum(v * u * u))
    det = uu * vv - uv * uv
    if not det > 1e-12 * uu * vv:
        return None
    uc, vc = (vv * b0 - uv * b1) / det, (uu * b1 - uv * b0) / det
    r2 = uc * uc + vc * vc + (uu + vv) / count
    if not math.isfinite(r2) or r2 <= 0:
        return None
    return (mx + uc, my + vc), math.sqrt(r2)


def _solve_symmetric3(a: tuple[float, ...], b: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """x with A x = b for the symmetric A = (a00, a01, a02, a11, a12, a22), by cofactors in a fixed
    order; None if A is singular."""
    a00, a01, a02, a11, a12, a22 = a
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0 or not math.isfinite(det):
        return None
    return ((c00 * b[0] + c01 * b[1] + c02 * b[2]) / det,
            (c01 * b[0] + c11 * b[1] + c12 * b[2]) / det,
            (c02 * b[0] + c12 * b[1] + c22 * b[2]) / det)


def least_squares_circle(points: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Kasa's fit, then Gauss-Newton on the geometric distances; None if degenerate.

    No BLAS: the small systems are solved in closed form on exactly rounded sums, so the circle
    has the same bits on every machine.
    """
    start = _kasa(points)
    if start is None:
        return None
    (cx, cy), radius = start
    count = float(len(points))
    for _ in range(5):
        dx, dy = points[:, 0] - cx, points[:, 1] - cy
        dist = _norm(dx, dy)
        if np.any(dist < 1e-12):
            break
        ux, uy, r = dx / dist, dy / dist, dist - radius
        normal = (_sum(ux * ux), _sum(ux * uy), _sum(ux), _sum(uy * uy), _sum(uy), count)
        step = _solve_symmetric3(normal, (_sum(ux * r), _sum(uy * r), _sum(r)))
        if step is None:
            break
        cx, cy, radius = cx + step[0], cy + step[1], radius + step[2]
        if max(abs(step[0]), abs(step[1]), abs(step[2])) < 1e-9:
            break
    if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(radius)) or radius <= 0:
        return None
    return np.array([cx, cy]), radius


def _residuals(points: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    return np.abs(_norm(points[:, 0] - centre[0], points[:, 1] - centre[1]) - radius)


def _refine(points: np.ndarray, inliers: np.ndarray, tol: float) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Least squares on the inliers, re-select the inliers, repeat until they settle."""
    for _ in range(REFINE_ROUNDS):
        fit = least_squares_circle(points[inliers])
        if fit is None:
            return None
        centre, radius = fit
        residual = _residuals(points, centre, radius)
        new = np.flatnonzero(residual <= tol)
        if new.size < 3 or np.array_equal(new, inliers):
            break
        inliers = new
    return centre, radius, inliers


def best_circle(points: Sequence[Vec], sigma: float, sampler: Sampler = counter_triples) -> Fit | None:
    """The circle with the most support among points, or None if no three points define one."""
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    count = len(pts)
    if count < 3:
        return None
    tol = inlier_tolerance(sigma)
    masks, drawn, top = [], 0, 0
    for tri in _batches(pts, sampler):
        centres, radii, ok = circumcircles(pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]])
        drawn += len(tri)
        if ok.any():
            dist = _norm(pts[None, :, 0] - centres[ok, None, 0], pts[None, :, 1] - centres[ok, None, 1])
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
    scored = []
    settled: list[np.ndarray] = []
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
        res = _residuals(pts[inl], centre, radius)
        rms = math.sqrt(_sum(res * res) / len(inl))
        tightness = round(rms / RMS_RESOLUTION)
        scored.append((-len(inl), tightness, float(centre[0]), float(centre[1]), radius,
                       tuple(int(i) for i in inl), rms))
    if not scored:
        return None
    scored.sort()
    best = scored[0]
    distinct = {s[5] for s in scored if s[0] == best[0]}
    return Fit(Circle((best[2], best[3]), best[4]), best[5], best[6], tied=len(distinct) > 1)


def largest_cluster(points: Sequence[Vec], radius: float) -> list[int]:
    """Indices of the points within radius of the point with the most such neighbours.

    Ties go to the earliest point, so callers order points by preference (indicator, sender).
    """
    if len(points) < 16:  # a MAV's own few replies: plain Python is faster than numpy here
        near_lists = [[j for j, b in enumerate(points) if math.dist(a, b) <= radius] for a in points]
        return max(near_lists, key=len, default=[])
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    near = _norm(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1]) <= radius
    seed = int(np.argmax(near.sum(axis=1)))
    return [int(i) for i in np.flatnonzero(near[seed])]
