"""A real Mav (agent 0) on geomav.testing's in-memory bus, in logical time, with the rest of the
swarm played by the test: what the others share and vote, when, and who is present."""

from __future__ import annotations

from pathlib import Path

import msgspec

from geomav.bus import keys
from geomav.bus.io.recording import Recorder, read
from geomav.bus.io.recording import decode as decode_record
from geomav.bus.io.security import Signer, Verifier, new_keys
from geomav.bus.messages import (
    Envelope,
    Hello,
    Message,
    RefPoint,
    Vote,
    encode,
    encode_envelope,
    kind_of,
)
from geomav.core.algorithms import Algorithm, algorithm, queried, share, voter
from geomav.core.flight import search_area, start_of
from geomav.core.protocol import estimate_of, own_decision, share_fields
from geomav.core.recognition import sense
from geomav.mission import RunParams
from geomav.runtime.mav import Mav
from geomav.testing import ManualClock, MemoryBus, Network
from geomav.testing.clock import EPOCH_NS
from geomav.worldgen import World, default_indicators, generate
from geomav.worldgen.frame import to_geo

N = 5
RUN = "unit"


def small_world() -> World:
    return generate(seed=7, n=N, k=3, indicators=default_indicators(3))


class Swarm:
    """One real Mav (agent 0) on a Network, and the others' messages as the test scripts them."""

    def __init__(self, world: World, tmp_path: Path, alg: Algorithm | None = None, **params: object) -> None:
        self.world, self.path = world, tmp_path / "mav0.mcap"
        self.params = RunParams(RUN, 7, alg or algorithm(2), deadline=1.0, **params).check(world)
        self.clock = ManualClock()
        self.net = Network(self.clock, RUN)
        self.recorder = Recorder(self.path)
        pairs = new_keys(N) if self.params.secure else []  # --secure: every MAV's keys, the others' to sign with
        self.signers = [Signer(private) for private, _ in pairs]
        self.verifier = Verifier([public for _, public in pairs]) if pairs else None
        self.mav = self.make(0)
        self.seqs = [0] * N

    def make(self, incarnation: int, telling: bool = False) -> Mav:
        return Mav(self.world, self.params, 0, self.net.bus(0, telling), self.recorder, clock=self.clock,
                   incarnation=incarnation, signer=self.signers[0] if self.signers else None, verifier=self.verifier)

    @property
    def bus(self) -> MemoryBus:
        return self.net.buses[0]

    def start(self) -> None:
        """The others are there and greet; the mission starts."""
        self.net.join(*range(1, N))
        for u in range(1, N):
            self.greet(u)
        self.mav.start()

    def hello(self, u: int, missing: list[int] | None = None, at: float | None = None) -> Hello:
        """Member u's greeting, its first at `at` (monotonic; None: now): missing none, it says it had
        heard every member by then."""
        first = self.clock.time_ns() if at is None else EPOCH_NS + round(at * 1e9)
        return Hello(run=RUN, sender=u, first_ns=first, missing=missing or [], heard_ns=None if missing else first)

    def greet(self, u: int, missing: list[int] | None = None, at: float | None = None) -> None:
        """Member u greets (at: then, its first greeting), missing those it names."""
        self.net.put(keys.hello(RUN, u), encode(self.hello(u, missing, at)), at=at, sender=u)

    def mission_at(self, seconds: float) -> float:
        """The monotonic time `seconds` into the mission."""
        return self.mav.time.at(seconds)

    def shares(self, step: int) -> dict[int, list[Message]]:
        """Every MAV's share of step, on course, numbered on from its last message."""
        clues, alg = self.world.clues(), self.params.algorithm
        start = self.world.waypoints[step - 1]
        area = search_area(start_of(start, None if step == 1 else start), clues, step)
        out = {}
        for u, (surveyed, replies) in enumerate(sense(self.world, self.params.seed, step, range(N), [area] * N,
                                                      queried(alg, self.world.m))):
            shared = share(alg, u, replies, clues.sigma)
            out[u] = []
            for make, body in share_fields(shared, clues.origin, voter(alg, u, bool(shared.points))):
                self.seqs[u] += 1
                out[u].append(make(run=RUN, step=step, sender=u, seq=self.seqs[u],
                                   pos=to_geo(clues.origin, surveyed.place), **body))
        return out

    def vote(self, u: int, step: int, points: list[RefPoint]) -> Vote:
        clues = self.world.clues()
        decision = own_decision(points, step, clues, self.params.algorithm, len(points))[0]
        self.seqs[u] += 1
        return Vote(run=RUN, step=step, sender=u, seq=self.seqs[u], pos=points[0].pos,
                    estimate=estimate_of(decision, clues.origin))

    def put(self, msg: Message, at: float | None = None, key: str | None = None, sent: float | None = None) -> None:
        """Publish msg at `at` (monotonic; None: now), stamped as sent at `sent` on the model's clock
        (mission seconds; None: unstamped, as before geomav 0.9)."""
        attachment = None if sent is None else encode_envelope(Envelope(at=sent))
        self.net.put(key or keys.message(RUN, kind_of(msg), msg.step, msg.sender), encode(msg), attachment, at=at,
                     sender=msg.sender)

    def play_step(self, step: int, senders: range | list[int] = range(1, N), votes: bool = True,
                  vote_for: list[RefPoint] | None = None) -> dict[int, list[Message]]:
        """The others share (and vote) at step, a tenth of a deadline into each round."""
        schedule = self.params.schedule(self.world)
        shares = self.shares(step)
        for u in senders:
            for msg in shares[u]:
                went = schedule.share_start(step) + 0.1
                self.put(msg, at=self.mission_at(went), sent=went)
        if votes:
            points = vote_for or [p for u in range(N) for p in shares[u] if isinstance(p, RefPoint)]
            for u in senders:
                went = schedule.vote_start(step) + 0.1
                self.put(self.vote(u, step, points), at=self.mission_at(went), sent=went)
        return shares

    def published(self) -> list[tuple[int, str, bytes, bytes | None]]:
        """What the MAVs published, greetings left out: (agent, key, data, attachment)."""
        return [p for p in self.net.published if not keys.is_hello(p[1])]

    def records(self) -> list[msgspec.Struct]:
        self.recorder.flush()
        return [decode_record(r) for r in read(self.path).records]

    def of(self, kind: type) -> list:
        return [r for r in self.records() if isinstance(r, kind)]
