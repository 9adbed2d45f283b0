"""What every benchmark's --smoke shares: seconds and tiny sizes through the same code, so that CI can
run each one (tests/benchmarks/smoke.sh) and a benchmark that no longer runs, or no longer measures
anything, fails there instead of rotting unnoticed."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parse(parser: argparse.ArgumentParser, **tiny: object) -> argparse.Namespace:
    """The arguments; with --smoke, `tiny` are the defaults (a flag given explicitly still wins)."""
    parser.add_argument("--smoke", action="store_true", help="seconds and tiny sizes: that it still runs and measures")
    if parser.parse_known_args()[0].smoke:
        parser.set_defaults(**tiny)
    return parser.parse_args()


def check(happened: object, what: str) -> None:
    """Exit non-zero, saying what, when the measured thing did not happen: a figure of nothing is none."""
    if not happened:
        raise SystemExit(f"{Path(sys.argv[0]).name}: {what}")
