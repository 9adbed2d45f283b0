"""The files a study leaves: its rows as CSV, everything as JSON."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path

import msgspec

from geomav.whole import whole


def write_csv(path: Path, rows: Sequence[msgspec.Struct], row_type: type[msgspec.Struct]) -> None:
    """One line per row, one column per field of row_type."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(row_type.__struct_fields__)
        writer.writerows([getattr(row, field) for field in row_type.__struct_fields__] for row in rows)


def write_json(path: Path, document: dict[str, object]) -> None:
    path.write_text(json.dumps(msgspec.to_builtins(document), indent=1))


def write_whole(path: Path, data: bytes) -> None:
    """The file whole or not at all (a study stopped midway leaves no half of it)."""
    with whole(path) as part:
        part.write_bytes(data)
