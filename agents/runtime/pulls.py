"""The pull strategy's client and server (see geomav.core.recovery), with what they hold.

Client: at each attempt of a round, ask for every share (or awaited vote) of a live member this
MAV still misses, naming the ids it has (an origin's incarnations apart). Server: answer from what
this MAV holds of the origin (what came from the origin itself, or its own), and keep the query
open, answering as what it asks for arrives, until its step is over, so that what a pull brings
does not hang on who was quicker. Queries and replies meet the link model as messages do.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, TypeVar

from geomav.bus import keys
from geomav.bus.bus import Asked, Replied
from geomav.bus.links import query_id, reply_id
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
from geomav.bus.records import Pull, Recovered
from geomav.core.receive import Rejected, admit_reply

if TYPE_CHECKING:
    from geomav.runtime.mav import Mav

What = tuple[int, str, int]  # (step, kind, origin): what a pull asks for
Keyed = TypeVar("Keyed", bound=tuple[Any, ...])  # a key whose first item is a step


def _forget(store: dict[Keyed, Any], before: int) -> None:
    """Delete what store keeps of the steps before `before`."""
    for key in [k for k in store if k[0] < before]:
        del store[key]


class Pulls:
    def __init__(self, mav: Mav) -> None:
        self.mav = mav
        self.holding: dict[What, dict[MsgId, Message]] = {}  # id -> message: from the origin itself, or its own
        self.signatures: dict[tuple[int, MsgId], bytes] = {}  # (step, id): of what it holds, to pass on (--secure)
        self.open: dict[What, list[tuple[Asked, Request, set[MsgId]]]] = {}  # answered as it arrives: ids replied
        self.answering: set[Asked] = set()  # queries not yet ended: open, or waiting out their delay
        self.asked_at: dict[What, float] = {}  # when it first pulled (monotonic)

    # -- the client ------------------------------------------------------------------------------
    def start(self, step: int, kind: str) -> None:
        """A round begins: pull what is missing at each attempt while it lasts."""
        mav = self.mav
        for attempt, at_s in enumerate(mav.recovery.attempt_offsets_s(mav.params.deadline)):
            mav.timers.later(at_s, functools.partial(self.pull, step, kind, attempt))

    def pull(self, step: int, kind: str, attempt: int) -> None:
        """Ask for every share (or awaited vote) of a live member this MAV still misses."""
        mav, inbox = self.mav, self.mav.inbox
        if mav.round != (step, kind) or inbox.step != step or (kind == SHARE and inbox.voting):
            return
        alive = mav.members() - {mav.me}
        if kind == SHARE:
            missing = [s for s in sorted(alive) if not inbox.has_shared(s)]
        else:
            missing = sorted((mav.awaited & alive) - inbox.votes().keys())
        now = mav.clock.monotonic()
        for origin in missing:
            have = sorted(inbox.held(step, kind, origin))
            request = Request(run=mav.params.run, step=step, requester=mav.me, origin=origin, kind=kind,
                              attempt=attempt, have=have, pos=mav.where(step))
            data = encode(request)
            responder = origin if attempt == 0 else None
            signature = None if mav.signer is None else encode_envelope(Envelope(mav.signer.sign(data)))
            mav.bus.ask(keys.held(mav.params.run, responder, kind, step, origin), data,
                        mav.clock.wall_s(mav.round_end - now), request, signature)
            self.asked_at.setdefault((step, kind, origin), now)
            mav.journal.pull(Pull(mav.me, "asked", mav.me, responder, origin, kind, step, attempt, len(data)))

    def replied(self, replied: Replied) -> None:
        """A reply to a pull: the link model decides whether it arrives, and when."""
        mav = self.mav
        request = replied.tag  # what this MAV asked it with
        assert isinstance(request, Request)
        verdict = admit_reply(replied.key, replied.data, replied.attachment, request, mav.receiving.rules)
        if isinstance(verdict, Rejected):
            return mav.journal.received(replied, verdict.fate, verdict.reason, verdict.msg, raw=verdict.raw)
        (msg, envelope), holder = verdict
        ident = reply_id(msg.sender, msg.seq, request.attempt, msg.incarnation)
        fate = mav.links.exchange(holder, mav.me, ident, msg.step, mav.elapsed(), mav.distance(envelope.pos, msg.step))
        mav.receiving.schedule(replied, msg, fate.dropped, fate.delays_ms[:1],
                               Recovered("pull", request.attempt, holder), envelope.at)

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
        """A pull reached this MAV: the link model decides whether the query arrives, and when."""
        mav = self.mav
        try:
            request = self._request(asked)
        except MalformedMessage as exc:
            mav.journal.pull(Pull(mav.me, "malformed", -1, mav.me, -1, "", 0, 0, len(asked.data), reason=str(exc)),
                             asked.time_ns)
            return self.drop(asked)
        refused = self._unsigned(asked, request)
        if refused:
            mav.journal.pull(self._record(request, "refused", [], 0, refused), asked.time_ns)
            return self.drop(asked)
        if mav.receiving.waits_for_place(request.step, asked):
            return None
        ident = query_id(request.origin, request.step, PULLED[request.kind], request.attempt)
        fate = mav.links.exchange(request.requester, mav.me, ident, request.step, mav.elapsed(),
                                  mav.distance(request.pos, request.step))
        if fate.dropped is not None:
            mav.journal.pull(self._record(request, "dropped", [], 0, fate.dropped), asked.time_ns)
            return self.drop(asked)
        self.answering.add(asked)
        mav.timers.later(fate.delays_ms[0] / 1000, lambda: self._serve(asked, request))

    def _request(self, asked: Asked) -> Request:
        """The request a query carries, if it is one of this run, for this MAV, of a mission's step."""
        mav, n = self.mav, self.mav.world.n
        request = decode_request(asked.data)
        if request.run != mav.params.run or asked.key not in (
                keys.held(request.run, h, request.kind, request.step, request.origin) for h in (mav.me, None)):
            raise MalformedMessage("key does not match payload")
        if not 0 <= request.requester < n or request.requester == mav.me:
            raise MalformedMessage(f"unknown requester {request.requester}")
        if not (0 <= request.origin < n and 1 <= request.step <= len(mav.world.steps)):
            raise MalformedMessage(f"no origin {request.origin} or step {request.step} in this mission")
        return request

    def _unsigned(self, asked: Asked, request: Request) -> str:
        """Why a query is not its requester's (--secure: it bears no signature of the requester it
        names), "" if it is."""
        verifier = self.mav.receiving.rules.verifier
        if verifier is None:
            return ""
        try:
            signature = decode_envelope(asked.attachment).signature
        except MalformedMessage as exc:
            return str(exc)
        return verifier.check(request.requester, asked.data, signature) or ""

    def _serve(self, asked: Asked, request: Request) -> None:
        """Reply with what this MAV holds of the request from its origin, but what the requester has;
        then, until its next step is over, with what arrives of it (its own share or vote, once sent;
        the origin's, once it comes, even after this MAV's own round)."""
        if asked not in self.answering:  # ended meanwhile (this MAV reopened its session)
            return
        what = (request.step, request.kind, request.origin)
        replied: set[MsgId] = set()
        self._reply(asked, request, replied, list((self.holding.get(what) or {}).values()), always=True)
        if request.step >= self.mav.inbox.step - 1:
            self.open.setdefault(what, []).append((asked, request, replied))
        else:
            self.drop(asked)

    def _reply(self, asked: Asked, request: Request, replied: set[MsgId], messages: list[Message],
               always: bool = False) -> None:
        """Send the messages the requester lacks and has not been sent; record what went (always: even nothing)."""
        mav = self.mav
        have = {tuple(ident) for ident in request.have} | replied
        fresh = [m for m in sorted(messages, key=msg_id) if msg_id(m) not in have]
        key = keys.held(mav.params.run, mav.me, request.kind, request.step, request.origin)
        where = mav.where(request.step)
        size = 0
        for m in fresh:
            data = encode(m)
            envelope = Envelope(self.signatures.get((m.step, msg_id(m))), where, mav.outbox.stamp(),
                                None if mav.signer is None else mav.signer.sign(served(key, data)))
            if not asked.query.reply(key, data, encode_envelope(envelope)):
                break  # the requester's query is over: nothing more goes to it
            size += len(data)
            replied.add(msg_id(m))
        fresh = [m for m in fresh if msg_id(m) in replied]
        if fresh or always:
            mav.journal.pull(self._record(request, "served", fresh, size))

    def _record(self, request: Request, role: str, replies: list[Message], size: int, reason: str = "") -> Pull:
        return Pull(self.mav.me, role, request.requester, self.mav.me, request.origin, request.kind, request.step,
                    request.attempt, size, [msg_id(m) for m in replies], reason)

    def drop(self, asked: Asked) -> None:
        """End a query for its requester (the bus sends the final reply)."""
        self.answering.discard(asked)
        asked.query.drop()

    def end_queries(self) -> None:
        """End every query this MAV answers: open, or still waiting out their delay."""
        for asked in list(self.answering):
            self.drop(asked)
        self.open.clear()

    def close(self, before: int) -> None:
        """End the open pulls of steps before `before`, and forget what they held: nothing more of
        them will come here."""
        for what in [w for w in self.open if w[0] < before]:
            for asked, _, _ in self.open.pop(what):
                self.drop(asked)
        _forget(self.holding, before)
        _forget(self.asked_at, before)
        _forget(self.signatures, before)
