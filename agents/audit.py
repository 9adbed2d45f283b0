"""The decision audit: re-run every recorded decision on exactly the messages it was made from.

A recording is a history; this is its checker. For each agent and step the Decision record names
the points and votes the agent used, by (sender, seq); the audit looks them up among what that
agent sent and was delivered, runs the same decision functions the agents run, and reports every
decision that does not come out the same.
"""

from __future__ import annotations

from collections import defaultdict

import msgspec

from agents.history import History
from agents.protocol import adoption_of, decision_of, estimate_of
from geomav_bus.messages import Message, RefPoint, Vote
from geomav_bus.records import MsgId
from worldgen.frame import to_geo


class Finding(msgspec.Struct, frozen=True):
    agent: int
    step: int
    what: str
    recorded: object
    recomputed: object


class AuditReport(msgspec.Struct, frozen=True):
    decisions: int
    reproduced: int
    findings: list[Finding]

    @property
    def ok(self) -> bool:
        return not self.findings


def holdings(history: History) -> dict[int, dict[MsgId, Message]]:
    """Per agent, every message it held: what it sent, and what was delivered to it."""
    held: dict[int, dict[MsgId, Message]] = defaultdict(dict)
    for _, s in history.sent:
        held[s.agent][(s.message.sender, s.message.seq)] = s.message
    for _, r in history.received:
        if r.fate == "delivered" and r.message is not None:
            held[r.agent][(r.message.sender, r.message.seq)] = r.message
    return held


def audit(history: History) -> AuditReport:
    clues = history.world.clues()
    held = holdings(history)
    findings: list[Finding] = []
    decided: dict[tuple[int, tuple[MsgId, ...]], object] = {}
    reproduced = 0
    for _, d in history.decisions:
        mine = held.get(d.agent, {})
        missing = [ref for ref in d.points + d.votes if tuple(ref) not in mine]
        if missing:
            findings.append(Finding(d.agent, d.step, "messages used but not in the recording", None, missing[:5]))
            continue
        points = [mine[tuple(ref)] for ref in d.points]
        votes = {mine[tuple(ref)].sender: mine[tuple(ref)] for ref in d.votes}
        if not all(isinstance(p, RefPoint) for p in points) or not all(isinstance(v, Vote) for v in votes.values()):
            findings.append(Finding(d.agent, d.step, "a used message is of the wrong kind", None, None))
            continue
        key = (d.step, tuple(tuple(ref) for ref in d.points))
        if key not in decided:
            decided[key] = estimate_of(decision_of(points, d.step, clues), clues.origin)
        estimate = decided[key]
        adoption = adoption_of(votes, clues)
        adopted = None if adoption.waypoint is None else to_geo(clues.origin, adoption.waypoint)
        before = len(findings)
        if estimate != d.estimate:
            findings.append(Finding(d.agent, d.step, "own decision", msgspec.to_builtins(d.estimate),
                                    msgspec.to_builtins(estimate)))
        if adopted != (None if d.adopted is None else tuple(d.adopted)) or adoption.support != d.adopted_support:
            findings.append(Finding(d.agent, d.step, "adopted waypoint", [d.adopted, d.adopted_support],
                                    [adopted, adoption.support]))
        reproduced += len(findings) == before
    return AuditReport(len(history.decisions), reproduced, findings)
