"""Thousands of missions on the in-process engine: mission success against swarm size (Figure 7).

Iteration i flies the world of seed base + i for every algorithm and loss rate, so the curves are
paired: they differ by algorithm and loss only. Work is split by (swarm size, block of iterations)
over processes; results do not depend on the split.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import msgspec

from geomav.analysis.stats import wilson
from geomav.analysis.theory import exact_error, paper_error
from geomav.bus.links import Faults, Link
from geomav.core.algorithms import algorithm
from geomav.errors import InputError
from geomav.output import Output
from geomav.sim.engine import fly
from geomav.studies.files import write_csv
from geomav.worldgen import default_indicators, generate

BLOCK = 50


class Setup(msgspec.Struct, frozen=True):
    algorithms: tuple[int, ...]
    ns: tuple[int, ...]
    losses: tuple[float, ...]
    iterations: int
    m: int = 3
    k: int = 6
    p: float | None = 0.3
    q: float | None = 1.0
    layout: str = "coherent"
    threshold: int | None = None
    seed: int = 1
    deadline_ms: float = 1000.0

    def check(self) -> "Setup":
        """This setup, or InputError (one line) for one that cannot be flown, before any work starts."""
        if self.iterations < 1 or not self.ns or any(n < 3 for n in self.ns):
            raise InputError("--iterations must be >= 1, every --n >= 3")
        for loss in self.losses:
            Faults(Link(loss=loss)).check()
        world = generate(self.seed, min(self.ns), self.k, default_indicators(self.m, self.p, self.q), self.layout)
        for number in self.algorithms:
            algorithm(number, self.threshold).check(world.n, world.m)
        return self


class Point(msgspec.Struct, frozen=True):
    algorithm: int
    n: int
    loss: float
    missions: int
    successes: int
    success: float
    low: float
    high: float
    steps: int  # steps flown with the swarm on course
    step_errors: int  # of those, steps where the majority adopted a wrong waypoint
    exact_success: float | None  # (1 - exact step error)^(k-1), for homogeneous p and no loss
    paper_success: float | None


class MonteCarloReport(Output, frozen=True, tag="montecarlo"):
    """What `geomav montecarlo --json` prints (and its .json file holds): the setup, every point."""

    setup: Setup
    wall_s: float
    points: list[Point]


Counts = dict[tuple[int, int, float], tuple[int, int, int, int]]  # (alg, n, loss) -> missions, wins, steps, errors


def _block(setup: Setup, n: int, start: int, stop: int) -> Counts:
    algs = [algorithm(a, setup.threshold) for a in setup.algorithms]
    counts: dict[tuple[int, int, float], list[int]] = {}
    indicators = default_indicators(setup.m, setup.p, setup.q)
    for i in range(start, stop):
        seed = setup.seed + i
        world = generate(seed, n, setup.k, indicators, setup.layout)
        for alg in algs:
            for loss in setup.losses:
                mission = fly(world, alg, seed, Faults(Link(loss=loss)), setup.deadline_ms)
                row = counts.setdefault((alg.number, n, loss), [0, 0, 0, 0])
                row[0] += 1
                row[1] += mission.success
                for s in mission.steps:
                    if s.on_course > n / 2:
                        row[2] += 1
                        row[3] += s.correct <= n / 2
    return {k: tuple(v) for k, v in counts.items()}


def run(setup: Setup, jobs: int = 1, on_block: Callable[[int], None] = lambda done: None) -> list[Point]:
    blocks = [(n, s, min(s + BLOCK, setup.iterations)) for n in setup.ns for s in range(0, setup.iterations, BLOCK)]
    totals: dict[tuple[int, int, float], list[int]] = {}

    def add(counts: Counts, done: int) -> None:
        for key, row in counts.items():
            acc = totals.setdefault(key, [0, 0, 0, 0])
            for j, x in enumerate(row):
                acc[j] += x
        on_block(done)

    if jobs <= 1:
        for done, b in enumerate(blocks, 1):
            add(_block(setup, *b), done)
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_block, setup, *b) for b in blocks]
            for done, future in enumerate(as_completed(futures), 1):
                add(future.result(), done)
    return [_point(setup, key, totals[key]) for key in sorted(totals)]


def _point(setup: Setup, key: tuple[int, int, float], row: Sequence[int]) -> Point:
    alg, n, loss = key
    missions, wins, steps, errors = row
    low, high = wilson(wins, missions)
    exact = paper = None
    if setup.p is not None and loss == 0 and setup.layout == "coherent":
        q = 1.0 if setup.q is None else setup.q
        exact = (1 - exact_error(alg, n, [setup.p] * setup.m, q, threshold=setup.threshold)) ** (setup.k - 1)
        paper = (1 - paper_error(alg, n, setup.m, setup.p)) ** (setup.k - 1)
    return Point(alg, n, loss, missions, wins, wins / missions, low, high, steps, errors, exact, paper)


def write(report: MonteCarloReport, out: Path) -> list[Path]:
    """The points as CSV and the whole report as JSON, beside the figure out."""
    csv_path, json_path = out.with_suffix(".csv"), out.with_suffix(".json")
    write_csv(csv_path, report.points, Point)
    json_path.write_bytes(msgspec.json.format(msgspec.json.encode(report)))
    return [csv_path, json_path]
