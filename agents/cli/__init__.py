"""The geomav command line: one module per verb, each parsing its flags and calling the package.

An InputError (bad flags or files, see geomav.errors) ends a command with a one-line message and exit
code 2, a WriteError (a file that cannot be written) with one and exit code 1; anything else is a bug
and shows its traceback.
"""

from __future__ import annotations

import sys

from geomav import __version__
from geomav.cli import (
    agent,
    audit,
    channel,
    check,
    filter,
    info,
    merge,
    model,
    montecarlo,
    play,
    plot,
    recover,
    report,
    router,
    schema,
    swarm,
    sweep,
    watch,
    whatif,
    world,
)
from geomav.cli.args import Parser
from geomav.errors import EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED, ClusterLost, HostExhausted, InputError, WriteError
from geomav.output import Error, dumps

VERBS = (swarm, world, info, filter, audit, check, report, whatif, play, watch, plot, merge, recover, router, sweep,
         montecarlo, model, channel, schema, agent)


def build_parser() -> Parser:
    parser = Parser(prog="geomav", description="A Zenoh message-bus emulator of MAV swarms that navigate by "
                                               "fallible place recognition; every exchange recorded to MCAP.")
    parser.add_argument("--version", action="version", version=f"geomav {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for verb in VERBS:
        verb.add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser().parse_args(argv)
        return args.verb(args)
    except InputError as exc:
        return _error(argv, str(exc), EXIT_INPUT)
    except (WriteError, ClusterLost, HostExhausted) as exc:  # a full disk, a lost cluster: what was done stays
        return _error(argv, str(exc), EXIT_FAILED)
    except KeyboardInterrupt:
        return _error(argv, "interrupted", EXIT_INTERRUPTED)


def _error(argv: list[str], message: str, code: int) -> int:
    """One line on stderr and, since --json always gives one object, an error object on stdout."""
    print(f"geomav: {'error: ' if code == EXIT_INPUT else ''}{message}", file=sys.stderr)
    if "--json" in argv:
        print(dumps(Error(error=message, exit_code=code)))
    return code
