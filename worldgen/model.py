"""The world model: a msgspec Struct saved as JSON, in a local metric frame (metres east, north)."""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

from geomav.errors import InputError, read_file

WORLD_VERSION = 3  # 2: lookalikes, Step.condition and Step.q; 3: p_by_mav. Older worlds read with their defaults

Vec = tuple[float, float]


class WorldError(InputError):
    """A world that cannot be built, read or trusted; its message is one line for the user."""


class Indicator(msgspec.Struct, frozen=True):
    """A place-recognition method: wrong place with probability p, any reply at all with probability q."""

    name: str
    p: float
    q: float = 1.0


class Circle(msgspec.Struct, frozen=True):
    centre: Vec
    radius: float

    def along(self, v: Vec) -> Vec:
        """The point c + R v: the waypoint that clue v designates on this circle."""
        return (self.centre[0] + self.radius * v[0], self.centre[1] + self.radius * v[1])


class Place(msgspec.Struct, frozen=True):
    """A reference place (MAV j's to find) and the look-alikes an indicator may return instead."""

    position: Vec
    decoys: list[Vec]


class Step(msgspec.Struct, frozen=True):
    """Step i >= 1: the circle S_i, its places, the clues v_i and d_i, and the decoy circle if any.

    condition names the conditions at the waypoint (wind, night, ...); q, when given, is each
    indicator's reply probability there instead of its own (sound unavailable in wind, ...).
    """

    index: int
    circle: Circle
    places: list[Place]
    v: Vec
    d: Vec
    decoy_circle: Circle | None = None
    condition: str = "calm"
    q: list[float] | None = None


class Clues(msgspec.Struct, frozen=True):
    """What every MAV is told before the mission: the only world knowledge decision code may use.

    d_i is the heading from p_(i-1) to step i's search area and reach_i how far along it that area
    lies (the paper's direction vector d, as a unit vector and a length).
    """

    origin: tuple[float, float]
    sigma: float
    tolerance: float
    v: dict[int, Vec]
    d: dict[int, Vec]
    reach: dict[int, float]


class World(msgspec.Struct, frozen=True):
    """k waypoints p_0..p_{k-1} and the k-1 steps between them.

    origin is the (latitude, longitude) of the local frame's (0, 0); sigma is the GPS noise (metres,
    per axis); tolerance is how far from p_i a waypoint may be and still count as p_i. lookalikes is
    the probability that a wrong search area holds look-alikes of a step's places (see recognition).
    p_by_mav, when given, is each MAV's own error probability of each indicator (n rows of m), in
    place of the indicators' p: "the probability p may depend on the MAV u and/or indicator i" (4.1).
    """

    seed: int
    layout: str
    origin: tuple[float, float]
    sigma: float
    tolerance: float
    indicators: list[Indicator]
    waypoints: list[Vec]
    steps: list[Step]
    version: int = WORLD_VERSION
    lookalikes: float = 0.5
    p_by_mav: list[list[float]] | None = None

    @property
    def n(self) -> int:
        return len(self.steps[0].places)

    @property
    def m(self) -> int:
        return len(self.indicators)

    @property
    def k(self) -> int:
        return len(self.waypoints)

    def is_waypoint(self, step: int, point: Vec | None) -> bool:
        """Whether point is p_step, to within the world's tolerance (None, no waypoint, is not)."""
        return point is not None and math.dist(point, self.waypoints[step]) <= self.tolerance

    def error_probabilities(self) -> list[list[float]]:
        """Each MAV's p of each indicator (n rows of m): its own, else the indicators'."""
        if self.p_by_mav is not None:
            return self.p_by_mav
        return [[ind.p for ind in self.indicators]] * self.n

    def mean_p(self) -> list[float]:
        """Each indicator's p over the MAVs: where a model that knows one p per indicator is taken."""
        return [math.fsum(row[i] for row in self.error_probabilities()) / self.n for i in range(self.m)]

    def reply_probabilities(self, step: int) -> list[float]:
        """Each indicator's q at step: the step's conditions, else the indicator's own."""
        q = self.steps[step - 1].q
        return [ind.q for ind in self.indicators] if q is None else list(q)

    def reach(self, step: int) -> float:
        """How far along d_step from p_(step-1) the search area lies: the circle's centre, projected."""
        s, start = self.steps[step - 1], self.waypoints[step - 1]
        return (s.circle.centre[0] - start[0]) * s.d[0] + (s.circle.centre[1] - start[1]) * s.d[1]

    def search_area(self, step: int) -> Vec:
        """The centre of step's true search area: p_(step-1) + reach d."""
        start, d, reach = self.waypoints[step - 1], self.steps[step - 1].d, self.reach(step)
        return (start[0] + reach * d[0], start[1] + reach * d[1])

    def clues(self) -> Clues:
        return Clues(
            origin=self.origin,
            sigma=self.sigma,
            tolerance=self.tolerance,
            v={s.index: s.v for s in self.steps},
            d={s.index: s.d for s in self.steps},
            reach={s.index: self.reach(s.index) for s in self.steps},
        )


def validate(world: World) -> World:
    """Check the invariants that generated worlds hold, so a hand-edited file cannot mislead a run."""
    if not 1 <= world.version <= WORLD_VERSION:
        raise WorldError(f"world version {world.version} is not supported "
                         f"(this geomav reads versions 1 to {WORLD_VERSION})")
    if len(world.waypoints) < 2:
        raise WorldError("a world needs at least 2 waypoints")
    if len(world.steps) != len(world.waypoints) - 1:
        raise WorldError(f"{len(world.waypoints)} waypoints need {len(world.waypoints) - 1} steps, "
                         f"found {len(world.steps)}")
    if not world.indicators:
        raise WorldError("a world needs at least 1 indicator")
    for ind in world.indicators:
        if not (0.0 <= ind.p <= 1.0 and 0.0 <= ind.q <= 1.0):
            raise WorldError(f"indicator {ind.name!r}: probabilities must lie in [0, 1]")
    if world.sigma < 0 or world.tolerance <= 0:
        raise WorldError("sigma must be >= 0 and tolerance > 0")
    if not 0.0 <= world.lookalikes <= 1.0:
        raise WorldError(f"lookalikes must lie in [0, 1], got {world.lookalikes}")
    n = len(world.steps[0].places)
    if n < 3:
        raise WorldError(f"a world needs at least 3 MAVs, found {n}")
    if world.p_by_mav is not None and (len(world.p_by_mav) != n or any(
            len(row) != len(world.indicators) or not all(0.0 <= p <= 1.0 for p in row) for row in world.p_by_mav)):
        raise WorldError(f"p_by_mav needs {n} rows (one a MAV) of {len(world.indicators)} probabilities in [0, 1]")
    for i, step in enumerate(world.steps, start=1):
        if step.index != i:
            raise WorldError(f"step {i} is numbered {step.index}")
        if len(step.places) != n:
            raise WorldError(f"step {i} has {len(step.places)} places, expected {n}")
        c, r = step.circle.centre, step.circle.radius
        for j, place in enumerate(step.places):
            if abs(math.dist(place.position, c) - r) > 1e-6 * max(1.0, r):
                raise WorldError(f"step {i}: place {j} is not on its circle")
        if math.dist(step.circle.along(step.v), world.waypoints[i]) > 1e-6 * max(1.0, r):
            raise WorldError(f"step {i}: waypoint is not c + R*v")
        if abs(math.hypot(*step.v) - 1) > 1e-6 or abs(math.hypot(*step.d) - 1) > 1e-6:
            raise WorldError(f"step {i}: v and d must be unit vectors")
        if step.q is not None and (len(step.q) != len(world.indicators) or not all(0.0 <= q <= 1.0 for q in step.q)):
            raise WorldError(f"step {i}: q needs one probability in [0, 1] per indicator")
        if world.reach(i) <= 0:
            raise WorldError(f"step {i}: its circle must lie ahead of p_{i - 1} along d")
    return world


def encode_world(world: World) -> bytes:
    return msgspec.json.format(msgspec.json.encode(world)) + b"\n"


def save_world(world: World, path: str | Path) -> None:
    Path(path).write_bytes(encode_world(world))


def decode_world(data: bytes | str) -> World:
    try:
        return validate(msgspec.json.decode(data, type=World))
    except msgspec.DecodeError as exc:
        raise WorldError(f"malformed world: {exc}") from None


def load_world(path: str | Path) -> World:
    data = read_file(path, "world file", WorldError)
    try:
        return decode_world(data)
    except WorldError as exc:
        raise WorldError(f"{path}: {exc}") from None
