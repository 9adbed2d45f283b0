"""ns-3 beside geomav's medium: the same scenarios (positions, sizes, send instants) through ns3_oracle.py
in the interpreter that has the `ns3` wheel, for bench_ns3 and the tests of the ns3 tier.

That interpreter is $GEOMAV_NS3_PYTHON, else .ns3-venv/bin/python at the repository's root
(python3 -m venv .ns3-venv && .ns3-venv/bin/pip install ns3: about 2 minutes, 520 MB)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path
from typing import Any

from geomav.bus.medium import Listener, Transmission

ROOT = Path(__file__).resolve().parents[2]
ORACLE = Path(__file__).with_name("ns3_oracle.py")
CRASHED = 139  # cppyy's compiler segfaults now and then (about 1 process in 100): the same input runs again


def ns3_python() -> Path | None:
    """The interpreter with ns-3, if there is one."""
    path = Path(os.environ.get("GEOMAV_NS3_PYTHON", ROOT / ".ns3-venv" / "bin" / "python"))
    return path if path.exists() else None


def run(python: Path, settings: dict[str, Any], runs: list[dict[str, Any]], timeout_s: float = 900) -> list[float]:
    """Each run's PDR by ns-3, the oracle run again if it crashed (at most three times)."""
    scenario = json.dumps({**settings, "runs": runs})
    for _ in range(3):
        done = subprocess.run([str(python), str(ORACLE), "--timeout", str(timeout_s)], input=scenario,
                              capture_output=True, text=True, timeout=timeout_s + 60)
        if done.returncode != CRASHED:
            break
    if done.returncode != 0:
        raise RuntimeError(f"ns3_oracle exited {done.returncode}: {done.stderr.strip().splitlines()[-1:]}")
    return [float(r["pdr"]) for r in json.loads(done.stdout)["runs"]]


def as_run(sent: list[Transmission], to: list[Listener], seed: int) -> dict[str, Any]:
    """One oracle run of these transmissions: the listeners are the nodes, each sender among them."""
    node = {lst.agent: i for i, lst in enumerate(to)}
    return {"seed": seed, "positions": [[lst.pos[0], lst.pos[1], 0.0] for lst in to if lst.pos is not None],
            "sends": [{"sender": node[t.sender], "at_s": t.at, "size": t.size} for t in sent]}
