"""The loss and liar studies: real process swarms for every (algorithm, vote policy, Zenoh transport,
recovery, liars, defence, loss) cell, paired by seed.

Run r of every cell flies the world of seed base + r, so cells differ only by algorithm, vote
policy, transport, recovery strategy, number of colluding liars, defence and loss.

Runs are a study's cells (see studies.cells and studies.cluster): one at a time in this process,
or as Dask tasks that each take a worker's `swarm` resource, so that a worker flies one swarm at a
time with its agents on that worker's host; every finished run is kept, and a study run again
flies only the runs it lacks.
"""

from __future__ import annotations

import csv
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Literal

import msgspec

from geomav.analysis.fidelity import DEGRADED
from geomav.analysis.results import RunResult
from geomav.analysis.stats import mean_interval, wilson
from geomav.bus.channel.reception import CAUSES, LOSSES
from geomav.bus.channel.settings import Channel
from geomav.bus.io.pids import gone
from geomav.bus.links import Faults, Link
from geomav.core.algorithms import Algorithm
from geomav.core.recovery import NONE, Recovery
from geomav.mission import RunParams
from geomav.output import Output
from geomav.runtime.dilation import auto
from geomav.runtime.swarm import run_swarm
from geomav.studies.cells import Store, results
from geomav.studies.cluster import Cluster
from geomav.studies.files import write_csv, write_json, write_whole
from geomav.studies.liars import defended, with_liars
from geomav.worldgen import World


class RunRow(msgspec.Struct, frozen=True):
    algorithm: int | str
    vote: str
    transport: str
    recovery: str
    liars: int
    defence: str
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
    recovered_per_step: float = 0.0
    requests_per_step: float = 0.0
    replies_per_step: float = 0.0
    rounds_s_per_step: float = 0.0
    datagrams_per_step: float = 0.0  # datagrams or IP packets on the links (transport layer), Zenoh's own included
    weak_per_step: float = 0.0  # on the channel: (frame, receiver) pairs lost, by cause (reception.LOSSES)
    faded_per_step: float = 0.0
    collided_per_step: float = 0.0
    transmitting_per_step: float = 0.0
    overflow_per_step: float = 0.0
    failed: str = ""
    fidelity: str = ""  # faithful or degraded (see analysis.fidelity); "" for a run that failed
    dilation: float = 1.0
    worker: str = ""  # the Dask worker that flew it ("": this process)


# the columns that say where and how fast a run flew: every other one is the same wherever it flew
WHERE_AND_WHEN = frozenset({"wall_s", "rounds_s_per_step", "datagrams_per_step", "fidelity", "dilation", "worker"})


def outcomes(csv_path: Path) -> list[dict[str, str]]:
    """A sweep.csv's runs, every column but where and how fast they flew: what two studies of the
    same runs agree on, wherever they flew."""
    with open(csv_path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in WHERE_AND_WHEN} for row in csv.DictReader(f)]


class Cell(msgspec.Struct, frozen=True):
    algorithm: int | str
    vote: str
    transport: str
    recovery: str
    liars: int
    defence: str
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
    recovered_per_step: float
    requests_per_step: float
    replies_per_step: float
    rounds_s_per_step: float
    datagrams_per_step: float
    delivered_per_step: float = 0.0
    weak_per_step: float = 0.0  # on the channel: (frame, receiver) pairs lost, by cause
    faded_per_step: float = 0.0
    collided_per_step: float = 0.0
    transmitting_per_step: float = 0.0
    overflow_per_step: float = 0.0
    degraded: int = 0  # runs of the cell the host degraded: their outcomes are not the model's alone


class SweepReport(Output, frozen=True, tag="sweep"):
    """What `geomav sweep --json` prints: every cell, the runs that failed and why, the files
    written; runs: how many the study has, reused: how many of them an earlier run of it had flown."""

    cells: list[Cell]
    failed: list[RunRow]
    files: list[str]
    runs: int = 0
    reused: int = 0


def row_of(result: RunResult, vote: str, defence: str, loss: float) -> RunRow:
    steps = result.steps
    count = len(steps)
    lost = [result.lost_by.get(cause, 0) / count for cause in CAUSES[1:]]  # on the channel, by cause (LOSSES)
    return RunRow(
        algorithm=result.algorithm, vote=vote, transport=result.transport, recovery=result.recovery,
        liars=len(result.liars), defence=defence, loss=loss,
        seed=result.seed, run=result.run,
        success=result.success,
        reached=result.reached, agreement=sum(s.agreement for s in steps) / count,
        correct_steps=sum(s.correct > result.n / 2 for s in steps) / count,
        sent_per_step=sum(s.sent for s in steps) / count, delivered_per_step=sum(s.delivered for s in steps) / count,
        dropped_per_step=sum(s.dropped for s in steps) / count, bytes_per_step=sum(s.bytes_sent for s in steps) / count,
        deadlines=sum(s.deadlines for s in steps), wall_s=result.wall_s or 0.0,
        recovered_per_step=sum(s.recovered for s in steps) / count,
        requests_per_step=sum(s.requests for s in steps) / count,
        replies_per_step=sum(s.replies for s in steps) / count,
        rounds_s_per_step=sum(s.rounds_s or 0.0 for s in steps) / count, datagrams_per_step=result.datagrams / count,
        fidelity="" if result.fidelity is None else result.fidelity.verdict,
        dilation=1.0 if result.fidelity is None else result.fidelity.dilation,
        weak_per_step=lost[0], faded_per_step=lost[1], collided_per_step=lost[2], transmitting_per_step=lost[3],
        overflow_per_step=lost[4],
    )


def cells(rows: list[RunRow]) -> list[Cell]:
    out = []
    order = {v: j for j, v in enumerate(dict.fromkeys((r.transport, r.recovery, r.defence) for r in rows))}

    def key_of(r: RunRow) -> tuple[int | str, str, str, str, int, str, float]:
        return r.algorithm, r.vote, r.transport, r.recovery, r.liars, r.defence, r.loss

    for key in sorted({key_of(r) for r in rows},
                      key=lambda k: (str(k[0]), k[1], order[(k[2], k[3], k[5])], k[4], k[6])):
        group = [r for r in rows if key_of(r) == key and not r.failed]
        if not group:  # every run of the cell failed: the report lists them, the figure has no point
            continue
        wins = sum(r.success for r in group)
        lo, hi = wilson(wins, len(group))
        agree, alo, ahi = mean_interval([r.agreement for r in group])
        alo, ahi = max(0.0, alo), min(1.0, ahi)  # a fraction's interval stays inside [0, 1]
        sent, slo, shi = mean_interval([r.sent_per_step for r in group])
        costs = {f: sum(getattr(r, f) for r in group) / len(group) for f in
                 ("bytes_per_step", "recovered_per_step", "requests_per_step", "replies_per_step", "rounds_s_per_step",
                  "datagrams_per_step", "delivered_per_step", *(f"{field}_per_step" for field in LOSSES))}
        out.append(Cell(*key, len(group), wins / max(1, len(group)), lo, hi, agree, alo, ahi, sent, slo, shi, **costs,
                        degraded=sum(r.fidelity == DEGRADED for r in group)))
    return out


class SweepSettings(msgspec.Struct, frozen=True, kw_only=True):
    """A sweep's grid and how its swarms fly: plain data, the same for every run of the study."""

    algorithms: tuple[Algorithm, ...]
    losses: tuple[float, ...]
    runs: int  # runs per cell: run r flies the world of seed + r
    seed: int
    deadline: float  # seconds a round waits at most
    jobs: int = 1  # swarms flown at once on one host
    variants: tuple[tuple[Literal["tcp", "udp"], Recovery], ...] = (("tcp", NONE),)  # (Zenoh transport, recovery)
    burst: float | None = None  # mean loss-burst length (> 1: Gilbert-Elliott)
    loss_layer: Literal["app", "transport"] = "app"
    liars: tuple[int, ...] = (0,)  # numbers of colluding liars
    liar_strategy: str = "fake-circle"
    defences: tuple[str, ...] = ("caps",)
    dilation: float | None = None  # None: each run's own --dilation auto, the host shared by `jobs` swarms
    channel: Channel | None = None  # every swarm on this shared 802.11 channel instead of the link model

    def tasks(self) -> list[Task]:
        """Every run of the sweep, cell by cell."""
        return [Task(alg, transport, rec, count, defence, loss, self.seed + r) for alg in self.algorithms
                for transport, rec in self.variants for count in self.liars for defence in self.defences
                for loss in self.losses for r in range(self.runs)]


class Task(msgspec.Struct, frozen=True):
    """One run of a sweep: its cell, and the seed of its world and run."""

    algorithm: Algorithm
    transport: Literal["tcp", "udp"]
    recovery: Recovery
    liars: int
    defence: str
    loss: float
    seed: int

    @property
    def name(self) -> str:
        return (f"sweep-a{self.algorithm.label}-v{self.algorithm.vote}-{self.transport}-r{self.recovery.label}"
                f"-x{self.liars}-d{self.defence}-l{self.loss:g}-s{self.seed}").replace(":", "-").replace("+", "-")


SWARM = {"swarm": 1.0}  # the Dask worker resource a process swarm takes


class Flown(msgspec.Struct, frozen=True):
    """A run as a worker gives it back: its row, and its recording if it was made on the worker's
    own disk (None: it is in the study's folder already, or there is none)."""

    row: RunRow
    recording: bytes | None = None


TEMP = "geomav-sweep-"  # and the pid of the process whose folder it is


def stale_folders(root: Path) -> list[Path]:
    """The temporary folders in root of sweep tasks whose process is gone."""
    entries = [(entry, entry.name.removeprefix(TEMP).split("-")[0]) for entry in root.glob(f"{TEMP}*-*")]
    return [entry for entry, pid in entries if pid.isdigit() and gone(int(pid))]


def own_folder() -> tempfile.TemporaryDirectory[str]:
    """A temporary folder named by this process, once those of processes gone are removed: a worker
    SIGKILLed mid-run leaves its folder, and the next run on its host takes it away."""
    for entry in stale_folders(Path(tempfile.gettempdir())):
        shutil.rmtree(entry, ignore_errors=True)
    return tempfile.TemporaryDirectory(prefix=f"{TEMP}{os.getpid()}-")


def fly_task(job: tuple[SweepSettings, str | None], task: Task, world: World) -> Flown:
    """One run of the sweep on a real process swarm, recorded in the job's folder of runs (None: in
    a temporary folder of this host, and given back); a run that fails is a row with its reason."""
    settings, runs = job
    with own_folder() if runs is None else nullcontext(runs) as folder:
        path = Path(folder) / f"{task.name}.mcap"
        row = _flown_row(settings, task, world, path)
        recording = path.read_bytes() if runs is None and path.exists() else None
    return Flown(msgspec.structs.replace(row, worker=_worker()), recording)


def _flown_row(settings: SweepSettings, task: Task, world: World, path: Path) -> RunRow:
    alg, name = task.algorithm, task.name
    faults = with_liars(Faults(Link(loss=task.loss, burst=settings.burst)), task.liars, settings.liar_strategy)
    params = RunParams(name, task.seed, defended(alg, task.defence), faults, settings.deadline, recovery=task.recovery,
                       loss_layer=settings.loss_layer, transport=task.transport, channel=settings.channel).check(world)
    dilation = settings.dilation or auto(world, params, 1, swarms=settings.jobs).factor
    params = msgspec.structs.replace(params, dilation=dilation)
    result = run_swarm(world, params, path)
    if result.failure is None:
        return row_of(result, alg.vote, task.defence, task.loss)
    if result.failure.startswith("interrupted"):  # Ctrl-C (or SIGTERM) of the study itself: it stops
        raise KeyboardInterrupt(result.failure)
    return RunRow(alg.label, alg.vote, task.transport, task.recovery.label, task.liars, task.defence, task.loss,
                  task.seed, name, False, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, failed=result.failure)


def _worker() -> str:
    """The address of the Dask worker this runs in, or "" (a process that never imported Dask is none)."""
    distributed = sys.modules.get("distributed")
    try:
        return "" if distributed is None else str(distributed.get_worker().address)
    except ValueError:  # not in a Dask worker
        return ""


def sweep(settings: SweepSettings, worlds: Callable[[int], World], out_dir: Path, where: Cluster | None = None,
          store: Store | None = None, on_done: Callable[[int], None] = lambda done: None) -> list[RunRow]:
    """Every run of the settings' grid, in the grid's order, worlds(seed) the world of each seed:
    flown on `where` (an entered Cluster; None: in this process) or, if the store has it, as it was
    flown before. Recordings go to out_dir/runs; a run that fails is kept as a row with its reason,
    not silently dropped (and is flown again by the next run of the study)."""
    runs = out_dir / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    tasks = settings.tasks()
    shared = where is None or where.address is None  # this host's disk: the runs are recorded where they belong
    alike = msgspec.structs.replace(settings, algorithms=(), losses=(), runs=0, jobs=1, variants=(), liars=(),
                                    defences=())

    def finish(index: int, flown: Flown) -> tuple[RunRow, bool]:
        if flown.recording is not None:
            write_whole(runs / f"{tasks[index].name}.mcap", flown.recording)
        return flown.row, not flown.row.failed

    world_of = {seed: worlds(seed) for seed in dict.fromkeys(task.seed for task in tasks)}
    cells = [(task, world_of[task.seed]) for task in tasks]
    return results(fly_task, (settings, str(runs) if shared else None), cells, alike, RunRow, where, store, on_done,
                   finish)


def write(rows: list[RunRow], out_dir: Path) -> list[Cell]:
    summary = cells(rows)
    write_csv(out_dir / "sweep.csv", rows, RunRow)
    write_json(out_dir / "sweep.json", {"runs": rows, "cells": summary})
    return summary
