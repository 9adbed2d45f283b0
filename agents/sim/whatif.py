"""What-if replays: re-decide a recorded mission offline under another algorithm or link model.

Where the recording holds what the new setting needs, the recorded share messages themselves go
through the new link model: the same algorithm always can; a flat (algorithm 3) recording of all
MAVs and indicators holds every reply, from which any algorithm's shares follow (from the replies
of the indicators it queries). The link model draws as the recording's own run drew. Otherwise (say,
algorithm 3 asked of an algorithm 2 recording, whose MAVs shared one majority point each) the
recording cannot answer, and the mission is re-flown from the recorded world and seed on the
in-process engine: sensing is counter-based, so those are the replies the MAVs would have had.
"""

from __future__ import annotations

from collections import defaultdict

import msgspec

from geomav.analysis.history import History
from geomav.bus.links import Faults
from geomav.bus.messages import Abstain, BusMessage, RefPoint
from geomav.core.algorithms import Algorithm, algorithm, queried
from geomav.core.recognition import Reply
from geomav.output import Output
from geomav.sim.engine import fly, play_rounds, share_messages
from geomav.worldgen import Vec
from geomav.worldgen.frame import to_local


class WhatIfStep(msgspec.Struct, frozen=True):
    step: int
    recorded_correct: int
    correct: int


class WhatIf(Output, frozen=True, tag="whatif"):
    """What `geomav whatif --json` prints: per step, how many MAVs were right then and would be now."""

    source: str  # "recorded messages" or "re-flown from world and seed"
    note: str
    algorithm: int | str
    steps: list[WhatIfStep]
    recorded_reached: int
    reached: int
    success: bool


def alternative(recorded: Algorithm, spec: int | str | None, m: int, indicator: int | None = None,
                threshold: int | None = None) -> Algorithm:
    """The algorithm a what-if asks for: the recorded one (spec None or the same) or another with its
    defaults, with the indicator (algorithm 1) and threshold (algorithm 4) the user gave."""
    base = recorded if spec is None or str(spec) == str(recorded.label) else algorithm(spec)
    changes = {"indicator": indicator if base.number == 1 else None, "threshold": threshold if base.number == 4 else None}
    return msgspec.structs.replace(base, **{name: value for name, value in changes.items() if value is not None})


def what_if(history: History, alg: Algorithm, faults: Faults, deadline_ms: float) -> WhatIf:
    """The recorded mission re-decided under alg and faults; InputError if they do not fit it."""
    world, recorded = history.world, history.params.algorithm
    faults.check(world.n)
    if alg != recorded:  # the recorded one ran already (and a plug-in need not be at hand to replay it)
        alg = alg.check(world.n, world.m)
    was = history.correct()
    before = {s.index: len(was.get(s.index, ())) for s in world.steps}
    recorded_reached = len(set(range(world.n)).intersection(*(was.get(s.index, set()) for s in world.steps)))
    full_flat = recorded.rule is None and recorded.number == 3 and recorded.members is None and recorded.indicators is None
    if alg == recorded or full_flat:
        return _replayed(history, alg, faults, deadline_ms, before, recorded_reached)
    mission = fly(world, alg, history.params.seed, faults, deadline_ms)
    steps = [WhatIfStep(s.step, before[s.step], s.correct) for s in mission.steps]
    note = (f"the recording (algorithm {recorded.label}) does not hold what algorithm {alg.label} shares; "
            "re-flown on the in-process engine from the recorded world and seed")
    return WhatIf("re-flown from world and seed", note, alg.label, steps, recorded_reached, mission.reached,
                  mission.success)


def _replayed(history: History, alg: Algorithm, faults: Faults, deadline_ms: float, before: dict[int, int],
              recorded_reached: int) -> WhatIf:
    """The recorded share messages (or, from a full flat recording, alg's shares of the recorded
    replies) through the new link model and the agents' own rounds."""
    world, clues, n = history.world, history.world.clues(), history.world.n
    wanted = set(queried(alg, world.m))
    shares_by_step: dict[int, list[BusMessage]] = defaultdict(list)
    for _, s in sorted(history.sent, key=lambda x: (x[1].message.step, x[1].message.sender, x[1].message.seq)):
        if isinstance(s.message, (RefPoint, Abstain)):
            shares_by_step[s.message.step].append(s.message)
    links = None if faults.perfect else history.link_model(faults)
    positions: list[Vec] = [world.waypoints[0]] * n
    seqs = [0] * n
    reached = set(range(n))
    steps = []
    for step in (s.index for s in world.steps):
        shares = shares_by_step[step]
        if alg != history.params.algorithm:  # derive the new shares from the flat recording's replies
            replies: dict[int, list[Reply]] = defaultdict(list)
            for m in shares:
                if isinstance(m, RefPoint) and m.indicator in wanted:
                    replies[m.sender].append(Reply(m.indicator, to_local(clues.origin, (m.lat, m.lon))))
            shares = share_messages(alg, replies, clues, step, positions, seqs, "what-if")
        else:
            for m in shares:
                seqs[m.sender] = max(seqs[m.sender], m.seq)
        played = play_rounds(clues, step, shares, n, links, deadline_ms, positions, seqs, "what-if", history.sampler)
        for v, p in enumerate(played.adopted):
            if p is not None:
                positions[v] = p
            if not world.is_waypoint(step, p):
                reached.discard(v)
        steps.append(WhatIfStep(step, before[step], sum(world.is_waypoint(step, p) for p in played.adopted)))
    note = ("the recorded share messages went through the new link model; points are those the MAVs recorded, "
            "even where the what-if would have sent a MAV off course earlier")
    return WhatIf("recorded messages", note, alg.label, steps, recorded_reached, len(reached), len(reached) > n / 2)
