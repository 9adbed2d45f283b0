"""A recording as its page shows it (`geomav report RUN.mcap`): the mission, a timeline of every
(message, receiver) fate, the result beside the paper's model, the check, as plain columns the
page's script (run.js) draws.

Past DETAIL receptions the timeline is drawn per round and per MAV instead, and the page says so:
a browser keeps drawing a few tens of thousands of markers, not half a million. `--mav` and
`--step` choose the receivers and steps whose every record the page keeps.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Collection
from pathlib import Path

import msgspec

from geomav.analysis import onair
from geomav.analysis.check import check
from geomav.analysis.history import History
from geomav.analysis.results import RunResult, label_of, summarize
from geomav.analysis.theory import exact_error
from geomav.bus.channel.reception import CAUSES, cause_of
from geomav.bus.messages import Abstain, Message, Points, Vote, round_of
from geomav.bus.records import DELIVERED, DROPPED, DUPLICATE, LATE, ON_AIR, Received
from geomav.errors import InputError
from geomav.worldgen.frame import to_local

DETAIL = 60_000  # receptions past which the timeline is drawn per round and per MAV
KINDS = ("share", "vote")
OUTCOMES = ("delivered", "by repeat", "by pull", "by zenoh", "late", "late: host lag", "dropped by the link",
            *CAUSES[1:], "duplicate", "ignored", "refused", "malformed")
_INDEX = {o: i for i, o in enumerate(OUTCOMES)}


class Focus(msgspec.Struct, frozen=True):
    """The receivers and steps whose records the timeline keeps (None: every one)."""

    mavs: frozenset[int] | None = None
    steps: frozenset[int] | None = None

    def keeps(self, mav: int, step: int) -> bool:
        return (self.mavs is None or mav in self.mavs) and (self.steps is None or step in self.steps)


def outcome(r: Received) -> str:
    """What became of a transmission at its receiver, as the page colours it: the fate, and the
    cause where the fate has several (how a delivery was recovered, whose lag made it late, what
    lost it)."""
    if r.fate == DELIVERED:
        by = "delivered" if r.recovered is None else f"by {r.recovered.strategy}"
        return by if by in _INDEX else "delivered"
    if r.fate == LATE:
        return "late: host lag" if r.model_late is False else "late"
    if r.fate == DROPPED:
        cause = cause_of(r.reason)
        return cause if cause in CAUSES[1:] else "dropped by the link"
    return r.fate if r.fate in _INDEX else "malformed"


class _Columns:
    """Columns of equal length, added to a row at a time, as the page's script reads them."""

    def __init__(self, *names: str) -> None:
        self.cols: dict[str, list] = {name: [] for name in names}

    def add(self, *values: object) -> None:
        for col, value in zip(self.cols.values(), values, strict=True):
            col.append(value)


def _what(msg: Message) -> str:
    """A message in a few words, as the hover says it."""
    if isinstance(msg, Vote):
        return "vote: no circle" if msg.estimate is None else f"vote for {msg.estimate.lat:.6f}, {msg.estimate.lon:.6f}"
    if isinstance(msg, Abstain):
        return f"abstains: {msg.reason}"
    if isinstance(msg, Points):
        return f"{len(msg.points)} points"
    return f"point {msg.index + 1}/{msg.count} of indicator {msg.indicator}"


def run_view(history: History, focus: Focus | None = None) -> dict:
    """Everything the run page draws, from the recording alone (every record, or focus's)."""
    focus = focus or Focus()
    result = summarize(history)
    t0 = min((t for t, _ in history.sent), default=min((t for t, _ in history.received), default=0))  # the first send
    return {
        "kind": "run",
        "title": f"geomav run {history.params.run}",
        "mission": _mission(history, result),
        "world": _world(history, t0),
        "timeline": _timeline(history, focus, t0),
        "result": msgspec.to_builtins(result),
        "paper": _paper(history, result),
        "check": _checked(history),
    }


def _mission(history: History, result: RunResult) -> dict:
    p, w = history.params, history.world
    return {"run": p.run, "recording": history.path, "records_version": history.records_version,
            "algorithm": str(p.algorithm.label), "n": w.n, "m": w.m, "k": w.k, "seed": p.seed, "layout": w.layout,
            "recovery": p.recovery.label, "channel": p.channel is not None, "dilation": p.dilation,
            "channel_settings": None if p.channel is None else msgspec.to_builtins(msgspec.structs.asdict(p.channel)),
            "reached": result.reached, "success": result.success,
            "decisions": len(history.decisions), "warning": history.warning or "", "provenance": history.provenance}


def _world(history: History, t0: int) -> dict:
    """The world in its local frame (metres east, north): circles, places, decoys, the true path,
    each MAV's track (fixes with their times), what each adopted at each step and when."""
    w = history.world
    tracks = {str(agent): [[_s(t, t0), *to_local(w.origin, (f.latitude, f.longitude))] for t, f in fixes]
              for agent, fixes in sorted(history.fixes.items())}
    adopted = [[step, agent, *(point or (None, None)), label_of(w, step, point)]
               for step, chosen in sorted(history.adopted().items()) for agent, point in sorted(chosen.items())]
    ends: dict[int, float] = {}
    for t, d in history.decisions:
        ends[d.step] = max(ends.get(d.step, -math.inf), _s(t, t0))
    return {
        "circles": [[s.index, *s.circle.centre, s.circle.radius] for s in w.steps],
        "decoy_circles": [[s.index, *s.decoy_circle.centre, s.decoy_circle.radius] for s in w.steps
                          if s.decoy_circle is not None],
        "places": [[s.index, *p.position] for s in w.steps for p in s.places],
        "decoys": [[s.index, *q] for s in w.steps for p in s.places for q in p.decoys],
        "waypoints": [list(p) for p in w.waypoints],
        "tracks": tracks,
        "adopted": adopted,
        "step_ends": ends,  # per step, when its last decision was taken
    }


def _timeline(history: History, focus: Focus, t0: int) -> dict:
    kept = [(t, r) for t, r in history.received if r.message is not None and focus.keeps(r.agent, r.message.step)]
    aside = Counter(outcome(r) for _, r in history.received if r.message is None)
    detail = len(kept) <= DETAIL
    out: dict = {"outcomes": OUTCOMES, "kinds": KINDS, "detail": detail, "records": len(history.received),
                 "kept": len(kept), "unnamed": dict(aside), "deadlines": _deadlines(history, t0),
                 "heard_late": sum(m.count for _, m in history.missed if m.source == ON_AIR),
                 "focus": {"mavs": sorted(focus.mavs or ()), "steps": sorted(focus.steps or ())}}
    out["rounds"] = _per_round(kept)
    if not detail:
        detail_page = Path(history.path).with_suffix(".detail.html")
        out["note"] = (f"{len(kept):,} receptions: drawn per round and per MAV. For every record, narrow it: "
                       f"geomav report {history.path} --mav 0,1 --step 2 -o {detail_page}")
        return out
    out["received"], out["reasons"] = _received(kept, t0)
    out["sent"] = _sent(history, focus, t0)
    ends = _Columns("t", "mav", "step", "kind", "end", "held", "awaited")
    for t, e in history.rounds:
        if focus.keeps(e.agent, e.step):
            ends.add(_s(t, t0), e.agent, e.step, KINDS.index(e.round), e.end, e.held, e.awaited)
    decisions = _Columns("t", "mav", "step", "label", "source", "support", "share_end", "vote_end")
    for t, d in history.decisions:
        if focus.keeps(d.agent, d.step):
            decisions.add(_s(t, t0), d.agent, d.step, _label(history, d.step, d.adopted), d.source, d.adopted_support,
                          d.share_end, d.vote_end)
    pulls = _Columns("t", "mav", "step", "kind", "role", "requester", "responder", "origin", "attempt", "reason")
    for t, q in history.pulls:
        if focus.keeps(q.agent, q.step):
            pulls.add(_s(t, t0), q.agent, q.step, KINDS.index(q.kind) if q.kind in KINDS else 0, q.role, q.requester,
                      q.responder, q.origin, q.attempt, q.reason)
    out["ends"], out["decisions"], out["pulls"] = ends.cols, decisions.cols, pulls.cols
    return out


def _s(t: int, t0: int) -> float:
    """A log time as the page's seconds since the run's first send."""
    return round((t - t0) / 1e9, 6)


def _label(history: History, step: int, adopted: tuple[float, float] | None) -> str:
    world = history.world
    return label_of(world, step, None if adopted is None else to_local(world.origin, adopted))


def _received(kept: list[tuple[int, Received]], t0: int) -> tuple[dict, list[str]]:
    reasons: dict[str, int] = {"": 0}
    cols = _Columns("t", "to", "from", "step", "kind", "outcome", "copy", "delay", "lag", "reason", "size")
    for t, r in kept:
        msg = r.message
        assert msg is not None
        step, kind = round_of(msg)
        cols.add(_s(t, t0), r.agent, msg.sender, step, KINDS.index(kind), _INDEX[outcome(r)], r.copy,
                 None if r.delay_ms is None else round(r.delay_ms, 3),
                 None if r.lag_ms is None else round(r.lag_ms, 3), reasons.setdefault(r.reason, len(reasons)), r.size)
    return cols.cols, list(reasons)


def _sent(history: History, focus: Focus, t0: int) -> dict:
    """What each MAV sent; a vote with what it voted for (true, decoy, other, none: who voted what)."""
    cols = _Columns("t", "mav", "step", "kind", "copy", "size", "what", "vote")
    for t, s in history.sent:
        msg = s.message
        if focus.keeps(s.agent, msg.step):
            step, kind = round_of(msg)
            vote = None if not isinstance(msg, Vote) else _label(
                history, step, None if msg.estimate is None else (msg.estimate.lat, msg.estimate.lon))
            cols.add(_s(t, t0), s.agent, step, KINDS.index(kind), msg.copy, s.size, _what(msg), vote)
    return cols.cols


def _deadlines(history: History, t0: int) -> list[list]:
    """Per round (step, kind): when its first message went (seconds since t0) and when its deadline
    fell, a deadline of model time later on the wall clock."""
    first: dict[tuple[int, str], int] = {}
    for t, s in history.sent:
        if s.message.copy == 0:
            group = round_of(s.message)
            first[group] = min(first.get(group, t), t)
    wall = history.params.deadline * history.params.dilation
    return [[step, KINDS.index(kind), (t - t0) / 1e9, (t - t0) / 1e9 + wall]
            for (step, kind), t in sorted(first.items())]


def _per_round(kept: list[tuple[int, Received]]) -> dict:
    """Outcomes per round (step, kind) and, per MAV and round, the share of what it was sent that
    it had delivered."""
    counts: dict[tuple[int, int], Counter[int]] = defaultdict(Counter)
    mine: dict[tuple[int, int, int], list[int]] = defaultdict(lambda: [0, 0])
    for _, r in kept:
        assert r.message is not None
        step, kind = round_of(r.message)
        group = (step, KINDS.index(kind))
        counts[group][_INDEX[outcome(r)]] += 1
        tally = mine[(r.agent, *group)]
        tally[0] += r.fate == DELIVERED
        tally[1] += r.fate != DUPLICATE
    groups = sorted(counts)
    return {"groups": [list(g) for g in groups],
            "counts": [[counts[g][i] for i in range(len(OUTCOMES))] for g in groups],
            "mavs": sorted({a for a, _, _ in mine}),
            "delivered": [[a, s, k, round(d / max(total, 1), 4)] for (a, s, k), (d, total) in sorted(mine.items())]}


def _paper(history: History, result: RunResult) -> list[dict]:
    """Per step: the share of MAVs that adopted the true waypoint against the exact model's chance
    that the swarm does (the paper's analysis: every MAV on course, every message delivered); on
    the shared channel, how long each round kept it busy."""
    alg, w = history.params.algorithm, history.world
    busy = onair.busy_s(history) if history.params.channel is not None else {}
    out = []
    for s in result.steps:
        try:
            exact = None if alg.rule is not None else 1 - exact_error(
                alg.number, w.n, w.mean_p(), w.reply_probabilities(s.step), threshold=alg.threshold,
                indicator=alg.indicator, subset=alg.indicators, by_mav=w.p_by_mav)
        except ValueError:
            exact = None
        out.append({"step": s.step, "correct": s.correct, "n": w.n, "share": s.correct / max(w.n, 1),
                    "agreement": s.agreement, "exact": exact,
                    "busy_ms": [round(busy[(s.step, k)] * 1e3, 3) if (s.step, k) in busy else None for k in KINDS]})
    return out


def _checked(history: History) -> dict:
    """geomav check's report, or why it could not run on this recording."""
    try:
        return msgspec.to_builtins(check(history))
    except InputError as exc:
        return {"error": str(exc)}


def parse_focus(mavs: Collection[int] | None, steps: Collection[int] | None, history: History) -> Focus:
    """The focus the flags ask for, each MAV and step checked against the mission (InputError)."""
    n, k = history.world.n, len(history.world.steps)
    for flag, given in (("--mav", mavs), ("--step", steps)):
        if given is not None and not given:
            raise InputError(f"{flag} names none: give ids or ranges such as 0-4,7")
    bad = sorted(m for m in mavs or () if not 0 <= m < n)
    if bad:
        raise InputError(f"--mav {bad[0]}: this run has MAVs 0 to {n - 1}")
    bad = sorted(s for s in steps or () if not 1 <= s <= k)
    if bad:
        raise InputError(f"--step {bad[0]}: this run has steps 1 to {k}")
    return Focus(None if mavs is None else frozenset(mavs), None if steps is None else frozenset(steps))


def summary(view: dict) -> dict:
    """What `geomav report --json` says of a run page: what it shows, as the page counts it."""
    timeline, mission = view["timeline"], view["mission"]
    counts = timeline["rounds"]["counts"]
    totals = [sum(col) for col in zip(*counts, strict=True)] if counts else [0] * len(OUTCOMES)
    return {"mavs": mission["n"], "steps": len(view["result"]["steps"]), "receptions": timeline["kept"],
            "detail": timeline["detail"], "decisions": mission["decisions"], "success": mission["success"],
            "by_outcome": {o: c for o, c in zip(OUTCOMES, totals, strict=True) if c}}
