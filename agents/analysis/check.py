"""The history checker: Jepsen-style invariants over a recording, apart from the decision audit.

The audit re-runs each decision on its inputs; the checker asks whether the history is one a
correct swarm could have made, whatever the network and the nemesis did:

  fates        every message a live agent sent under its own id has an outcome at every live
               receiver (delivered, dropped, late, refused, ...) for its first send and each of
               its copies, is delivered at most once, and every pulled delivery was served by the
               holder it names
  used         no decision used a message that was not the agent's own or delivered to it before
  termination  every live agent decided every step it was there for, by the round's deadline
  validity     every adopted waypoint was proposed: some vote's, or the agent's own decision
  nemesis      every scheduled action appears, at its step or time; a killed process records
               nothing after it died, a frozen one sends nothing while frozen
  agreement    reported, not required (loss may split a swarm legitimately): the share of honest
               on-course agents in the largest group of each step

"Live" is what the recording shows: a receiver is live for a step it decided and got past (it
decided the next one or finished). `fates` excuses what was sent while the nemesis struck: from
just before a process died or froze until Zenoh noticed (its lease) and, after a restart, until the
new process was back, a message in flight through that router, to it or from it, may be lost with
it; likewise around the death of one of the hub's routers (records version 13), until its clients
are through to another. It leaves out the agents the nemesis froze, from their freeze on: a woken agent opens a new
session, and Zenoh 1.10 did not always route that session's publications to every subscriber (a
receiver then got them only through pulls). Where the loss acts below Zenoh, a dropped datagram has
no per-message outcome, and `fates` is not checked.
"""

from __future__ import annotations

import math
from collections import defaultdict

import msgspec

from geomav.analysis.audit import TOLERANCE_M
from geomav.analysis.engine import EngineCheck
from geomav.analysis.excerpt import keeps, undecidable
from geomav.analysis.fidelity import UNKNOWN, WHY_UNKNOWN, Fidelity, fidelity
from geomav.analysis.history import History
from geomav.analysis.onair import recomputed
from geomav.analysis.results import groups
from geomav.bus.io.topology import RETRY_MAX_S, lease_s
from geomav.bus.messages import MsgId, Vote, carried, msg_id
from geomav.bus.nemesis import RECORDED, plan
from geomav.bus.records import DELIVERED, NOT_CARRIED_OUT
from geomav.core.recognition import TRUE_AREA
from geomav.mission import format_ids, ids_of
from geomav.output import Output
from geomav.worldgen.frame import to_local

# the host's lag first: it explains the rest
INVARIANTS = ("fidelity", "fates", "used", "termination", "validity", "nemesis", "channel")
SLACK_S = 0.5  # what the checker allows beyond a deadline or a strike's time: process scheduling
FINDINGS_SHOWN = 100


class Violation(msgspec.Struct, frozen=True):
    invariant: str
    agent: int | None
    step: int | None
    what: str


class Tally(msgspec.Struct, frozen=True):
    checked: int
    violated: int


class CheckReport(Output, frozen=True, tag="check"):
    """What `geomav check --json` prints; ok when no invariant is violated. agreement: per step, the
    share of honest on-course agents that adopted the waypoint most of them adopted (None: none
    on course). not_checked: what the recording cannot tell, and why."""

    recording: str
    ok: bool
    invariants: dict[str, Tally]
    findings: list[Violation]
    agreement: dict[int, float | None]
    not_checked: list[str] = []
    fidelity: Fidelity | None = None
    engine: EngineCheck | None = None  # check --engine: the decisions against the in-process engine's


class _Checker:
    def __init__(self, history: History) -> None:
        self.h = history
        self.findings: list[Violation] = []
        self.checked: dict[str, int] = defaultdict(int)
        self.not_checked: list[str] = []
        self.judged: Fidelity | None = None
        self.steps = len(history.world.steps)
        self.decided: dict[tuple[int, int], int] = {(d.agent, d.step): t for t, d in history.decisions}
        self.finished = {e.agent for _, e in history.lifecycle if e.event == "finished"}
        struck = [(t, n) for t, n in history.nemesis if n.carried_out]
        self.frozen = {n.agent: t for t, n in reversed(struck) if n.action == "pause"}  # agent: when it first froze
        self.restarted = {n.agent for _, n in struck if n.action == "restart"}
        self.ended = _ended(history)
        self.kept = keeps(history.filtered)  # what a filtered recording kept (agent, step)

    def find(self, invariant: str, agent: int | None, step: int | None, what: str) -> None:
        self.findings.append(Violation(invariant, agent, step, what))

    def live(self, agent: int, step: int) -> bool:
        """Whether agent decided step and got past it."""
        return (agent, step) in self.decided and ((agent, step + 1) in self.decided or agent in self.finished)

    def fidelity(self) -> None:
        """The host kept up with the model: a degraded run's outcomes are not the model's to report."""
        judged = self.judged = fidelity(self.h)
        if judged.verdict == UNKNOWN:
            self.not_checked.append(f"fidelity: {'; '.join(judged.findings) or WHY_UNKNOWN}")
            return
        self.checked["fidelity"] += 1
        if judged.findings:
            self.find("fidelity", None, None, f"host lag: {'; '.join(judged.findings)} (fly it again with --dilation "
                                              f"{judged.dilation_needed:g})")

    def fates(self) -> None:
        h = self.h
        if h.params.loss_layer == "transport":
            self.not_checked.append("fates: the loss acts below Zenoh, where a dropped datagram has no outcome per "
                                    "message")
            return
        windows, thawed = self.struck(), self.frozen
        if thawed:
            self.not_checked.append(f"fates to and from agents {sorted(thawed)} from their freeze on: their sessions "
                                    "were opened anew")
        excused = 0
        records: dict[tuple[MsgId, int], list] = defaultdict(list)
        for _, r in h.received:
            if r.message is not None:
                records[(msg_id(r.message), r.agent)].append(r)
        copies: dict[MsgId, dict[int, int]] = defaultdict(dict)  # each transmission's copy: when it went out
        origins: dict[MsgId, tuple[int, int, int]] = {}  # sender, step, when its first transmission went out
        for t, s in h.sent:
            m = s.message
            if s.agent != m.sender or t >= thawed.get(m.sender, math.inf):  # forged, replayed, or a thawed sender's
                continue
            if any(start <= t <= end for start, end in windows):
                excused += 1
                continue
            copies[msg_id(m)].setdefault(m.copy, t)
            origins.setdefault(msg_id(m), (m.sender, m.step, t))
        # what a receiver's recording could not hold: sent too late to reach it before its recording ended
        grace = int((h.params.deadline + max((r.delay_ms or 0.0 for _, r in h.received), default=0.0) / 1e3) * 1e9)
        unheard = 0
        for ident, sent in copies.items():
            sender, step, first = origins[ident]
            for receiver in range(h.world.n):
                if receiver == sender or not self.live(receiver, step) or first >= thawed.get(receiver, math.inf):
                    continue
                self.checked["fates"] += 1
                got = records.get((ident, receiver), [])
                heard = {c for c, t in sent.items() if t < self.ended.get(receiver, math.inf) - grace}
                unheard += len(sent) - len(heard)
                missing = sorted(c for c in heard if not any(x.message.copy == c and _first(x) for x in got))
                delivered = sum(x.fate == DELIVERED for x in got)
                if missing:
                    self.find("fates", receiver, step,
                              f"message {list(ident)}: no outcome for its transmission(s) {missing}")
                elif delivered > 1:
                    self.find("fates", receiver, step, f"message {list(ident)} delivered {delivered} times")
        if excused:
            self.not_checked.append(f"fates of {excused} transmission(s) sent while the nemesis struck")
        if unheard:
            self.not_checked.append(f"fates of {unheard} transmission(s) sent within {grace / 1e9:.2f} s (a deadline "
                                    "and the longest delay) of their receiver's recording's end")
        served = {(q.requester, q.agent, tuple(ref)) for _, q in h.pulls if q.role == "served" for ref in q.replies}
        for _, r in h.received:
            if r.recovered is not None and r.recovered.strategy == "pull" and r.message is not None:
                self.checked["fates"] += 1
                ident = msg_id(r.message) if h.has.reply_ids else (r.message.sender, r.message.seq)
                if (r.agent, r.recovered.source, ident) not in served:
                    self.find("fates", r.agent, r.message.step, f"message {list(msg_id(r.message))} pulled from "
                              f"{r.recovered.source}, who served no such reply")

    def struck(self) -> list[tuple[int, int]]:
        """(from, to) log times around the nemesis's strikes, while a process was dead or frozen unnoticed
        (a router's too)."""
        h = self.h
        slack, notice = int(SLACK_S * 1e9), int((lease_s(h.params.deadline) + SLACK_S) * 1e9)
        rerouted = int((2 * RETRY_MAX_S + SLACK_S) * 1e9)  # a client's next try of another router, and a margin

        def after(t: int, agent: int, event: str) -> int:
            """When agent's process next recorded event (restarted: ready again; woken: reconnected)."""
            return min((u for u, e in h.lifecycle if e.agent == agent and e.event == event and u > t
                        and (event != "ready" or e.detail)), default=t)

        out = []
        for t, n in h.nemesis:  # a killed process's sockets close at once; a frozen one's links outlive it a lease
            if not n.carried_out:
                continue
            if n.action == "kill":
                out.append((t - slack, t + slack))
            elif n.action == "crash":
                out.append((t - slack, after(t, n.agent, "ready") + slack))
            elif n.action == "pause":
                woke = min((u for u, r in h.nemesis if r.agent == n.agent and r.action == "resume" and u >= t),
                           default=t)
                out.append((t - slack, max(woke + notice, after(woke, n.agent, "reconnected") + slack)))
            elif n.action == "kill-router":
                out.append((t - slack, t + rerouted))
        # a hub router's death: what was in flight through it is lost until its clients are through to
        # another router (they see its links close at once); the spawner notices one the nemesis did
        # not kill within a second of its end
        out += [(t - slack - int(1e9), t + rerouted) for t, r in h.routers
                if r.event == "down" and r.code != 0 and not r.scheduled]
        return out

    def used(self) -> None:
        h = self.h
        own: dict[int, set[MsgId]] = defaultdict(set)
        for _, s in h.sent:
            if s.message.sender == s.agent:
                own[s.agent].update(msg_id(m) for m in carried(s.message))
        delivered: dict[tuple[int, MsgId], int] = {}
        for t, r in h.received:
            if r.fate == DELIVERED and r.message is not None:
                for m in carried(r.message):  # a batch's points with it
                    delivered.setdefault((r.agent, msg_id(m)), t)
        steps = {msg_id(s.message): s.message.step for _, s in h.sent}
        steps.update({msg_id(r.message): r.message.step for _, r in h.received if r.message is not None})
        for t, d in h.decisions:
            for ref in d.points + d.votes + d.abstains:
                ident = tuple(ref)
                self.checked["used"] += 1
                at = delivered.get((d.agent, ident))
                if ident not in own[d.agent] and (at is None or at > t):
                    self.find("used", d.agent, d.step, f"used message {list(ident)}, " +
                              ("never delivered to it" if at is None else "delivered only after the decision"))
                elif steps.get(ident, d.step) != d.step:
                    self.find("used", d.agent, d.step, f"used message {list(ident)} of step {steps[ident]}")

    def termination(self) -> None:
        h = self.h
        readies = [t for t, e in h.lifecycle if e.event == "ready" and not e.detail]
        if not readies:
            self.not_checked.append("termination: the mission never started")
            return
        sched = h.schedule(h.params.deadline)
        start = max(readies)
        slack = 2 * h.params.deadline * h.params.recovery.shortest_round + SLACK_S
        ends = (lambda s: sched.share_end(s)) if h.params.algorithm.vote == "none" else (lambda s: sched.vote_end(s))
        dead_from = {n.agent: n.step for _, n in h.nemesis
                     if n.action == "kill" and n.step is not None and n.carried_out}
        skipped = {(e.agent, e.step) for _, e in h.lifecycle if e.event == "skipped"}
        away = self.frozen.keys() | self.restarted  # may skip, by the rule
        cut = 0
        for agent in range(h.world.n):
            for step in range(1, min(self.steps, dead_from.get(agent, self.steps + 1) - 1) + 1):
                if not self.kept(agent, step):
                    continue
                t = self.decided.get((agent, step))
                if t is None and start + (ends(step) + slack) * 1e9 > self.ended.get(agent, math.inf):
                    cut += 1
                    continue
                self.checked["termination"] += 1
                if t is None and not ((agent, step) in skipped and agent in away):
                    self.find("termination", agent, step, "skipped the step" if (agent, step) in skipped
                              else "recorded no decision")
                elif t is not None and (t - start) / 1e9 > ends(step) + slack:
                    late = (t - start) / 1e9 - ends(step)
                    self.find("termination", agent, step, f"decided {late:.2f} s after the round's deadline")
        if cut:
            self.not_checked.append(f"termination of {cut} step(s) due after their agent's recording ended (agents "
                                    f"{format_ids(sorted(self.ended))}: interrupted, or cut short)")

    def validity(self) -> None:
        h = self.h
        origin = h.world.origin
        proposed: dict[int, list[tuple[float, float]]] = defaultdict(list)
        votes = [s.message for _, s in h.sent] + [r.message for _, r in h.received if r.fate == DELIVERED]
        for m in votes:  # delivered ones too: a process killed mid-vote may not have flushed its Sent record
            if isinstance(m, Vote) and m.estimate is not None:
                proposed[m.step].append(to_local(origin, (m.estimate.lat, m.estimate.lon)))
        for _, d in h.decisions:
            if d.adopted is None:
                continue
            self.checked["validity"] += 1
            adopted = to_local(origin, d.adopted)
            mine = [] if d.estimate is None else [to_local(origin, (d.estimate.lat, d.estimate.lon))]
            if not any(math.dist(adopted, p) <= TOLERANCE_M for p in mine + proposed[d.step]):
                self.find("validity", d.agent, d.step, f"adopted {list(d.adopted)}, which no agent proposed")

    def nemesis(self) -> None:
        h = self.h
        done = defaultdict(list)
        for t, n in h.nemesis:
            done[(n.agent, n.action)].append((t, n))
        unknown: list[int] = []  # a recovered run's strikes the spawner died before recording
        for strike in plan(h.params.faults.nemesis, h.world.n, h.params.seed):
            self.checked["nemesis"] += 1
            expected = [RECORDED[strike.action]] + (["restart"] if strike.action == "crash-restart" else [])
            records = []
            for action in expected:  # each strike's records, by when it was scheduled, in order
                mine = [n for _, n in done.get((strike.agent, action), []) if n.scheduled == strike.when]
                if mine:
                    records.append(mine[0])
                    done[(strike.agent, action)] = [x for x in done[(strike.agent, action)] if x[1] is not mine[0]]
            failed = [n.detail for n in records if not n.carried_out]
            if len(records) < len(expected) and not failed and h.recovered:
                unknown.append(strike.agent)
                continue
            if len(records) < len(expected) or failed:
                why = failed[0] if failed else NOT_CARRIED_OUT
                self.find("nemesis", strike.agent, strike.step, f"{strike.action} ({strike.when}): {why}")
                continue
            n = records[0]
            if strike.step is not None and n.step != strike.step:
                self.find("nemesis", strike.agent, n.step,
                          f"{strike.action} due at step {strike.step}, struck at {n.step}")
            elif strike.at_s is not None and (n.at_s is None or abs(n.at_s - strike.at_s) > SLACK_S):
                self.find("nemesis", strike.agent, n.step,
                          f"{strike.action} due at {strike.at_s:g} s, struck at {n.at_s}")
        if unknown:
            self.checked["nemesis"] -= len(unknown)
            self.not_checked.append(f"nemesis: the strikes on agent(s) {format_ids(unknown)}, which the spawner died "
                                    "before it recorded (a recovered run)")
        for t, n in h.nemesis:
            if n.action not in ("kill", "crash", "pause") or not n.carried_out:
                continue
            ends = {"pause": "resume", "crash": "restart"}.get(n.action)  # when it could send again
            until = min((u for u, r in h.nemesis if r.agent == n.agent and r.action == ends and u >= t),
                        default=math.inf)
            quiet = [s for u, s in h.sent if s.agent == n.agent and t + SLACK_S * 1e9 < u < until - SLACK_S * 1e9]
            self.checked["nemesis"] += 1
            if quiet:
                state = "frozen" if n.action == "pause" else "dead"
                self.find("nemesis", n.agent, n.step, f"sent {len(quiet)} message(s) while {state}")

    def channel(self) -> None:
        """On a shared channel, every recorded fate of a frame is the medium's, recomputed from the
        recording alone (see analysis.onair)."""
        if self.h.params.channel is None:
            return
        checked, wrong = recomputed(self.h)
        self.checked["channel"] += checked
        for agent, step, what in wrong:
            self.find("channel", agent, step, what)

    def agreement(self) -> dict[int, float | None]:
        h = self.h
        liars = h.liars()
        flew = h.has.flights  # where none flew, each searched where the paper has it: the true area
        on_course = {(d.agent, d.step) for _, d in h.decisions if not flew or d.area == TRUE_AREA}
        out: dict[int, float | None] = {}
        for step, chosen in sorted(h.adopted().items()):
            honest = {a: p for a, p in chosen.items() if a not in liars and (a, step) in on_course}
            found = groups(honest, h.world.tolerance)
            out[step] = (max((len(agents) for p, agents in found if p is not None), default=0) / len(honest)
                         if honest else None)
        return out


def _ended(h: History) -> dict[int, int]:
    """When the recording of each agent that did not fly to the end ended: its last process was
    interrupted (the spawner stopped it: Ctrl-C, SIGTERM, the spawner's death), or its part was cut
    short (a recovered run). What it would have done after is no violation."""
    last: dict[int, tuple[int, str]] = {}
    for t, e in h.lifecycle:
        last[e.agent] = (t, e.event)
    ended = {agent: t for agent, (t, event) in last.items() if event == "interrupted"}
    cut = set(ids_of(h.recovered.get("cut", "")))
    if cut:
        for records in (h.sent, h.received, h.decisions, h.lifecycle, h.rounds):
            for t, r in records:
                if r.agent in cut:
                    ended[r.agent] = max(t, ended.get(r.agent, 0))
    return ended


def _first(record) -> bool:
    """Whether a Received record is of a transmission as its sender sent it (not a pulled reply)."""
    return record.recovered is None or record.recovered.strategy != "pull"


def check(history: History) -> CheckReport:
    c = _Checker(history)
    cut = undecidable(history.filtered) if history.filtered else {}  # a filtered recording: what it leaves out
    for invariant in INVARIANTS:
        if invariant in cut:
            c.not_checked.append(f"{invariant}: undecidable here: {cut[invariant]}")
        else:
            getattr(c, invariant)()
    violated: dict[str, int] = defaultdict(int)
    for f in c.findings:
        violated[f.invariant] += 1
    return CheckReport(
        recording=history.path, ok=not c.findings,
        invariants={i: Tally(c.checked[i], violated[i]) for i in INVARIANTS},
        findings=c.findings[:FINDINGS_SHOWN], agreement=c.agreement(), not_checked=c.not_checked, fidelity=c.judged)
