"""One MAV as one process: the imperative shell around sense, share, decide, vote and move.

The shell owns the mission (its world feeds the recognition simulator, the only reader of the
truth), the bus and the recorder; the decision functions get only the clues and what arrived on the bus.
"""

from __future__ import annotations

import ctypes
import heapq
import itertools
import json
import math
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import msgspec
import zenoh

from geomav.bus import keys, telemetry
from geomav.bus.links import LinkModel, query_id, reply_id
from geomav.bus.messages import (
    PULLED,
    SHARE,
    VOTE,
    Envelope,
    MalformedMessage,
    Message,
    MsgId,
    Points,
    RefPoint,
    Request,
    Vote,
    decode,
    decode_envelope,
    decode_request,
    encode,
    encode_envelope,
    kind_of,
    msg_id,
    pulled_kind,
    signed,
)
from geomav.bus.nemesis import liars
from geomav.bus.recording import Recorder
from geomav.bus.records import (
    TOPIC_DECISION,
    TOPIC_LIFECYCLE,
    TOPIC_MISSED,
    TOPIC_PULL,
    TOPIC_RECEIVED,
    TOPIC_ROUND,
    TOPIC_SENT,
    TOPIC_TELEMETRY,
    Lifecycle,
    LocationFix,
    Missed,
    Pull,
    Received,
    Recovered,
    Round,
    Sent,
    Telemetry,
    Time,
    fix_topic,
)
from geomav.bus.records import Decision as DecisionRecord
from geomav.bus.security import Signer, Verifier, load_secret, secure_settings, secured
from geomav.bus.topology import RETRY_MAX_S, lease_s, session_config, zenoh_reason
from geomav.bus.zenoh_bus import Arrival, Asked, Miss, Replied, ZenohBus, close_session
from geomav.core.algorithms import Decision, cap, points_per_mav, queried, share, voter
from geomav.core.flight import outbound, search_area, start_of, timed
from geomav.core.inbox import DELIVERED, DUPLICATE, IGNORED, LATE, MALFORMED, REFUSED, Inbox
from geomav.core.liars import FORGED, forged, lying_share, lying_vote, most_per_step, victim, votes_per_round
from geomav.core.protocol import POINTS, VOTES, estimate_of, expectations, own_decision, settle, share_fields
from geomav.core.recognition import sense
from geomav.core.recovery import RETRY
from geomav.core.subsets import adapted
from geomav.errors import EXIT_INTERRUPTED, EXIT_STARTUP
from geomav.mission import Mission, RunParams, record_of
from geomav.worldgen import Clues, Vec, World
from geomav.worldgen.frame import to_geo, to_local
from geomav.worldgen.model import encode_world

SPAWNER_ENV = "GEOMAV_SPAWNER"  # the spawner's pid, as it starts an agent
LIVE_GRACE_S = 0.05  # how long a streamed sample may wait to be seen live before it counts as recovered
TICK_S = 0.05  # the watchdog's tick: a longer silence of the clock is a freeze
REOPEN_AFTER_S = 1.0  # how long a woken MAV waits, its session closed, before it opens a new one
STOP_WITHIN_S = 3.0  # how long a process's agents may take to stop on their threads (the spawner waits 5 s)


def watchdog(mav: "Mav", lease: float) -> None:
    """Close a MAV's session the moment its process wakes from a freeze (the clock jumped by more
    than 3/4 of the lease while this thread slept too), before Zenoh's own reconnection can lose its
    race; the MAV's loop then opens a new one. Closing from the loop came too late in tests."""
    last = time.monotonic()
    while True:
        time.sleep(TICK_S)
        now = time.monotonic()
        if now - last > 0.75 * lease and not mav.thawed.is_set():
            mav.bus.shut()
            mav.thawed.set()
        last = now


class Interrupted(Exception):
    pass


class StartupTimeout(Exception):
    pass


def _raise_interrupted(signum: int, frame: object) -> None:
    raise Interrupted(signal.Signals(signum).name)


STOP = "stop"  # the event that interrupts an agent's flight on a thread: its process was told to stop
_saying = threading.Lock()


def _say(**event: object) -> None:
    """A progress line for the spawner on stdout, whole whichever of a process's agents says it (and
    to nobody once the spawner is gone)."""
    with _saying:
        try:
            sys.stdout.write(json.dumps(event) + "\n")
            sys.stdout.flush()
        except OSError:  # the pipe closed with the spawner: this agent is being stopped with it
            pass


class Mav:
    """incarnation: how many times this MAV's process was restarted; signer and verifier: the
    --secure signatures (None: off); reopen: a new bus, for a MAV woken from a freeze."""

    def __init__(self, world: World, params: RunParams, me: int, bus: ZenohBus, recorder: Recorder,
                 incarnation: int = 0, signer: Signer | None = None, verifier: Verifier | None = None,
                 reopen: Callable[[], ZenohBus] | None = None) -> None:
        self.world, self.params, self.me, self.bus, self.recorder = world, params, me, bus, recorder
        self.incarnation, self.signer, self.verifier, self.reopen = incarnation, signer, verifier, reopen
        self.thawed = threading.Event()  # set by the watchdog: the process was frozen, its session closed
        self.thaws = 0  # how many times it reconnected
        self.done_declared = False
        self.clues: Clues = world.clues()
        self.schedule = params.schedule(world)
        self.alg = params.algorithm  # this MAV's view of it: algorithm 3's N' and I' may adapt per waypoint
        self.recovery = params.recovery
        self.inbox = Inbox(params.run, world.n, len(world.steps), cap(params.algorithm, world.m))
        self.strategy = liars(params.faults.nemesis, world.n, params.seed).get(me)  # None: honest
        self.replays: list[tuple[str, bytes, bytes | None, Message]] = []  # a replaying liar's last step
        self.signatures: dict[tuple[int, MsgId], bytes] = {}  # (step, id): of what it holds, to pass on (--secure)
        self.most_seq = (most_per_step(world.m) + params.batch) * len(world.steps)  # a batch is numbered too
        self.rejoin = 1  # a restarted MAV: the first step it takes part in
        self.decided_before = 0  # and the last its earlier incarnations decided
        self.seq = 0
        self.adopted: Vec | None = None  # what the last step adopted
        self.position: Vec = world.waypoints[0]
        self.places: dict[int, Vec] = {}  # step -> where this MAV queries, shares and votes
        self.early: dict[int, list[Arrival | Asked]] = {}  # arrivals of steps whose place is not known yet
        self.links = LinkModel(params.app_faults, params.seed, params.recovery.copies)
        # (due, order, arrival, message, delay, how it was recovered): delayed deliveries
        self.pending: list[tuple[float, int, Arrival | Replied, Message, float, Recovered | None]] = []
        self.timers: list[tuple[float, int, Callable[[], None]]] = []  # (due, order, action): copies, pulls, replies
        self._order = itertools.count()
        self.ready_at: float | None = None
        self.round: tuple[int, str] = (0, SHARE)  # the step and kind of the round this MAV is in
        self.round_end = 0.0  # its deadline (monotonic)
        self.awaited: frozenset[int] = frozenset()  # the voters whose vote this round waits for
        # (step, kind, origin) -> seq -> message: what this MAV holds from the origin itself, and serves to pulls
        self.holding: dict[tuple[int, str, int], dict[int, Message]] = {}
        # (step, kind, origin) -> the pulls it answers as what they ask for arrives: (query, request, seqs replied)
        self.open: dict[tuple[int, str, int], list[tuple[Asked, Request, set[int]]]] = {}
        self.unsent = 0  # copies still to go out
        self.answering: set[Asked] = set()  # queries not yet ended: open, or waiting out their delay
        self.asked_at: dict[tuple[int, str, int], float] = {}  # when it first pulled (step, kind, origin)
        self.tally = telemetry.Tally()  # the fates of its next telemetry sample of them
        self.told = (0, 0)  # telemetry samples and bytes

    # -- the bus, recorded --------------------------------------------------------------------
    def _elapsed(self) -> float | None:
        return None if self.ready_at is None else time.monotonic() - self.ready_at

    def _later(self, delay_s: float, action: Callable[[], None]) -> None:
        heapq.heappush(self.timers, (time.monotonic() + delay_s, next(self._order), action))

    def _key(self, msg: Message, sender: int) -> str:
        return (keys.stream(self.params.run, sender) if self.recovery.strategy == "zenoh"
                else keys.message(self.params.run, kind_of(msg), msg.step, sender))

    def _envelope(self, msg: Message) -> Envelope:
        """What msg carries beside it: this MAV's signature of it, under --secure."""
        return Envelope(None if self.signer is None else self.signer.sign(signed(msg)))

    def _send(self, key: str, msg: Message, envelope: Envelope = Envelope(), data: bytes | None = None,
              attachment: bytes | None = None) -> None:
        """Record and publish msg (data and attachment: its bytes as they were, for a replay)."""
        data = encode(msg) if data is None else data
        now = time.time_ns()
        self.recorder.write(TOPIC_SENT, Sent(self.me, key, len(data), msg), now)
        self.recorder.flush()  # on disk before it goes out: the receivers' records name it (records v7)
        self.bus.publish(key, data, encode_envelope(envelope) if attachment is None else attachment)
        if isinstance(msg, Vote) and msg.copy == 0:
            self._tell("vote", msg, now)

    def _tell(self, kind: str, record: msgspec.Struct, time_ns: int) -> None:
        """A telemetry sample of what this MAV just recorded, if its bus tells any (see geomav.bus.telemetry)."""
        if self.bus.telling:
            payload, attachment = telemetry.sample(record, time_ns)
            if self.bus.tell(kind, payload, attachment):
                self.told = (self.told[0] + 1, self.told[1] + len(payload))

    def _tell_fates(self, step: int | None) -> None:
        """The fates recorded since the last such sample, as this MAV ends a step or the mission."""
        fates = self.tally.take(self.me, step)
        if fates is not None:
            self._tell("fates", fates, time.time_ns())

    def record_told(self) -> None:
        """Record what this MAV told, if it tells any, as it ends."""
        if self.bus.telling:
            self.recorder.write(TOPIC_TELEMETRY, Telemetry(self.me, *self.told), time.time_ns())

    def _message(self, make: Callable[..., Message], step: int, **fields: object) -> Message:
        """This MAV's next message, numbered on."""
        self.seq += 1
        return make(run=self.params.run, step=step, sender=self.me, seq=self.seq, incarnation=self.incarnation,
                    pos=to_geo(self.clues.origin, self.position), **fields)

    def _share(self, step: int, fields: list[tuple[type, dict[str, object]]]) -> None:
        """Publish a share: its points, or under --batch all of them in one message; or its abstain."""
        messages = [self._message(make, step, **body) for make, body in fields]
        if self.params.batch and isinstance(messages[0], RefPoint):
            self.seq += 1
            messages = [Points.of(messages, self.seq)]
        for msg in messages:
            self._publish(msg)

    def _publish(self, msg: Message) -> None:
        """Publish a message, and its further copies at their offsets under the repeat strategy."""
        key = self._key(msg, self.me)
        envelope = self._envelope(msg)

        def send_later(copy: Message) -> None:
            self.unsent -= 1
            self._send(key, copy, envelope)

        self._send(key, msg, envelope)
        for c, offset_s in enumerate(self.recovery.copy_offsets_s(self.params.deadline)[1:], 1):
            self.unsent += 1
            self._later(offset_s, lambda copy=msgspec.structs.replace(msg, copy=c): send_later(copy))
        self.inbox.offer(msg)
        self._hold(msg, envelope.signature)
        if self.strategy == "replay":
            self.replays.append((key, encode(msg), encode_envelope(envelope), msg))

    def _forge(self, make: Callable[..., Message], step: int, **fields: object) -> None:
        """A mimic's forgery: a message under its victim's id, sent on its own key (which the
        receivers' key check refuses) and on the victim's (which only --secure refuses); signed, if
        at all, with the mimic's own key, the only one it has."""
        self.seq += 1
        msg = make(run=self.params.run, step=step, sender=victim(self.me, self.world.n), seq=self.seq,
                   incarnation=FORGED, pos=to_geo(self.clues.origin, self.position), **fields)
        envelope = self._envelope(msg)
        for sender in (self.me, msg.sender):
            self._send(self._key(msg, sender), msg, envelope)

    def _replay(self) -> None:
        """A replaying liar re-sends, as they were, the messages it sent and was delivered since it
        last replayed: in the step before."""
        replays, self.replays = self.replays, []
        for key, data, attachment, msg in replays:
            self._send(key, msg, data=data, attachment=attachment)

    def _hold(self, msg: Message, signature: bytes | None) -> None:
        """Keep a message from its origin (or its own) to serve to pulls, with its signature, and
        serve the open ones."""
        what = (msg.step, pulled_kind(msg), msg.sender)
        self.holding.setdefault(what, {})[msg.seq] = msg
        if signature is not None:
            self.signatures[(msg.step, msg_id(msg))] = signature
        for asked, request, replied in self.open.get(what, []):
            self._reply(asked, request, replied, [msg])

    def _record(self, arrival: Arrival | Replied, fate: str, reason: str = "", msg: Message | None = None,
                delay_ms: float | None = None, raw: str | None = None, time_ns: int | None = None,
                recovered: Recovered | None = None) -> None:
        if msg is not None and fate not in (IGNORED, MALFORMED, REFUSED):  # its Sent record holds it
            record = Received(self.me, arrival.key, len(arrival.data), fate, reason, None, raw, delay_ms, recovered,
                              msg_id(msg), msg.copy)
        else:
            record = Received(self.me, arrival.key, len(arrival.data), fate, reason, msg, raw, delay_ms, recovered)
        self.recorder.write(TOPIC_RECEIVED, record, time_ns or arrival.time_ns)
        if msg is not None and self.bus.telling:
            self.tally.add(msg.step, msg.sender, fate)

    def _distance(self, pos: tuple[float, float] | None, step: int) -> float | None:
        """From pos to where this MAV is at step (where it is now, if it does not know yet)."""
        return None if pos is None else math.dist(to_local(self.clues.origin, pos), self.places.get(step, self.position))

    def _waits_for_place(self, step: int, event: Arrival | Asked) -> bool:
        """Keep an event of a step whose place this MAV does not know yet until it knows it."""
        if step not in self.places and self.inbox.step <= step <= len(self.world.steps):
            self.early.setdefault(step, []).append(event)
            return True
        return False

    def _arrive(self, arrival: Arrival) -> None:
        """Bytes from Zenoh: decode, then let the link model drop, delay or duplicate them.

        The distance is taken between the sender's and this MAV's places at the message's step, so
        a message of a step this MAV has not reached waits until it knows where it will be.
        """
        try:
            msg = decode(arrival.data)
            envelope = decode_envelope(arrival.attachment)
        except MalformedMessage as exc:
            return self._record(arrival, MALFORMED, str(exc), raw=arrival.data[:200].decode("utf-8", "replace"))
        try:
            author = keys.sender_of(arrival.key)
        except ValueError:
            author = None
        if arrival.key not in (keys.message(msg.run, kind_of(msg), msg.step, author), keys.stream(msg.run, author)):
            return self._record(arrival, MALFORMED, "key does not match payload", msg)
        if msg.run != self.params.run:
            return self._record(arrival, IGNORED, f"another run ({msg.run})", msg)
        seqs = [msg.seq, *(p.seq for p in msg.points)] if isinstance(msg, Points) else [msg.seq]
        if not all(1 <= seq <= self.most_seq for seq in seqs) or not 0 <= msg.copy < self.recovery.copies \
                or msg.incarnation < 0:
            return self._record(arrival, MALFORMED, f"seq {msg.seq}, copy {msg.copy}, incarnation {msg.incarnation}: "
                                                      "no such transmission", msg)
        refused = self._impostor(msg, author, envelope)
        if refused:
            return self._record(arrival, REFUSED, refused, msg)
        if self._waits_for_place(msg.step, arrival):
            return None
        fate = self.links.fate(msg.sender, self.me, msg.seq, msg.step, self._elapsed(), self._distance(msg.pos, msg.step),
                               copy=msg.copy, incarnation=msg.incarnation)
        recovered = None
        if arrival.streamed and not self.bus.seen_live(arrival.data):
            if time.time_ns() - arrival.time_ns < LIVE_GRACE_S * 1e9:  # the plain subscriber may not have run yet
                return self._later(LIVE_GRACE_S, lambda: self._arrive(arrival))
            recovered = Recovered("zenoh", 0, msg.sender)  # it came back from the sender's cache
        if msg.copy:
            after_ms = self.recovery.copy_offsets_s(self.params.deadline)[msg.copy] * 1000
            recovered = Recovered("repeat", msg.copy, msg.sender, after_ms + (fate.delays_ms or (0.0,))[0])
        self._schedule(arrival, msg, fate.dropped, fate.delays_ms, recovered)

    def _impostor(self, msg: Message, author: int | None, envelope: Envelope) -> str:
        """Why a message is not its sender's: its key names another sender, or (--secure) it does not
        bear the signature of the sender it names; "" if it is."""
        if author is not None and author != msg.sender:
            return f"sender {msg.sender} in the payload, {author} in the key"
        if msg.sender == self.me:
            return f"sender {msg.sender} is this MAV"
        if self.verifier is None:
            return ""
        return self.verifier.check(msg.sender, signed(msg), envelope.signature) or ""

    def _schedule(self, arrival: Arrival | Replied, msg: Message, dropped: str | None, delays_ms: tuple[float, ...],
                  recovered: Recovered | None) -> None:
        if dropped is not None:
            return self._record(arrival, "dropped", dropped, msg, recovered=recovered)
        now = time.monotonic()
        for delay_ms in delays_ms:
            heapq.heappush(self.pending, (now + delay_ms / 1000, next(self._order), arrival, msg, delay_ms, recovered))

    def _deliver_due(self) -> None:
        while self.pending and self.pending[0][0] <= time.monotonic():
            _, _, arrival, msg, delay_ms, recovered = heapq.heappop(self.pending)
            fate, reason = self.inbox.offer(msg)
            if fate in (DELIVERED, DUPLICATE, LATE) and isinstance(arrival, Arrival):  # from its origin: served to pulls
                self._hold(msgspec.structs.replace(msg, copy=0), decode_envelope(arrival.attachment).signature)
                if self.strategy == "replay" and fate == DELIVERED:
                    self.replays.append((arrival.key, arrival.data, arrival.attachment, msg))
            if recovered is not None and recovered.strategy == "pull":
                asked = self.asked_at.get((msg.step, pulled_kind(msg), msg.sender), time.monotonic())
                recovered = msgspec.structs.replace(recovered, after_ms=(time.monotonic() - asked) * 1000)
            self._record(arrival, fate, reason, msg, delay_ms, time_ns=time.time_ns(), recovered=recovered)

    def _run_timers(self) -> None:
        while self.timers and self.timers[0][0] <= time.monotonic():
            heapq.heappop(self.timers)[2]()

    def _wait(self, done: Callable[[], bool], deadline: float) -> str:
        """Handle arrivals, pulls, due deliveries and timers until done() or the deadline (monotonic);
        how it ended."""
        while True:
            if self.thawed.is_set() and self.reopen is not None:
                self._reconnect()
            self._run_timers()
            self._deliver_due()
            if done():
                return "complete"
            now = time.monotonic()
            if now >= deadline:
                return "deadline"
            wake = min([deadline] + [heap[0][0] for heap in (self.pending, self.timers) if heap])
            try:
                event = self.bus.events.get(timeout=max(0.0, wake - now))
            except queue.Empty:
                continue
            self._handle(event)

    def _reconnect(self) -> None:
        """A MAV woken from a freeze opens its Zenoh session anew (the watchdog closed the old one as
        it woke): the others closed its links when its lease ran out, and Zenoh 1.10 reconnects them
        by itself but loses a race in doing so (eclipse-zenoh/zenoh#1886), after which some routers
        never hear it again. What came in on the old session is handled; the queries it was
        answering there end."""
        assert self.reopen is not None
        self.thawed.clear()
        self.thaws += 1
        started = time.monotonic()
        time.sleep(REOPEN_AFTER_S)  # the others drop the old session's links first
        self._end_queries()
        for events in self.early.values():
            for asked in [e for e in events if isinstance(e, Asked)]:
                events.remove(asked)
                asked.query.drop()
        old = self.bus
        known = len(old.alive)
        old.close()
        self._drain(old, handle=True)
        self.bus = self.reopen()
        self.bus.at_step(old.step)
        if self.done_declared:
            self.bus.declare_done()
        # what it sends before its routes are back is lost: wait (a round at most) to see the others again
        self._wait(lambda: len(self.bus.alive) >= known, time.monotonic() + self.params.deadline)
        self._lifecycle("reconnected", f"woke from a freeze: Zenoh session reopened in {time.monotonic() - started:.2f} s")

    def _handle(self, event: Arrival | Asked | Replied | Miss | str) -> None:
        if isinstance(event, Arrival):
            self._arrive(event)
        elif isinstance(event, Asked):
            self._asked(event)
        elif isinstance(event, Replied):
            self._replied(event)
        elif isinstance(event, Miss):
            self.recorder.write(TOPIC_MISSED, Missed(self.me, event.source, event.count), event.time_ns)
        elif event == STOP:
            raise Interrupted("SIGTERM")

    # -- pull: asking, serving, replies ---------------------------------------------------------
    def _start_round(self, step: int, kind: str, deadline: float) -> None:
        """Enter a round: pull what is missing at each attempt while the round lasts."""
        self.round, self.round_end = (step, kind), deadline
        for attempt, at_s in enumerate(self.recovery.attempt_offsets_s(self.params.deadline)):
            self._later(at_s, lambda attempt=attempt: self._pull(step, kind, attempt))

    def _pull(self, step: int, kind: str, attempt: int) -> None:
        """Ask for every share (or awaited vote) of a live member this MAV still misses."""
        if self.round != (step, kind) or self.inbox.step != step or (kind == SHARE and self.inbox.voting):
            return
        alive = self._members() - {self.me}
        if kind == SHARE:
            missing = [s for s in sorted(alive) if not self.inbox.has_shared(s)]
        else:
            missing = sorted((self.awaited & alive) - self.inbox.votes().keys())
        now = time.monotonic()
        for origin in missing:
            have = sorted(self.inbox.seqs(step, kind, origin))
            request = Request(run=self.params.run, step=step, requester=self.me, origin=origin, kind=kind,
                              attempt=attempt, have=have, pos=to_geo(self.clues.origin, self.places.get(step, self.position)))
            data = encode(request)
            responder = origin if attempt == 0 else None
            self.bus.ask(keys.held(self.params.run, responder, kind, step, origin), data, self.round_end - now, request)
            self.asked_at.setdefault((step, kind, origin), now)
            self.recorder.write(TOPIC_PULL, Pull(self.me, "asked", self.me, responder, origin, kind, step, attempt,
                                                 len(data)), time.time_ns())

    def _asked(self, asked: Asked) -> None:
        """A pull reached this MAV: the link model decides whether the query arrives, and when."""
        try:
            request = decode_request(asked.data)
            if request.run != self.params.run or asked.key not in (
                    keys.held(request.run, h, request.kind, request.step, request.origin) for h in (self.me, None)):
                raise MalformedMessage("key does not match payload")
            if not 0 <= request.requester < self.world.n or request.requester == self.me:
                raise MalformedMessage(f"unknown requester {request.requester}")
            if not (0 <= request.origin < self.world.n and 1 <= request.step <= len(self.world.steps)):
                raise MalformedMessage(f"no origin {request.origin} or step {request.step} in this mission")
        except MalformedMessage as exc:
            self.recorder.write(TOPIC_PULL, Pull(self.me, "malformed", -1, self.me, -1, "", 0, 0, len(asked.data),
                                                 reason=str(exc)), asked.time_ns)
            return self._drop(asked)
        if self._waits_for_place(request.step, asked):
            return None
        ident = query_id(request.origin, request.step, PULLED[request.kind], request.attempt)
        fate = self.links.exchange(request.requester, self.me, ident, request.step, self._elapsed(),
                                   self._distance(request.pos, request.step))
        if fate.dropped is not None:
            self.recorder.write(TOPIC_PULL, self._pull_record(request, "dropped", [], 0, fate.dropped), asked.time_ns)
            return self._drop(asked)
        self.answering.add(asked)
        self._later(fate.delays_ms[0] / 1000, lambda: self._serve(asked, request))

    def _drop(self, asked: Asked) -> None:
        """End a query for its requester (Zenoh sends the final reply)."""
        self.answering.discard(asked)
        asked.query.drop()

    def _end_queries(self) -> None:
        """End every query this MAV answers: open, or still waiting out their delay."""
        for asked in list(self.answering):
            self._drop(asked)
        self.open.clear()

    def _drain(self, bus: ZenohBus, handle: bool) -> None:
        """Empty a bus's events: its queries end, the rest is handled (handle) or let go."""
        while not bus.events.empty():
            event = bus.events.get_nowait()
            if isinstance(event, Asked):
                event.query.drop()
            elif handle:
                self._handle(event)

    def _pull_record(self, request: Request, role: str, replies: list[Message], size: int, reason: str = "") -> Pull:
        return Pull(self.me, role, request.requester, self.me, request.origin, request.kind, request.step,
                    request.attempt, size, [(m.sender, m.seq) for m in replies], reason)

    def _serve(self, asked: Asked, request: Request) -> None:
        """Reply with what this MAV holds of the request from its origin, but what the requester has;
        then, until its next step is over, with what arrives of it (its own share or vote, once sent;
        the origin's, once it comes, even after this MAV's own round), so that what a pull brings
        does not hang on who was quicker."""
        if asked not in self.answering:  # ended meanwhile (this MAV reopened its session)
            return
        what = (request.step, request.kind, request.origin)
        replied: set[int] = set()
        self._reply(asked, request, replied, list((self.holding.get(what) or {}).values()), always=True)
        if request.step >= self.inbox.step - 1:
            self.open.setdefault(what, []).append((asked, request, replied))
        else:
            self._drop(asked)

    def _reply(self, asked: Asked, request: Request, replied: set[int], messages: list[Message],
               always: bool = False) -> None:
        """Send the messages the requester lacks and has not been sent; record what went (always: even nothing)."""
        fresh = [m for m in sorted(messages, key=lambda m: m.seq) if m.seq not in request.have and m.seq not in replied]
        key = keys.held(self.params.run, self.me, request.kind, request.step, request.origin)
        where = to_geo(self.clues.origin, self.places.get(request.step, self.position))
        size = 0
        for m in fresh:
            data = encode(m)
            try:
                asked.query.reply(key, data, attachment=encode_envelope(Envelope(self.signatures.get((m.step, msg_id(m))), where)))
            except zenoh.ZError:  # the requester's query is over: nothing more goes to it
                break
            size += len(data)
            replied.add(m.seq)
        fresh = [m for m in fresh if m.seq in replied]
        if fresh or always:
            self.recorder.write(TOPIC_PULL, self._pull_record(request, "served", fresh, size), time.time_ns())

    def _close(self, before: int) -> None:
        """End the open pulls of steps before `before`: nothing more of them will come here."""
        for what in [w for w in self.open if w[0] < before]:
            for asked, _, _ in self.open.pop(what):
                self._drop(asked)

    def _replied(self, replied: Replied) -> None:
        """A reply to a pull: the link model decides whether it arrives, and when."""
        request: Request = replied.tag
        try:
            msg = decode(replied.data)
            holder = keys.holder_of(replied.key)
            if (msg.run, msg.step, msg.sender, pulled_kind(msg)) != (request.run, request.step, request.origin, request.kind):
                raise MalformedMessage("reply does not match the request")
            envelope = decode_envelope(replied.attachment)
        except (MalformedMessage, ValueError, IndexError) as exc:
            return self._record(replied, MALFORMED, str(exc), raw=replied.data[:200].decode("utf-8", "replace"))
        refused = self._impostor(msg, None, envelope)
        if refused:
            return self._record(replied, REFUSED, refused, msg)
        pos = envelope.pos
        fate = self.links.exchange(holder, self.me, reply_id(msg.sender, msg.seq, request.attempt), msg.step,
                                   self._elapsed(), self._distance(pos, msg.step))
        self._schedule(replied, msg, fate.dropped, fate.delays_ms[:1], Recovered("pull", request.attempt, holder))

    def _deadline(self, end_s: float) -> float:
        """When a round ending end_s into the mission (see `rounds`) ends at the latest, on the
        monotonic clock. An agent behind the schedule (a starved CPU) still gets a quarter deadline,
        or what its recovery strategy's pulls need."""
        assert self.ready_at is not None
        return max(self.ready_at + end_s, time.monotonic() + self.params.deadline * self.recovery.shortest_round)

    def _lifecycle(self, event: str, detail: str = "", step: int | None = None, told: bool = False) -> None:
        """Record a milestone, and tell it (told: it was told before, see finish)."""
        record, now = Lifecycle(self.me, event, detail, step), time.time_ns()
        if not told:
            if event == "skipped":
                self._tell_fates(step)
            self._tell("lifecycle", record, now)
        self.recorder.write(TOPIC_LIFECYCLE, record, now)
        self.recorder.flush()

    def _round(self, step: int, kind: str, end: str, held: int, awaited: int) -> None:
        record, now = Round(self.me, step, kind, end, held, awaited), time.time_ns()
        self.recorder.write(TOPIC_ROUND, record, now)
        self._tell("round", record, now)

    def _fix(self) -> None:
        lat, lon = to_geo(self.clues.origin, self.position)
        now = time.time_ns()
        sigma2 = self.clues.sigma ** 2
        fix = LocationFix(Time.of(now), f"mav{self.me}", lat, lon, 0.0, [sigma2, 0, 0, 0, sigma2, 0, 0, 0, 0], 2)
        self.recorder.write(fix_topic(self.me), fix, now)
        self._tell("fix", fix, now)

    def _fly(self, legs: list[Vec], window_s: float) -> None:
        """Fly the legs in the window (handling arrivals meanwhile), a LocationFix at the end of each."""
        setoff = time.monotonic()
        for at_s, end in timed(self.position, legs, window_s):
            self._wait(lambda: False, setoff + at_s)
            self.position = end
            self._fix()

    # -- the mission --------------------------------------------------------------------------
    def start(self, joined_ns: int | None = None) -> None:
        """Wait for the whole swarm; the mission starts when it is there. A restarted MAV (joined_ns:
        when the mission started, wall clock) waits only to hear one other member, then takes up the
        mission's clock where it is."""
        self._lifecycle("started", "" if not self.incarnation else f"incarnation {self.incarnation}")
        if joined_ns is not None:
            return self._rejoin(joined_ns)
        timeout = self.params.startup_timeout
        everyone = frozenset(range(self.world.n))
        if self._wait(lambda: self.bus.alive >= everyone, time.monotonic() + timeout) != "complete":
            missing = sorted(everyone - self.bus.alive)
            raise StartupTimeout(f"{len(missing)} of {self.world.n} agents not present after {timeout:g} s: {missing[:10]}")
        self.ready_at = time.monotonic()
        self._lifecycle("ready")
        self._fix()
        _say(agent=self.me, event="ready")

    def _rejoin(self, joined_ns: int) -> None:
        """A restarted MAV takes up the mission's clock where it is, and rejoins the swarm at the step
        it hears it at (a round on at the latest). A swarm it cannot find before the schedule is over
        (gone home, say) it does not rejoin: it skips what is left."""
        self.ready_at = time.monotonic() - (time.time_ns() - joined_ns) / 1e9
        left = self.ready_at + self.schedule.closing_end() - time.monotonic()
        if self._wait(lambda: len(self.bus.alive) > 1, time.monotonic() + min(self.params.startup_timeout, left)) == "complete":
            # the others' links to its new session come up on their next try, and Zenoh's routes with
            # them: what it sent meanwhile went astray (seen: its own points came back to it, and two
            # of four never got them), so it rejoins once they are up
            self._wait(lambda: False, time.monotonic() + 1.5 * RETRY_MAX_S)
            self.rejoin = max(self.decided_before + 1, self.bus.swarm_step())
            detail = f"rejoined {self._elapsed():.3f} s into the mission, at step {self.rejoin}"
        else:
            self.rejoin = len(self.world.steps) + 1
            detail = f"found no member {self._elapsed():.3f} s into the mission: nothing to rejoin"
        self._lifecycle("ready", detail)
        self._fix()
        _say(agent=self.me, event="ready")

    def resume_from(self, paths: list[Path]) -> None:
        """What a restarted MAV knows: its own recordings (of its earlier incarnations, in order),
        the last place it fixed and the last step it decided, and the waypoint it adopted there (its
        process died, not the airframe). Nothing else: no messages, no sequence numbers (its new
        incarnation numbers them apart)."""
        from geomav.bus import recording

        records = []
        for path in paths:
            try:
                records += recording.read(path).records
            except recording.RecordingError:
                continue
        for raw in records:
            record = recording.decode(raw)
            if isinstance(record, LocationFix):
                self.position = to_local(self.clues.origin, (record.latitude, record.longitude))
            elif isinstance(record, DecisionRecord):
                self.adopted = None if record.adopted is None else to_local(self.clues.origin, tuple(record.adopted))
                self.decided_before = record.step

    def _members(self) -> frozenset[int]:
        """The live members this MAV waits for: those at its step or the one before (see ZenohBus.present)."""
        return self.bus.present(self.inbox.step - 1)

    def late_for(self, end_s: float) -> bool:
        """Whether this MAV comes to a round that ended, on the mission's clock, more than the slack a
        loaded CPU gets ago: it was frozen, or restarted. It then skips the step (see `step`), as it
        does a step the swarm is past: most of the others are two steps on."""
        assert self.ready_at is not None
        return time.monotonic() - (self.ready_at + end_s) > self.params.deadline * self.recovery.shortest_round

    def skip(self, step: int, what: str, why: str = "") -> None:
        """The rule for a MAV that was away: it shares, votes and decides nothing at a step whose
        round it missed, and takes the next one from where it is; the swarm's votes bring it back.
        What came early for the step is late now."""
        for event in self.early.pop(step, []):
            if isinstance(event, Asked):
                self._drop(event)
            else:
                self._record(event, LATE, f"step {step} skipped", decode(event.data), time_ns=time.time_ns())
        self._lifecycle("skipped", why or f"step {step}: its {what} round was over when this MAV came to it", step)
        self._end_step(step)

    def step(self, step: int) -> None:
        if step <= self.decided_before:
            return self.skip(step, "", f"step {step}: decided by an earlier incarnation")
        if step < self.rejoin or self.bus.swarm_step() > step + 1:
            return self.skip(step, "", f"step {step}: the swarm was past it")
        if self.late_for(self.schedule.share_end(step)):
            return self.skip(step, SHARE)
        alg, clues, sched, world, seed = self.alg, self.clues, self.schedule, self.world, self.params.seed
        self.bus.at_step(step)
        area = search_area(start_of(self.position, self.adopted), clues, step)
        surveyed, replies = sense(world, seed, step, [self.me], [area], queried(alg, world.m))[0]
        self.places[step] = surveyed.place
        for event in self.early.pop(step, []):
            self._handle(event)
        self._fly(outbound(self.adopted, area, surveyed.place), sched.flights_s[step - 1])
        if self.late_for(sched.share_end(step)):
            return self.skip(step, SHARE)
        shared = share(alg, self.me, replies, clues.sigma)
        votes_too = voter(alg, self.me, bool(shared.points))
        per_mav = points_per_mav(alg, world.m)
        if self.strategy is not None:
            shared, votes_too = lying_share(self.strategy, world, seed, step, self.me, shared, alg, per_mav, surveyed.place)
        deadline = self._deadline(sched.share_end(step))
        self._start_round(step, SHARE, deadline)
        thaws = self.thaws  # a freeze inside a round: the rule applies when it wakes, too
        if self.strategy == "replay":
            self._replay()
        self._share(step, share_fields(shared, clues.origin, votes_too))
        forgery = forged(world, seed, step, self.me, per_mav) if self.strategy == "mimic" else None
        if forgery is not None:
            for make, body in share_fields(forgery[0], clues.origin, True):
                self._forge(make, step, **body)
        share_end = self._wait(lambda: self.inbox.share_complete(self._members()), deadline)
        if self.thaws != thaws and self.late_for(sched.share_end(step)):
            return self.skip(step, SHARE)
        points = self.inbox.points()
        alive = sorted(self._members())
        self._round(step, SHARE, share_end, len(points), len(alive))
        expected_points, voters = expectations(self.inbox.announced(), alive, per_mav)
        decision, lacked_points = own_decision(points, step, clues, alg, expected_points)
        estimate = estimate_of(decision, clues.origin)
        vote_end = "none"
        if alg.vote != "none":
            if self.late_for(sched.vote_end(step)):
                return self.skip(step, VOTE)
            deadline = self._deadline(sched.vote_end(step))
            self.awaited = voters
            self._start_round(step, VOTE, deadline)
            if votes_too:
                mine: Decision | None = decision
                if self.strategy is not None:
                    mine = lying_vote(self.strategy, world, seed, step, self.me, decision, surveyed.place)
                for _ in range(votes_per_round(self.strategy)):
                    self._publish(self._message(Vote, step, estimate=estimate_of(mine, clues.origin)))
            if forgery is not None:
                self._forge(Vote, step, estimate=estimate_of(forgery[1], clues.origin))
            vote_end = self._wait(lambda: self.inbox.votes_complete(voters & self._members()), deadline)
            if self.thaws != thaws and self.late_for(sched.vote_end(step)):
                return self.skip(step, VOTE)
        votes = self.inbox.votes()
        if vote_end != "none":
            self._round(step, VOTE, vote_end, len(votes), len(voters & self._members()))
        settled = settle(decision, votes, clues, alg, len(voters))
        self.adopted = settled.adoption.waypoint
        self.alg = adapted(alg, self.params.algorithm, points, settled.circle, clues, world.n, world.m)
        self._tell_fates(step)
        record = DecisionRecord(
            agent=self.me, step=step, points=[msg_id(p) for p in points],
            estimate=estimate, tied=decision is not None and decision.tied,
            votes=[msg_id(v) for v in votes.values()],
            adopted=None if self.adopted is None else to_geo(clues.origin, self.adopted),
            adopted_support=settled.adoption.support, members=len(alive), share_end=share_end, vote_end=vote_end,
            inliers=[] if decision is None else [msg_id(points[i]) for i in decision.inliers],
            voter=votes_too, source=settled.source,
            lacking=[name for name, lacked in ((POINTS, lacked_points), (VOTES, settled.lacked_votes)) if lacked],
            expected_points=expected_points, expected_votes=len(voters), area=surveyed.kind,
            abstains=[msg_id(a) for a in self.inbox.abstains()], alive=alive,
            n_prime=None if alg.members is None else list(alg.members),
            i_prime=None if alg.indicators is None else list(alg.indicators),
        )
        now = time.time_ns()
        self.recorder.write(TOPIC_DECISION, record, now)
        self._tell("decision", record, now)
        self._end_step(step)

    def _end_step(self, step: int) -> None:
        self.recorder.flush()
        self.inbox.next_step()
        self._close(step)  # a requester behind this MAV may still be in this step's rounds
        for store in (self.holding, self.asked_at, self.signatures):
            for key in [k for k in store if k[0] < step]:
                del store[key]
        _say(agent=self.me, event="step", step=step)

    def finish(self) -> None:
        """Fly to the last adopted waypoint, then stay (bounded) until every live member is done, so
        nobody leaves while others still relay."""
        if self.adopted is not None:
            self._fly([self.adopted], self.schedule.home_s)
        # told before the swarm disbands, while the observer's router is sure to be there: told after
        # the wait, a "finished" was lost 2 times in 15 (the router closed before it forwarded it)
        self._tell_fates(None)
        self._tell("lifecycle", Lifecycle(self.me, "finished"), time.time_ns())
        self.bus.declare_done()
        self.done_declared = True
        self._wait(lambda: self.bus.done >= self._members() and not self.unsent, self._deadline(self.schedule.closing_end()))
        for _, _, arrival, msg, delay_ms, recovered in sorted(self.pending, key=lambda x: x[:2]):  # too late for anything
            self._record(arrival, LATE, "mission over", msg, delay_ms, time_ns=time.time_ns(), recovered=recovered)
        self.pending.clear()
        self._end_queries()  # over with the mission
        self._drain(self.bus, handle=False)
        self._lifecycle("finished", told=True)
        _say(agent=self.me, event="finished")


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this agent if its spawner dies, even by SIGKILL: no orphans."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the spawner's own teardown still reaps agents
        pass


def _fly(mav: Mav, joined_ns: int | None, resume: list[Path]) -> None:
    if resume:
        mav.resume_from(resume)
    mav.start(joined_ns)
    for step in range(1, len(mav.world.steps) + 1):
        mav.step(step)
    mav.finish()


def _ended(me: int, recorder: Recorder, exc: Exception, mav: Mav | None = None) -> int:
    """The exit code of an agent whose flight raised exc; why, on record, told (mav: if it flew) and
    (failed) on stderr."""
    def milestone(event: str, detail: str) -> None:
        if mav is None:
            recorder.write(TOPIC_LIFECYCLE, Lifecycle(me, event, detail), time.time_ns())
        else:
            mav._lifecycle(event, detail)

    if isinstance(exc, Interrupted):
        milestone("interrupted", str(exc))
        return EXIT_INTERRUPTED
    if isinstance(exc, StartupTimeout):
        milestone("failed", str(exc))
        print(f"geomav agent {me}: {exc}", file=sys.stderr)
        return EXIT_STARTUP
    # a bug: the recording must survive it; one line for the spawner, then the traceback
    milestone("failed", f"{type(exc).__name__}: {exc}")
    print(f"geomav agent {me}: {type(exc).__name__}: {exc}", file=sys.stderr)
    traceback.print_exception(exc)
    return 1


def _told(mission: Mission) -> bytes | None:
    """The world the agents serve to observers as they tell their telemetry (None: they tell none)."""
    return encode_world(mission.world) if mission.telemetry else None


def _open(config: zenoh.Config) -> zenoh.Session:
    """A new session, opened aside, so that a SIGTERM (the spawner gone, say) interrupts the wait for
    its links; StartupTimeout if Zenoh cannot open it."""
    opened: list[zenoh.Session | zenoh.ZError] = []

    def open_it() -> None:
        try:
            opened.append(zenoh.open(config))
        except zenoh.ZError as exc:
            opened.append(exc)

    opener = threading.Thread(target=open_it, daemon=True)
    opener.start()
    while opener.is_alive():
        opener.join(0.1)
    if isinstance(opened[0], zenoh.ZError):
        raise StartupTimeout(f"cannot open the Zenoh session: {zenoh_reason(opened[0])}")
    return opened[0]


def run(mission: Mission, ids: list[int], incarnation: int = 0, joined_ns: int | None = None) -> int:
    """Fly the parts of agents ids in this process, in their incarnation (> 0: restarted after a crash,
    the mission having started at joined_ns); one agent alone, on the main thread with a session of
    its own, or several, each on its thread, sharing one. Each agent's exit code goes on stdout
    ("exited"), and the process's is the first that is not 0: 0 done, 3 startup timed out, 130
    interrupted, 1 failed."""
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGINT, _raise_interrupted)
    parent = int(os.environ.get(SPAWNER_ENV, os.getppid()))  # the spawner may be gone before this runs
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the request took effect
        return EXIT_INTERRUPTED
    recorders = {}
    for u in ids:
        record = record_of(mission.agents[u], incarnation)
        Path(record).parent.mkdir(parents=True, exist_ok=True)
        recorders[u] = Recorder(record)
    codes = dict.fromkeys(ids, 1)  # what an agent whose flight never told ends with
    try:
        if len(ids) == 1:
            codes[ids[0]] = _alone(mission, ids[0], recorders[ids[0]], incarnation, joined_ns)
        else:
            codes = _together(mission, recorders)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        for u, recorder in recorders.items():
            recorder.close()
            _say(agent=u, event="exited", code=codes[u])
    return next((c for c in codes.values() if c), 0)


def _alone(mission: Mission, me: int, recorder: Recorder, incarnation: int, joined_ns: int | None) -> int:
    """One agent with a session of its own, which a watchdog reopens as it wakes from a freeze."""
    world, params, setup = mission.world, mission.params, mission.agents[me]
    told = _told(mission)
    bus = mav = None
    try:
        signer = verifier = None
        secure = None
        if setup.secret is not None and mission.identities is not None:
            secret, ids = load_secret(setup.secret), mission.identities
            secure = secure_settings(secret.user, secret.password, ids.dictionary, ids.users, params.run, ids.observer)
            signer, verifier = Signer(secret.private), Verifier(ids.public_keys)

        def open_bus(wait_for_links: bool) -> ZenohBus:
            """The agent's bus; a first incarnation opens it only once its links are up, a restarted
            or thawed agent at once, since a link's other end may be dead."""
            config = session_config(setup.listen, setup.connect, mission.zenoh_config, params.startup_timeout,
                                    lease_s(params.deadline), wait_for_links)
            recovery_s = params.deadline * RETRY if params.recovery.strategy == "zenoh" else None
            return ZenohBus(_open(config if secure is None else secured(config, secure)), params.run, me, recovery_s,
                            world=told)

        if incarnation:  # as a woken MAV does: the others drop the dead process's links first (see _reconnect)
            time.sleep(REOPEN_AFTER_S)
        bus = open_bus(not incarnation)
        mav = Mav(world, params, me, bus, recorder, incarnation, signer, verifier, lambda: open_bus(False))
        threading.Thread(target=watchdog, args=(mav, lease_s(params.deadline)), daemon=True).start()
        _fly(mav, joined_ns, [Path(record_of(setup, i)) for i in range(incarnation)])
        return 0
    except Exception as exc:
        return _ended(me, recorder, exc, mav)
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if mav is not None:
            mav.record_told()
        recorder.flush()
        if mav is not None:
            mav.bus.close()
        elif bus is not None:
            bus.close()


def _together(mission: Mission, recorders: dict[int, Recorder]) -> dict[int, int]:
    """Agents sharing this process's session (the first's endpoints), each flying on its own thread
    with its own bus, state, link model and recording; no watchdog, since a reopened session would be
    every agent's (and no nemesis freezes such a process). A SIGTERM stops them all."""
    world, params, setup = mission.world, mission.params, mission.agents[next(iter(recorders))]
    codes = dict.fromkeys(recorders, EXIT_INTERRUPTED)  # an agent's thread that never ends
    session = None
    try:
        config = session_config(setup.listen, setup.connect, mission.zenoh_config, params.startup_timeout,
                                lease_s(params.deadline))
        session = _open(config)
        told = _told(mission)
        mavs = [Mav(world, params, u, ZenohBus(session, params.run, u, owned=False, world=told), recorder)
                for u, recorder in recorders.items()]

        def fly(mav: Mav) -> None:
            try:
                _fly(mav, None, [])
                codes[mav.me] = 0
            except Exception as exc:
                codes[mav.me] = _ended(mav.me, mav.recorder, exc, mav)
            finally:
                mav.record_told()
                mav.recorder.flush()
                mav.bus.close()

        threads = [threading.Thread(target=fly, args=(mav,), daemon=True) for mav in mavs]
        for thread in threads:
            thread.start()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(0.1)
        except Interrupted:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            for mav in mavs:
                mav.bus.events.put(STOP)
            end = time.monotonic() + STOP_WITHIN_S
            for thread in threads:
                thread.join(max(0.0, end - time.monotonic()))
    except Exception as exc:  # before any agent flies: the session did not open
        for u, recorder in recorders.items():
            codes[u] = _ended(u, recorder, exc)
    finally:
        if session is not None:
            close_session(session)
    return codes
