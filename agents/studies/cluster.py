"""Where a study's cells run: on Dask (`distributed`), an embedded local cluster of --jobs worker
processes on loopback, or a running scheduler (--cluster tcp://HOST:8786) and the workers that
joined it; with --jobs 1 and no --cluster, in this process.

A cell may need a worker resource (a process swarm needs `swarm`, which a worker started with
`--resources swarm=1` offers once: one swarm per worker at a time, its agents on that worker's
host): the embedded workers offer it, and a running scheduler must have a worker that does.

A cell is a pure function of its settings (its seeds derive from the study's seed and the cell's
own settings), so which worker ran it, in what order, or how often (a worker lost midway has its
tasks run again elsewhere) changes nothing in its result; the study adds results up in the cells'
order, never in the order they came back.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import CancelledError
from contextlib import AbstractContextManager
from typing import Any

from geomav import __version__
from geomav.errors import ClusterLost, InputError

CONNECT_S = 5  # how long a --cluster scheduler has to answer
POLL_S = 1.0  # how often the wait for cells looks at the client's connection
LOST_S = 10.0  # how long the client may be cut from its scheduler before the study stops
LOST = (OSError, TimeoutError)  # a lost connection (CommClosedError is an OSError), or a wait that timed out


def _version() -> str:
    import geomav

    return geomav.__version__


class Cluster(AbstractContextManager):
    """Where a study runs its cells: entered, run(fn, tasks) yields (index, fn(*task)) as each task finishes."""

    def __init__(self, address: str | None, jobs: int, resources: dict[str, float] | None = None) -> None:
        self.address, self.jobs, self.resources = address, jobs, resources
        self.client: Any = None
        self.cluster: Any = None
        self._level: int | None = None  # the level logging was disabled at before (None: not entered)

    def __enter__(self) -> Cluster:
        if self.address is None and self.jobs <= 1:
            return self
        from distributed import Client, LocalCluster

        # what goes wrong is the study's to say, in one line: not Dask's logs and tracebacks on stderr
        self._level = logging.root.manager.disable
        logging.disable(logging.ERROR)  # Dask sets its loggers' levels one by one: all of them, then
        if self.address is None:
            self.cluster = LocalCluster(n_workers=self.jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                                        dashboard_address=None, silence_logs=logging.ERROR, resources=self.resources)
            self.client = Client(self.cluster)
            return self
        try:
            self.client = Client(self.address, timeout=CONNECT_S)
        except LOST as exc:
            self.__exit__()
            raise InputError(f"no Dask scheduler answered at {self.address} within {CONNECT_S} s ({exc})") from None
        self._check_workers()
        return self

    def _check_workers(self) -> None:
        """Refuse a scheduler whose workers run another geomav, or none of which can run the cells."""
        versions = self.client.run(_version)
        other = {worker: v for worker, v in versions.items() if v != __version__}
        problem = (", ".join(f"{w} has {v}" for w, v in other.items()) if other else
                   "no worker joined" if not versions else None)
        if problem is not None:
            self.__exit__()
            raise InputError(f"the Dask workers at {self.address} must run geomav {__version__}: {problem}")
        if not self._able():
            self.__exit__()
            wanted = " ".join(f"{name}={amount:g}" for name, amount in (self.resources or {}).items())
            raise InputError(f"no Dask worker at {self.address} offers {wanted}: start one per host with "
                             f"`dask worker {self.address} --resources {wanted}`")

    def _able(self) -> int:
        """How many of the scheduler's workers can run the cells (offer their resources)."""
        info = self.client.sync(self.client.scheduler.identity, n_workers=-1, callback_timeout=CONNECT_S)
        workers = info.get("workers", {}).values()
        return sum(all(w.get("resources", {}).get(name, 0) >= amount for name, amount in (self.resources or {}).items())
                   for w in workers)

    def __exit__(self, *exc: object) -> None:
        for part in (self.client, self.cluster):
            if part is not None:
                part.close()
        if self._level is not None:
            logging.disable(self._level)
        self.client = self.cluster = self._level = None

    @property
    def dashboard(self) -> str | None:
        """A running scheduler's dashboard, if it serves one (the embedded cluster serves none)."""
        if self.client is None or self.cluster is not None:
            return None
        return self.client.dashboard_link if "dashboard" in self.client.scheduler_info().get("services", {}) else None

    def run(self, fn: Callable[..., Any], tasks: Sequence[tuple]) -> Iterator[tuple[int, Any]]:
        """(index of the task, fn(*task)) for every task, as each finishes."""
        if self.client is None:
            for index, task in enumerate(tasks):
                yield index, fn(*task)
            return
        from distributed import KilledWorker

        futures = {self.client.submit(fn, *task, pure=False, resources=self.resources): index
                   for index, task in enumerate(tasks)}
        for future in self._completed(list(futures)):
            try:
                result = future.result()
            except (*LOST, CancelledError) as exc:
                raise ClusterLost(f"the Dask scheduler was lost ({type(exc).__name__})") from None
            except KilledWorker as exc:  # Dask gave a task up after it had ended several workers
                raise ClusterLost(f"a cell's workers kept dying ({exc})") from None
            future.release()  # taken: the scheduler is not to run it again if the worker holding it dies
            yield futures[future], result

    def _completed(self, futures: list[Any]) -> Iterator[Any]:
        """The futures as they finish; ClusterLost once the client has been cut from its scheduler,
        or the scheduler has had no worker able to run them, for LOST_S (a worker lost is the
        scheduler's to make up for: it runs its tasks elsewhere)."""
        from distributed import wait
        from distributed.client import FuturesCancelledError

        pending, cut_since = set(futures), None
        while pending:
            try:
                done, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
            except LOST:  # nothing finished within POLL_S, or the connection is down
                done = set()
            except (CancelledError, FuturesCancelledError):  # the client gave them up: its scheduler is gone
                raise ClusterLost("the Dask scheduler was lost (the client lost its connection)") from None
            yield from done
            if not pending:
                return
            if self._working():
                cut_since = None
            elif cut_since is None:
                cut_since = time.monotonic()
            elif time.monotonic() - cut_since > LOST_S:
                raise ClusterLost(f"the Dask scheduler was lost, or has had no worker left, for {LOST_S:g} s")

    def _working(self) -> bool:
        if self.client.status != "running":
            return False
        try:
            return self._able() > 0
        except LOST:
            return False
