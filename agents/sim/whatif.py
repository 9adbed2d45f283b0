"""What-if replays: re-decide a recorded mission offline under another algorithm or link model.

Where the recording holds what the new setting needs, the recorded share messages themselves go
through the new link model, from the places the MAVs sent them from: the same algorithm always can,
under any vote policy and quorum; a flat (algorithm 3) recording of all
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
from geomav.bus.messages import Abstain, RefPoint
from geomav.core.algorithms import Algorithm, algorithm, queried, voter
from geomav.core.flight import start_of
from geomav.core.recognition import Reply
from geomav.core.recovery import NONE, Recovery, in_logical_time
from geomav.errors import InputError
from geomav.output import Output
from geomav.sim.engine import engine_lies, fly, play_rounds, share_messages
from geomav.sim.exchange import RoundSettings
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
    recovery: str
    steps: list[WhatIfStep]
    recorded_reached: int
    reached: int
    success: bool


def alternative(recorded: Algorithm, spec: int | str | None, m: int, indicator: int | None = None,
                threshold: int | None = None, vote: str | None = None, quorum: float | None = None,
                adapt: float | None = None, chernoff: float | None = None) -> Algorithm:
    """The algorithm a what-if asks for: the recorded one (spec None or the same) or another with its
    defaults, with the indicator (algorithm 1), threshold (algorithm 4, and the eps Eq. 5 picked it
    at), adaptation (algorithm 3), vote policy and quorum the user gave."""
    base = recorded if spec is None or str(spec) == str(recorded.label) else algorithm(spec)
    changes = {"indicator": indicator if base.number == 1 else None,
               "threshold": threshold if base.number == 4 else None,
               "vote": vote, "quorum": quorum, "adapt": adapt if base.number == 3 else None}
    if changes["threshold"] is not None:  # a t given, or picked by Eq. 5 (chernoff: at which eps)
        changes["chernoff"] = chernoff
    return msgspec.structs.replace(base, **{name: value for name, value in changes.items()
                                            if value is not None or name == "chernoff"})


def what_if(history: History, alg: Algorithm, faults: Faults, deadline_ms: float, recovery: Recovery = NONE) -> WhatIf:
    """The recorded mission re-decided under alg, faults and the recovery strategy; InputError if
    they do not fit it."""
    world, recorded = history.world, history.params.algorithm
    if history.filtered:
        raise InputError(f"{history.path} is an excerpt (geomav filter): what-if flies the whole mission again; "
                         f"give it the recording it was cut from, {history.filtered.get('source', '')}")
    if history.params.batch:
        raise InputError("a recording flown with --batch: the engine sends one message a point, so it cannot "
                         "re-decide what the link model did to batches")
    faults.check(world.n)
    in_logical_time(recovery)
    engine_lies(faults, world.n, history.params.seed, world)  # a nemesis the rounds cannot replay is refused
    if alg != recorded:  # the recorded one ran already (and a plug-in need not be at hand to replay it)
        alg = alg.check(world.n, world.m)
    was = history.correct()
    before = {s.index: len(was.get(s.index, ())) for s in world.steps}
    recorded_reached = len(history.reached())
    full_flat = (recorded.rule is None and recorded.number == 3 and recorded.members is None
                 and recorded.indicators is None and recorded.adapt is None and alg.adapt is None)
    same_shares = msgspec.structs.replace(alg, vote=recorded.vote, quorum=recorded.quorum) == recorded
    if same_shares or full_flat:
        return _replayed(history, alg, same_shares, faults, deadline_ms, recovery, before, recorded_reached)
    p = history.params
    mission = fly(world, alg, p.seed, faults, deadline_ms, speed=p.speed, time_scale=p.time_scale, recovery=recovery,
                  channel=p.channel)
    steps = [WhatIfStep(s.step, before[s.step], s.correct) for s in mission.steps]
    note = (f"the recording (algorithm {recorded.label}) does not hold what algorithm {alg.label} shares; "
            "re-flown on the in-process engine from the recorded world and seed")
    return WhatIf("re-flown from world and seed", note, alg.label, recovery.label, steps, recorded_reached,
                  mission.reached, mission.success)


def _replayed(history: History, alg: Algorithm, same_shares: bool, faults: Faults, deadline_ms: float,
              recovery: Recovery, before: dict[int, int], recorded_reached: int) -> WhatIf:
    """The recorded share messages (their voter flags as alg says, each MAV under the N' and I' it
    recorded; or, from a full flat recording, alg's shares of the recorded replies) through the new
    link model and the agents' own rounds."""
    world, clues, n, params = history.world, history.world.clues(), history.world.n, history.params
    recorded_views = history.views()
    wanted = set(queried(alg, world.m))
    shares_by_step: dict[int, list[RefPoint | Abstain]] = defaultdict(list)
    for _, s in sorted(history.sent, key=lambda x: (x[1].message.step, x[1].message.sender, x[1].message.seq)):
        if isinstance(s.message, (RefPoint, Abstain)) and s.message.copy == 0:
            shares_by_step[s.message.step].append(s.message)
    medium = None if faults.perfect and params.channel is None else history.medium(faults, recovery.copies)
    rules = RoundSettings(clues=clues, m=world.m, medium=medium, sched=history.schedule(deadline_ms / 1000),
                          recovery=recovery, run="what-if", sampler=history.sampler)
    places: list[Vec] = [world.waypoints[0]] * n
    adopted: list[Vec | None] = [None] * n
    seqs = [0] * n
    steps = []
    chosen: dict[int, dict[int, Vec | None]] = {}  # per step, per MAV, the waypoint adopted
    for step in (s.index for s in world.steps):
        shares = shares_by_step[step]
        for m in shares:  # each MAV's place: where it sent its share from
            if m.pos is not None:
                places[m.sender] = to_local(clues.origin, m.pos)
        views = [alg] * n
        if same_shares:
            views = [msgspec.structs.replace(recorded_views.get((u, step), alg), vote=alg.vote, quorum=alg.quorum)
                     for u in range(n)]
            if alg.vote != params.algorithm.vote:  # each share's voter flag as the new policy has it
                shares = [msgspec.structs.replace(m, voter=voter(views[m.sender], m.sender, isinstance(m, RefPoint)))
                          for m in shares]
            for m in shares:
                seqs[m.sender] = max(seqs[m.sender], m.seq)
        else:  # derive the new shares from the flat recording's replies
            replies: dict[int, list[Reply]] = defaultdict(list)
            for m in shares:
                if isinstance(m, RefPoint) and m.indicator in wanted:
                    replies[m.sender].append(Reply(m.indicator, to_local(clues.origin, (m.lat, m.lon))))
            shares = share_messages(rules, views, replies, step, places, seqs)
        played = play_rounds(rules, views, step, shares, places, seqs)
        adopted = played.adopted
        chosen[step] = dict(enumerate(adopted))
        steps.append(WhatIfStep(step, before[step], sum(world.is_waypoint(step, p) for p in adopted)))
    final = {v: start_of(places[v], adopted[v]) for v in range(n)}
    reached = len(history.reached_from(chosen, final))  # as that run counted it
    note = ("the recorded share messages went through the new link model from the places they were sent from; "
            "points are those the MAVs recorded, even where the what-if would have sent a MAV elsewhere")
    if history.params.loss_layer == "transport":
        note += "; the run's faults acted on datagrams below Zenoh, the what-if's act on messages"
    if history.params.recovery.strategy == "zenoh":
        note += "; the run's zenoh recovery acted below the messages and is not replayed"
    return WhatIf("recorded messages", note, alg.label, recovery.label, steps, recorded_reached, reached,
                  reached > n / 2)
