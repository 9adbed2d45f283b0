"""The loss study: real process swarms for every (algorithm, loss) cell, paired by seed.

Run r of every cell flies the world of seed base + r, so cells differ only by algorithm and loss.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import msgspec

from geomav.core.algorithms import Algorithm
from geomav.analysis.results import RunResult
from geomav.analysis.stats import mean_interval, wilson
from geomav.runtime.swarm import SwarmFailed, SwarmOptions, run_swarm
from geomav.bus.links import Faults, Link
from geomav.worldgen import World


class RunRow(msgspec.Struct, frozen=True):
    algorithm: int
    loss: float
    seed: int
    run: str
    success: bool
    reached: int
    agreement: float
    correct_steps: float
    sent_per_step: float
    delivered_per_step: float
    dropped_per_step: float
    bytes_per_step: float
    deadlines: int
    wall_s: float
    failed: str = ""


class Cell(msgspec.Struct, frozen=True):
    algorithm: int
    loss: float
    runs: int
    success: float
    success_low: float
    success_high: float
    agreement: float
    agreement_low: float
    agreement_high: float
    sent_per_step: float
    sent_low: float
    sent_high: float
    bytes_per_step: float


def row_of(result: RunResult, loss: float) -> RunRow:
    steps = result.steps
    count = len(steps)
    return RunRow(
        algorithm=result.algorithm, loss=loss, seed=result.seed, run=result.run, success=result.success,
        reached=result.reached, agreement=sum(s.agreement for s in steps) / count,
        correct_steps=sum(s.correct > result.n / 2 for s in steps) / count,
        sent_per_step=sum(s.sent for s in steps) / count, delivered_per_step=sum(s.delivered for s in steps) / count,
        dropped_per_step=sum(s.dropped for s in steps) / count, bytes_per_step=sum(s.bytes_sent for s in steps) / count,
        deadlines=sum(s.deadlines for s in steps), wall_s=result.wall_s or 0.0,
    )


def cells(rows: list[RunRow]) -> list[Cell]:
    out = []
    for key in sorted({(r.algorithm, r.loss) for r in rows}):
        group = [r for r in rows if (r.algorithm, r.loss) == key and not r.failed]
        wins = sum(r.success for r in group)
        lo, hi = wilson(wins, len(group))
        agree, alo, ahi = mean_interval([r.agreement for r in group])
        alo, ahi = max(0.0, alo), min(1.0, ahi)  # a fraction's interval stays inside [0, 1]
        sent, slo, shi = mean_interval([r.sent_per_step for r in group])
        bytes_, _, _ = mean_interval([r.bytes_per_step for r in group])
        out.append(Cell(key[0], key[1], len(group), wins / max(1, len(group)), lo, hi, agree, alo, ahi, sent, slo, shi, bytes_))
    return out


def sweep(worlds: Callable[[int], World], algorithms: list[Algorithm], losses: list[float], runs: int, base_seed: int,
          out_dir: Path, deadline: float, jobs: int, on_done: Callable[[], None] = lambda: None) -> list[RunRow]:
    """Fly every run; a run that fails is kept as a row with its reason, not silently dropped."""
    out_dir.mkdir(parents=True, exist_ok=True)
    tasks = [(alg, loss, base_seed + r) for alg in algorithms for loss in losses for r in range(runs)]

    def one(task: tuple[Algorithm, float, int]) -> RunRow:
        alg, loss, seed = task
        world = worlds(seed)
        name = f"sweep-a{alg.number}-l{loss:g}-s{seed}"
        opts = SwarmOptions(
            run=name, seed=seed, algorithm=alg, faults=Faults(Link(loss=loss)), deadline=deadline,
            startup_timeout=60.0, timeout=60.0 + len(world.steps) * (2 * deadline + 5) + 30,
            out=str(out_dir / "runs" / f"{name}.mcap"),
        )
        try:
            row = row_of(run_swarm(world, opts), loss)
        except SwarmFailed as exc:
            row = RunRow(alg.number, loss, seed, name, False, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, failed=str(exc))
        on_done()
        return row

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(one, tasks))


def write(rows: list[RunRow], out_dir: Path) -> list[Cell]:
    summary = cells(rows)
    with open(out_dir / "sweep.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(RunRow.__struct_fields__)
        for r in rows:
            writer.writerow([getattr(r, field) for field in RunRow.__struct_fields__])
    (out_dir / "sweep.json").write_text(json.dumps({"runs": msgspec.to_builtins(rows), "cells": msgspec.to_builtins(summary)}, indent=1))
    return summary
