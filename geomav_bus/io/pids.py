"""Whether the process a leftover is named by is gone: a network namespace, a temporary folder.

A process SIGKILLed with its parent stays a zombie until its new parent reaps it, which on some
hosts takes seconds; a zombie runs nothing, so it counts as gone.
"""

from __future__ import annotations

from pathlib import Path


def gone(pid: int) -> bool:
    """No such process, or a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return True
    return stat.rsplit(")", 1)[1].split()[0] in ("Z", "X")  # the name, in brackets, may hold anything
