"""Studies on Dask: the embedded cluster, a running scheduler and its workers on loopback, a worker
killed midway, a study stopped and resumed, a scheduler unreachable or lost: the same numbers."""

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
from itertools import pairwise
from pathlib import Path

import pytest
from conftest import as_from_a_terminal, command, wait_for
from mcap.reader import make_reader

from geomav.bus.io.pids import gone
from geomav.studies.sweep import TEMP, outcomes, own_folder, stale_folders

STUDY = ("montecarlo", "--algorithms", "2", "--n", "5,6", "--iterations", "150", "--k", "3", "--loss", "0,0.2")
CELLS = 2 * 3  # sizes x blocks of 50 iterations
SWEEP = ("sweep", "--algorithms", "2", "--loss", "0,0.3", "--n", "4", "--k", "2", "--deadline", "0.5")


def study_of(args: tuple[str, ...], out: Path, *flags: str) -> tuple[subprocess.CompletedProcess, dict]:
    result = subprocess.run(command(*args, "-o", out, "--json", *flags), capture_output=True, text=True, timeout=300)
    return result, json.loads(result.stdout)


def study(out: Path, *flags: str) -> tuple[subprocess.CompletedProcess, dict]:
    return study_of(STUDY, out, *flags)


def same(a: dict, b: dict) -> bool:
    """Two reports alike but for the wall-clock time and the cells reused."""
    return {**a, "wall_s": 0, "reused": 0} == {**b, "wall_s": 0, "reused": 0}


def sweep(out: Path, *flags: str, runs: int = 2) -> tuple[subprocess.CompletedProcess, dict]:
    return study_of((*SWEEP, "--runs", str(runs)), out, *flags)


def dask(*args: str | Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *map(str, args[1:])],
                            stdout=subprocess.DEVNULL, stderr=open(log, "wb"), start_new_session=True)


def start_cluster(tmp_path: Path, workers: int, *worker_flags: str) -> list[subprocess.Popen]:
    """A scheduler on loopback (first) and its one-thread workers, all joined; its address is in
    tmp_path / "scheduler.json"."""
    file = tmp_path / "scheduler.json"
    procs = [dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", "127.0.0.1:0",
                  "--scheduler-file", file,
                  log=tmp_path / "scheduler.log")]
    wait_for(file.exists, 30, "the scheduler's file")
    address = json.loads(file.read_text())["address"]
    procs += [dask("worker", address, "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard", *worker_flags,
                   log=tmp_path / f"worker{i}.log") for i in range(workers)]
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(workers, timeout=60)
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)


@pytest.fixture
def scheduler(tmp_path):
    """A running scheduler with two workers: its address, the workers, the scheduler's process."""
    procs = start_cluster(tmp_path, 2)
    yield json.loads((tmp_path / "scheduler.json").read_text())["address"], procs[1:], procs[0]
    stop(procs)


@pytest.mark.swarm  # process clusters: the heavy tier
def test_a_study_on_the_embedded_cluster_is_the_one_flown_in_this_process(tmp_path):
    one, alone = study(tmp_path / "one.png", "--jobs", "1")
    two, cluster = study(tmp_path / "two.png", "--jobs", "2")
    assert one.returncode == two.returncode == 0, two.stderr
    assert same(alone, cluster) and cluster["cells"] == CELLS and cluster["reused"] == 0
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "two.csv").read_bytes()
    assert len(list((tmp_path / "two.cells").glob("*.json"))) == CELLS


@pytest.mark.swarm
def test_a_running_scheduler_s_workers_give_the_same_numbers_even_with_one_killed_midway(tmp_path, scheduler):
    address, workers, _ = scheduler
    refused = subprocess.run(command(*SWEEP, "-o", tmp_path / "sweep", "--cluster", address), capture_output=True,
                             text=True, timeout=120)  # its workers offer no swarm
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr
    assert "offers swarm=1" in refused.stderr and "--resources swarm=1" in refused.stderr
    _, alone = study(tmp_path / "alone.png", "--jobs", "1")
    flying = subprocess.Popen(command(*STUDY, "-o", tmp_path / "there.png", "--json", "--cluster", address),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: len(list((tmp_path / "there.cells").glob("*.json"))) >= 1, 120, "a first cell")
    os.killpg(workers[0].pid, signal.SIGKILL)  # its tasks go to the other worker
    out, err = flying.communicate(timeout=300)
    assert flying.returncode == 0, err
    assert same(json.loads(out), alone)
    assert (tmp_path / "there.csv").read_bytes() == (tmp_path / "alone.csv").read_bytes()


@pytest.mark.swarm
def test_a_study_stopped_midway_resumes_running_only_what_it_had_not_finished(tmp_path):
    _, whole = study(tmp_path / "whole.png", "--jobs", "1")
    stopped = subprocess.Popen(command(*STUDY, "-o", tmp_path / "s.png", "--json", "--jobs", "1"),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=as_from_a_terminal)
    cells = tmp_path / "s.cells"
    wait_for(lambda: len(list(cells.glob("*.json"))) >= 2, 120, "two cells")
    stopped.send_signal(signal.SIGINT)
    stopped.communicate(timeout=60)
    kept = len(list(cells.glob("*.json")))
    assert stopped.returncode == 130 and 2 <= kept < CELLS
    resumed = subprocess.run(command(*STUDY, "-o", tmp_path / "s.png", "--jobs", "1"), capture_output=True, text=True,
                             timeout=120)
    assert resumed.returncode == 0 and f"{kept} of {CELLS} cells reused from {cells}" in resumed.stdout
    assert (tmp_path / "s.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert same(json.loads((tmp_path / "s.json").read_text()), whole)


@pytest.mark.swarm
def test_a_sweep_on_the_embedded_cluster_flies_what_this_process_flies_and_resumes(tmp_path):
    """Half the runs flown in this process, then the rest by the same command with more runs; all
    of them flown on the embedded cluster: the same outcomes."""
    first, _ = sweep(tmp_path / "here", "--jobs", "1", runs=1)
    two, there = sweep(tmp_path / "there", "--jobs", "2")
    assert first.returncode == two.returncode == 0, two.stderr
    assert there["runs"] == 4 and there["reused"] == 0
    workers = {row["worker"] for row in csv.DictReader(open(tmp_path / "there" / "sweep.csv"))}
    assert len(workers) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in workers)
    assert len(list((tmp_path / "there" / "runs").glob("*.mcap"))) == 4
    more = subprocess.run(command(*SWEEP, "--runs", "2", "-o", tmp_path / "here"), capture_output=True, text=True,
                          timeout=120)
    assert more.returncode == 0 and f"2 of 4 runs reused from {tmp_path / 'here' / 'cells'}" in more.stdout
    assert outcomes(tmp_path / "here" / "sweep.csv") == outcomes(tmp_path / "there" / "sweep.csv")


@pytest.mark.swarm
def test_an_unreachable_scheduler_is_one_line_and_exit_2(tmp_path):
    result = subprocess.run(command(*STUDY, "-o", tmp_path / "x.png", "--cluster", "tcp://127.0.0.1:9"),
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert result.stderr.startswith("geomav: error: no Dask scheduler answered at tcp://127.0.0.1:9")


@pytest.mark.swarm
def test_a_scheduler_lost_midway_stops_the_study_keeping_its_cells(tmp_path, scheduler):
    address, _, scheduler_process = scheduler
    flying = subprocess.Popen(command(*STUDY, "-o", tmp_path / "lost.png", "--json", "--cluster", address),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: len(list((tmp_path / "lost.cells").glob("*.json"))) >= 1, 120, "a first cell")
    os.killpg(scheduler_process.pid, signal.SIGKILL)
    out, err = flying.communicate(timeout=120)
    error = json.loads(out)
    assert flying.returncode == 1 and error["kind"] == "error" and error["exit_code"] == 1
    lines = [line for line in err.splitlines() if not line.startswith("geomav montecarlo: the Dask dashboard")]
    assert len(lines) == 1 and "the Dask scheduler was lost" in lines[0], err
    assert "run the same command to resume" in lines[0]
    assert list((tmp_path / "lost.cells").glob("*.json"))


@pytest.mark.swarm
def test_workers_of_another_geomav_version_are_refused(tmp_path):
    (tmp_path / "older.py").write_text("import geomav\ngeomav.__version__ = '0.0.1'  # a worker of another install\n")
    procs = start_cluster(tmp_path, 1, "--preload", str(tmp_path / "older.py"))
    try:
        address = json.loads((tmp_path / "scheduler.json").read_text())["address"]
        result = subprocess.run(command(*STUDY, "-o", tmp_path / "x.png", "--json", "--cluster", address),
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2 and json.loads(result.stdout)["exit_code"] == 2
        assert "must run geomav" in result.stderr and "has 0.0.1" in result.stderr
    finally:
        stop(procs)


@contextlib.contextmanager
def two_host_cluster(two_hosts, *worker_flags: str):
    """A scheduler and a worker on host a, a worker on host b (network namespaces joined by a veth
    pair), all joined: the scheduler's address, the processes (host b's worker last), a command
    running on host a."""
    (a, at_a), (b, at_b) = two_hosts
    address = f"tcp://{at_a}:8786"

    def inside(ns: str, *args: str) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", f"distributed.cli.dask_{args[0]}",
                                 *args[1:]], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)

    def at_host_a(*args: object) -> subprocess.Popen:
        return subprocess.Popen(["ip", "netns", "exec", a, *command(*args, "--cluster", address)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    procs = [inside(a, "scheduler", "--host", at_a, "--port", "8786", "--dashboard-address", f"{at_a}:0")]
    try:
        procs += [inside(a, "worker", address, "--host", at_a, "--no-dashboard", *worker_flags),
                  inside(b, "worker", address, "--host", at_b, "--no-dashboard", *worker_flags)]
        joined = subprocess.run(["ip", "netns", "exec", a, sys.executable, "-c", "import distributed, sys; "
                                 f"distributed.Client('{address}', timeout=60).wait_for_workers(2, timeout=60)"],
                                capture_output=True, text=True, timeout=150)  # a loaded host starts them slowly
        assert joined.returncode == 0, joined.stderr[-2000:]
        yield address, procs, at_host_a
    finally:
        stop(procs)


def kill_once_a_cell_is_in(flying: subprocess.Popen, cells: Path, worker: subprocess.Popen) -> None:
    wait_for(lambda: flying.poll() is not None or any(cells.glob("*.json")), 120, "a first cell")
    assert flying.poll() is None, flying.communicate()
    os.killpg(worker.pid, signal.SIGKILL)  # its tasks go to the other worker


@pytest.mark.netns
def test_figure_7_on_two_workers_in_two_hosts_is_the_one_flown_here_even_with_one_killed(tmp_path, two_hosts):
    """The study run from host a; host b's worker is SIGKILLed once the first cell is in."""
    figure = ("montecarlo", "--figure", "7", "--iterations", "100", "--n", "10,20")
    _, alone = study_of(figure, tmp_path / "alone.png", "--jobs", "1")
    with two_host_cluster(two_hosts, "--nthreads", "1") as (_, procs, at_host_a):
        flying = at_host_a(*figure, "-o", tmp_path / "there.png", "--json")
        kill_once_a_cell_is_in(flying, tmp_path / "there.cells", procs[-1])
        out, err = flying.communicate(timeout=300)
    assert flying.returncode == 0, err
    assert same(json.loads(out), alone) and (tmp_path / "there.csv").read_bytes() == \
        (tmp_path / "alone.csv").read_bytes()


@pytest.mark.fast
def test_a_sweep_task_s_folder_is_named_by_its_process_and_outlives_no_process(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    reaped, zombie = subprocess.Popen(["true"]), subprocess.Popen(["sleep", "60"])
    reaped.wait()
    zombie.kill()  # and not reaped yet, as a worker SIGKILLed with its nanny may stay a while
    wait_for(lambda: gone(zombie.pid), 10, "a zombie")  # only this process can reap it, and it does not yet
    for pid in (reaped.pid, zombie.pid):
        (tmp_path / f"{TEMP}{pid}-abc").mkdir()
        (tmp_path / f"{TEMP}{pid}-abc" / "run.mcap").write_bytes(b"a killed worker's part")
    (tmp_path / f"{TEMP}1-def").mkdir()  # pid 1 lives
    with own_folder() as folder:
        assert Path(folder).name.startswith(f"{TEMP}{os.getpid()}-")
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f"{TEMP}1-def", Path(folder).name])
    assert [p.name for p in tmp_path.iterdir()] == [f"{TEMP}1-def"] and stale_folders(tmp_path) == []
    zombie.wait()


def spans(runs: Path) -> dict[str, tuple[int, int]]:
    """Each recording's first and last message times (ns)."""
    out = {}
    for path in runs.glob("*.mcap"):
        with open(path, "rb") as f:
            stats = make_reader(f).get_summary().statistics
        out[path.stem] = (stats.message_start_time, stats.message_end_time)
    return out


@pytest.mark.netns
def test_a_sweep_on_two_hosts_flies_one_swarm_per_worker_at_a_time_and_the_outcomes_flown_here(tmp_path, two_hosts):
    """Each worker has two threads but one swarm; host b's worker is SIGKILLed once a run is in, its
    swarm in flight (if any) flown again by host a's."""
    slow = ("--dilation", "2")  # the two hosts share this machine's cores: no swarm is to fall behind
    alone, _ = sweep(tmp_path / "alone", "--jobs", "1", *slow)
    assert alone.returncode == 0, alone.stderr
    with two_host_cluster(two_hosts, "--nthreads", "2", "--resources", "swarm=1") as (_, procs, at_host_a):
        flying = at_host_a(*SWEEP, "--runs", "2", "-o", tmp_path / "there", "--json", *slow)
        kill_once_a_cell_is_in(flying, tmp_path / "there" / "cells", procs[-1])
        out, err = flying.communicate(timeout=300)
    assert flying.returncode == 0, err
    assert json.loads(out)["failed"] == []
    assert outcomes(tmp_path / "there" / "sweep.csv") == outcomes(tmp_path / "alone" / "sweep.csv")
    rows = list(csv.DictReader(open(tmp_path / "there" / "sweep.csv")))
    flown = spans(tmp_path / "there" / "runs")
    assert len(flown) == 4  # every recording given back, the worker's disk being another host's
    for worker in {row["worker"] for row in rows}:
        times = sorted(flown[row["run"]] for row in rows if row["worker"] == worker)
        assert all(end <= start for (_, end), (start, _) in pairwise(times)), (worker, times)
    assert stale_folders(Path(tempfile.gettempdir())) == []  # host b's, if it was flying, went with its rerun
