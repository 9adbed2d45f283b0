"""What-if replays: re-decide a recorded mission offline under another algorithm or link model.

Where the recording holds what the new setting needs, the recorded share messages themselves go
through the new link model: the same algorithm always can; a flat (algorithm 3) recording of all
MAVs and indicators holds every reply, from which any algorithm's shares follow. Otherwise (say,
algorithm 3 asked of an algorithm 2 recording, whose MAVs shared one majority point each) the
recording cannot answer, and the mission is re-flown from the recorded world and seed on the
in-process engine: sensing is counter-based, so those are the replies the MAVs would have had.
"""

from __future__ import annotations

from collections import defaultdict

import msgspec

from geomav.core.algorithms import Algorithm
from geomav.sim.engine import fly, play_rounds, share_messages
from geomav.analysis.history import History
from geomav.core.recognition import Reply
from geomav.bus.links import Faults, LinkModel
from geomav.bus.messages import Abstain, BusMessage, RefPoint
from geomav.worldgen import Vec
from geomav.worldgen.frame import to_local


class WhatIfStep(msgspec.Struct, frozen=True):
    step: int
    recorded_correct: int
    correct: int


class WhatIf(msgspec.Struct, frozen=True):
    source: str  # "recorded messages" or "re-flown from world and seed"
    note: str
    algorithm: int
    steps: list[WhatIfStep]
    recorded_reached: int
    reached: int
    success: bool


def what_if(history: History, alg: Algorithm, faults: Faults, deadline_ms: float) -> WhatIf:
    world, clues = history.world, history.world.clues()
    n, seed = world.n, int(history.params["seed"])
    recorded = msgspec.convert(history.params["algorithm_options"], Algorithm)
    recorded_correct: dict[int, dict[int, bool]] = defaultdict(dict)
    for _, d in history.decisions:
        p = None if d.adopted is None else to_local(clues.origin, d.adopted)
        recorded_correct[d.step][d.agent] = world.is_waypoint(d.step, p)
    recorded_reached = sum(all(recorded_correct[s.index].get(u, False) for s in world.steps) for u in range(n))
    full_flat = recorded.number == 3 and recorded.members is None and recorded.indicators is None
    if alg != recorded and not full_flat:
        mission = fly(world, alg, seed, faults, deadline_ms)
        steps = [WhatIfStep(s.step, sum(recorded_correct[s.step].values()), s.correct) for s in mission.steps]
        note = (f"the recording (algorithm {recorded.number}) does not hold what algorithm {alg.number} shares; "
                "re-flown on the in-process engine from the recorded world and seed")
        return WhatIf("re-flown from world and seed", note, alg.number, steps, recorded_reached, mission.reached,
                      mission.success)
    shares_by_step: dict[int, list[BusMessage]] = defaultdict(list)
    for _, s in sorted(history.sent, key=lambda x: (x[1].message.step, x[1].message.sender, x[1].message.seq)):
        if isinstance(s.message, (RefPoint, Abstain)):
            shares_by_step[s.message.step].append(s.message)
    links = None if faults == Faults() else LinkModel(faults, seed)
    positions: list[Vec] = [world.waypoints[0]] * n
    seqs = [0] * n
    reached = set(range(n))
    steps = []
    for step in (s.index for s in world.steps):
        shares = shares_by_step[step]
        if alg != recorded:  # derive the new shares from the flat recording's replies
            replies: dict[int, list[Reply]] = defaultdict(list)
            for m in shares:
                if isinstance(m, RefPoint):
                    replies[m.sender].append(Reply(m.indicator, to_local(clues.origin, (m.lat, m.lon))))
            shares = share_messages(alg, replies, clues, step, positions, seqs, "what-if")
        else:
            for m in shares:
                seqs[m.sender] = max(seqs[m.sender], m.seq)
        rounds = play_rounds(clues, step, shares, n, links, deadline_ms, 2 * (step - 1) * deadline_ms / 1000,
                             positions, seqs, "what-if")
        for v, p in enumerate(rounds.adopted):
            if p is not None:
                positions[v] = p
            if not world.is_waypoint(step, p):
                reached.discard(v)
        correct = sum(world.is_waypoint(step, p) for p in rounds.adopted)
        steps.append(WhatIfStep(step, sum(recorded_correct[step].values()), correct))
    note = ("the recorded share messages went through the new link model; points are those the MAVs recorded, "
            "even where the what-if would have sent a MAV off course earlier")
    return WhatIf("recorded messages", note, alg.number, steps, recorded_reached, len(reached), len(reached) > n / 2)
