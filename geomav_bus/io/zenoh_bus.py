"""One agent's live Zenoh bus (a bus.Bus): publish, receive, track who is present and who is done;
serve what it holds to pulls (a queryable) and pull from the others (get).

Callbacks run on Zenoh's threads; they only append to the agent's events (see _Events), so the
agent's loop reads one event stream and every wait on it has a deadline. A query is answered from
that loop, later if need be: Zenoh ends the query for its requester when the loop drops it.

Agents that share a process share its session (see geomav.runtime.process): each bus still declares its own
subscriber, queryable and tokens, and hears its co-residents' publications and queries through
Zenoh's local delivery, all but its own.
"""

from __future__ import annotations

import contextlib
import secrets
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from datetime import timedelta

import zenoh
from zenoh import ext

from geomav.bus import keys
from geomav.bus.bus import MEMBERSHIP, STOP, Arrival, Asked, Event, Miss, Replied, majority_step
from geomav.bus.io.telemetry import Teller


def _attachment(sample: zenoh.Sample) -> bytes | None:
    return None if sample.attachment is None else sample.attachment.to_bytes()


class _Query:
    """A Zenoh query as an agent answers it (see bus.Query)."""

    __slots__ = ("query",)

    def __init__(self, query: zenoh.Query) -> None:
        self.query = query

    def reply(self, key: str, data: bytes, attachment: bytes | None) -> bool:
        try:
            self.query.reply(key, data, attachment=attachment)
        except zenoh.ZError:  # the requester's query is over
            return False
        return True

    def drop(self) -> None:
        self.query.drop()


def _asked(query: zenoh.Query, time_ns: int) -> Asked:
    return Asked(_Query(query), str(query.key_expr), b"" if query.payload is None else query.payload.to_bytes(),
                 time_ns, None if query.attachment is None else query.attachment.to_bytes())


CACHE = 100_000  # samples an advanced publisher keeps for recovery: a whole mission's


class _Events:
    """What Zenoh's threads hand the agent's loop: appended as they come, taken in order, the loop
    woken only if it waits for them. A queue.Queue takes a lock and notifies a condition for every
    sample; an append to a deque is atomic, and a busy loop, which rarely waits, is rarely woken
    (measured at n = 90: 6-9 µs of CPU a reception all-in, against 8-14 with a queue)."""

    def __init__(self) -> None:
        self._items: deque[Event] = deque()
        self._wake = threading.Event()
        self._waiting = False

    def put(self, event: Event) -> None:
        self._items.append(event)
        if self._waiting:
            self._wake.set()

    def get(self, timeout: float) -> Event | None:
        """The next event, waiting at most timeout seconds for one."""
        if not self._items:
            self._waiting = True
            if not self._items:  # one put before the flag was up is in the deque by now
                self._wake.wait(timeout)
            self._waiting = False
            self._wake.clear()
        return self._items.popleft() if self._items else None

    def empty(self) -> bool:
        return not self._items

    def take(self) -> list[Event]:
        """Every event there is, taken."""
        out = []
        while self._items:
            out.append(self._items.popleft())
        return out


class ZenohBus:
    """An agent's bus on a session: its own (owned, closed with the bus) or one its process's agents
    share. recovery_s: carry the messages through Zenoh advanced publishers and subscribers, which
    query the senders' caches for what they missed every recovery_s (None: plain puts). world: the
    run's world, which the agent serves to observers as it tells them its telemetry (None: it does not)."""

    def __init__(self, session: zenoh.Session, run: str, agent: int, recovery_s: float | None = None,
                 owned: bool = True, world: bytes | None = None, now_ns: Callable[[], int] = time.time_ns) -> None:
        """now_ns: the clock events are stamped on (the mission's, under --dilation)."""
        self.run, self.agent, self.owned, self.now_ns = run, agent, owned, now_ns
        self._events = _Events()
        self._lock = threading.Lock()
        self._alive: dict[int, dict[str, int]] = {}  # sender -> its alive tokens (key: step)
        self._present: dict[int, frozenset[int]] = {}  # present(since), until a token comes or goes
        self._session = secrets.token_hex(4)  # in this session's token keys: a late delete of another's spares them
        self._done: set[int] = set()
        self._live: set[int] = set()  # hashes of the streamed payloads a plain subscriber saw arrive live
        self._streamed = keys.stream(run).removesuffix("*")  # the keys they come on
        self._sent: set[int] = set()  # hashes of what this bus published or asked: a co-resident's are not
        self.shut_down = False
        self.step = 0
        self.session = session
        self._declared: list[zenoh.Subscriber | zenoh.Queryable] = [
            self.session.declare_subscriber(keys.ALL, self._on_sample, allowed_origin=zenoh.Locality.REMOTE)]
        if not owned:
            self._declared.append(self.session.declare_subscriber(
                keys.ALL, self._on_local, allowed_origin=zenoh.Locality.SESSION_LOCAL))
        self._stream = self._streams = None
        if recovery_s is not None:
            # zenoh.ext's stubs give these configs no defaults and take seconds as numbers; the
            # runtime has the defaults and takes a timedelta
            misses = ext.MissDetectionConfig()  # type: ignore[call-arg]
            recovery = ext.RecoveryConfig(periodic_queries=timedelta(seconds=recovery_s))  # type: ignore[call-arg, arg-type]
            self._stream = ext.declare_advanced_publisher(
                self.session, keys.stream(run, agent), cache=ext.CacheConfig(max_samples=CACHE),
                sample_miss_detection=misses, publisher_detection=True,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._streams = ext.declare_advanced_subscriber(
                self.session, keys.stream(run), self._on_stream, allowed_origin=zenoh.Locality.REMOTE,
                # publishers found through liveliness get their state (and periodic queries) before
                # their first sample arrives, so a lost first sample is recovered too
                history=ext.HistoryConfig(detect_late_publishers=True),
                recovery=recovery)
            self._streams.sample_miss_listener(
                lambda miss: self._events.put(Miss(str(miss.source), miss.nb, self.now_ns())))
        self._declared.append(self.session.declare_queryable(
            keys.held(run, agent), lambda query: self._events.put(_asked(query, self.now_ns())),
            allowed_origin=zenoh.Locality.REMOTE))
        if not owned:
            self._declared.append(self.session.declare_queryable(
                keys.held(run, agent), self._on_local_query, allowed_origin=zenoh.Locality.SESSION_LOCAL))
        live = self.session.liveliness()
        self._declared += [live.declare_subscriber(keys.alive(run), self._on_alive, history=True),
                           live.declare_subscriber(keys.done(run), self._on_done, history=True)]
        self._step_token = live.declare_token(keys.alive(run, agent, 0, self._session))
        self._tokens: list[zenoh.LivelinessToken] = []
        self._teller = None if world is None else Teller(session, run, agent, world)

    def next_event(self, timeout: float) -> Event | None:
        return self._events.get(timeout)

    def queued(self) -> list[Event]:
        return self._events.take()

    def stop(self) -> None:
        self._events.put(STOP)

    @property
    def telling(self) -> bool:
        return self._teller is not None

    def tell(self, kind: str, payload: bytes, attachment: bytes) -> bool:
        """Whether a telemetry sample (see geomav.bus.io.telemetry) went out."""
        return self._teller is not None and self._teller.tell(kind, payload, attachment)

    def _on_local(self, sample: zenoh.Sample) -> None:
        """A co-resident agent's publication, or this bus's own (which a bus with a session of its own
        never hears)."""
        data = sample.payload.to_bytes()
        if hash(data) not in self._sent:
            self._on_sample(sample, data)

    def _on_local_query(self, query: zenoh.Query) -> None:
        if query.payload is not None and hash(query.payload.to_bytes()) in self._sent:
            return query.drop()
        self._events.put(_asked(query, self.now_ns()))

    def _on_sample(self, sample: zenoh.Sample, data: bytes | None = None) -> None:
        key, data = str(sample.key_expr), sample.payload.to_bytes() if data is None else data
        # on a stream key, what an advanced publisher sent is the advanced subscriber's to deliver;
        # what none did (a plain put: a forgery under a member's key, say) is this one's, so that the
        # receive path judges it and it goes on record (refused, under --secure), whatever the
        # advanced subscriber makes of it
        if self._streams is not None and key.startswith(self._streamed) and sample.source_info is not None:
            with self._lock:
                self._live.add(hash(data))
            return
        self._events.put(Arrival(key, data, _attachment(sample), self.now_ns()))

    def _on_stream(self, sample: zenoh.Sample) -> None:
        if sample.source_info is None:  # no advanced publisher's: the plain subscriber handed it over
            return
        self._events.put(Arrival(str(sample.key_expr), sample.payload.to_bytes(), _attachment(sample), self.now_ns(),
                                streamed=True))

    def seen_live(self, data: bytes) -> bool:
        """Whether streamed bytes arrived live, not through the advanced subscriber's recovery."""
        with self._lock:
            return hash(data) in self._live

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            sender, step = keys.alive_of(key)
        except ValueError:
            return
        with self._lock:
            tokens = self._alive.setdefault(sender, {})
            before = max(tokens.values(), default=-1)  # -1: no token
            if sample.kind == zenoh.SampleKind.PUT:
                tokens[key] = step
            else:
                tokens.pop(key, None)
            after = max(tokens.values(), default=-1)
            if not tokens:
                del self._alive[sender]
            changed = [s for s in self._present if (before >= s) != (after >= s)]
            for since in changed:
                del self._present[since]
        # the agent waits only on answers it has asked for, so only a change to one of those wakes it:
        # not the other agents' every step (n^2 tokens come and go per step)
        if changed:
            self._events.put(MEMBERSHIP)

    def _on_done(self, sample: zenoh.Sample) -> None:
        try:
            sender = keys.sender_of(str(sample.key_expr))
        except ValueError:
            return
        with self._lock:
            (self._done.add if sample.kind == zenoh.SampleKind.PUT else self._done.discard)(sender)
        self._events.put(MEMBERSHIP)

    def at_step(self, step: int) -> None:
        """Say this agent has reached step: its token of the step first, then its last one withdrawn."""
        self.step = step
        with self._unless_shut():  # shut: the next session declares it
            token = self.session.liveliness().declare_token(keys.alive(self.run, self.agent, step, self._session))
            self._step_token, old = token, self._step_token
            old.undeclare()

    def shut(self) -> None:
        """Close the session from another thread (the agent's watchdog, as the process wakes from a
        freeze); what the agent does on this bus meanwhile is lost, until it opens a new one."""
        assert self.owned, "a shared session is its process's to close"
        self.shut_down = True
        close_session(self.session)

    @contextlib.contextmanager
    def _unless_shut(self) -> Iterator[None]:
        """What the agent does on this bus is lost once it is shut, as on a dead link: the watchdog may
        shut it between the agent's look at shut_down and its call, so the call's error is what tells."""
        try:
            yield
        except zenoh.ZError:
            if not self.shut_down:
                raise

    def present(self, since: int = 0) -> frozenset[int]:
        """The members whose latest token is of step `since` or later, this agent included.

        Tokens per step, not one per agent: when routers die together, a token they carried can
        outlive its owner at the others (seen with Zenoh 1.10 when two of nine were killed at once);
        a dead agent's last token stays behind the swarm's steps, so it stops counting a step later.
        A round asks at every event, so the answer is kept until a member's latest step crosses since."""
        with self._lock:
            members = self._present.get(since)
            if members is None:
                members = self._present[since] = frozenset(
                    {u for u, tokens in self._alive.items() if max(tokens.values()) >= since} | {self.agent})
            return members

    def swarm_step(self) -> int:
        """The step more than half of the other members have reached, by their tokens (see bus.majority_step)."""
        with self._lock:
            return majority_step(max(t.values()) for u, t in self._alive.items() if u != self.agent)

    @property
    def alive(self) -> frozenset[int]:
        """Every member with a token, whatever its step."""
        return self.present()

    @property
    def done(self) -> frozenset[int]:
        with self._lock:
            return frozenset(self._done)

    def publish(self, key: str, data: bytes, attachment: bytes | None = None) -> None:
        """Publish on key: this agent's stream, under the zenoh strategy, goes through its advanced
        publisher."""
        if not self.owned:
            self._sent.add(hash(data))
        with self._unless_shut():
            if self._stream is not None and key == keys.stream(self.run, self.agent):
                self._stream.put(data, attachment=attachment)
            else:
                # a put waits for room rather than drop: on a hub, a router's queue to a client the host
                # left unscheduled fills, and a dropped message would be a loss the model did not make
                # (seen at n = 90, 2 cores: thousands a run)
                self.session.put(key, data, attachment=attachment, congestion_control=zenoh.CongestionControl.BLOCK)

    def ask(self, key: str, payload: bytes, timeout_s: float, tag: object, attachment: bytes | None = None) -> None:
        """A pull of every queryable on key but this agent's own; each reply becomes a Replied event."""
        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is not None:
                self._events.put(Replied(tag, str(sample.key_expr), sample.payload.to_bytes(), _attachment(sample),
                                        self.now_ns()))
        if not self.owned:
            self._sent.add(hash(payload))
        with self._unless_shut():
            self.session.get(key, on_reply, target=zenoh.QueryTarget.ALL, consolidation=zenoh.ConsolidationMode.NONE,
                             timeout=max(0.01, timeout_s), payload=payload, attachment=attachment,
                             allowed_destination=zenoh.Locality.REMOTE if self.owned else zenoh.Locality.ANY)

    def declare_done(self) -> None:
        with self._lock:
            self._done.add(self.agent)
        with self._unless_shut():  # shut: the next session declares it
            self._tokens.append(self.session.liveliness().declare_token(keys.done(self.run, self.agent)))

    def close(self, timeout: float = 3.0) -> bool:
        """Close the session, or (shared) withdraw what this bus declared on it, as a closing session would."""
        if self.owned:
            return close_session(self.session, timeout)
        with self._unless_shut():
            for declared in [*self._declared, self._step_token, *self._tokens]:
                declared.undeclare()
            if self._teller is not None:
                self._teller.close()
        return True


def close_session(session: zenoh.Session, timeout: float = 3.0) -> bool:
    """Close a session in the background and wait at most timeout: close() can stall under load."""
    def close() -> None:
        try:
            session.close()
        except Exception:  # a session torn down under load may already be closing
            pass
    worker = threading.Thread(target=close, daemon=True)
    worker.start()
    worker.join(timeout)
    return not worker.is_alive()
