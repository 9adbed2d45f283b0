"""An agent's place on the model's clock: when each event of its mission happens in the model, a
host that computes and carries messages in no time. The gap between that and when it really
happens is the host's lag; a fate the two clocks disagree on is the host's doing, not the model's.

Mission seconds throughout (since the agent's mission started). The model's times are known at
the phase boundaries (ready: 0; a flight: its window on; a round: its start, then its end, when
its last counted message arrived in the model or at its deadline); between them the model clock
runs with the real one. A message carries the model time it was sent at (Envelope.at); it arrives
in the model that plus the delay the link model gave it.
"""

from __future__ import annotations

from collections.abc import Callable

Round = tuple[int, str]  # (step, "share" or "vote")
SHARE_OF_DEADLINE = 0.5  # the most of a round's deadline the host may take to handle the round (--dilation aims)


class ModelClock:
    """end_of: a round's deadline on the schedule; slack: the least a round lasts (a starved agent's
    quarter deadline, see Mav.deadline), in the model as on the host."""

    def __init__(self, end_of: Callable[[int, str], float], slack: float) -> None:
        self.end_of, self.slack = end_of, slack
        self.model_s = 0.0  # the model's time at the last boundary
        self.real_s = 0.0  # the real mission time then
        self.ends: dict[Round, float] = {}  # when each round this agent closed ended in the model
        self._latest: dict[Round, float] = {}  # the latest model arrival counted in each round

    def sync(self, model_s: float, real_s: float) -> None:
        """A boundary: the model is at model_s when the host is at real_s."""
        self.model_s, self.real_s = model_s, real_s

    def now(self, real_s: float) -> float:
        return self.model_s + (real_s - self.real_s)

    def deadline(self, step: int, kind: str) -> float:
        """The round's deadline in the model, had it started at the last boundary."""
        return max(self.end_of(step, kind), self.model_s + self.slack)

    def counted(self, round_: Round, arrival_s: float) -> None:
        """A message that arrived (in the model) at arrival_s counts in round_."""
        self._latest[round_] = max(self._latest.get(round_, arrival_s), arrival_s)

    def close(self, round_: Round, complete: bool, real_s: float) -> None:
        """The round closed on the host at real_s: in the model it ended when its last counted
        message arrived (complete) or at its deadline; the next phase starts there."""
        deadline = self.deadline(*round_)
        end = min(deadline, max(self.model_s, self._latest.pop(round_, self.model_s))) if complete else deadline
        self.ends[round_] = end
        self.sync(end, real_s)

    def late(self, round_: Round, arrival_s: float) -> bool:
        """Whether the model has a message arriving at arrival_s late for round_: after the round
        ended (or, for a round not closed yet, after its deadline on the schedule)."""
        end = self.ends.get(round_)
        return arrival_s > (self.end_of(*round_) if end is None else end)
