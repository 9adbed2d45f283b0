"""The decision audit: re-run every recorded decision on exactly the messages it was made from.

A recording is a history; this is its checker. For each agent and step the Decision record names
the points and votes the agent used, by (sender, seq), and what its quorums were taken of; the
audit looks them up among what that agent sent and was delivered, runs the same decision functions
the agents run under the recorded vote policy and quorum, and reports every decision that does not
come out the same.

"The same" is what a decision is, not the last bits of its floats: whether a circle was found,
its support (the inlier set where the recording holds it, else its size), the tie flag, and the
circle, waypoint and adopted waypoint to within TOLERANCE_M. A recording made on another CPU
therefore audits here, and a decision that changed does not. Decisions are re-run with the RANSAC
draws their run made, and checked on what their recording holds (History.has).
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, cast

import msgspec

from geomav.analysis.history import History
from geomav.bus.messages import Abstain, Estimate, Message, RefPoint, Vote, carried, msg_id
from geomav.bus.records import DELIVERED, Decision, MsgId
from geomav.core.algorithms import Algorithm, OwnDecision, cap, points_per_mav
from geomav.core.protocol import POINTS, VOTES, Settled, announced_by, decision_of, expectations, quorate, settle
from geomav.core.subsets import adapted
from geomav.output import Output
from geomav.worldgen import Clues, Vec
from geomav.worldgen.frame import to_local

TOLERANCE_M = 1e-3


class Difference(msgspec.Struct, frozen=True):
    """One field of one decision that did not reproduce."""

    agent: int
    step: int
    what: str
    recorded: Any
    recomputed: Any


class AuditReport(Output, frozen=True, tag="audit"):
    """What `geomav audit --json` prints; ok when every decision reproduced."""

    decisions: int
    reproduced: int
    findings: list[Difference]
    ok: bool
    tolerance_m: float = TOLERANCE_M
    wall_s: float | None = None
    undecidable: int = 0  # in a filtered recording (geomav filter): decisions whose inputs the cut left out


def holdings(history: History) -> dict[int, dict[MsgId, Message]]:
    """Per agent, every message it held: what it sent, and what was delivered to it."""
    held: dict[int, dict[MsgId, Message]] = defaultdict(dict)
    for _, s in history.sent:
        for m in carried(s.message):
            held[s.agent][msg_id(m)] = m
    for _, r in history.received:
        if r.fate == DELIVERED and r.message is not None:
            for m in carried(r.message):
                held[r.agent][msg_id(m)] = m
    return held


def _apart(a: Vec | None, b: Vec | None) -> bool:
    """Whether two points (None: no point) differ by more than the tolerance."""
    if a is None or b is None:
        return (a is None) != (b is None)
    return math.dist(a, b) > TOLERANCE_M


def _own(d: Decision, decision: OwnDecision | None, clues: Clues,
         has_inliers: bool) -> list[tuple[str, object, object]]:
    """(field, recorded, recomputed) for each field of the own decision that differs (its inliers
    where the recording names them)."""
    recorded: Estimate | None = d.estimate
    if (recorded is None) != (decision is None):
        return [("own decision", msgspec.to_builtins(recorded), None if decision is None else "a circle")]
    if recorded is None or decision is None:
        return []
    out: list[tuple[str, object, object]] = []
    inliers = [tuple(d.points[i]) for i in decision.inliers]
    if has_inliers and [tuple(x) for x in d.inliers or ()] != inliers:
        out.append(("inliers", d.inliers, inliers))
    if recorded.support != decision.support:
        out.append(("support", recorded.support, decision.support))
    if d.tied != decision.tied:
        out.append(("tie flag", d.tied, decision.tied))
    origin = clues.origin
    for name, was, now in (
        ("waypoint", to_local(origin, (recorded.lat, recorded.lon)), decision.waypoint),
        ("centre", to_local(origin, (recorded.centre_lat, recorded.centre_lon)), decision.circle.centre),
    ):
        if _apart(was, now):
            out.append((name, was, now))
    if abs(recorded.radius - decision.circle.radius) > TOLERANCE_M:
        out.append(("radius", recorded.radius, decision.circle.radius))
    return out


def _flown(d: Decision, view: Algorithm, mine: dict[MsgId, Message], own: list[Message],
           m: int, configured: Algorithm) -> list[tuple[str, object, object]]:
    """(field, recorded, recomputed) for what a decision was taken with besides its messages (where the
    recording holds it) and that differs: its N' and I', whether it voted (its share's flag, its
    vote), what its quorums expected."""
    out: list[tuple[str, object, object]] = []
    subsets = [None if x is None else list(x) for x in (view.members, view.indicators)]
    if [d.n_prime, d.i_prime] != subsets:
        out.append(("N' and I'", [d.n_prime, d.i_prime], subsets))
    flags = {msg.voter for msg in own if isinstance(msg, (RefPoint, Abstain))}  # carried: never a batch
    voted = any(isinstance(msg, Vote) for msg in own)
    if flags != {d.voter} or voted != d.voter:
        out.append(("voter", d.voter, {"share says": sorted(flags), "voted": voted}))
    # the points were checked RefPoints (see audit); an agent names only its Abstains among abstains
    shares = cast(list[RefPoint | Abstain], [mine[tuple(ref)] for ref in d.points + d.abstains])
    points, voters = expectations(announced_by(shares, cap(configured, m)), d.alive or [], points_per_mav(view, m))
    if [points, len(voters)] != [d.expected_points, d.expected_votes]:
        out.append(("expected points and votes", [d.expected_points, d.expected_votes], [points, len(voters)]))
    return out


def audit(history: History) -> AuditReport:
    world, clues, sampler, alg = history.world, history.world.clues(), history.sampler, history.params.algorithm
    has = history.has
    held = holdings(history)
    sent_by: dict[tuple[int, int], list[Message]] = defaultdict(list)
    for _, s in history.sent:
        if s.message.sender == s.agent:  # not a liar's forgeries or replays of others' messages
            sent_by[(s.agent, s.message.step)] += carried(s.message)
    findings: list[Difference] = []
    decided: dict[tuple[int, tuple[MsgId, ...]], OwnDecision | None] = {}
    views: dict[int, Algorithm] = {}  # each agent's N' and I' as they adapt
    reproduced = 0
    recorded, undecidable = history.views() if history.filtered else {}, 0  # a cut's first step: its view then
    for d in sorted((d for _, d in history.decisions), key=lambda d: (d.agent, d.step)):
        mine, view = held.get(d.agent, {}), views.get(d.agent, recorded.get((d.agent, d.step), alg))
        missing = [ref for ref in d.points + d.votes + d.abstains if tuple(ref) not in mine]
        if missing and history.filtered:
            undecidable += 1
            continue
        if missing:
            findings.append(Difference(d.agent, d.step, "messages used but not in the recording", None, missing[:5]))
            continue
        used_points = [mine[tuple(ref)] for ref in d.points]
        used_votes = {mine[tuple(ref)].sender: mine[tuple(ref)] for ref in d.votes}
        points = [p for p in used_points if isinstance(p, RefPoint)]
        votes = {sender: v for sender, v in used_votes.items() if isinstance(v, Vote)}
        if len(points) < len(used_points) or len(votes) < len(used_votes):
            findings.append(Difference(d.agent, d.step, "a used message is of the wrong kind", None, None))
            continue
        key = (d.step, tuple(tuple(ref) for ref in d.points))
        if key not in decided:
            decided[key] = decision_of(points, d.step, clues, sampler)
        decision = decided[key]
        lacked_points = decision is not None and not quorate(decision.support, d.expected_points or 0, alg.quorum)
        differences = _own(d, None if lacked_points else decision, clues, has.inliers)
        if has.decision_inputs:
            differences += _flown(d, view, mine, sent_by[(d.agent, d.step)], world.m, alg)
        settled = settle(None if lacked_points else decision, votes, clues, alg, d.expected_votes or 0)
        differences += _adopted(d, settled, lacked_points, clues)
        views[d.agent] = adapted(view, alg, points, settled.circle, clues, world.n, world.m)
        findings += [Difference(d.agent, d.step, what, was, now) for what, was, now in differences]
        reproduced += not differences
    return AuditReport(len(history.decisions), reproduced, findings, not findings, undecidable=undecidable)


def _adopted(d: Decision, settled: Settled, lacked_points: bool,
             clues: Clues) -> list[tuple[str, object, object]]:
    """(field, recorded, recomputed) for each part of the adoption that differs."""
    out: list[tuple[str, object, object]] = []
    adoption = settled.adoption
    recorded_adopted = None if d.adopted is None else to_local(clues.origin, d.adopted)
    if _apart(recorded_adopted, adoption.waypoint):
        out.append(("adopted waypoint", recorded_adopted, adoption.waypoint))
    if adoption.support != d.adopted_support:
        out.append(("adopted support", d.adopted_support, adoption.support))
    if settled.source != d.source:
        out.append(("adopted from", d.source, settled.source))
    lacking = [name for name, lacked in ((POINTS, lacked_points), (VOTES, settled.lacked_votes)) if lacked]
    if lacking != d.lacking:
        out.append(("quorums missed", d.lacking, lacking))
    return out
