"""How likely a receiver decodes a frame at a given SINR: ns-3's table-based error model, as ns-3 3.44
measured it on this machine (tests/benchmarks/ns3_oracle.py: two nodes, preamble detection off, no
fading, 200 B broadcasts, 1 000 or 400 a point). ns-3 treats interference exactly as noise, through
this same curve: a frame's chance is the product over its chunks (the stretches in which the same
frames overlap it) of the curve at each chunk's SINR, to the power of the chunk's share of the frame.

A curve is given by the SINRs (dB) at which 10, 50, 90 and 99 % of the frames got through, and is
interpolated linearly in logit(PDR) between them, extrapolated with the end slopes. Codes: OFDM by
its data bits per 20 MHz symbol (the same code at 10 MHz, 802.11p: its 6 Mb/s is 11a's 12), DSSS by
its rate.
"""

from __future__ import annotations

import numpy as np

QUANTILES = (0.1, 0.5, 0.9, 0.99)
CURVES: dict[str, dict[float, tuple[float, float, float, float]]] = {
    "ofdm": {24: (-0.82, -0.29, 0.42, 1.15),  # BPSK 1/2: 6 Mb/s at 20 MHz, 1 000 a point, 0.1 dB apart
             36: (0.73, 1.40, 2.30, 3.21),  # BPSK 3/4 (400 a point, 0.2 dB apart, as the rest but 48, 96, 216)
             48: (2.20, 2.73, 3.43, 4.20),  # QPSK 1/2
             72: (4.64, 5.21, 5.93, 6.60),  # QPSK 3/4
             96: (7.58, 8.22, 8.98, 9.94),  # 16-QAM 1/2
             144: (10.77, 11.37, 12.20, 13.05),  # 16-QAM 3/4
             192: (14.77, 15.43, 16.39, 17.23),  # 64-QAM 2/3
             216: (16.05, 16.75, 17.64, 18.70)},  # 64-QAM 3/4: 54 Mb/s
    "dsss": {1.0: (-5.92, -5.22, -4.22, -3.20),  # DBPSK, against ns-3's noise over 22 MHz
             2.0: (-1.58, -0.81, 0.38, 1.50),  # DQPSK
             5.5: (1.02, 1.84, 2.94, 3.97),  # CCK
             11.0: (4.03, 4.89, 5.95, 6.97)},
}


def _logit(p: np.ndarray | tuple[float, ...]) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    return np.log(p / (1 - p))


class Decoder:
    """The chance a frame of one code is decoded at an SINR (dB); threshold_db instead: a hard step
    (decoded at or above it, never below)."""

    def __init__(self, code: tuple[float, float, float, float], threshold_db: float | None = None) -> None:
        self.snr = np.asarray(code, dtype=float)
        self.logit = _logit(QUANTILES)
        self.threshold_db = threshold_db

    def success(self, sinr_db: np.ndarray) -> np.ndarray:
        sinr_db = np.asarray(sinr_db, dtype=float)
        if self.threshold_db is not None:
            return (sinr_db >= self.threshold_db).astype(float)
        x, y = self.snr, self.logit
        inside = np.interp(sinr_db, x, y)
        low = y[0] + (sinr_db - x[0]) * (y[1] - y[0]) / (x[1] - x[0])
        high = y[-1] + (sinr_db - x[-1]) * (y[-1] - y[-2]) / (x[-1] - x[-2])
        z = np.where(sinr_db < x[0], low, np.where(sinr_db > x[-1], high, inside))
        return 1 / (1 + np.exp(-np.clip(z, -700, 700)))


def decoder(rate_mbps: float, bits_per_symbol: int, threshold_db: float | None = None) -> Decoder:
    """The decoder of a rate (bits_per_symbol 0: DSSS)."""
    code = CURVES["dsss"][rate_mbps] if bits_per_symbol == 0 else CURVES["ofdm"][bits_per_symbol]
    return Decoder(code, threshold_db)
