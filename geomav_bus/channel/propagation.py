"""What reaches a receiver of a transmission: the mean power by path loss (log-distance, free space
or two-ray ground, as ns-3's loss models), then Nakagami-m fading drawn per (transmission,
receiver), a chain like ns-3's PropagationLossModel::SetNext. Vectorised over pairs."""

from __future__ import annotations

import math

import numpy as np

from geomav import draws
from geomav.bus.channel.settings import Channel

SPEED_OF_LIGHT_M_S = 299_792_458.0
_ATTEMPTS = 24  # Marsaglia-Tsang accepts an attempt with probability > 0.95: 24 failures never happen
_NORMAL_1, _NORMAL_2, _ACCEPT, _BOOST = range(4)  # purposes of the uniforms of one attempt


def log_distance_db(d: np.ndarray, exponent: float, reference_m: float, reference_db: float) -> np.ndarray:
    """ns-3's LogDistancePropagationLossModel: the reference loss within the reference distance."""
    return reference_db + 10 * exponent * np.log10(np.maximum(d, reference_m) / reference_m)


def free_space_db(d: np.ndarray, frequency_hz: float) -> np.ndarray:
    """Friis, with ns-3's floor: no gain closer than where the loss would turn negative."""
    wavelength = SPEED_OF_LIGHT_M_S / frequency_hz
    return np.maximum(0.0, 20 * np.log10(4 * math.pi * np.maximum(d, 1e-9) / wavelength))


def two_ray_db(d: np.ndarray, frequency_hz: float, height_m: float) -> np.ndarray:
    """ns-3's TwoRayGroundPropagationLossModel with both antennas at height_m: Friis up to the
    crossover distance 4 pi h h / lambda, d^4 beyond it."""
    wavelength = SPEED_OF_LIGHT_M_S / frequency_hz
    crossover = 4 * math.pi * height_m * height_m / wavelength
    far = 40 * np.log10(np.maximum(d, 1e-9)) - 20 * math.log10(height_m * height_m)
    return np.where(d <= crossover, free_space_db(d, frequency_hz), far)


def mean_dbm(channel: Channel, frequency_hz: float, d: np.ndarray) -> np.ndarray:
    """The mean received power at distance d: the transmit power less the path loss."""
    if channel.propagation == "free-space":
        loss = free_space_db(d, frequency_hz)
    elif channel.propagation == "two-ray":
        loss = two_ray_db(d, frequency_hz, channel.altitude_m)
    else:
        loss = log_distance_db(d, channel.exponent, channel.reference_distance_m, channel.reference_loss_db)
    return channel.tx_power_dbm - loss


def nakagami_m(channel: Channel, d: np.ndarray) -> np.ndarray:
    """The shape of the fading at each distance, by ns-3's three bands."""
    (m0, m1, m2), (d1, d2) = channel.nakagami_m, channel.nakagami_distances_m
    return np.where(d < d1, m0, np.where(d < d2, m1, m2))


def gamma_unit(keys: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Gamma(shape, 1) variates, one per key (uint64 hashes of what each draw is for), from
    counter-based uniforms: Marsaglia and Tsang's method, boosted below shape 1 (G(a) = G(a + 1)
    U^(1/a)); the same values on every machine, whatever else was drawn."""
    if keys.ndim != 1:
        return gamma_unit(keys.ravel(), np.broadcast_to(shape, keys.shape).ravel()).reshape(keys.shape)
    a = np.where(shape < 1, shape + 1, shape)
    c3 = a - 1 / 3
    c = 1 / np.sqrt(9 * c3)
    out = np.full(keys.shape, np.nan)
    todo = np.ones(keys.shape, dtype=bool)
    for attempt in range(_ATTEMPTS):
        k = keys[todo]
        u1, u2, u3 = (draws.to_unit(draws.extend(k, attempt, p)) for p in (_NORMAL_1, _NORMAL_2, _ACCEPT))
        z = np.sqrt(-2 * np.log1p(-u1)) * np.cos(2 * math.pi * u2)
        v = (1 + c[todo] * z) ** 3
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = (v > 0) & (np.log1p(-u3) < 0.5 * z * z + c3[todo] * (1 - v + np.log(v)))
        index = np.flatnonzero(todo)[ok]
        out[index] = (c3[todo] * v)[ok]
        todo[index] = False
        if not todo.any():
            break
    boost = draws.to_unit(draws.extend(keys, _ATTEMPTS, _BOOST))
    return np.where(shape < 1, out * (1 - boost) ** (1 / shape), out)


def received_dbm(channel: Channel, frequency_hz: float, d: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray,
                                                                                                np.ndarray]:
    """The mean and the received power (dBm) at distance d, faded by the draws keyed by keys (one per
    pair); with no fading both are the mean."""
    mean = mean_dbm(channel, frequency_hz, d)
    if channel.fading == "none":
        return mean, mean
    m = nakagami_m(channel, d)
    gain = gamma_unit(keys, m) / m  # power ~ Gamma(m, mean / m): unit mean
    return mean, mean + 10 * np.log10(np.maximum(gain, 1e-300))
