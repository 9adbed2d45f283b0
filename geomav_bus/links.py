"""The link model: what happens to each message on each receiving link (sender -> receiver).

Kernel netem is not available here, so faults are injected in the bus layer: at the receiver (the
application layer), or on the links below Zenoh (see relay and netns), by the same model. Every
decision is a pure function of (run seed, sender, receiver, message id) and of the step, the time
and the two positions the rule names, drawn from counter-based uniforms (`geomav.draws`) of those
identifiers, never from a shared random stream: the same seed drops the same messages whatever
the scheduling, and an offline tool can recompute every fate.
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
from collections.abc import Callable, Sequence
from typing import Any, Literal

import msgspec

from geomav import draws
from geomav.bus.nemesis import Action
from geomav.errors import InputError

Distribution = Literal["constant", "uniform", "normal", "pareto"]
PARETO_SHAPE = 2.5  # finite variance, heavy right tail
_PARETO_MEAN = PARETO_SHAPE / (PARETO_SHAPE - 1)
_PARETO_STD = math.sqrt(PARETO_SHAPE / ((PARETO_SHAPE - 1) ** 2 * (PARETO_SHAPE - 2)))


class FaultError(InputError):
    """A fault specification that cannot be used; its message is one line."""


class Link(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """netem-like settings of one link. Fields left None inherit from the layer below.

    loss: mean loss rate; burst: mean loss-burst length in messages (> 1 makes the loss bursty,
    Gilbert-Elliott); latency_ms, jitter_ms and distribution: the delay; duplicate: probability of
    a second copy; reorder: probability that a message is held back reorder_ms more, so that later
    ones overtake it.
    """

    loss: float | None = None
    burst: float | None = None
    latency_ms: float | None = None
    jitter_ms: float | None = None
    distribution: Distribution | None = None
    duplicate: float | None = None
    reorder: float | None = None
    reorder_ms: float | None = None

    def over(self, base: "Link") -> "Link":
        """self's settings on top of base's."""
        return Link(**self._on(base))

    def resolved(self, base: "Resolved") -> "Resolved":
        """self's settings on top of a link's whole settings: none left to inherit."""
        return Resolved(**self._on(base))

    def _on(self, base: "Link | Resolved") -> dict[str, Any]:
        return {f: getattr(base, f) if getattr(self, f) is None else getattr(self, f) for f in self.__struct_fields__}


class Resolved(msgspec.Struct, frozen=True):
    """A link's settings with every layer applied (see Link): what the link model meets messages with."""

    loss: float
    burst: float
    latency_ms: float
    jitter_ms: float
    distribution: Distribution
    duplicate: float
    reorder: float
    reorder_ms: float


NO_FAULTS = Resolved(loss=0.0, burst=1.0, latency_ms=0.0, jitter_ms=0.0, distribution="constant", duplicate=0.0,
                    reorder=0.0, reorder_ms=50.0)


class Override(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Link settings for messages from sender and/or to receiver (None: any) during steps
    from_step..to_step. Agent 3 deaf from step 2: receiver = 3, from_step = 2, loss = 1."""

    link: Link
    sender: int | None = None
    receiver: int | None = None
    from_step: int = 1
    to_step: int | None = None


class Partition(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Groups that cannot hear each other (agents in no group form one more group), during steps
    from_step..to_step and/or the window start_s..end_s (seconds since the mission started)."""

    groups: list[list[int]]
    from_step: int = 1
    to_step: int | None = None
    start_s: float | None = None
    end_s: float | None = None


class Range(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Distance-based loss: none up to reliable_m, rising as ((d - reliable_m) / (range_m - reliable_m))
    ** exponent, certain beyond range_m (the radio's range cut-off)."""

    range_m: float
    reliable_m: float = 0.0
    exponent: float = 2.0


class Faults(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The faults of a run: the link model (defaults for every link, then overrides, partitions,
    range) and the nemesis, the faults of the agents themselves (see geomav.bus.nemesis)."""

    link: Link = Link()
    overrides: list[Override] = []
    partitions: list[Partition] = []
    range: Range | None = None
    nemesis: list[Action] = []

    @property
    def perfect(self) -> bool:
        """Whether every message arrives at once, exactly once: the paper's perfect network (the
        nemesis aside)."""
        link = self.link.resolved(NO_FAULTS)
        lossless = link.loss == link.duplicate == link.reorder == link.latency_ms == link.jitter_ms == 0
        return lossless and not self.overrides and not self.partitions and self.range is None

    def check(self, n: int | None = None) -> "Faults":
        """Raise FaultError (one line) on any value that makes no sense; n checks agent ids."""
        for where, link in [("link", self.link)] + [(f"override {i}", o.link) for i, o in enumerate(self.overrides)]:
            for name in ("loss", "duplicate", "reorder"):
                value = getattr(link, name)
                if value is not None and not 0.0 <= value <= 1.0:
                    raise FaultError(f"{where}: {name} must lie in [0, 1], got {value}")
            for name in ("latency_ms", "jitter_ms", "reorder_ms"):
                value = getattr(link, name)
                if value is not None and (value < 0 or not math.isfinite(value)):
                    raise FaultError(f"{where}: {name} must be >= 0, got {value}")
            if link.burst is not None and link.burst < 1:
                raise FaultError(f"{where}: burst (mean burst length, messages) must be >= 1, got {link.burst}")
        ids = [("override", x) for o in self.overrides for x in (o.sender, o.receiver) if x is not None]
        ids += [("partition", x) for p in self.partitions for g in p.groups for x in g]
        for kind, x in ids:
            if x < 0 or (n is not None and x >= n):
                raise FaultError(f"{kind} names agent {x}, but the swarm has agents 0..{(n or 1) - 1}")
        for p in self.partitions:
            flat = [x for g in p.groups for x in g]
            if len(flat) != len(set(flat)):
                raise FaultError("a partition lists an agent in two groups")
        if self.range is not None and not 0 <= self.range.reliable_m < self.range.range_m:
            raise FaultError("range: need 0 <= reliable_m < range_m")
        for action in self.nemesis:
            action.check(n)
        return self


PERFECT = Faults()  # the paper's assumption: no loss, no delay


def decode_faults(data: bytes, name: str) -> Faults:
    """A fault file's bytes, TOML (or JSON, by name's .json suffix), decoded; FaultError (one line,
    naming it) if they are not faults. Faults.check judges its values."""
    try:
        raw = msgspec.json.decode(data) if name.endswith(".json") else msgspec.toml.decode(data)
        if isinstance(raw, dict):
            raw.pop("channel", None)  # the shared channel's settings (geomav.cli.medium reads them)
        return msgspec.convert(raw, Faults)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise FaultError(f"{name}: {exc}") from None


def check_transport(faults: Faults) -> Faults:
    """Faults a relay can apply below Zenoh: per-link settings, overrides by sender and receiver,
    partitions in time. Steps and distances are the application's: a datagram knows neither
    (FaultError)."""
    for o in faults.overrides:
        if o.from_step != 1 or o.to_step is not None:
            raise FaultError("an override with steps needs --loss-layer app: a datagram knows no step")
    for p in faults.partitions:
        if p.from_step != 1 or p.to_step is not None or (p.start_s is None and p.end_s is None):
            raise FaultError("at the transport layer a partition needs start_s/end_s and no steps")
    if faults.range is not None:
        raise FaultError("distance-based loss needs --loss-layer app: a datagram knows no position")
    return faults


def parse_duration_ms(text: str) -> float:
    """'30ms', '0.2s', '150us' or a bare number of milliseconds."""
    t = text.strip().lower()
    for suffix, scale in (("ms", 1.0), ("us", 1e-3), ("s", 1e3)):
        if t.endswith(suffix):
            t, factor = t[: -len(suffix)], scale
            break
    else:
        factor = 1.0
    try:
        value = float(t) * factor
    except ValueError:
        raise FaultError(f"not a duration: {text!r} (e.g. 30ms, 0.2s)") from None
    if value < 0 or not math.isfinite(value):
        raise FaultError(f"a duration must be >= 0, got {text!r}")
    return value


class Passage(msgspec.Struct, frozen=True):
    """What a link does to one transmission: dropped (why), or (None) delivered after delays_ms[0],
    with one more copy per further entry. The Received record's fate follows from it and the inbox."""

    dropped: str | None
    delays_ms: tuple[float, ...] = ()


OWN = Passage(None, (0.0,))  # at once: a sender's own (it holds it as it sends it), and all on the perfect network

# purposes of the uniforms drawn for one (message, receiver)
_LOSS, _DELAY, _DELAY2, _DUP, _DUP_DELAY, _REORDER, _RANGE = range(7)


def _delay(link: Resolved, u: Callable[[int], float], first: int, second: int) -> float:
    """A delay from the uniforms of purposes first (and second), drawn only if the law needs them."""
    mean, jitter = link.latency_ms, link.jitter_ms
    if link.distribution == "constant" or jitter == 0:
        d = mean
    elif link.distribution == "uniform":
        d = mean + jitter * (2 * u(first) - 1)
    elif link.distribution == "normal":  # Box-Muller
        d = mean + jitter * math.sqrt(-2 * math.log(1 - u(first))) * math.cos(2 * math.pi * u(second))
    else:  # Pareto-tailed with this mean and standard deviation
        x = (1 - u(first)) ** (-1 / PARETO_SHAPE)
        d = mean + jitter * (x - _PARETO_MEAN) / _PARETO_STD
    return max(0.0, d)


# Words that key the draws of a recovery's transmissions apart from a message's first send, whose
# draws are those of (seq) alone: copy c > 0 of a message (seq, COPY, c), a pull's reply (REPLY,
# origin, seq, attempt), a pull's query (QUERY, origin, step, kind, attempt). No seq reaches them.
COPY, REPLY, QUERY, INCARNATION = 1 << 48, 1 << 49, 1 << 50, 1 << 51


class LinkModel:
    """Fates for one run. Keeps the Gilbert-Elliott state of each link, advanced along the link's
    transmissions (copy c of message seq is transmission (seq - 1) * copies + c + 1), so bursty
    loss too is a function of (seed, sender, receiver, message id, copy). The copies of a message
    follow each other on the chain, as if sent back to back (the agents space them within the
    round): bursts take them together more often than they would in time."""

    def __init__(self, faults: Faults, seed: int, copies: int = 1, stream: int = draws.LINKS) -> None:
        self.faults, self.seed, self.copies, self.stream = faults, seed, copies, stream
        self._base = faults.link.resolved(NO_FAULTS)
        self._perfect = faults.perfect
        self._chains: dict[tuple[int, int, int], list[bool]] = {}
        self._keys: dict[tuple[int, int], int] = {}

    def uniforms(self, sender: int, receiver: int, *ident: int) -> Callable[[int], float]:
        """The uniforms of one transmission on a link by purpose: draws.uniform(seed, stream, sender,
        receiver, *ident, purpose), the link's prefix hashed once."""
        key = self._keys.get((sender, receiver))
        if key is None:
            key = self._keys[(sender, receiver)] = draws.hash64(self.seed, self.stream, sender, receiver)
        message: list[int] = []  # hashed at the first draw: a fault-free link draws nothing

        def u(purpose: int) -> float:
            if not message:
                message.append(draws.extend(key, *ident))
            return draws.to_unit(draws.extend(message[0], purpose))
        return u

    def link(self, sender: int, receiver: int, step: int) -> Resolved:
        link = self._base
        for o in self.faults.overrides:
            if (o.sender in (None, sender) and o.receiver in (None, receiver)
                    and o.from_step <= step and (o.to_step is None or step <= o.to_step)):
                link = o.link.resolved(link)
        return link

    def partitioned(self, sender: int, receiver: int, step: int, elapsed_s: float | None) -> bool:
        for p in self.faults.partitions:
            in_steps = p.from_step <= step and (p.to_step is None or step <= p.to_step)
            timed = p.start_s is not None or p.end_s is not None
            in_window = (elapsed_s is not None and (p.start_s or 0.0) <= elapsed_s
                         and (p.end_s is None or elapsed_s < p.end_s))
            if in_steps and (not timed or in_window):
                group = {x: g for g, members in enumerate(p.groups) for x in members}
                if group.get(sender, -1) != group.get(receiver, -1):
                    return True
        return False

    def _bad(self, sender: int, receiver: int, transmission: int, loss: float, burst: float, incarnation: int) -> bool:
        """Gilbert-Elliott: in the bad state every message is lost; P(G->B) = p, P(B->G) = 1/burst,
        with p chosen so that the stationary loss rate is `loss`. A restarted sender's incarnation
        starts a chain of its own."""
        r = 1.0 / burst
        p = min(1.0, loss * r / (1 - loss)) if loss < 1 else 1.0
        states = self._chains.setdefault((sender, receiver, incarnation), [])
        while len(states) < transmission:
            seq, copy = divmod(len(states), self.copies)
            u = self.uniforms(sender, receiver, *transmission_id(seq + 1, copy, incarnation))(_LOSS)
            states.append(u < loss if not states else (u >= r if states[-1] else u < p))  # starts stationary
        return states[transmission - 1]

    def fate(self, sender: int, receiver: int, seq: int, step: int, elapsed_s: float | None = None,
             distance_m: float | None = None, copy: int = 0, incarnation: int = 0) -> Passage:
        """What becomes of transmission copy of message seq (0: its first send) of the sender's incarnation."""
        return self._fate(sender, receiver, step, elapsed_s, distance_m, transmission_id(seq, copy, incarnation),
                          functools.partial(self._chained, sender, receiver, seq, copy, incarnation))

    horizon_s = 0.0  # each transmission is decided alone, as it comes (see geomav.bus.medium)

    def fates(self, sent: Sequence[Any], to: Sequence[Any]) -> list[list[Passage]]:
        """The medium's answer (geomav.bus.medium.Medium): each transmission on each link on its own
        (on the perfect network, every one at once)."""
        if self._perfect:
            return [[OWN] * len(to) for _ in sent]
        out = []
        for t in sent:
            row = []
            for listener in to:
                receiver = listener.agent
                if receiver == t.sender:
                    row.append(OWN)
                    continue
                distance = None if t.pos is None or listener.pos is None else math.dist(t.pos, listener.pos)
                bursty = None
                if t.chain is not None:
                    seq, copy, incarnation = t.chain
                    bursty = functools.partial(self._chained, t.sender, receiver, seq, copy, incarnation)
                row.append(self._fate(t.sender, receiver, t.step, t.at, distance, t.ident, bursty))
            out.append(row)
        return out

    def _chained(self, sender: int, receiver: int, seq: int, copy: int, incarnation: int, link: Resolved) -> bool:
        """Whether a message's transmission falls in a burst of its link's chain."""
        return self._bad(sender, receiver, (seq - 1) * self.copies + copy + 1, link.loss, link.burst, incarnation)

    def exchange(self, sender: int, receiver: int, ident: tuple[int, ...], step: int, elapsed_s: float | None = None,
                 distance_m: float | None = None) -> Passage:
        """What becomes of a pull's query or reply (ident: see COPY, REPLY, QUERY). It meets the
        link's mean loss on its own draw even where the loss is bursty: queries and replies go out
        later than the messages whose bursts the chains follow."""
        return self._fate(sender, receiver, step, elapsed_s, distance_m, ident, None)

    def _fate(self, sender: int, receiver: int, step: int, elapsed_s: float | None, distance_m: float | None,
              ident: tuple[int, ...], bursty: Callable[[Resolved], bool] | None) -> Passage:
        if self.partitioned(sender, receiver, step, elapsed_s):
            return Passage("partition")
        link = self.link(sender, receiver, step)
        u = self.uniforms(sender, receiver, *ident)
        rng = self.faults.range
        if rng is not None and distance_m is not None and distance_m > rng.reliable_m:
            p_range = min(1.0, ((distance_m - rng.reliable_m) / (rng.range_m - rng.reliable_m)) ** rng.exponent)
            if u(_RANGE) < p_range:
                return Passage("distance")
        if link.loss > 0:
            if link.burst > 1 and bursty is not None:
                if bursty(link):
                    return Passage("burst")
            elif u(_LOSS) < link.loss:
                return Passage("loss")
        delay = _delay(link, u, _DELAY, _DELAY2)
        if link.reorder > 0 and u(_REORDER) < link.reorder:
            delay += link.reorder_ms
        delays = [delay]
        if link.duplicate > 0 and u(_DUP) < link.duplicate:
            delays.append(delay + _delay(link, u, _DUP_DELAY, _DELAY))
        return Passage(None, tuple(delays))


def transmission_id(seq: int, copy: int = 0, incarnation: int = 0) -> tuple[int, ...]:
    """The draw identifiers of copy `copy` of message seq: (seq) for the first send of a sender's
    first incarnation."""
    return (seq,) + ((COPY, copy) if copy else ()) + ((INCARNATION, incarnation) if incarnation else ())


def reply_id(origin: int, seq: int, attempt: int, incarnation: int = 0) -> tuple[int, ...]:
    """A reply carrying origin's message seq: a holder's replies for two origins draw apart, and for
    two incarnations of one (a first incarnation's as before records version 11)."""
    return (REPLY, origin, seq, attempt) + ((incarnation,) if incarnation else ())


def query_id(origin: int, step: int, kind: int, attempt: int) -> tuple[int, ...]:
    return (QUERY, origin, step, kind, attempt)


class Blake2bLinkModel(LinkModel):
    """The link model with the draws of records versions 1 and 2 (a blake2b hash of the
    identifiers), so that a what-if of those recordings drops what their runs dropped."""

    def uniforms(self, sender: int, receiver: int, *ident: int) -> Callable[[int], float]:
        def u(purpose: int) -> float:
            key = struct.pack(f"<{len(ident) + 4}q", self.seed, sender, receiver, *ident, purpose)
            return (int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little") >> 11) * (1.0 / (1 << 53))
        return u
