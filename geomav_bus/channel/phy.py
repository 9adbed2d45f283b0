"""The 802.11 PHYs a broadcast may be sent on: their timing (IEEE 802.11-2016, as ns-3 3.44 has it)
and a frame's airtime from the bytes its sender handed to the radio."""

from __future__ import annotations

import math

import msgspec

# What a UDP broadcast carries beyond its payload: UDP 8, IPv4 20, LLC/SNAP 8, MAC header 24, FCS 4.
OVERHEAD_BYTES = 64
_SERVICE_AND_TAIL_BITS = 16 + 6  # OFDM: the SERVICE field and the tail, coded with the PSDU


class Phy(msgspec.Struct, frozen=True):
    """One standard's timing, in µs, and its rates: Mb/s to data bits per OFDM symbol (DSSS: the
    symbol is 0 and the PSDU goes at the rate itself)."""

    name: str
    slot_us: float
    sifs_us: float
    preamble_us: float  # preamble and PLCP header, and 11g's 6 µs signal extension
    symbol_us: float
    bandwidth_hz: float
    frequency_hz: float
    cw_min: int
    rates: dict[float, int]

    def difs_us(self, aifsn: int = 2) -> float:
        """The idle time a station waits before it counts down or sends: SIFS + aifsn slots (DIFS: 2)."""
        return self.sifs_us + aifsn * self.slot_us


_OFDM_20 = {6.0: 24, 9.0: 36, 12.0: 48, 18.0: 72, 24.0: 96, 36.0: 144, 48.0: 192, 54.0: 216}
PHYS = {
    "80211a": Phy("80211a", 9.0, 16.0, 20.0, 4.0, 20e6, 5.18e9, 15, _OFDM_20),
    # ns-3 gives an ad hoc 11g station the long slot (20 µs) unless short slots are set
    "80211g": Phy("80211g", 20.0, 10.0, 26.0, 4.0, 20e6, 2.412e9, 15, _OFDM_20),
    "80211p": Phy("80211p", 13.0, 32.0, 40.0, 8.0, 10e6, 5.86e9, 15,
                  {3.0: 24, 4.5: 36, 6.0: 48, 9.0: 72, 12.0: 96, 18.0: 144, 24.0: 192, 27.0: 216}),
    "80211b": Phy("80211b", 20.0, 10.0, 192.0, 0.0, 22e6, 2.412e9, 31, {1.0: 0, 2.0: 0, 5.5: 0, 11.0: 0}),
}


def psdu_bytes(payload: int, overhead: int = OVERHEAD_BYTES) -> int:
    """The bytes on the air for a payload of this many bytes."""
    return payload + overhead


def airtime_us(phy: Phy, rate_mbps: float, payload: int, overhead: int = OVERHEAD_BYTES) -> float:
    """How long a broadcast of payload bytes occupies the medium: preamble and header, then the
    PSDU in whole OFDM symbols (DSSS: in whole µs at the rate, as ns-3 rounds it)."""
    bits = 8 * psdu_bytes(payload, overhead)
    if phy.symbol_us == 0:
        return phy.preamble_us + math.ceil(bits / rate_mbps)
    return phy.preamble_us + phy.symbol_us * math.ceil((bits + _SERVICE_AND_TAIL_BITS) / phy.rates[rate_mbps])


def noise_dbm(phy: Phy, noise_figure_db: float) -> float:
    """Thermal noise over the channel's bandwidth at 290 K, plus the receiver's noise figure."""
    return -174.0 + 10 * math.log10(phy.bandwidth_hz) + noise_figure_db
