"""The nemesis: faults of the agent processes themselves, and of the hub's routers, scheduled like
the link faults.

kill: SIGKILL. pause: SIGSTOP, then SIGCONT after duration_s. crash-restart: SIGKILL, then a new
process with the same id in its next incarnation. liar: a Byzantine MAV from the start (see
geomav.core.liars). kill-router: SIGKILL to one of the hub's router processes, named by its index,
whose clients carry on through the others. An action names its agents by id, or by a selector as
Jepsen's nemesis does: "one", "minority" (floor((n-1)/2)), "majority" (floor(n/2)+1), "all", or a
share such as "30%", whose agents are drawn from the run seed, so the same seed strikes the same
MAVs. A process fault strikes when its agent begins step `step` (a router's, when the first agent
does), or `at_s` seconds into the mission (all agents ready).
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec

from geomav import draws
from geomav.errors import InputError

Kind = Literal["kill", "pause", "crash-restart", "liar", "kill-router"]
STRATEGIES = ("fake-circle", "random", "wrong-vote", "stuff", "replay", "mimic")
SELECTORS = ("one", "minority", "majority", "all")
RECORDED = {"kill": "kill", "pause": "pause", "crash-restart": "crash", "liar": "liar",  # as its first record says
            "kill-router": "kill-router"}
ON_ROUTERS = ("kill-router",)  # what strikes a router process: its agents are the routers' indices


class NemesisError(InputError):
    """A nemesis action that cannot be carried out; one line."""


class Action(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """One entry of the schedule ([[nemesis]] in a fault file)."""

    action: Kind
    agents: list[int] | str
    step: int | None = None
    at_s: float | None = None
    duration_s: float | None = None
    strategy: str | None = None

    def check(self, n: int | None = None, steps: int | None = None, routers: int | None = None) -> "Action":
        """Raise NemesisError (one line) unless it can be carried out in a swarm of n agents and
        `routers` routers, over steps steps (None: not known here)."""
        what = f"nemesis {self.action}"
        if self.action in ON_ROUTERS:
            self._check_routers(routers)
        elif isinstance(self.agents, str):
            if n is not None and not count(self.agents, n):
                raise NemesisError(f"{what}: {self.agents} of {n} agents is none of them")
            count(self.agents, n or 1)
        else:
            if not self.agents:
                raise NemesisError(f"{what} names no agent")
            for u in self.agents:
                if u < 0 or (n is not None and u >= n):
                    raise NemesisError(f"{what} names agent {u}, but the swarm has agents 0..{(n or 1) - 1}")
        return self._check_timing(steps)

    def _check_routers(self, routers: int | None) -> None:
        what = f"nemesis {self.action}"
        if isinstance(self.agents, str) or not self.agents:
            raise NemesisError(f"{what} names routers by their index (0, 1, ...), got {self.agents!r}")
        if routers == 0:
            raise NemesisError(f"{what}: the swarm has no routers of its own (--routers 0: every agent a router)")
        for r in self.agents:
            if r < 0 or (routers is not None and r >= routers):
                raise NemesisError(f"{what} names router {r}, but the swarm has routers 0..{(routers or 1) - 1}")

    def _check_timing(self, steps: int | None) -> "Action":
        what = f"nemesis {self.action}"
        timed = (self.step is not None) + (self.at_s is not None)
        if self.action == "liar":
            if timed or self.duration_s is not None:
                raise NemesisError("a liar lies from the start: it takes no step, time or duration")
            if self.strategy not in STRATEGIES:
                raise NemesisError(f"liar strategy {self.strategy!r}: expected one of {', '.join(STRATEGIES)}")
            return self
        if timed != 1:
            raise NemesisError(f"{what} needs a step or a time (U@STEP or U@SECONDSs), exactly one")
        if self.step is not None and (self.step < 1 or (steps is not None and self.step > steps)):
            raise NemesisError(f"{what} at step {self.step}, but the mission has steps 1..{steps}")
        if self.at_s is not None and not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise NemesisError(f"{what} at {self.at_s} s: a time must be >= 0")
        if (self.action == "pause") != (self.duration_s is not None):
            raise NemesisError("a pause takes a duration (U@STEP:SECONDS), and only a pause does")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise NemesisError(f"a pause of {self.duration_s} s: a duration must be > 0")
        if self.strategy is not None:
            raise NemesisError(f"{what} takes no strategy")
        return self


class Strike(msgspec.Struct, frozen=True):
    """One action on one agent, its selector resolved."""

    action: Kind
    agent: int
    step: int | None = None
    at_s: float | None = None
    duration_s: float | None = None
    strategy: str | None = None

    @property
    def when(self) -> str:
        return "from the start" if self.action == "liar" else (
            f"step {self.step}" if self.step is not None else f"{self.at_s:g} s")


def count(selector: str, n: int) -> int:
    """How many agents a selector takes out of n."""
    fixed = {"one": 1, "minority": (n - 1) // 2, "majority": n // 2 + 1, "all": n}
    if selector in fixed:
        return fixed[selector]
    try:
        share = float(selector.removesuffix("%")) / 100
    except ValueError:
        share = -1.0
    if not selector.endswith("%") or not 0 <= share <= 1:
        raise NemesisError(f"agents {selector!r}: expected ids, {', '.join(SELECTORS)} or a share such as 30%")
    return round(share * n)


def plan(actions: list[Action], n: int, seed: int) -> list[Strike]:
    """Every action on each of its agents; a selector's agents drawn from the seed (by action)."""
    out = []
    for i, a in enumerate(actions):
        if isinstance(a.agents, str):
            order = sorted(range(n), key=lambda u: draws.hash64(seed, draws.NEMESIS, i, u))
            agents = sorted(order[:count(a.agents, n)])
        else:
            agents = sorted(set(a.agents))
        out += [Strike(a.action, u, a.step, a.at_s, a.duration_s, a.strategy) for u in agents]
    return out


def liars(actions: list[Action], n: int, seed: int) -> dict[int, str]:
    """agent -> its lying strategy (the last one named for it)."""
    out: dict[int, str] = {}
    for s in plan(actions, n, seed):
        if s.action == "liar":
            assert s.strategy is not None  # Action.check refuses a liar without one
            out[s.agent] = s.strategy
    return out


def _targets(text: str) -> list[int] | str:
    if text in SELECTORS or text.endswith("%"):
        return text
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise NemesisError(f"agents {text!r}: expected ids, {', '.join(SELECTORS)} or a share such as 30%") from None


def _seconds(text: str) -> float:
    try:
        return float(text.removesuffix("s"))
    except ValueError:
        raise NemesisError(f"not a number of seconds: {text!r}") from None


def parse(action: Kind, text: str) -> Action:
    """A flag's value: U@STEP or U@SECONDSs (kill, crash-restart; kill-router: R@...), U@WHEN:SECONDS
    (pause), U:STRATEGY (liar)."""
    if action == "liar":
        who, _, strategy = text.partition(":")
        return Action("liar", _targets(who), strategy=strategy or None)
    who, at, when = text.partition("@")
    if not at:
        raise NemesisError(f"--{action} {text!r}: expected AGENTS@STEP or AGENTS@SECONDSs")
    when, _, duration = when.partition(":")
    timing = {"at_s": _seconds(when)} if when.endswith("s") else {"step": _int(when)}
    return Action(action, _targets(who), duration_s=_seconds(duration) if duration else None, **timing)


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise NemesisError(f"not a step: {text!r} (a time takes an s: 2.5s)") from None
