"""Where an agent's MAV is: where it is now, and where it queries, shares and votes at each step it
has come to; what the medium measures distances from, and what its messages say of its place."""

from __future__ import annotations

from geomav.worldgen import Vec
from geomav.worldgen.frame import to_geo, to_local


class Whereabouts:
    """origin: the world's GPS origin; start: where the MAV is as the mission starts."""

    def __init__(self, origin: tuple[float, float], start: Vec) -> None:
        self.origin = origin
        self.position: Vec = start
        self.places: dict[int, Vec] = {}  # step -> where this MAV queries, shares and votes
        self._local: dict[tuple[float, float], Vec] = {}  # the GPS places others gave, in the local frame

    def move(self, position: Vec) -> None:
        self.position = position

    def arrive(self, step: int, place: Vec) -> None:
        """The MAV found its place of step (where it will be through the step's rounds)."""
        self.places[step] = place

    def knows(self, step: int) -> bool:
        """Whether the MAV knows its place of step yet."""
        return step in self.places

    def at(self, step: int) -> Vec:
        """Where this MAV is at step (where it is now, if it does not know yet)."""
        return self.places.get(step, self.position)

    def where(self, step: int) -> tuple[float, float]:
        """Where this MAV is at step, as GPS."""
        return to_geo(self.origin, self.at(step))

    def gps(self) -> tuple[float, float]:
        """Where it is now, as GPS."""
        return to_geo(self.origin, self.position)

    def local(self, pos: tuple[float, float] | None) -> Vec | None:
        """A GPS position another MAV gave, in the local frame (None: none given)."""
        if pos is None:
            return None
        local = self._local.get(pos)
        if local is None:  # each sender gives one place a step: each converted once
            if len(self._local) > 100_000:
                self._local.clear()
            local = self._local[pos] = to_local(self.origin, pos)
        return local
