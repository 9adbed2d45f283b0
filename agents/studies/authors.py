"""The paper's Figure 7 as its authors made it (`montecarlo --figure 7 --p-draw authors`).

Their simulation (the companion repository's code/java/Montecarlo.java and Sim.java) draws at every
waypoint step one p, uniformly from P_VALUES, and counts the step a success with probability one
minus the algorithm's error at that p, from their MATLAB tables (which `paper_error` reproduces);
1000 steps make a repetition, 100 repetitions a box of success rates per swarm size. That is the
model series, redrawn here on counter-based draws.

The emulation series flies the same steps on the engine: each step one mission of one step (the
swarm on course at p_0, as every one of the authors' steps is), every indicator at the very p the
model drew for that step, coherent decoys (the paper counts every wrong point as one answer). It
flies fewer repetitions of the same length, as many as a run affords, so that its boxes spread as
the model's do; its pooled success carries a Wilson interval. Algorithm 4 flies at the q where
about half the MAVs vote (theory.voting_q), the voters the model assumes.
"""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np

from geomav import draws
from geomav.analysis.stats import wilson
from geomav.analysis.theory import exact_error, paper_error, voting_q
from geomav.core.algorithms import algorithm, default_threshold
from geomav.errors import InputError
from geomav.output import Output
from geomav.sim.engine import fly
from geomav.studies.cells import Store, results
from geomav.studies.cluster import Cluster
from geomav.worldgen import default_indicators, generate

P_VALUES = tuple(j / 20 for j in range(11))  # the authors' p: 0, 0.05, ..., 0.5, each as likely
MS = {1: 1, 2: 5, 3: 7, 4: 10}  # the caption's m of each algorithm
LAYOUT = "coherent"
_P, _SUCCESS = 0, 1  # the purposes of a step's two draws


class AuthorsSetup(msgspec.Struct, frozen=True):
    """ns: swarm sizes; repetitions of the model and emulated ones of the engine, each of iterations
    steps; seed: of every draw."""

    ns: tuple[int, ...] = tuple(range(10, 100, 10))
    repetitions: int = 100
    iterations: int = 1000
    emulated: int = 2
    seed: int = 1
    deadline_ms: float = 1000.0

    def check(self) -> AuthorsSetup:
        if self.repetitions < 1 or self.iterations < 1 or self.emulated < 0:
            raise InputError("--repetitions and --iterations must be >= 1, --emulated >= 0")
        if self.emulated > self.repetitions:
            raise InputError(f"--emulated {self.emulated} flies more repetitions than the model's {self.repetitions}")
        if not self.ns or any(n < 3 or n > 360 for n in self.ns):
            raise InputError("every --n must lie in 3..360")
        return self


class Box(msgspec.Struct, frozen=True):
    """Success rates of repetitions as a box plot draws them: quartiles, and whiskers at the most
    extreme rates within 1.5 interquartile ranges (matplotlib's default)."""

    median: float
    q1: float
    q3: float
    low: float
    high: float

    @classmethod
    def of(cls, rates: np.ndarray) -> Box:
        q1, median, q3 = (float(x) for x in np.percentile(rates, [25, 50, 75]))
        reach = 1.5 * (q3 - q1)
        inside = rates[(rates >= q1 - reach) & (rates <= q3 + reach)]
        return cls(median, q1, q3, float(inside.min()), float(inside.max()))


class AuthorsPoint(msgspec.Struct, frozen=True):
    """One panel's swarm size. model: the paper's model over the setup's repetitions (model_rates,
    one per repetition); the emulation's repetitions (None: none flown), its steps and successes
    pooled with their 95 % interval, and its mean voters a step; q: the emulation's reply
    probability, t: algorithm 4's threshold; exact: the exact model of the implemented rules at the
    same draw of p (the mean over P_VALUES of 1 - its step error at the emulation's q)."""

    algorithm: int
    n: int
    m: int
    q: float
    t: int | None
    model: Box
    model_rates: list[float]
    emulation: Box | None
    emulation_rates: list[float]
    steps: int
    successes: int
    success: float | None
    low: float
    high: float
    voters: float | None
    exact: float


class AuthorsReport(Output, frozen=True, tag="figure7-authors"):
    """What `geomav montecarlo --figure 7 --p-draw authors --json` prints: the setup, every point."""

    setup: AuthorsSetup
    wall_s: float
    points: list[AuthorsPoint]
    cells: int = 0  # the emulated repetitions the study is made of
    reused: int = 0  # of them, those an earlier run had finished (see studies.cells)


def reply_q(number: int) -> float:
    """The emulation's q: 1 (every indicator replies, as Eq. 1-4 assume), and for algorithm 4 the q
    at which about half the MAVs vote."""
    return voting_q(MS[4], default_threshold(MS[4])) if number == 4 else 1.0


def step_draws(setup: AuthorsSetup, number: int, n: int, repetitions: int) -> tuple[np.ndarray, np.ndarray]:
    """Each step's p (an index into P_VALUES) and the uniform its model success is drawn from, of
    shape (repetitions, iterations): a function of the seed, the algorithm, n and the step alone."""
    u = draws.uniform(setup.seed, draws.STEPS, number, n, draws.words(range(repetitions))[:, None, None],
                      draws.words(range(setup.iterations))[None, :, None], draws.words([_P, _SUCCESS])[None, None, :])
    return np.minimum((u[..., _P] * len(P_VALUES)).astype(int), len(P_VALUES) - 1), u[..., _SUCCESS]


def model_rates(setup: AuthorsSetup, number: int, n: int) -> np.ndarray:
    """The authors' series: a step succeeds when its uniform is at least the error at its p."""
    errors = np.array([paper_error(number, n, MS[number], p) for p in P_VALUES])
    index, u = step_draws(setup, number, n, setup.repetitions)
    return (u >= errors[index]).mean(axis=1)


def emulated(setup: AuthorsSetup, number: int, n: int, repetition: int) -> tuple[int, int]:
    """(successes, voters) over one repetition's steps on the engine, each a one-step mission at
    its drawn p (its world and draws seeded by the step's identity)."""
    index = step_draws(setup, number, n, repetition + 1)[0][repetition]
    alg, m, q = algorithm(number), MS[number], reply_q(number)
    successes = voters = 0
    for step, j in enumerate(index):
        seed = draws.hash64(setup.seed, draws.STEPS, number, n, repetition, step) >> 1
        world = generate(seed, n, 2, default_indicators(m, P_VALUES[j], q), LAYOUT)
        flight = fly(world, alg, seed, deadline_ms=setup.deadline_ms)
        successes += flight.success
        voters += flight.steps[0].voters
    return successes, voters


def run(setup: AuthorsSetup, where: Cluster | None = None, on_task: Callable[[int], None] = lambda done: None,
        store: Store | None = None) -> list[AuthorsPoint]:
    """Every (algorithm, n) point; the emulated repetitions run on `where` (an entered Cluster;
    None: in this process), those the store holds reused (the result does not depend on either). A
    repetition depends on the setup but for its sizes and counts."""
    tasks = [(number, n, r) for number in MS for n in setup.ns for r in range(setup.emulated)]
    alike = msgspec.structs.replace(setup, ns=(), repetitions=0, emulated=0)
    flown = dict(zip(tasks, results(emulated, setup, tasks, alike, tuple[int, int], where, store, on_task),
                     strict=True))
    return [_point(setup, number, n, [flown[(number, n, r)] for r in range(setup.emulated)])
            for number in MS for n in setup.ns]


def _point(setup: AuthorsSetup, number: int, n: int, flown: list[tuple[int, int]]) -> AuthorsPoint:
    rates = model_rates(setup, number, n)
    exact = 1 - float(np.mean([exact_error(number, n, [p] * MS[number], reply_q(number)) for p in P_VALUES]))
    ours = np.array([s / setup.iterations for s, _ in flown])
    steps, successes = setup.iterations * len(flown), sum(s for s, _ in flown)
    low, high = wilson(successes, steps)
    return AuthorsPoint(number, n, MS[number], reply_q(number), default_threshold(MS[4]) if number == 4 else None,
                        Box.of(rates), [float(x) for x in rates], Box.of(ours) if flown else None,
                        [float(x) for x in ours], steps, successes, successes / steps if steps else None, low, high,
                        sum(v for _, v in flown) / steps if steps else None, exact)
