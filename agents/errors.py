"""The one error a user can cause: bad input. Anything else is a bug and shows its traceback."""

EXIT_INPUT = 2


class InputError(Exception):
    """Bad flags, unreadable or unwritable paths, malformed world, fault and mission files, corrupt
    or foreign recordings: the command stops with this one-line message and exit code 2."""
