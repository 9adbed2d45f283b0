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


def recording(path: Path | None, n: int, k: int, tmp: str) -> Path:
    """The recording given, or one flown for the benchmark (`geomav swarm --n N --algorithm 3 --m 5
    --k K`, a minute or two at n = 90) into tmp."""
    if path is not None:
        return path
    import subprocess

    path = Path(tmp) / "run.mcap"
    subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(n), "--algorithm", "3", "--m", "5",
                    "--k", str(k), "--out", str(path)], check=True, capture_output=True)
    return path
