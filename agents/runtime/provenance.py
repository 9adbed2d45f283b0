"""Where a recording was made: the software and the machine, so that a result that differs between
two machines can be traced to what differs between them."""

from __future__ import annotations

import ctypes
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import numpy as np

from geomav import __version__

_OPENBLAS_CONFIG = ("scipy_openblas_get_config64_", "openblas_get_config64_", "openblas_get_config")


def _git_commit() -> str:
    """The checkout's commit (with -dirty for local changes) when geomav runs from one, else ''."""
    root = Path(__file__).resolve().parents[2]  # agents/runtime/provenance.py in a checkout
    if not (root / ".git").exists():
        return ""
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=40"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.split(":")[0].strip() in ("model name", "Hardware", "Model"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _blas() -> str:
    """The BLAS numpy loaded, with the kernel OpenBLAS chose for this CPU when it says."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        maps = ""
    for path in sorted({line.split()[-1] for line in maps.splitlines() if "openblas" in line.lower()}):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _OPENBLAS_CONFIG:
            if hasattr(lib, name):
                getter = getattr(lib, name)
                getter.restype = ctypes.c_char_p
                return " ".join(getter().decode(errors="replace").split())
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        return f"{blas.get('name', '?')} {blas.get('version', '?')}"
    except (TypeError, KeyError):
        return "unknown"


def _version(distribution: str) -> str:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return "not installed"


def provenance() -> dict[str, str]:
    return {
        "geomav": __version__,
        "git": _git_commit(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "zenoh": _version("eclipse-zenoh"),
        "msgspec": _version("msgspec"),
        "mcap": _version("mcap"),
        "os": platform.platform(),
        "cpu": _cpu(),
        "blas": _blas(),
    }
