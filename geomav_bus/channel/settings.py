"""The settings of the shared radio medium: a fault file's `[channel]` table, validated.

Defaults are ns-3 3.44's (YansWifiChannelHelper::Default, WifiPhy and the preamble detection model,
a non-QoS ad hoc station at 6 Mb/s), so that a user can build the same scenario in ns-3 and compare.
The `uav` preset is for air-to-air links between multirotors: about free-space path loss (exponent
2.0, Erdemir et al., arXiv 2306.08474; 2.0-2.6 measured air-to-ground, Yanmaz et al.) with
Nakagami-m fading of m = 1.5 (fitted air-to-ground at 5 GHz, Yanmaz, Kuschnig and Bettstetter,
INFOCOM 2013); see docs/channel.md.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import msgspec

from geomav.bus.channel.phy import OVERHEAD_BYTES, PHYS
from geomav.errors import InputError

Propagation = Literal["log-distance", "free-space", "two-ray"]
Fading = Literal["none", "nakagami"]
Access = Literal["dcf", "ac_bk", "ac_be", "ac_vi", "ac_vo"]
# EDCA's default parameter sets (IEEE 802.11-2016, Table 9-155; Table 9-156 for 802.11p, outside a
# BSS): per access category, CWmin from the PHY's aCWmin (cw + 1 halved or quartered, less one) and
# AIFSN. A broadcast is never retried, so CWmax and the TXOP limit never act. DCF: CWmin, DIFS.
_EDCA = {"dcf": (1, 2), "ac_bk": (1, 7), "ac_be": (1, 3), "ac_vi": (2, 2), "ac_vo": (4, 2)}
_EDCA_OCB = {"dcf": (1, 2), "ac_bk": (1, 9), "ac_be": (1, 6), "ac_vi": (2, 3), "ac_vo": (4, 2)}


CHANNEL_ALONE = "the shared channel replaces the link model: no loss, latency, partition or range with it"


class ChannelError(InputError):
    """A `[channel]` table or flag that cannot be used; its message is one line."""


class Channel(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """One shared 802.11 broadcast channel: the PHY (standard, rate, power, noise figure), the
    propagation (path loss, then fading), the receivers (preamble detection, carrier sense, SINR,
    capture) and the MAC (contention window, AIFSN, queue). Distances in m, powers in dBm."""

    standard: str = "80211a"
    rate_mbps: float = 6.0
    tx_power_dbm: float = 16.0206
    noise_figure_db: float = 7.0
    propagation: Propagation = "log-distance"
    exponent: float = 3.0
    reference_distance_m: float = 1.0
    reference_loss_db: float = 46.6777
    altitude_m: float = 30.0  # every MAV's antenna height, for two-ray ground reflection
    fading: Fading = "none"
    nakagami_m: tuple[float, float, float] = (1.5, 0.75, 0.75)  # ns-3's m0, m1, m2
    nakagami_distances_m: tuple[float, float] = (80.0, 200.0)  # ns-3's Distance1, Distance2
    preamble_detection: bool = True  # False: ns-3's DisablePreambleDetectionModel
    preamble_dbm: float = -82.0  # the weakest frame a receiver detects (ns-3's MinimumRssi)
    preamble_snr_db: float = 4.0
    sensitivity_dbm: float = -101.0  # without preamble detection, the weakest it syncs on (RxSensitivity)
    energy_dbm: float = -62.0  # carrier sense by energy, of what a receiver is not locked on
    # how a station senses the air busy: "ns3" as ns-3's PHY does, a frame once its 4 µs preamble
    # detection window has ended there, while the air holds cca_sensitivity_dbm (ns-3's CcaSensitivity;
    # energy_dbm if lower); "energy": a frame from its start, at energy_dbm (geomav before records
    # version 15, which those recordings are read back with)
    sensing: Literal["ns3", "energy"] = "ns3"
    cca_sensitivity_dbm: float = -82.0
    sinr_db: float | None = None  # a hard SINR threshold for decoding; None: the rate's curve (decoding)
    capture: bool = False
    capture_margin_db: float = 5.0
    access: Access = "dcf"  # how a station contends: DCF (non-QoS, ns-3's ad hoc default) or an EDCA category
    cw_min: int | None = None  # None: the access category's, from the standard's (15 OFDM, 31 DSSS)
    aifsn: int | None = None  # None: the access category's (DCF: DIFS = SIFS + 2 slots)
    overhead_bytes: int = OVERHEAD_BYTES
    queue_frames: int = 500  # ns-3's WifiMacQueue MaxSize
    max_delay_ms: float = 500.0  # ns-3's WifiMacQueue MaxDelay: a frame older than this is dropped
    send_jitter_ms: float = 10.0  # a MAV hands each broadcast to its radio U[0, this] late (RFC 5148); 0: at once
    tdma_slot_ms: float | None = None  # each MAV u hands its round's messages over u slots into it (then its jitter)
    signature_bytes: int = 0  # what a signature adds to each frame (--secure sets it; see RunParams.check)

    @property
    def cw(self) -> int:
        """The contention window a broadcast draws its backoff from, {0, ..., cw} slots."""
        if self.cw_min is not None:
            return self.cw_min
        return (PHYS[self.standard].cw_min + 1) // self._edca[0] - 1

    @property
    def aifs_slots(self) -> int:
        """The slots after SIFS a station waits idle before it counts down or sends (AIFSN)."""
        return self._edca[1] if self.aifsn is None else self.aifsn

    @property
    def _edca(self) -> tuple[int, int]:
        return (_EDCA_OCB if self.standard == "80211p" else _EDCA)[self.access]

    def check(self) -> Channel:
        """Raise ChannelError (one line) on any value that makes no sense."""
        if self.standard not in PHYS:
            raise ChannelError(f"channel: unknown standard {self.standard!r} (one of {', '.join(PHYS)})")
        rates = PHYS[self.standard].rates
        if self.rate_mbps not in rates:
            raise ChannelError(f"channel: {self.standard} has no rate {self.rate_mbps:g} Mb/s "
                               f"(one of {', '.join(f'{r:g}' for r in rates)})")
        finite = {k: v for k, v in msgspec.structs.asdict(self).items() if isinstance(v, float)}
        for name, value in finite.items():
            if not math.isfinite(value):
                raise ChannelError(f"channel: {name} must be finite, got {value}")
        positive = {"reference_distance_m": self.reference_distance_m, "altitude_m": self.altitude_m,
                    "max_delay_ms": self.max_delay_ms, "queue_frames": self.queue_frames}
        for name, value in positive.items():
            if value <= 0:
                raise ChannelError(f"channel: {name} must be positive, got {value}")
        if self.send_jitter_ms < 0:
            raise ChannelError(f"channel: send_jitter_ms must be >= 0, got {self.send_jitter_ms}")
        if self.tdma_slot_ms is not None and not (math.isfinite(self.tdma_slot_ms) and self.tdma_slot_ms > 0):
            raise ChannelError(f"channel: tdma_slot_ms must be positive, got {self.tdma_slot_ms}")
        if self.exponent < 1:
            raise ChannelError(f"channel: exponent must be >= 1, got {self.exponent}")
        if min(self.nakagami_m) < 0.5:
            raise ChannelError(f"channel: Nakagami m must be >= 0.5, got {min(self.nakagami_m)}")
        d1, d2 = self.nakagami_distances_m
        if not 0 < d1 <= d2:
            raise ChannelError(f"channel: nakagami_distances_m must be 0 < d1 <= d2, got {d1}, {d2}")
        if self.cw < 1 or self.aifs_slots < 1 or min(self.overhead_bytes, self.signature_bytes,
                                                      self.capture_margin_db) < 0:
            raise ChannelError("channel: need cw_min >= 1, aifsn >= 1, overhead_bytes, signature_bytes and "
                               "capture_margin_db >= 0")
        return self


PRESETS: dict[str, dict[str, Any]] = {
    "ns3": {},
    "uav": {"exponent": 2.0, "fading": "nakagami", "nakagami_m": (1.5, 1.5, 1.5)},
}


def channel_of(table: dict[str, Any], where: str = "channel") -> Channel:
    """A channel from a table (a fault file's `[channel]`, or flags), on top of its `preset`
    (ns3, the default, or uav); ChannelError, one line naming where, if it is not one."""
    table = dict(table)
    preset = table.pop("preset", "ns3")
    if preset not in PRESETS:
        raise ChannelError(f"{where}: unknown preset {preset!r} (one of {', '.join(PRESETS)})")
    try:
        return msgspec.convert({**PRESETS[preset], **table}, Channel).check()
    except msgspec.ValidationError as exc:
        raise ChannelError(f"{where}: {exc}") from None


def sending(text: str) -> dict[str, Any]:
    """When the MAVs hand their messages to the radio, as a flag says it: MS (uniform in [0, MS];
    0: at once) or tdma:SLOT_MS (each in its own slot), as [channel] keys; ChannelError if neither."""
    try:
        slotted = text.startswith("tdma:")
        value = float(text[5:] if slotted else text)
        if not math.isfinite(value) or value < 0 or (slotted and value == 0):
            raise ValueError
    except ValueError:
        raise ChannelError(f"not a jitter in ms (>= 0) nor tdma:SLOT_MS (> 0): {text!r}") from None
    if slotted:
        return {"tdma_slot_ms": value, "send_jitter_ms": 0.0}
    return {"send_jitter_ms": value, "tdma_slot_ms": None}
