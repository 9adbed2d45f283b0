"""geomav's exceptions, under one root, and the exit codes. Bad input, InputError, is the one error
a user can cause; anything that is no GeomavError is a bug and shows its traceback."""

from __future__ import annotations

from pathlib import Path

EXIT_FAILED = 1  # the run or the command failed (a WriteError, say)
EXIT_INPUT = 2  # bad input (an InputError)
EXIT_STARTUP = 3  # an agent did not see the whole swarm within its startup timeout
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM, as shells report SIGINT


class GeomavError(Exception):
    """The root of geomav's own exceptions: what a caller catches to tell geomav's errors from bugs."""


class InputError(GeomavError):
    """Bad flags, unreadable or unwritable paths, malformed world, fault and mission files, corrupt
    or foreign recordings: the command stops with this one-line message and exit code 2."""


class WriteError(GeomavError):
    """A file geomav records to could not be written (a full disk, a vanished folder, a read-only
    mount): not a bug, but the run failed; the command says the path and the cause in one line and
    exits 1, and what was written before stays readable."""


class HostExhausted(GeomavError):
    """This host ran out of what a run needs before it began (free loopback ports): not bad input, not a
    bug; the command says which in one line and exits 1, nothing started."""


class ClusterLost(GeomavError):
    """A study's Dask scheduler went away midway: the study stops, exit 1, its finished cells kept
    for the same command to resume from."""


class Interrupted(GeomavError):
    """An agent's process was told to stop (SIGTERM, SIGINT): its flight ends, its recording stays."""


class StartupTimeout(GeomavError):
    """An agent could not open its session, or see the whole swarm, within its startup timeout."""


def read_file(path: str | Path, what: str, error: type[InputError] = InputError) -> bytes:
    """The bytes of a file the user named (what: "world file", ...); error, one line, if it cannot be read."""
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
