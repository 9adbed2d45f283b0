"""The plug-in point: a researcher's own sharing rule, named "module:function".

A rule is a function (mav, replies, sigma) -> Share: given a MAV's id, its replies from every
indicator and the GPS noise, the points it shares (geomav.core.algorithms.Share), or none and why.
Finding it is the only import geomav does on a user's behalf, so it lives here, outside the core.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
from collections.abc import Callable

from geomav.errors import InputError

Rule = Callable[..., object]  # (mav: int, replies: list[Reply], sigma: float) -> Share


@functools.cache
def rule(spec: str) -> Rule:
    """The function a "module:function" spec names, looked for on sys.path and then in the working
    folder, where a researcher's rules usually are; InputError when it cannot be had."""
    module_name, _, function = spec.partition(":")
    if not module_name or not function:
        raise InputError(f"a plug-in algorithm is module:function, got {spec!r}")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise InputError(f"cannot import {module_name} for algorithm {spec}: {exc}") from None
    found = getattr(module, function, None)
    if not callable(found):
        raise InputError(f"{module_name} has no function {function} (algorithm {spec})")
    return found
