"""The mission schedule, one for the process agents, the engine and the what-if replay.

Each step has a flight window, a share round and a vote round, then after the last step the flight
home and one closing round in which agents wait for each other to finish. Each ends at the latest a
fixed time after the mission started (all agents ready), on one clock, not when an agent entered it:
an agent that waited out a lost vote starts its next step late, and on a per-agent clock its points
would reach the others after their share round had closed. An agent moves on as soon as a round is
complete, and then flies its next window in full.
"""

from __future__ import annotations

import math

import msgspec

from geomav.core.flight import flight_s, home_s
from geomav.worldgen import Clues


class Schedule(msgspec.Struct, frozen=True):
    """Wall seconds: a round's deadline, step i's flight window (flights_s[i-1]) and the last leg's;
    the methods give times since the mission started."""

    deadline_s: float
    flights_s: tuple[float, ...]
    home_s: float

    def share_start(self, step: int) -> float:
        """When step's share round begins at the latest: its flight is over."""
        return math.fsum(self.flights_s[:step]) + 2 * (step - 1) * self.deadline_s

    def share_end(self, step: int) -> float:
        return self.share_start(step) + self.deadline_s

    def vote_start(self, step: int) -> float:
        return self.share_end(step)

    def vote_end(self, step: int) -> float:
        return self.share_start(step) + 2 * self.deadline_s

    def closing_end(self) -> float:
        return self.vote_end(len(self.flights_s)) + self.home_s + self.deadline_s


def schedule(clues: Clues, deadline_s: float, speed: float, time_scale: float) -> Schedule:
    steps = sorted(clues.reach)
    return Schedule(deadline_s, tuple(flight_s(clues, i, speed, time_scale) for i in steps), home_s(speed, time_scale))
