"""A study's finished cells on disk, so that a study stopped halfway (Ctrl-C, a crash, a lost
cluster) starts again where it was: each cell's result in a file of the study's cells folder, named
by a hash of the cell's settings and the geomav version. A changed setting changes the names of
the cells it touches, and only of those; a result is written whole (to a temporary file, then
renamed) or not at all."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import msgspec

from geomav import __version__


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
