"""The README's theory-against-emulation table: per-step error of each algorithm from the paper's
equations, the exact model of the implemented rules, and the in-process engine (first step of
fresh missions, 95 % Wilson intervals), for coherent, fig3 and scattered decoys.

    python tests/benchmarks/theory_table.py [--missions 2000] [--smoke]
"""

from __future__ import annotations

import argparse
import math

from _smoke import check, parse

import geomav
from geomav.analysis.stats import wilson
from geomav.analysis.theory import exact_error, paper_error

CASES = [  # (n, m, p, q)
    (5, 3, 0.3, 1.0),
    (7, 3, 0.3, 1.0),
    (5, 5, 0.3, 1.0),
    (8, 3, 0.3, 1.0),
    (9, 3, 0.3, 0.9),
]


def emulate(alg: int, n: int, m: int, p: float, q: float, layout: str, missions: int) -> str:
    errors = searched = 0
    for seed in range(missions):
        world = geomav.generate(seed, n, 2, geomav.default_indicators(m, p, q), layout)
        step = geomav.fly(world, geomav.algorithm(alg), seed).steps[0]
        errors += step.correct <= n / 2
        searched += step.on_course
    check(searched == n * missions, f"n={n} algorithm {alg} {layout}: {searched} of {n * missions} MAVs searched the "
                                    "true area of the first step, where every one starts")
    low, high = wilson(errors, missions)
    return f"{errors / missions:.3f} [{low:.3f}, {high:.3f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--missions", type=int, default=2000)
    args = parse(parser, missions=10)
    print("| n | m | p | q | alg | paper (Eq. 1-4) | exact "
          "| emulated, coherent | emulated, fig3 | emulated, scattered |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n, m, p, q in CASES:
        for alg in (1, 2, 3, 4):
            paper = paper_error(alg, n, m, p)
            exact = exact_error(alg, n, [p] * m, q)
            check(all(math.isfinite(e) and 0 <= e <= 1 for e in (paper, exact)),
                  f"errors {paper}, {exact} of n={n}, m={m}, p={p}, q={q}")
            cells = [emulate(alg, n, m, p, q, layout, args.missions) for layout in ("coherent", "fig3", "scattered")]
            print(f"| {n} | {m} | {p} | {q} | {alg} | {paper:.3f} | {exact:.3f} | " + " | ".join(cells) + " |",
                  flush=True)


if __name__ == "__main__":
    main()
