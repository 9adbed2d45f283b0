"""The pull strategy's client and server (what they ask, of whom and when, and what they serve:
geomav.core.recovery), with what they hold.

Client: at each attempt of a round, ask for every share (or awaited vote) of a live member this
MAV still misses, naming the ids it has (an origin's incarnations apart). Server: answer from what
this MAV holds of the origin (what came from the origin itself, or its own), and keep the query
open, answering as what it asks for arrives, until its step is over, so that what a pull brings
does not hang on who was quicker. Queries meet the medium as messages do; the replies come back
through the receive path (geomav.runtime.receiving).
"""

from __future__ import annotations

import functools
from typing import Any, TypeVar

from geomav.bus import keys
from geomav.bus.bus import Asked
from geomav.bus.io.security import Signer
from geomav.bus.links import query_id
from geomav.bus.medium import Listener, Medium, Transmission, decide
from geomav.bus.messages import (
    PULLED,
    SHARE,
    Envelope,
    MalformedMessage,
    Message,
    MsgId,
    Request,
    decode_envelope,
    decode_request,
    encode,
    encode_envelope,
    msg_id,
    pulled_kind,
    served,
)
from geomav.bus.records import Pull
from geomav.core.inbox import Inbox
from geomav.core.receive import SignatureCheck
from geomav.core.recovery import Ask, Recovery, fresh, responder, wanted
from geomav.runtime.events import Timers
from geomav.runtime.journal import Journal
from geomav.runtime.membership import Membership
from geomav.runtime.missiontime import MissionTime
from geomav.runtime.whereabouts import Whereabouts

What = tuple[int, str, int]  # (step, kind, origin): what a pull asks for
Keyed = TypeVar("Keyed", bound=tuple[Any, ...])  # a key whose first item is a step


def _forget(store: dict[Keyed, Any], before: int) -> None:
    """Delete what store keeps of the steps before `before`."""
    for key in [k for k in store if k[0] < before]:
        del store[key]


class Pulls:
    """me, run, n and steps: this MAV, its run and mission; deadline_s: a round's; signer and
    verifier: the --secure signatures (None: off)."""

    def __init__(self, me: int, run: str, n: int, steps: int, recovery: Recovery, deadline_s: float, inbox: Inbox,
                 membership: Membership, time: MissionTime, where: Whereabouts, medium: Medium, journal: Journal,
                 timers: Timers, signer: Signer | None, verifier: SignatureCheck | None) -> None:
        self.me, self.run, self.n, self.steps, self.recovery, self.deadline_s = me, run, n, steps, recovery, deadline_s
        self.inbox, self.membership, self.time, self.where, self.medium = inbox, membership, time, where, medium
        self.journal, self.timers, self.signer, self.verifier = journal, timers, signer, verifier
        self.round: tuple[int, str] = (0, SHARE)  # the round this MAV pulls for, its deadline and awaited voters
        self.round_end = 0.0
        self.awaited: frozenset[int] = frozenset()
        self.holding: dict[What, dict[MsgId, Message]] = {}  # id -> message: from the origin itself, or its own
        self.signatures: dict[tuple[int, MsgId], bytes] = {}  # (step, id): of what it holds, to pass on (--secure)
        self.open: dict[What, list[tuple[Asked, Request, set[MsgId]]]] = {}  # answered as it arrives: ids replied
        self.answering: set[Asked] = set()  # queries not yet ended: open, or waiting out their delay
        self.early: dict[int, list[tuple[Asked, Request]]] = {}  # queries of steps whose place is not known yet
        self.asked_at: dict[What, float] = {}  # when it first pulled (monotonic)

    # -- the client ------------------------------------------------------------------------------
    def start(self, step: int, kind: str, deadline: float, awaited: frozenset[int] = frozenset()) -> None:
        """A round begins (ending at deadline, monotonic; a vote round awaiting those voters): pull
        what is missing at each attempt while it lasts."""
        self.round, self.round_end, self.awaited = (step, kind), deadline, awaited
        for attempt, at_s in enumerate(self.recovery.attempt_offsets_s(self.deadline_s)):
            self.timers.later(at_s, functools.partial(self.pull, step, kind, attempt))

    def pull(self, step: int, kind: str, attempt: int) -> None:
        """Ask for every share (or awaited vote) of a live member this MAV still misses."""
        inbox = self.inbox
        if self.round != (step, kind) or inbox.step != step or (kind == SHARE and inbox.voting):
            return
        alive = self.membership.members(step)
        if kind == SHARE:
            missing = wanted(alive, self.me, inbox.has_shared)
        else:
            missing = wanted(self.awaited & alive, self.me, inbox.votes().__contains__)
        now = self.time.clock.monotonic()
        for origin in missing:
            request = Request(run=self.run, step=step, requester=self.me, origin=origin, kind=kind, attempt=attempt,
                              have=sorted(inbox.held(step, kind, origin)), pos=self.where.where(step))
            data = encode(request)
            signature = None if self.signer is None else encode_envelope(Envelope(self.signer.sign(data)))
            since = self.asked_at.setdefault((step, kind, origin), now)
            self.membership.ask(keys.held(self.run, responder(attempt, origin), kind, step, origin), data,
                                self.time.clock.wall_s(self.round_end - now), Ask(request, since), signature)
            self.journal.pull(Pull(self.me, "asked", self.me, responder(attempt, origin), origin, kind, step, attempt,
                                   len(data)))

    # -- the server ------------------------------------------------------------------------------
    def hold(self, msg: Message, signature: bytes | None) -> None:
        """Keep a message from its origin (or its own) to serve to pulls, with its signature, and
        serve the open queries for it."""
        what = (msg.step, pulled_kind(msg), msg.sender)
        self.holding.setdefault(what, {})[msg_id(msg)] = msg
        if signature is not None:
            self.signatures[(msg.step, msg_id(msg))] = signature
        for asked, request, replied in self.open.get(what, []):
            self._reply(asked, request, replied, [msg])

    def asked(self, asked: Asked) -> None:
        """A pull reached this MAV: judged, then (once its step's place is known) the medium decides
        whether the query arrives, and when."""
        try:
            request = self._request(asked)
        except MalformedMessage as exc:
            self.journal.pull(Pull(self.me, "malformed", -1, self.me, -1, "", 0, 0, len(asked.data), reason=str(exc)),
                              asked.time_ns)
            return self.drop(asked)
        refused = self._unsigned(asked, request)
        if refused:
            self.journal.pull(self._record(request, "refused", [], 0, refused), asked.time_ns)
            return self.drop(asked)
        if not self.where.knows(request.step) and self.inbox.step <= request.step <= self.steps:
            self.early.setdefault(request.step, []).append((asked, request))
            return None
        self._meet(asked, request)

    def place_known(self, step: int) -> None:
        """This MAV knows its place of step now: the queries that waited for it go on."""
        for asked, request in self.early.pop(step, []):
            self._meet(asked, request)

    def skipped(self, step: int) -> None:
        """The queries that waited for a step this MAV skips end."""
        for asked, _ in self.early.pop(step, []):
            self.drop(asked)

    def _meet(self, asked: Asked, request: Request) -> None:
        query = Transmission(request.requester, request.step,
                             query_id(request.origin, request.step, PULLED[request.kind], request.attempt),
                             self.time.elapsed(), self.where.local(request.pos), len(asked.data))
        fate = decide(self.medium, query, Listener(self.me, self.where.at(request.step)))
        if fate.dropped is not None:
            self.journal.pull(self._record(request, "dropped", [], 0, fate.dropped), asked.time_ns)
            return self.drop(asked)
        self.answering.add(asked)
        self.timers.later(fate.delays_ms[0] / 1000, lambda: self._serve(asked, request))

    def _request(self, asked: Asked) -> Request:
        """The request a query carries, if it is one of this run, for this MAV, of a mission's step."""
        request = decode_request(asked.data)
        if request.run != self.run or asked.key not in (
                keys.held(request.run, h, request.kind, request.step, request.origin) for h in (self.me, None)):
            raise MalformedMessage("key does not match payload")
        if not 0 <= request.requester < self.n or request.requester == self.me:
            raise MalformedMessage(f"unknown requester {request.requester}")
        if not (0 <= request.origin < self.n and 1 <= request.step <= self.steps):
            raise MalformedMessage(f"no origin {request.origin} or step {request.step} in this mission")
        return request

    def _unsigned(self, asked: Asked, request: Request) -> str:
        """Why a query is not its requester's (--secure: it bears no signature of the requester it
        names), "" if it is."""
        if self.verifier is None:
            return ""
        try:
            signature = decode_envelope(asked.attachment).signature
        except MalformedMessage as exc:
            return str(exc)
        return self.verifier.check(request.requester, asked.data, signature) or ""

    def _serve(self, asked: Asked, request: Request) -> None:
        """Reply with what this MAV holds of the request from its origin, but what the requester has;
        then, until its next step is over, with what arrives of it (its own share or vote, once sent;
        the origin's, once it comes, even after this MAV's own round)."""
        if asked not in self.answering:  # ended meanwhile (this MAV reopened its session)
            return
        what = (request.step, request.kind, request.origin)
        replied: set[MsgId] = set()
        self._reply(asked, request, replied, list((self.holding.get(what) or {}).values()), always=True)
        if request.step >= self.inbox.step - 1:
            self.open.setdefault(what, []).append((asked, request, replied))
        else:
            self.drop(asked)

    def _reply(self, asked: Asked, request: Request, replied: set[MsgId], messages: list[Message],
               always: bool = False) -> None:
        """Send the messages the requester lacks and has not been sent; record what went (always: even nothing)."""
        key = keys.held(self.run, self.me, request.kind, request.step, request.origin)
        where = self.where.where(request.step)
        size = 0
        sent = []
        for m in fresh(messages, {tuple(ident) for ident in request.have} | replied):
            data = encode(m)
            at = self.time.stamp()
            envelope = Envelope(self.signatures.get((m.step, msg_id(m))), where, at,
                                None if self.signer is None else self.signer.sign(served(key, data, at)))
            if not asked.query.reply(key, data, encode_envelope(envelope)):
                break  # the requester's query is over: nothing more goes to it
            size += len(data)
            replied.add(msg_id(m))
            sent.append(m)
        if sent or always:
            self.journal.pull(self._record(request, "served", sent, size))

    def _record(self, request: Request, role: str, replies: list[Message], size: int, reason: str = "") -> Pull:
        return Pull(self.me, role, request.requester, self.me, request.origin, request.kind, request.step,
                    request.attempt, size, [msg_id(m) for m in replies], reason)

    def drop(self, asked: Asked) -> None:
        """End a query for its requester (the bus sends the final reply)."""
        self.answering.discard(asked)
        asked.query.drop()

    def end_queries(self) -> None:
        """End every query this MAV answers: open, waiting out their delay, or waiting for a place
        (a MAV reopening its session answers none of them)."""
        for asked in list(self.answering):
            self.drop(asked)
        self.open.clear()
        for step in list(self.early):
            self.skipped(step)

    def close(self, before: int) -> None:
        """End the open pulls of steps before `before`, and forget what they held: nothing more of
        them will come here."""
        for what in [w for w in self.open if w[0] < before]:
            for asked, _, _ in self.open.pop(what):
                self.drop(asked)
        _forget(self.holding, before)
        _forget(self.asked_at, before)
        _forget(self.signatures, before)
