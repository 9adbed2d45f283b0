"""Logarithm, sine and cosine that give the same bits on every machine.

numpy's log, sin and cos, and libm's behind `math`, pick SIMD or FMA code paths by CPU, so their
last bits differ between, say, an AVX-512 Xeon and an AMD EPYC, and so would worlds, GPS fixes and
the decisions made from them. These are built from frexp, rint, +, -, * and / alone, which IEEE 754
rounds identically everywhere; they are accurate to a few units in the last place. Arrays in,
arrays out (0-d for a scalar).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

# Constants split in two (as fdlibm does) so that k * _HI is exact for the |k| < 2**20 used here.
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_PIO2_HI, _PIO2_LO = 1.57079632673412561417e+00, 6.07710050650619224932e-11
_TWO_OVER_PI = 2.0 / math.pi
_SQRT_HALF = math.sqrt(0.5)
# Series truncated where the next term is below 1e-17 of the result on the reduced range.
_ATANH = [1.0 / (2 * j + 1) for j in range(11)]  # log m = 2 atanh s, |s| <= 0.172
_SIN = [(-1) ** j / math.factorial(2 * j + 1) for j in range(10)]  # |r| <= pi/4
_COS = [(-1) ** j / math.factorial(2 * j) for j in range(10)]


def _horner(x: np.ndarray, coefficients: list[float]) -> np.ndarray:
    acc = np.full_like(x, coefficients[-1])
    for c in reversed(coefficients[:-1]):
        acc = acc * x + c
    return acc


def log(x: ArrayLike) -> np.ndarray:
    """Natural logarithm of positive x: x = m 2^e with m in [sqrt(1/2), sqrt(2)), log m by series."""
    m, e = np.frexp(np.asarray(x, dtype=np.float64))
    low = m < _SQRT_HALF
    m = np.where(low, 2.0 * m, m)
    k = (e - low).astype(np.float64)
    s = (m - 1.0) / (m + 1.0)
    return k * _LN2_HI + (k * _LN2_LO + 2.0 * s * _horner(s * s, _ATANH))


def cos_sin(x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """(cos x, sin x) for |x| < 1e5 radians: reduced by multiples of pi/2, then by series."""
    x = np.asarray(x, dtype=np.float64)
    k = np.rint(x * _TWO_OVER_PI)
    r = (x - k * _PIO2_HI) - k * _PIO2_LO
    r2 = r * r
    s, c = r * _horner(r2, _SIN), _horner(r2, _COS)
    quadrant = k.astype(np.int64) & 3
    return np.choose(quadrant, [c, -s, -c, s]), np.choose(quadrant, [s, c, -s, -c])


def unit(angle: float) -> tuple[float, float]:
    """(cos angle, sin angle) as Python floats."""
    c, s = cos_sin(angle)
    return float(c), float(s)
