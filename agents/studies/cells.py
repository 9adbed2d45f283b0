"""A study's finished cells on disk, so that a study stopped halfway (Ctrl-C, a crash, a lost
cluster) starts again where it was: each cell's result in a file of the study's cells folder, named
by a hash of the cell's settings and the geomav version. A changed setting changes the names of
the cells it touches, and only of those; a result is written whole (to a temporary file, then
renamed) or not at all."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from geomav import __version__
from geomav.studies.cluster import Cluster
from geomav.studies.files import write_whole


class Store:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.reused = 0  # how many cells the study took from here (set by the study)

    def said(self, total: int, what: str = "cells") -> str:
        """How many of the study's total cells it reused, for its last line ("" when none)."""
        return f"{self.reused} of {total} {what} reused from {self.folder}" if self.reused else ""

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
        write_whole(self.folder / f"{key}.json", data)


Finish = Callable[[int, Any], tuple[Any, bool]]  # (cell's index, what fn gave) -> (its result, finished for good)


def results(fn: Callable[..., Any], setup: object, cells: Sequence[tuple], alike: object, kind: Any,
            where: Cluster | None = None, store: Store | None = None,
            on_done: Callable[[int], None] = lambda done: None,
            finish: Finish = lambda index, result: (result, True)) -> list[Any]:
    """fn(setup, *cell) of every cell, in the cells' order: those the store holds read back (as kind),
    the others run on `where` (an entered Cluster; None: in this process) and, once finish says
    they are finished for good (a run that failed is not: it runs again next time), stored as each
    comes back. A cell's name is the hash of alike (the setup but for what only says which cells
    there are) and the cell."""
    done: dict[int, Any] = {}
    keys = [store.key((alike, cell)) for cell in cells] if store is not None else []
    if store is not None:
        for index, key in enumerate(keys):
            data = store.get(key)
            if data is not None:
                try:
                    done[index] = msgspec.json.decode(data, type=kind)
                except msgspec.DecodeError:  # not a cell this study wrote: run again
                    pass
        store.reused = len(done)
    on_done(len(done))
    todo = [index for index in range(len(cells)) if index not in done]
    for j, flown in (where or Cluster(None, 1)).run(fn, [(setup, *cells[index]) for index in todo]):
        index = todo[j]
        done[index], final = finish(index, flown)
        if store is not None and final:
            store.put(keys[index], msgspec.json.encode(done[index]))
        on_done(len(done))
    return [done[index] for index in range(len(cells))]
