import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from geomav.worldgen import default_indicators, generate

RECORDINGS = Path(__file__).parent.parent / "recordings"


def ring(centre, radius, angles_deg):
    return [(centre[0] + radius * math.cos(math.radians(a)), centre[1] + radius * math.sin(math.radians(a))) for a in angles_deg]


def geomav(*args, timeout=120, **kwargs):
    """The command line in its own process, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "geomav.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, **kwargs)


def swarm(tmp_path: Path, name: str, *args: str):
    """A swarm flown by the command line as run `name`: its --json result and its recording read back."""
    from geomav.analysis.history import load

    out = tmp_path / f"{name}.mcap"
    result = geomav("swarm", "--out", out, "--json", "--run", name, *args)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout), load(out)


def cli(capsys, *args) -> tuple[int, str, str]:
    """The command line in this process (no process needed): exit code, stdout, stderr."""
    from geomav.cli import main

    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def wait_for(condition, timeout: float, what: str, interval: float = 0.1):
    """Poll until condition() is true; fail naming what was waited for when the timeout passes."""
    end = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)
    return value


def agents_of(work: Path) -> list[int]:
    """The pids of the agent processes flying the mission in the parts folder work."""
    found = subprocess.run(["pgrep", "-f", "--", f"geomav.cli agent --mission {work}/"], capture_output=True,
                           text=True).stdout.split()
    return [int(p) for p in found]


@pytest.fixture
def world():
    return generate(seed=7, n=10, k=4, indicators=default_indicators(5), layout="coherent")
