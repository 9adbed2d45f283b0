"""What holds across the package: one root for its exceptions, and the Literal types of fates and
milestones covering every value any recording holds."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from pathlib import Path
from typing import get_args

import pytest

import geomav
import geomav.bus
import geomav.worldgen
from geomav.analysis.history import load
from geomav.bus.records import Fate, Milestone
from geomav.errors import GeomavError

pytestmark = pytest.mark.fast

RECORDINGS = Path(__file__).parent.parent / "recordings"


def modules() -> set[str]:
    """Every module of the package: the three folders walked one by one, since the default editable
    install maps geomav.bus and geomav.worldgen onto folders that geomav's own path does not hold."""
    return {m.name for package in (geomav, geomav.bus, geomav.worldgen)
            for m in pkgutil.walk_packages(package.__path__, f"{package.__name__}.") if not m.name.endswith("__main__")}


def test_every_exception_of_the_package_is_a_geomav_error():
    found = {}
    for name in modules():
        for _, value in inspect.getmembers(importlib.import_module(name), inspect.isclass):
            if issubclass(value, BaseException) and value.__module__.startswith("geomav."):
                found[f"{value.__module__}.{value.__qualname__}"] = value
    # the three folders' own, whatever the install maps them with
    assert {"geomav.bus.io.telemetry.BadSample", "geomav.worldgen.model.WorldError", "geomav.errors.InputError"} \
        <= set(found)
    assert [name for name, cls in found.items() if not issubclass(cls, GeomavError)] == []


@pytest.mark.parametrize("golden", sorted(RECORDINGS.glob("golden-v*.mcap")), ids=lambda p: p.stem)
def test_the_fates_and_milestones_of_every_recording_are_of_their_types(golden):
    history = load(golden)
    assert {r.fate for _, r in history.received} <= set(get_args(Fate))
    assert {e.event for _, e in history.lifecycle} <= set(get_args(Milestone))
