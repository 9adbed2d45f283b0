"""The geomav command line: one module per verb, each parsing its flags and calling the package.

Only an InputError (bad flags or files, see geomav.errors) ends a command with a one-line message and
exit code 2; anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import sys

from geomav import __version__
from geomav.cli import (
    agent,
    audit,
    info,
    model,
    montecarlo,
    play,
    plot,
    schema,
    swarm,
    sweep,
    whatif,
    world,
)
from geomav.cli.args import Parser
from geomav.errors import EXIT_INPUT, EXIT_INTERRUPTED, InputError
from geomav.output import Error, dumps

VERBS = (swarm, world, info, audit, whatif, play, plot, sweep, montecarlo, model, schema, agent)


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
        print(f"geomav: error: {exc}", file=sys.stderr)
        if "--json" in argv:  # --json always gives one object
            print(dumps(Error(error=str(exc), exit_code=EXIT_INPUT)))
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("geomav: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
