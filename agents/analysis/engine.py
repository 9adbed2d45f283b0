"""What `geomav check --engine` found: a recording's decisions set beside those of the in-process
engine flying the same mission (geomav.sim.ground flies and compares; the check reports)."""

from __future__ import annotations

import msgspec


class Difference(msgspec.Struct, frozen=True):
    agent: int
    step: int
    recorded: tuple[float, float] | None  # the waypoint the agent adopted, local metres (None: none)
    engine: tuple[float, float] | None


class EngineCheck(msgspec.Struct, frozen=True):
    """compared: the (agent, step) decisions of honest agents set side by side; differences: those
    the engine took otherwise; not_modelled: why the engine cannot fly this run (then nothing is
    compared)."""

    compared: int = 0
    differences: list[Difference] = []
    not_modelled: str = ""

    @property
    def ok(self) -> bool:
        return not self.differences
