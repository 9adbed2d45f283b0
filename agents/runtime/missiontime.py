"""When an agent's mission is: when it started on this host's clock, and the model's time (see
core.timing), which every room that stamps, delays or times out a message asks."""

from __future__ import annotations

import functools

from geomav.bus.messages import SHARE, VOTE
from geomav.core.rounds import Schedule
from geomav.core.timing import ModelClock
from geomav.runtime.clock import Clock


class MissionTime:
    """clock: what rounds and deadlines are measured on; slack: the least a round lasts, for an
    agent behind the schedule (a quarter deadline, or what its recovery strategy's pulls need)."""

    def __init__(self, clock: Clock, schedule: Schedule, slack: float) -> None:
        self.clock, self.schedule, self.slack = clock, schedule, slack
        self.ready_at: float | None = None  # when the mission started (monotonic)
        ends = {SHARE: schedule.share_end, VOTE: schedule.vote_end}
        self.model = ModelClock(functools.cache(lambda step, kind: ends[kind](step)), slack)

    def start(self, ready_at: float, model_s: float = 0.0) -> None:
        """The mission started at ready_at (monotonic), and the model is at model_s now."""
        self.ready_at = ready_at
        self.synced(model_s)

    def elapsed(self) -> float | None:
        """Seconds since the mission started (None: not yet)."""
        return None if self.ready_at is None else self.clock.monotonic() - self.ready_at

    def at(self, seconds: float) -> float:
        """The monotonic time `seconds` into the mission."""
        assert self.ready_at is not None
        return self.ready_at + seconds

    def when(self, model_s: float) -> float:
        """The monotonic time the model reaches model_s, as the model's clock runs now."""
        return self.at(self.model.real_s + model_s - self.model.model_s)

    def model_now(self) -> float | None:
        """The model's time now (mission seconds; None: the mission has not started)."""
        elapsed = self.elapsed()
        return None if elapsed is None else self.model.now(elapsed)

    def stamp(self, later_s: float = 0.0) -> float | None:
        """The model time a transmission later_s from now goes at (None: before the mission)."""
        now = self.model_now()
        return None if now is None else now + later_s

    def synced(self, model_s: float) -> None:
        """A phase boundary: the model is at model_s now."""
        elapsed = self.elapsed()
        assert elapsed is not None
        self.model.sync(model_s, elapsed)

    def closed(self, step: int, kind: str, end: str) -> None:
        """A round closed: the model's clock goes on from where the round ended in the model."""
        elapsed = self.elapsed()
        assert elapsed is not None
        self.model.close((step, kind), end == "complete", elapsed)

    def deadline(self, end_s: float) -> float:
        """When a round ending end_s into the mission (see `rounds`) ends at the latest, on the
        monotonic clock. An agent behind the schedule (a starved CPU) still gets the slack."""
        return max(self.at(end_s), self.clock.monotonic() + self.slack)

    def late_for(self, end_s: float) -> bool:
        """Whether this MAV comes to a round that ended, on the mission's clock, more than the slack a
        loaded CPU gets ago: it was frozen, or restarted. It then skips the step (see Mav.skip), as it
        does a step the swarm is past: most of the others are two steps on."""
        return self.clock.monotonic() - self.at(end_s) > self.slack
