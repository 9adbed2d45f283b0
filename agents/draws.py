"""The one random generator: counter-based uniforms, a hash of the identifiers of each draw.

A draw depends on its identifiers alone (a seed and a stream, then counters such as step, MAV,
indicator, message id, purpose), never on which other draws were made or in what order, so a process
agent and the in-process engine draw the same values, and an offline tool can redraw any of them.
The hash is a fold of SplitMix64's finaliser over the words: integer arithmetic only, the same bits
on every machine. One implementation serves Python ints (one draw) and numpy uint64 arrays (many
draws, broadcast over the counters).
"""

from __future__ import annotations

from typing import Any, overload

import numpy as np

MASK = (1 << 64) - 1
_M1, _M2, _GOLDEN = 0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0x9E3779B97F4A7C15
_UNIT = 1.0 / (1 << 53)

# Streams: the first word of every draw, so that two uses of one seed never draw alike.
SENSE = 0x5E45E
LINKS = 0x11E45
RANSAC = 0x5A4C
LOOKALIKES = 0x100CA
PRIORS = 0xF1607  # a Monte Carlo mission's indicator error probabilities
DATAGRAMS = 0xDA7A  # the transport relays' fates
NEMESIS = 0x4E3E  # which agents a nemesis selector strikes
LIES = 0x11E5  # what liars make up
SPREAD = 0x5B7EAD  # each MAV's own p of each indicator, around the indicator's
STEPS = 0x57E95  # the authors' Figure 7: each step's p and its success by the model

Words = int | np.ndarray  # one word, or an array of them
# The array overloads return Any: a mix of int and array counters broadcasts to an array, but a
# signature that took both and promised an ndarray would overlap the all-int one unsoundly.


def _mix(x: Words) -> Words:
    """SplitMix64's finaliser: a bijection of 64-bit words that scrambles every bit."""
    x = ((x ^ (x >> 30)) * _M1) & MASK
    x = ((x ^ (x >> 27)) * _M2) & MASK
    return x ^ (x >> 31)


def words(values: object) -> np.ndarray:
    """Counters as uint64, for the vectorised form."""
    return np.asarray(values, dtype=np.uint64)


@overload
def extend(h: int, *counters: int) -> int: ...
@overload
def extend(h: Words, *counters: Words) -> Any: ...
def extend(h: Words, *counters: Words) -> Words:
    """The hash continued over more counters: extend(hash64(s, t, a), b) == hash64(s, t, a, b), so a
    caller that draws many values under one prefix hashes the prefix once."""
    for c in counters:
        h = _mix((h + ((c + 1) * _GOLDEN & MASK)) & MASK)
    return h


@overload
def hash64(seed: int, stream: int, *counters: int) -> int: ...
@overload
def hash64(seed: int, stream: int, *counters: Words) -> Any: ...
def hash64(seed: int, stream: int, *counters: Words) -> Words:
    """A 64-bit hash of (seed, stream, counters...), broadcast over array counters."""
    return extend(_mix((seed ^ stream) & MASK), *counters)


@overload
def to_unit(h: int) -> float: ...
@overload
def to_unit(h: np.ndarray) -> np.ndarray: ...
def to_unit(h: Words) -> float | np.ndarray:
    """A hash as a uniform in [0, 1): its top 53 bits, a multiple of 2**-53."""
    return (h >> 11) * _UNIT


@overload
def uniform(seed: int, stream: int, *counters: int) -> float: ...
@overload
def uniform(seed: int, stream: int, *counters: Words) -> Any: ...
def uniform(seed: int, stream: int, *counters: Words) -> float | np.ndarray:
    """A uniform in [0, 1) for each combination of the counters."""
    return to_unit(hash64(seed, stream, *counters))
