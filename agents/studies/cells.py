"""A study's finished cells on disk, so that a study stopped halfway (Ctrl-C, a crash, a lost
cluster) starts again where it was: each cell's result in a file of the study's cells folder, named
by a hash of the cell's settings and the geomav version. A changed setting changes the names of
the cells it touches, and only of those; a result is written whole (to a temporary file, then
renamed) or not at all."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from geomav import __version__
from geomav.studies.cluster import Cluster


class Store:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.reused = 0  # how many cells the study took from here (set by the study)

    def key(self, settings: object) -> str:
        data = msgspec.json.encode([__version__, settings])
        return hashlib.sha256(data).hexdigest()[:32]

    def get(self, key: str) -> bytes | None:
        """A finished cell's result as it was stored, or None: never finished (or unreadable)."""
        try:
            data = (self.folder / f"{key}.json").read_bytes()
        except OSError:
            return None
        return data

    def put(self, key: str, data: bytes) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        partial = self.folder / f".{key}.{os.getpid()}.partial"
        partial.write_bytes(data)
        partial.replace(self.folder / f"{key}.json")


def results(fn: Callable[..., Any], setup: msgspec.Struct, cells: Sequence[tuple], alike: msgspec.Struct,
            kind: Any, where: Cluster | None = None, store: Store | None = None,
            on_done: Callable[[int], None] = lambda done: None) -> dict[tuple, Any]:
    """fn(setup, *cell) of every cell: those the store holds read back (as kind), the others run on
    `where` (an entered Cluster; None: in this process) and stored as each finishes. A cell's name
    is the hash of alike (the setup but for what only says which cells there are) and the cell."""
    done: dict[tuple, Any] = {}
    for cell in cells:
        data = None if store is None else store.get(store.key((alike, cell)))
        if data is not None:
            try:
                done[cell] = msgspec.json.decode(data, type=kind)
            except msgspec.DecodeError:  # not a cell this study wrote: run again
                pass
    if store is not None:
        store.reused = len(done)
    on_done(len(done))
    for (_, *rest), result in (where or Cluster(None, 1)).run(fn, [(setup, *c) for c in cells if c not in done]):
        cell = tuple(rest)
        done[cell] = result
        if store is not None:
            store.put(store.key((alike, cell)), msgspec.json.encode(result))
        on_done(len(done))
    return done
