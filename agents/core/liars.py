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
"""

from __future__ import annotations

import math

from geomav import draws
from geomav.core.algorithms import Algorithm, Decision, Share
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


def lying_share(strategy: str, world: World, seed: int, step: int, liar: int, honest: Share, alg: Algorithm,
                per_mav: int, place: Vec) -> tuple[Share, bool]:
    """What a liar shares at step instead of its honest share, and whether it says it votes: always,
    where there is a vote round."""
    if strategy == "fake-circle":
        lie = Share(_on_fake(world, seed, step, liar, per_mav))
    elif strategy == "stuff":
        lie = Share(_on_fake(world, seed, step, liar, STUFF))
    elif strategy == "random":
        lie = Share([Reply(-1, _noise(seed, step, liar, i, place)) for i in range(per_mav)])
    else:
        lie = honest
    return lie, alg.vote != "none"


def lying_vote(strategy: str, world: World, seed: int, step: int, liar: int, honest: Decision | None,
               place: Vec) -> Decision | None:
    """What a liar votes at step instead of its honest decision."""
    if strategy in ("fake-circle", "wrong-vote", "stuff"):
        fake = fake_circle(world, seed, step)
        return Decision(fake, fake.along(world.steps[step - 1].v), (), False)
    if strategy == "random":
        waypoint = _noise(seed, step, liar, _VOTE, place)
        return Decision(Circle(place, math.dist(place, waypoint)), waypoint, (), False)
    return honest


def votes_per_round(strategy: str | None) -> int:
    return STUFF if strategy == "stuff" else 1


def victim(liar: int, n: int) -> int:
    """Whose id a mimic claims."""
    return (liar + 1) % n


def forged(world: World, seed: int, step: int, liar: int, per_mav: int) -> tuple[Share, Decision]:
    """A mimic's forgery at step: fake-circle points and vote, to be sent under victim(liar)'s id."""
    vote = lying_vote("fake-circle", world, seed, step, liar, None, (0.0, 0.0))
    assert vote is not None
    return Share(_on_fake(world, seed, step, liar, per_mav)), vote
