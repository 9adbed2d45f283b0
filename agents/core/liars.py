"""What a Byzantine MAV shares and votes: pure functions of the seed, the step and the world.

Liars are the nemesis's, not decision code, so they may read the truth, as the worst case does:
fake-circle liars put their points on S', a circle of the true radius whose centre lies on the true
circle, so S' crosses S as in the paper's Figure 3 and honest MAVs near the crossings are deceived.
S' depends on (seed, step) alone, so every fake-circle liar of a run lies on the same circle: they
collude without a word. Each lie is drawn from `draws` (stream LIES), the same in a process agent
and in the engine.

  fake-circle  its points on S', its vote for S''s waypoint
  random       noise points in its search area, a vote for a noise waypoint
  wrong-vote   its honest points, a vote for S''s waypoint
  stuff        STUFF points on S' and STUFF votes for its waypoint in every round
  replay       honest, and re-sends every message of the step before (the shell does that)
  mimic        honest, and sends fake-circle points and a vote under the next MAV's id

Each is a Strategy the agent and the engine call at the same points of a step, honest MAVs
included (Strategy itself is the truth), so no caller asks which strategy it holds.
"""

from __future__ import annotations

import math

from geomav import draws
from geomav.core.algorithms import Algorithm, OwnDecision, Share
from geomav.core.flight import SEARCH_RADIUS_M
from geomav.core.recognition import Reply
from geomav.worldgen import Circle, Vec, World
from geomav.worldgen.portable import unit

STUFF = 100  # points, and votes, a stuffing liar sends in one round
FORGED = 1 << 20  # the incarnation a mimic's forgeries claim: numbered apart from the victim's own messages


def most_per_step(m: int) -> int:
    """More messages than any MAV, liar or not, numbers in one step: a receiver takes a larger seq
    for garbage (and so never walks a link's loss chain that far)."""
    return 2 * max(STUFF, m + 1)


_CENTRE, _POINT, _NOISE_R, _NOISE_A, _VOTE = range(5)


def _u(seed: int, *counters: int) -> float:
    return draws.uniform(seed, draws.LIES, *counters)


def fake_circle(world: World, seed: int, step: int) -> Circle:
    """S' for step: the true radius, its centre on the true circle at a seeded angle."""
    s = world.steps[step - 1].circle
    return Circle(s.along(unit(2 * math.pi * _u(seed, step, _CENTRE))), s.radius)


def _on_fake(world: World, seed: int, step: int, liar: int, count: int) -> list[Reply]:
    fake = fake_circle(world, seed, step)
    return [Reply(-1, fake.along(unit(2 * math.pi * _u(seed, step, _POINT, liar, i)))) for i in range(count)]


def _noise(seed: int, step: int, liar: int, i: int, around: Vec) -> Vec:
    r = SEARCH_RADIUS_M * math.sqrt(_u(seed, step, _NOISE_R, liar, i))
    c, s = unit(2 * math.pi * _u(seed, step, _NOISE_A, liar, i))
    return around[0] + r * c, around[1] + r * s


class Strategy:
    """What a MAV shares, votes and sends at each step: the truth. A liar's strategy lies instead,
    about what its name says; bound to the MAV (me) and its run's world and seed, whose draws
    every lie is made of."""

    name = "honest"
    votes_per_round = 1  # votes it sends in a vote round
    replays = False  # whether it re-sends, as they were, the messages of the step before (the shell does)

    def __init__(self, world: World, seed: int, me: int) -> None:
        self.world, self.seed, self.me = world, seed, me

    def share(self, step: int, honest: Share, per_mav: int, place: Vec) -> Share:
        """What it shares at step, its honest share being honest."""
        return honest

    def says_votes(self, alg: Algorithm, honest: bool) -> bool:
        """Whether its share says it votes (honest: whether the algorithm makes it a voter)."""
        return honest

    def vote(self, step: int, honest: OwnDecision | None, place: Vec) -> OwnDecision | None:
        """What it votes for at step, its honest decision being honest."""
        return honest

    def forgery(self, step: int, per_mav: int) -> tuple[Share, OwnDecision] | None:
        """What it sends under another MAV's id at step, besides its own (None: nothing)."""
        return None


class _Liar(Strategy):
    def says_votes(self, alg: Algorithm, honest: bool) -> bool:
        return alg.vote != "none"  # always, where there is a vote round


class FakeCircle(_Liar):
    name = "fake-circle"

    def share(self, step: int, honest: Share, per_mav: int, place: Vec) -> Share:
        return Share(_on_fake(self.world, self.seed, step, self.me, per_mav))

    def vote(self, step: int, honest: OwnDecision | None, place: Vec) -> OwnDecision | None:
        return _fake_vote(self.world, self.seed, step)


class Stuff(FakeCircle):
    name = "stuff"
    votes_per_round = STUFF

    def share(self, step: int, honest: Share, per_mav: int, place: Vec) -> Share:
        return Share(_on_fake(self.world, self.seed, step, self.me, STUFF))


class Random(_Liar):
    name = "random"

    def share(self, step: int, honest: Share, per_mav: int, place: Vec) -> Share:
        return Share([Reply(-1, _noise(self.seed, step, self.me, i, place)) for i in range(per_mav)])

    def vote(self, step: int, honest: OwnDecision | None, place: Vec) -> OwnDecision | None:
        waypoint = _noise(self.seed, step, self.me, _VOTE, place)
        return OwnDecision(Circle(place, math.dist(place, waypoint)), waypoint, (), False)


class WrongVote(_Liar):
    name = "wrong-vote"

    def vote(self, step: int, honest: OwnDecision | None, place: Vec) -> OwnDecision | None:
        return _fake_vote(self.world, self.seed, step)


class Replay(_Liar):
    name = "replay"
    replays = True


class Mimic(_Liar):
    name = "mimic"

    def forgery(self, step: int, per_mav: int) -> tuple[Share, OwnDecision] | None:
        """Fake-circle points and vote, to be sent under victim(me)'s id."""
        return Share(_on_fake(self.world, self.seed, step, self.me, per_mav)), _fake_vote(self.world, self.seed, step)


LIARS: dict[str, type[Strategy]] = {s.name: s for s in (FakeCircle, Random, WrongVote, Stuff, Replay, Mimic)}


def strategy(name: str | None, world: World, seed: int, me: int) -> Strategy:
    """MAV me's strategy: the liar's of that name, or (None) the truth."""
    return (Strategy if name is None else LIARS[name])(world, seed, me)


def _fake_vote(world: World, seed: int, step: int) -> OwnDecision:
    fake = fake_circle(world, seed, step)
    return OwnDecision(fake, fake.along(world.steps[step - 1].v), (), False)


def victim(liar: int, n: int) -> int:
    """Whose id a mimic claims."""
    return (liar + 1) % n

