"""The round schedule, one for the process agents, the engine and the what-if replay.

Each step has a share round and then a vote round: round 2i-1 and round 2i of step i, then one
closing round in which agents wait for each other to finish. Round r ends r deadlines after the
mission started (all agents ready), on one clock, not when an agent entered the round: an agent that
waited out a lost vote starts its next step late, and on a per-agent clock its points would reach
the others after their share round had closed.
"""

from __future__ import annotations


def share_round(step: int) -> int:
    return 2 * step - 1


def vote_round(step: int) -> int:
    return 2 * step


def closing_round(steps: int) -> int:
    return 2 * steps + 1


def start_s(round_number: int, deadline_s: float) -> float:
    """When the round begins, in seconds since the mission started."""
    return (round_number - 1) * deadline_s


def end_s(round_number: int, deadline_s: float) -> float:
    """When the round ends at the latest, in seconds since the mission started."""
    return round_number * deadline_s
