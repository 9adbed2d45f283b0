"""The rounds protocol state of one MAV: which messages count, for which step, and who was heard.

No I/O: the agent loop offers every arriving message and asks whether a round is complete.
"""

from __future__ import annotations

from collections import defaultdict

from geomav.bus.messages import Abstain, Message, MsgId, Points, RefPoint, Vote, msg_id
from geomav.bus.records import DELIVERED, DUPLICATE, IGNORED, LATE, REFUSED, Fate
from geomav.core.protocol import announced_by, refusal


class Inbox:
    """Messages for the current step and later ones (early messages wait for their step).

    Late: the message's round is over (its step is finished, or a share message arrived after the
    share round). Duplicate: its (sender, seq, incarnation) was seen. Ignored: another run, an
    unknown sender or step. Refused: over the per-sender caps (see protocol.refusal; cap None: no
    caps), the cap being what one MAV shares at most under the receiver's view of the algorithm.
    A batch (--batch) is delivered if any of its points is, each point taking its own fate here.
    """

    def __init__(self, run: str, n: int, steps: int, cap: int | None = None) -> None:
        self.run, self.n, self.steps, self.cap = run, n, steps, cap
        self.step, self.voting = 1, False
        self._seen: set[MsgId] = set()
        self._points: dict[int, dict[int, dict[int, RefPoint]]] = defaultdict(lambda: defaultdict(dict))
        self._abstains: dict[int, dict[int, Abstain]] = defaultdict(dict)
        self._votes: dict[int, dict[int, Vote]] = defaultdict(dict)
        # step -> the senders whose share is whole: kept as it fills, since a round asks at every event
        # (and, with those whose vote came, past the step, to tell whether a late message would have counted)
        self._shared: dict[int, set[int]] = defaultdict(set)
        self._voted: dict[int, set[int]] = defaultdict(set)
        self._answered: dict[str, tuple[object, int, bool]] = {}  # round kind -> (its question, heard, answer)

    def offer(self, msg: Message) -> tuple[Fate, str]:
        """Keep msg if it counts; (fate, reason) either way."""
        step, sender = msg.step, msg.sender
        if msg.run != self.run:
            return IGNORED, f"another run ({msg.run})"
        if not 0 <= sender < self.n:
            return IGNORED, f"unknown sender {sender}"
        if not 1 <= step <= self.steps:
            return IGNORED, f"no step {step}"
        ident = msg_id(msg)
        if ident in self._seen:
            return DUPLICATE, ""
        self._seen.add(ident)
        if step < self.step:
            return LATE, f"step {step} is finished"
        if step == self.step and self.voting and not isinstance(msg, Vote):
            return LATE, f"share round of step {step} is over"
        if isinstance(msg, Points):  # its points count one by one, under the caps
            fates = [self.offer(p) for p in msg.refpoints()]
            return next((f for f in fates if f[0] == DELIVERED), fates[0])
        if self.cap is not None:
            why = refusal(msg, self._points[step].get(sender, {}), sender in self._abstains[step],
                          sender in self._votes[step], self.cap)
            if why:
                return REFUSED, why
        if isinstance(msg, RefPoint):
            points = self._points[step][sender]
            points[msg.index] = msg
            count = next(iter(points.values())).count  # as its first point announced it
            if len(points) >= (count if self.cap is None else min(count, self.cap)):
                self._shared[step].add(sender)
        elif isinstance(msg, Abstain):
            self._abstains[step][sender] = msg
            self._shared[step].add(sender)
        else:
            self._votes[step][sender] = msg
            self._voted[step].add(sender)
        return DELIVERED, ""

    def would_count(self, msg: Message) -> bool:
        """Whether a late message would have counted in its round: its sender's share (or vote) of
        the step was not whole without it."""
        return msg.sender not in (self._voted if isinstance(msg, Vote) else self._shared).get(msg.step, ())

    def has_shared(self, sender: int) -> bool:
        """Whether sender's share of this step is whole: an abstain, or every point its first one
        announced (within the cap)."""
        return sender in self._shared[self.step]

    def share_complete(self, members: frozenset[int]) -> bool:
        """Whether every member's share of this step is whole (asked at every event of a round: the
        answer is kept until the members, or who was heard, change)."""
        return self._complete("share", members, self._shared[self.step])

    def _complete(self, kind: str, awaited: frozenset[int], heard: set[int] | dict[int, Vote]) -> bool:
        question, count, answer = self._answered.get(kind, (None, -1, False))
        if question is not awaited or count != len(heard):
            answer = awaited <= heard.keys() if isinstance(heard, dict) else awaited <= heard
            self._answered[kind] = (awaited, len(heard), answer)
        return answer

    def announced(self) -> dict[int, tuple[int, bool]]:
        """What each sender's share of this step announced so far (see protocol.announced_by)."""
        return announced_by([*self._abstains[self.step].values(),
                             *(next(iter(points.values())) for points in self._points[self.step].values() if points)],
                            self.cap)

    def held(self, step: int, kind: str, sender: int) -> set[MsgId]:
        """The ids of sender's share ("share") or vote ("vote") of step held, incarnations apart: what
        a pull need not bring."""
        if kind == "vote":
            vote = self._votes[step].get(sender)
            return set() if vote is None else {msg_id(vote)}
        shares = [*self._points[step].get(sender, {}).values(), *filter(None, [self._abstains[step].get(sender)])]
        return {msg_id(m) for m in shares}

    def votes_complete(self, voters: frozenset[int]) -> bool:
        """Whether every voter's vote of this step was heard (its answer kept, as share_complete's)."""
        return self._complete("vote", voters, self._votes[self.step])

    def points(self) -> list[RefPoint]:
        """The current step's points, by sender then index; ends the share round."""
        self.voting = True
        return [p for s in sorted(self._points[self.step]) for _, p in sorted(self._points[self.step][s].items())]

    def abstains(self) -> list[Abstain]:
        """The current step's abstains, by sender."""
        return [a for _, a in sorted(self._abstains[self.step].items())]

    def votes(self) -> dict[int, Vote]:
        return dict(sorted(self._votes[self.step].items()))

    def next_step(self) -> None:
        for store in (self._points, self._abstains, self._votes):
            store.pop(self.step, None)
        self.step, self.voting = self.step + 1, False
        self._answered.clear()
