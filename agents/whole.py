"""A file written whole or not at all: written beside its path, handed to the disk, then renamed onto
it. A full disk, a Ctrl-C or a crash leaves the file as it was before and no part of the new one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from geomav.errors import WriteError


@contextlib.contextmanager
def whole(path: Path) -> Iterator[Path]:
    """The part file to write path's new content to; once the block ends, it replaces path. An
    OSError is a WriteError naming path (one line); anything that stops the block removes the part."""
    part = path.with_name(f".{path.name}.part")
    try:
        yield part
        with open(part, "rb+") as f:
            os.fsync(f.fileno())
        os.replace(part, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            part.unlink()
        if isinstance(exc, OSError):
            raise WriteError(f"cannot write {path}: {exc.strerror or exc}") from None
        raise
