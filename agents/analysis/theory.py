"""Error models of the four algorithms: the paper's equations and the exact models of our own rules.

The paper (its Eq. 1-4) counts a step as right when at least ceil(n/2) of the shared points are
right, so a tie counts as a success, and it assumes every indicator replies. The exact models
follow the rules as implemented, with coherent decoys (every wrong point on the one decoy circle):

* a MAV's own majority (algorithms 2 and 4) is the larger cluster of its replies; a tie goes to
  the cluster of its lowest-numbered replying indicator;
* the swarm's circle is the one with more points, c correct against w wrong: right when c > w
  and c >= 4; a tie c = w >= 4 is won by the tighter fit, a coin flip (1/2); with at most three
  points on either circle every triple of points is a circle of support 3, and the choice among
  those C(c + w, 3) equal circles is taken as uniform; fewer than three points decide nothing.
* each indicator i replies with probability q_i, and is wrong with probability p_i (heterogeneous
  indicators: Poisson-binomial counts, by recurrences, never by large binomials).

Everything is computed with log-space binomials or convex-combination recurrences, so it stays
finite and accurate up to n*m = 1000 points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from geomav.core.algorithms import default_threshold
from geomav.output import Output


def binomial_pmf(n: int, p: float) -> np.ndarray:
    """P[X = k], k = 0..n, for X ~ B(n, p), in log space."""
    if p <= 0 or p >= 1:
        out = np.zeros(n + 1)
        out[0 if p <= 0 else n] = 1.0
        return out
    log = [math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1) + k * math.log(p) + (n - k) * math.log1p(-p)
           for k in range(n + 1)]
    return np.exp(np.array(log))


def _below_half(n: int, p_right: float) -> float:
    """P[fewer than ceil(n/2) of n are right]: the complement of the paper's sums, summed directly
    so that tiny error probabilities are not lost to 1 - (1 - e)."""
    return float(binomial_pmf(n, p_right)[:math.ceil(n / 2)].sum())


# -- the paper ---------------------------------------------------------------------------------

def paper_voters(n: int) -> int:
    """Algorithm 4's voters in the paper's supplementary code, v = round(n/2) as MATLAB rounds
    (half away from zero): n = 5 has 3 voters, not Python's round(2.5) = 2."""
    return (n + 1) // 2


def paper_error(algorithm: int, n: int, m: int, p: float) -> float:
    """The paper's Eq. 1-4 for homogeneous p. Algorithm 4 is given, as in the paper's supplementary
    code, with a fixed number of voters (paper_voters), each taking the majority of its m indicators."""
    mav = 1 - _below_half(m, 1 - p)  # a MAV's own majority is right
    if algorithm == 1:
        return _below_half(n, 1 - p)
    if algorithm == 2:
        return _below_half(n, mav)
    if algorithm == 3:
        return _below_half(n * m, 1 - p)
    if algorithm == 4:
        return _below_half(paper_voters(n), mav)
    raise ValueError(f"unknown algorithm {algorithm}")


def voting_q(m: int, t: int) -> float:
    """The reply probability q at which a MAV votes (more than t of its m indicators reply) with
    probability 1/2: algorithm 4 then has about round(n/2) voters, the paper's model (its
    supplementary code's v = round(n/2)), where q = 1 would make every MAV a voter."""
    if not 0 <= t < m:
        raise ValueError(f"no q makes half the MAVs vote with t = {t} of m = {m}")
    low, high = 0.0, 1.0
    for _ in range(60):  # P[B(m, q) > t] grows with q: bisect to 1e-18
        mid = (low + high) / 2
        low, high = (mid, high) if binomial_pmf(m, mid)[t + 1:].sum() < 0.5 else (low, mid)
    return round((low + high) / 2, 12)


def eq5(m: int, q: float, t: int) -> float | None:
    """The paper's Eq. 5, a Chernoff bound on the upper tail: Pr[I_u > t] <= (e lambda / t)^t e^-lambda
    for I_u ~ B(m, q), lambda = mq and t > lambda; None where it does not apply (t <= lambda)."""
    lam = m * q
    if t <= lam:
        return None
    return math.exp(t * (1 + math.log(lam) - math.log(t)) - lam) if lam > 0 else 0.0


def chernoff_threshold(m: int, q: float, eps: float) -> int | None:
    """Algorithm 4's t from Eq. 5, as §4.3 proposes: the largest t for which Eq. 5 bounds the
    share of MAVs it leaves out of the vote, Pr[I_u <= t], by eps. Eq. 5 bounds an upper tail, for
    t > lambda only, so it is applied to the silent indicators m - I_u ~ B(m, 1 - q):
    Pr[I_u <= t] = Pr[m - I_u > m - 1 - t] <= eq5(m, 1 - q, m - 1 - t). None: no t in 0..m-1 is
    bounded so (the bound is loose: at m = 10, q = 0.5, none is below 0.276)."""
    picked = None
    for t in range(m):
        bound = eq5(m, 1 - q, m - 1 - t)
        if bound is not None and bound <= eps:
            picked = t
    return picked


def lower_reply_bound(m: int, q: float, t: int) -> float:
    """Not in the paper: the lower-tail Chernoff bound Pr[I_u > t] >= 1 - exp(-(mq - t)^2 / (2 mq))
    for t < mq (else 0), which says how likely a MAV is to become a VOTER; propose_threshold uses it."""
    mu = m * q
    if t >= mu or mu == 0:
        return 0.0
    return 1 - math.exp(-((mu - t) ** 2) / (2 * mu))


def propose_threshold(m: int, q: float, confidence: float = 0.9) -> int | None:
    """The largest t whose lower bound still promises Pr[I_u > t] >= confidence (None: no t does)."""
    best = None
    for t in range(m):
        if lower_reply_bound(m, q, t) >= confidence:
            best = t
    return best


# -- the exact models of the implemented rules -------------------------------------------------

def circle_right(c: np.ndarray, w: np.ndarray) -> np.ndarray:
    """P[the swarm picks S] given c correct and w wrong points, by the rule as implemented."""
    c, w = np.broadcast_arrays(np.asarray(c), np.asarray(w))
    total = c + w
    triples = np.maximum(1, total * (total - 1) * (total - 2) // 6)
    out = np.where((c > w) & (c >= 4), 1.0, 0.0)
    out = np.where((c == w) & (c >= 4), 0.5, out)
    out = np.where((c == 3) & (w <= 3), 1.0 / triples, out)
    return np.where(total < 3, 0.0, out)


def mav_share(ps: Sequence[float], qs: Sequence[float], threshold: int = 0) -> tuple[float, float]:
    """(P[shares a right point], P[shares a wrong one]) for one MAV taking its own majority of the
    indicators (p_i, q_i), in index order, and sharing only with more than threshold replies."""
    # state: (right replies, wrong replies, first reply: 0 none / 1 right / 2 wrong)
    m = len(ps)
    dist = np.zeros((m + 1, m + 1, 3))
    dist[0, 0, 0] = 1.0
    for p, q in zip(ps, qs, strict=True):
        new = dist * (1 - q)
        right, wrong = q * (1 - p), q * p
        new[1:, :, 1:] += dist[:-1, :, 1:] * right
        new[:, 1:, 1:] += dist[:, :-1, 1:] * wrong
        new[1:, :, 1] += dist[:-1, :, 0] * right  # first reply decides the tie
        new[:, 1:, 2] += dist[:, :-1, 0] * wrong
        dist = new
    grid = np.arange(m + 1)
    c, w, first = grid[:, None, None], grid[None, :, None], np.arange(3)[None, None, :]
    voter = (c + w) > threshold
    right = voter & ((c > w) | ((c == w) & (first == 1)))
    wrong = voter & ((c < w) | ((c == w) & (first == 2)))
    return float(dist[right].sum()), float(dist[wrong].sum())


def _points(draws: Sequence[tuple[int, float, float]]) -> np.ndarray:
    """Joint (c, w) distribution of independent points, count of each kind right a / wrong b.

    One point at a time, a convex mix of shifted copies: no large binomials, no cancellation; when
    every point is alike (one p for all), the trinomial in log space at once.
    """
    total = sum(count for count, _, _ in draws)
    if len({(a, b) for _, a, b in draws}) == 1:
        return _alike(total, draws[0][1], draws[0][2])
    dist = np.zeros((total + 1, total + 1))
    dist[0, 0] = 1.0
    size = 1
    for count, a, b in draws:
        r = max(0.0, 1.0 - a - b)
        for _ in range(count):
            old = dist[:size, :size].copy()
            dist[:size, :size] = old * r
            dist[1:size + 1, :size] += old * a
            dist[:size, 1:size + 1] += old * b
            size += 1
    return dist


def _alike(n: int, a: float, b: float) -> np.ndarray:
    """_points of n points each right with probability a and wrong with b."""
    c, w = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    rest = n - c - w
    log_factorial = np.array([math.lgamma(k + 1) for k in range(n + 1)])

    def times_log(k: np.ndarray, x: float) -> np.ndarray:  # k log x, 0 where k = 0 (even for x = 0)
        return k * math.log(x) if x > 0 else np.where(k > 0, -np.inf, 0.0)

    log = (log_factorial[n] - log_factorial[c] - log_factorial[w] - log_factorial[np.maximum(rest, 0)]
           + times_log(c, a) + times_log(w, b) + times_log(rest, max(0.0, 1.0 - a - b)))
    return np.exp(np.where(rest >= 0, log, -np.inf))


def exact_error(algorithm: int, n: int, ps: Sequence[float], qs: Sequence[float] | float = 1.0,
                threshold: int | None = None, indicator: int = 0, subset: Sequence[int] | None = None,
                by_mav: Sequence[Sequence[float]] | None = None) -> float:
    """P[the swarm adopts a wrong waypoint (or none)] at one step, every MAV on course and every
    message delivered, under the rules as implemented (see the module docstring); by_mav: each
    MAV's own p of each indicator, in place of ps for all."""
    qs = [qs] * len(ps) if isinstance(qs, (int, float)) else list(qs)
    t = default_threshold(len(ps)) if threshold is None else threshold
    rows = [tuple(ps)] * n if by_mav is None else [tuple(row) for row in by_mav]
    if algorithm == 1:
        i = indicator
        draws = [(1, qs[i] * (1 - row[i]), qs[i] * row[i]) for row in rows]
    elif algorithm in (2, 4):
        shares = {row: mav_share(row, qs, t if algorithm == 4 else 0) for row in set(rows)}
        draws = [(1, *shares[row]) for row in rows]
    elif algorithm == 3:
        chosen = range(len(ps)) if subset is None else subset
        draws = [(1, qs[i] * (1 - row[i]), qs[i] * row[i]) for row in rows for i in chosen]
    else:
        raise ValueError(f"unknown algorithm {algorithm}")
    dist = _points(draws)
    c, w = np.meshgrid(np.arange(dist.shape[0]), np.arange(dist.shape[1]), indexing="ij")
    return float(min(1.0, (dist * (1.0 - circle_right(c, w))).sum()))  # summed directly: tiny errors stay exact


class ModelResult(Output, frozen=True, tag="model"):
    """What `geomav model --json` prints: one step's error probability by the paper's equations
    (homogeneous p only) and by the exact model; the paper's Eq. 5 bound on Pr[I_u > t] (None unless
    t > mq); the threshold the lower bound proposes; chernoff, the eps at which Eq. 5 picked t (None:
    t given, or the default); by_mav: the exact model took each MAV's own p (a world's), p is their
    mean per indicator and the paper's equations are taken at the mean over all."""

    algorithm: int
    n: int
    m: int
    p: float | list[float]
    q: float
    t: int
    paper: float | None
    exact: float
    proposed_t: int | None
    eq5: float | None = None
    chernoff: float | None = None
    by_mav: bool = False


def model(algorithm: int, n: int, ps: Sequence[float], q: float, threshold: int | None = None,
          chernoff: float | None = None, by_mav: Sequence[Sequence[float]] | None = None) -> ModelResult:
    t = default_threshold(len(ps)) if threshold is None else threshold
    homogeneous = len(set(ps)) == 1
    at = ps[0] if homogeneous else math.fsum(ps) / len(ps) if by_mav is not None else None  # the paper knows one p
    return ModelResult(
        algorithm, n, len(ps), ps[0] if homogeneous else list(ps), q, t,
        None if at is None else paper_error(algorithm, n, len(ps), at),
        exact_error(algorithm, n, ps, q, threshold=t, by_mav=by_mav), propose_threshold(len(ps), q),
        eq5(len(ps), q, t), chernoff, by_mav is not None,
    )
