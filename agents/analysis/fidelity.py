"""Whether a run's host kept up with its model: every late fate, every round ended at its deadline
and every step skipped is explained by the model (latency, loss, partitions, the nemesis) or by the
host (slowness that passes for the network's), and a run any of whose outcomes the host could
have changed is degraded. The agents measure (Received.lag_ms and model_late, see
geomav.core.timing); this reads what they measured.
"""

from __future__ import annotations

from collections import defaultdict
from typing import NamedTuple

import msgspec
import numpy as np

from geomav.analysis.history import History
from geomav.bus.messages import round_of
from geomav.bus.records import DELIVERED, DUPLICATE, LATE, ON_AIR, Decision, Received
from geomav.core.timing import SHARE_OF_DEADLINE

FAITHFUL, DEGRADED, UNKNOWN = "faithful", "degraded", "unknown"
WHY_UNKNOWN = "this recording did not measure the host's lag (records before version 10)"
HANDED = (DELIVERED, DUPLICATE, LATE)  # the fates of a message the receiver handed over, its lag measured
Place = tuple[int, int]  # (agent, step)


class Fidelity(msgspec.Struct, frozen=True):
    """verdict: faithful, degraded (findings say why) or unknown (a recording before records version
    10 measured nothing, or the run ended before its first round: findings say which). lag_*_ms:
    how long after the model had a message arrive its receiver got it, over the `measured` ones.
    host_late / model_late: late fates by whose doing; host_admitted: deliveries the model has late
    (a round the host let run long); *_deadline_rounds: rounds ended at their deadline, the host's
    if it held back what they waited for; host_skips: steps MAVs skipped, left behind by the host;
    at_risk: the (agent, step) decisions the host could have changed (or kept from being taken);
    heard_late: on a shared channel, frames a receiver heard after it had decided past them.
    Where the nemesis paused, crashed or killed an agent, what it saw and sent counts as the
    model's. dilation: how many times slower than the wall clock the run's clock went; a degraded
    run's dilation_needed: the factor likely to make it faithful."""

    verdict: str
    dilation: float = 1.0
    dilation_needed: float | None = None
    measured: int = 0
    lag_p50_ms: float | None = None
    lag_p99_ms: float | None = None
    lag_max_ms: float | None = None
    host_late: int = 0
    model_late: int = 0
    host_admitted: int = 0
    host_deadline_rounds: int = 0
    model_deadline_rounds: int = 0
    host_skips: int = 0
    at_risk: list[Place] = []
    heard_late: int = 0
    findings: list[str] = []

    def line(self) -> str:
        """The verdict in one line, as the text output has it."""
        if self.verdict == UNKNOWN:
            return f"fidelity unknown: {'; '.join(self.findings) or WHY_UNKNOWN}"
        lag = "" if self.lag_max_ms is None else \
            f"host lag p50 {self.lag_p50_ms:.1f} / p99 {self.lag_p99_ms:.1f} / max {self.lag_max_ms:.1f} ms"
        if self.verdict == FAITHFUL:
            return f"faithful: the host kept up with the model ({lag or 'nothing measured'})"
        return (f"DEGRADED by the host: {'; '.join(self.findings)}; {len(self.at_risk)} decisions at risk ({lag}); "
                f"fly it again with --dilation {self.dilation_needed:g}")


NOTHING_MEASURED = "the run ended before any MAV played a round: nothing of the host was measured"


def fidelity(history: History) -> Fidelity:
    if not history.has.timing:
        return Fidelity(UNKNOWN, history.params.dilation)
    if not history.rounds and not history.decisions:  # it failed before its first round (startup, say)
        return Fidelity(UNKNOWN, history.params.dilation, findings=[NOTHING_MEASURED])
    struck = {n.agent for _, n in history.nemesis if n.action != "liar" and n.carried_out}
    host_skipped = {(e.agent, e.step) for _, e in history.lifecycle
                    if e.event == "skipped" and e.step is not None and e.agent not in struck}
    # agent -> the step from which the host had it behind the model: it skipped it, or a round of it
    # ended at its deadline by the host's doing; its model clock then went on from the host's, so
    # what it sent and got from there on is the host's doing too (until nothing more is found)
    behind: dict[int, int] = {}
    for agent, step in sorted(host_skipped):
        behind.setdefault(agent, step)
    handed = [r for _, r in history.received if r.message is not None and r.fate in HANDED]
    while True:
        tally = _tally(handed, struck, behind)
        rounds = _deadline_rounds(history, struck, tally.held_back, behind)
        further = dict(behind)
        for agent, step, _ in rounds[True]:
            further[agent] = min(further.get(agent, step), step)
        if further == behind:
            break
        behind = further
    risk = host_skipped | tally.risk | {(agent, step) for agent, step, _ in rounds[True]}
    lags = [r.lag_ms for r in handed if r.lag_ms is not None]
    judged = _verdict(lags, tally.late, tally.admitted, {k: len(v) for k, v in rounds.items()}, len(host_skipped),
                      sorted(risk), sum(m.count for _, m in history.missed if m.source == ON_AIR))
    p = history.params
    if judged.verdict == FAITHFUL:
        return msgspec.structs.replace(judged, dilation=p.dilation)
    played = len(history.world.steps) * (1 if p.algorithm.vote == "none" else 2)  # rounds the lag built up over
    return msgspec.structs.replace(judged, dilation=p.dilation, dilation_needed=needed(
        p.dilation, (judged.lag_max_ms or 0.0) / 1000 / played, p.deadline))


def needed(dilation: float, lag_s: float, deadline_s: float) -> float:
    """A factor likely to do where `dilation` left the host lag_s behind the model a round: one that
    makes a round's lag half a deadline at most (as --dilation auto aims), and at least twice as
    slow; rounded up to a half."""
    factor = dilation * max(2.0, 1 + lag_s / (SHARE_OF_DEADLINE * deadline_s))
    return -(-factor // 0.5) * 0.5


class _Tally(NamedTuple):
    late: dict[bool, int]  # late fates by the host's doing (True) or the model's
    admitted: int  # deliveries the model has late
    held_back: dict[tuple[int, int, str], int]  # (agent, step, round) -> the host-late messages it had
    risk: set[Place]


def _tally(handed: list[Received], struck: set[int], behind: dict[int, int]) -> _Tally:
    """Whose doing each late fate is: the model's where the nemesis struck its sender or receiver, or
    the model has it late too; else the host's."""
    late = {True: 0, False: 0}
    admitted = 0
    held_back: dict[tuple[int, int, str], int] = defaultdict(int)
    risk: set[Place] = set()
    for r in handed:
        m = r.message
        assert m is not None
        if r.agent in struck or m.sender in struck:
            late[False] += r.fate == LATE
        elif r.fate == LATE:
            host = r.model_late is False or m.step >= min(behind.get(r.agent, m.step + 1),
                                                          behind.get(m.sender, m.step + 1))
            late[host] += 1
            if host:
                held_back[(r.agent, *round_of(m))] += 1
                risk.add((r.agent, m.step))
        elif r.fate == DELIVERED and r.model_late:
            admitted += 1
            risk.add((r.agent, m.step))
    return _Tally(late, admitted, held_back, risk)


def _deadline_rounds(history: History, struck: set[int], held_back: dict[tuple[int, int, str], int],
                     behind: dict[int, int]) -> dict[bool, list[tuple[int, int, str]]]:
    """The rounds that ended at their deadline, the host's (it held back a message the round could
    have had, or left behind the agent or a member it waited for) and the model's."""
    decisions: dict[Place, Decision] = {(d.agent, d.step): d for _, d in history.decisions}
    out: dict[bool, list[tuple[int, int, str]]] = {True: [], False: []}
    for _, rnd in history.rounds:
        if rnd.end != "deadline":
            continue
        where = (rnd.agent, rnd.step, rnd.round)
        decision = decisions.get((rnd.agent, rnd.step))
        heard = set() if decision is None else {i[0] for i in (
            decision.points + decision.abstains if rnd.round == "share" else decision.votes)}
        missing = set() if decision is None or decision.alive is None else set(decision.alive) - heard
        host = rnd.agent not in struck and (held_back.get(where, 0) > 0 or rnd.step >= min(
            behind.get(u, rnd.step + 1) for u in {rnd.agent, *missing}))
        out[host].append(where)
    return out


def _verdict(lags: list[float], late: dict[bool, int], admitted: int, rounds: dict[bool, int], skips: int,
             risk: list[Place], heard_late: int) -> Fidelity:
    findings = [what for count, what in (
        (late[True], f"{late[True]} deliveries late because of the host"),
        (admitted, f"{admitted} deliveries counted that the model has late"),
        (rounds[True], f"{rounds[True]} rounds ended at their deadline waiting for what the host held back"),
        (skips, f"{skips} steps skipped by MAVs the host left behind"),
        (heard_late, f"{heard_late} frames heard on the channel after their receiver had decided past them"),
    ) if count]
    p50, p99, top = (float(v) for v in np.percentile(lags, [50, 99, 100])) if lags else (None, None, None)
    return Fidelity(DEGRADED if findings else FAITHFUL, measured=len(lags), lag_p50_ms=p50, lag_p99_ms=p99,
                    lag_max_ms=top, host_late=late[True], model_late=late[False], host_admitted=admitted,
                    host_deadline_rounds=rounds[True], model_deadline_rounds=rounds[False], host_skips=skips,
                    at_risk=risk, heard_late=heard_late, findings=findings)
