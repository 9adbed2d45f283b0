"""Seeded world generation: the same seed and parameters always give the same world."""

from __future__ import annotations

import math
from collections.abc import Container, Sequence

import msgspec
import numpy as np

from geomav import draws
from geomav.worldgen.model import (
    Circle,
    Indicator,
    Place,
    Step,
    Vec,
    World,
    WorldError,
    validate,
)
from geomav.worldgen.portable import cos_sin, unit

LAYOUTS = ("coherent", "fig3", "scattered")
# Conditions at a waypoint: which kinds of indicator reply less there, by how much (q multiplied).
CONDITIONS: dict[str, dict[str, float]] = {
    "calm": {},
    "wind": {"environmental sound": 0.1},  # wind noise drowns the soundscape
    "night": {"visual recognition": 0.2},  # cameras need light; thermal does not
    "heat": {"thermal infrared": 0.2},  # midday heat washes out thermal contrast
    "fog": {"visual recognition": 0.3, "lidar scan matching": 0.5},
}
CHANGING = "changing"  # a seeded condition per waypoint
DEFAULT_ORIGIN = (43.6045, 1.4440)  # an open field's worth of Toulouse; any origin will do
SCATTERED_DECOYS = 3
MAX_TRIES = 2000

# Error probabilities inside the ranges reported for each kind of place recognition (see
# docs/architecture.md, "The world").
DEFAULT_INDICATORS = (
    Indicator("navigation system", 0.10, 0.95),
    Indicator("visual recognition", 0.15, 0.90),
    Indicator("environmental sound", 0.30, 0.85),
    Indicator("thermal infrared", 0.20, 0.90),
    Indicator("radio fingerprint", 0.12, 0.90),
    Indicator("lidar scan matching", 0.08, 0.90),
)


# The wrong-place rates the literature reports for each kind (see docs/architecture.md, "The world");
# Figure 7 draws p from them.
P_RANGES = {
    "navigation system": (0.05, 0.15),
    "visual recognition": (0.05, 0.30),
    "environmental sound": (0.20, 0.40),
    "thermal infrared": (0.10, 0.40),
    "radio fingerprint": (0.05, 0.15),
    "lidar scan matching": (0.03, 0.10),
}


def p_range(indicator: Indicator) -> tuple[float, float]:
    return P_RANGES[indicator.name.split(" #")[0]]


def default_indicators(m: int, p: float | None = None, q: float | None = None) -> list[Indicator]:
    """The first m default methods (cycled, numbered, past six); p or q, if given, for all of them."""
    if m < 1:
        raise WorldError(f"--m must be at least 1, got {m}")
    for name, value in (("p", p), ("q", q)):
        if value is not None and not 0.0 <= value <= 1.0:
            raise WorldError(f"--{name} must lie in [0, 1], got {value}")
    out = []
    for i in range(m):
        base = DEFAULT_INDICATORS[i % len(DEFAULT_INDICATORS)]
        name = base.name if i < len(DEFAULT_INDICATORS) else f"{base.name} #{i // len(DEFAULT_INDICATORS) + 1}"
        out.append(Indicator(name, base.p if p is None else p, base.q if q is None else q))
    return out


def conditions_of(spec: str, steps: int, rng: np.random.Generator) -> list[str]:
    """Each step's condition: "steady" (calm throughout), "changing" (drawn per waypoint, calm half
    the time), or a comma-separated list of CONDITIONS, repeated over the steps."""
    if spec == "steady":
        return ["calm"] * steps
    if spec == CHANGING:
        others = [c for c in CONDITIONS if c != "calm"]
        return ["calm" if rng.random() < 0.5 else others[int(rng.integers(len(others)))] for _ in range(steps)]
    names = [c.strip() for c in spec.split(",") if c.strip()]
    unknown = [c for c in names if c not in CONDITIONS]
    if not names or unknown:
        raise WorldError(f"unknown conditions {', '.join(unknown) or spec!r} (choose steady, {CHANGING}, or a list of "
                         f"{', '.join(CONDITIONS)})")
    return [names[i % len(names)] for i in range(steps)]


def reply_probabilities(indicators: Sequence[Indicator], condition: str) -> list[float] | None:
    """The indicators' q under a condition, None where it changes none of them."""
    effect = CONDITIONS[condition]
    qs = [ind.q * effect.get(ind.name.split(" #")[0], 1.0) for ind in indicators]
    return None if qs == [ind.q for ind in indicators] else qs


def _on(circle: Circle, angle: float) -> Vec:
    return circle.along(unit(angle))


def _units(angles: Sequence[float]) -> list[Vec]:
    """Unit vectors at the given angles, in one vectorised call (worlds have hundreds)."""
    cos, sin = cos_sin(np.asarray(angles, dtype=float).reshape(-1))
    return list(zip(cos.tolist(), sin.tolist(), strict=True))


def _all_on(circle: Circle, angles: Sequence[float]) -> list[Vec]:
    return [circle.along(u) for u in _units(angles)]


def _off(point: Vec, circle: Circle) -> float:
    """Distance from a point to a circle's curve."""
    return abs(math.dist(point, circle.centre) - circle.radius)


def _spread(rng: np.random.Generator, count: int) -> list[float]:
    """count angles round a circle, evenly spaced with jitter, so that places are well apart."""
    phase = rng.uniform(0, 2 * math.pi)
    return [phase + 2 * math.pi * (j + rng.uniform(-0.3, 0.3)) / count for j in range(count)]


def _clear(rng: np.random.Generator, angles: list[float], circle: Circle, away: list[Circle], margin: float,
           keep: Container[int] = frozenset()) -> list[Vec]:
    """Points on circle at the given angles, each moved (at random) until it is clear of every
    circle in away by margin; indices in keep stay where they are."""
    points = []
    for j, point in enumerate(_all_on(circle, angles)):
        for _ in range(MAX_TRIES):
            if j in keep or all(_off(point, other) > margin for other in away):
                break
            point = _on(circle, rng.uniform(0, 2 * math.pi))
        else:
            raise WorldError("no room for the decoys at this swarm size; try another seed")
        points.append(point)
    return points


def _decoy_circle(rng: np.random.Generator, s: Circle, angles: list[float], layout: str,
                  margin: float) -> tuple[Circle, set[int]]:
    """The decoy circle S' and the indices of the places it passes through.

    coherent: S' lies outside S, touching none of its places. fig3: S' crosses S through two places.
    """
    if layout == "coherent":
        radius = float(rng.uniform(0.6, 1.1) * s.radius)
        dist, angle = s.radius + radius + margin + rng.uniform(0, 0.5) * s.radius, rng.uniform(0, 2 * math.pi)
        return Circle(Circle(s.centre, dist).along(unit(angle)), radius), set()
    n = len(angles)
    a = int(rng.integers(n))
    b = (a + n // 3 + int(rng.integers(max(1, n // 3)))) % n  # a third to two thirds of the way round
    pa, pb = _on(s, angles[a]), _on(s, angles[b])
    mid = ((pa[0] + pb[0]) / 2, (pa[1] + pb[1]) / 2)
    chord = math.dist(pa, pb)
    normal = ((pb[1] - pa[1]) / chord, (pa[0] - pb[0]) / chord)
    t_s = (s.centre[0] - mid[0]) * normal[0] + (s.centre[1] - mid[1]) * normal[1]
    t = t_s + (1.0 if rng.random() < 0.5 else -1.0) * rng.uniform(0.5, 1.2) * s.radius
    centre = (mid[0] + t * normal[0], mid[1] + t * normal[1])
    return Circle(centre, math.dist(centre, pa)), {a, b}


def _step(rng: np.random.Generator, index: int, start: Vec, heading: float, n: int, layout: str,
          margin: float, tolerance: float) -> Step:
    d = unit(heading)
    dist = rng.uniform(400.0, 600.0)
    s = Circle((start[0] + dist * d[0], start[1] + dist * d[1]), float(rng.uniform(60.0, 120.0)))
    v = unit(rng.uniform(0, 2 * math.pi))
    waypoint = s.along(v)
    angles = _spread(rng, n)
    if layout == "scattered":
        places = _all_on(s, angles)
        area = 2.0 * s.radius
        polar: list[tuple[float, float]] = []  # (distance from the centre, angle), uniform over the disc
        while len(polar) < SCATTERED_DECOYS * n:
            r, a = area * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            if abs(r - s.radius) > margin:  # clear of S
                polar.append((r, a))
        decoys = [Circle(s.centre, r).along(u) for (r, _), u in zip(polar, _units([a for _, a in polar]), strict=True)]
        grouped = [decoys[j * SCATTERED_DECOYS:(j + 1) * SCATTERED_DECOYS] for j in range(n)]
        return Step(index, s, [Place(p, ds) for p, ds in zip(places, grouped, strict=True)], v, d)
    for _ in range(MAX_TRIES):
        s2, shared = _decoy_circle(rng, s, angles, layout, margin)
        if math.dist(s2.along(v), waypoint) > 3 * tolerance:
            break
    else:
        raise WorldError(f"could not lay out {layout} decoys at step {index}; try another seed")
    places = _clear(rng, angles, s, [s2], margin, keep=shared)
    decoys = _clear(rng, _spread(rng, n), s2, [s], margin)  # clear of S is clear of every place on it
    return Step(index, s, [Place(p, [q]) for p, q in zip(places, decoys, strict=True)], v, d, s2)


def generate(
    seed: int,
    n: int,
    k: int,
    indicators: Sequence[Indicator],
    layout: str = "coherent",
    sigma: float = 2.0,
    origin: tuple[float, float] = DEFAULT_ORIGIN,
    conditions: str = "steady",
    p_spread: float = 0.0,
) -> World:
    """A world of k waypoints for n MAVs. Decoys stay clear of the curve they must not support by
    a margin of 8 sigma (at least 10 m), so a reply is unambiguously right or wrong. conditions: see
    conditions_of (drawn from a stream of their own, so that the geometry is the same under any)."""
    if n < 3:
        raise WorldError(f"a swarm needs at least 3 MAVs (--n), got {n}")
    if k < 2:
        raise WorldError(f"a mission needs at least 2 waypoints (--k), got {k}")
    if not indicators:
        raise WorldError("at least 1 indicator (--m) is needed")
    if layout not in LAYOUTS:
        raise WorldError(f"unknown decoy layout {layout!r} (choose from {', '.join(LAYOUTS)})")
    if sigma < 0 or not math.isfinite(sigma):
        raise WorldError(f"GPS noise sigma must be >= 0, got {sigma}")
    if n > 360:
        raise WorldError(f"at most 360 MAVs are supported, got {n}")
    margin = max(8.0 * sigma, 10.0)
    tolerance = max(10.0 * sigma, 5.0)
    rng = np.random.default_rng([seed, 0x5EED])
    heading = rng.uniform(0, 2 * math.pi)
    waypoints: list[Vec] = [(0.0, 0.0)]
    steps = []
    for i in range(1, k):
        heading += rng.uniform(-math.pi / 3, math.pi / 3)
        step = _step(rng, i, waypoints[-1], heading, n, layout, margin, tolerance)
        steps.append(step)
        waypoints.append(step.circle.along(step.v))
    weather = conditions_of(conditions, k - 1, np.random.default_rng([seed, 0xC0D1]))
    steps = [msgspec.structs.replace(s, condition=c, q=reply_probabilities(indicators, c))
             for s, c in zip(steps, weather, strict=True)]
    world = World(seed, layout, origin, sigma, tolerance, list(indicators), waypoints, steps,
                  p_by_mav=spread_p(seed, n, indicators, p_spread))
    return validate(world)


def spread_p(seed: int, n: int, indicators: Sequence[Indicator], spread: float) -> list[list[float]] | None:
    """Each MAV's p of each indicator, drawn uniformly within spread of the indicator's p (clipped to
    [0, 1]), by MAV and indicator from the world's seed; None for no spread."""
    if not (0.0 <= spread <= 1.0):
        raise WorldError(f"--p-spread must lie in [0, 1], got {spread}")
    if spread == 0:
        return None
    u = draws.uniform(seed, draws.SPREAD, draws.words(range(n))[:, None], draws.words(range(len(indicators)))[None, :])
    p = np.array([ind.p for ind in indicators])[None, :] + spread * (2 * u - 1)
    return np.clip(p, 0.0, 1.0).tolist()
