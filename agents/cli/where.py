"""--jobs and --cluster: where a study's cells run (studies.cluster), the same for every study."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from geomav.errors import ClusterLost, InputError

if TYPE_CHECKING:
    from geomav.studies.cells import Store
    from geomav.studies.cluster import Cluster


def add_where(p: argparse.ArgumentParser, jobs: int, jobs_help: str, cluster_help: str) -> None:
    p.add_argument("--jobs", type=int, default=jobs, help=jobs_help)
    p.add_argument("--cluster", default=None, metavar="tcp://HOST:8786", help=cluster_help)


@contextmanager
def cluster(args: argparse.Namespace, store: Store, resources: dict[str, float] | None = None) -> Iterator[Cluster]:
    """Where the study's cells run (--cluster, --jobs), its dashboard said; if it is lost midway,
    the one line says where the finished cells are and how to resume."""
    from geomav.studies.cluster import Cluster

    if args.jobs < 1:
        raise InputError("--jobs must be >= 1")
    with Cluster(args.cluster, args.jobs, resources) as where:
        if where.dashboard:
            print(f"geomav {args.command}: the Dask dashboard is at {where.dashboard}", file=sys.stderr)
        try:
            yield where
        except ClusterLost as exc:
            raise ClusterLost(f"{exc}: the finished cells are kept in {store.folder}; run the same command to "
                              "resume") from None
