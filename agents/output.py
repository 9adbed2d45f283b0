"""The objects `--json` prints: each a Struct tagged with its kind and the version of its schema.

`geomav schema KIND` prints the JSON Schema of a kind, generated from its Struct; a change to one of
these Structs that is not an addition bumps OUTPUT_VERSION.
"""

from __future__ import annotations

import msgspec

OUTPUT_VERSION = 1


class Output(msgspec.Struct, kw_only=True, frozen=True, tag_field="kind"):
    """What every --json object carries: "kind" (its tag) and "version"."""

    version: int = OUTPUT_VERSION


class Error(Output, frozen=True, tag="error"):
    """A command that could not run: the one-line message and the exit code."""

    error: str
    exit_code: int


def dumps(output: Output) -> str:
    return msgspec.json.encode(output).decode()
