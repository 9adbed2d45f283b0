"""The liar study's two knobs, shared by the engine's and the process swarms' studies: how many
colluding liars, and which defences the honest MAVs keep."""

from __future__ import annotations

import msgspec

from geomav.bus.links import Faults
from geomav.bus.nemesis import STRATEGIES, Action
from geomav.core.algorithms import Algorithm
from geomav.errors import InputError

QUORUM = 0.5  # the quorum a defended swarm keeps: a decision needs more than half the expected points or votes
DEFENCES = {"none": (False, None), "caps": (True, None), "quorum": (False, QUORUM), "caps+quorum": (True, QUORUM)}


def defended(alg: Algorithm, defence: str) -> Algorithm:
    """alg with the defence's caps and quorum."""
    caps, quorum = DEFENCES[defence]
    return msgspec.structs.replace(alg, caps=caps, quorum=quorum)


def with_liars(faults: Faults, count: int, strategy: str) -> Faults:
    """faults with agents 0..count-1 lying by strategy (the worlds are random: which ids lie is not)."""
    if not count:
        return faults
    return msgspec.structs.replace(faults,
                                   nemesis=[*faults.nemesis, Action("liar", list(range(count)), strategy=strategy)])


def check(liars: tuple[int, ...], strategy: str, defences: tuple[str, ...], largest_n: int) -> None:
    """InputError unless every count of liars fits the largest swarm (a smaller one skips those it cannot hold)."""
    if any(x < 0 or x >= largest_n for x in liars):
        raise InputError(f"--liars must lie in 0..{largest_n - 1} (the largest swarm has {largest_n} MAVs)")
    if strategy not in STRATEGIES:
        raise InputError(f"--liar-strategy {strategy!r}: expected one of {', '.join(STRATEGIES)}")
    unknown = [d for d in defences if d not in DEFENCES]
    if unknown or not defences:
        raise InputError(f"--defences {','.join(unknown)}: expected comma-separated {', '.join(DEFENCES)}")
