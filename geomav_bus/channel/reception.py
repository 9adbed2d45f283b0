"""The receivers' side of the medium, as ns-3's PHY judges a frame: a receiver that is idle (not
transmitting, not locked on another frame) locks on a frame whose preamble it detects (power at
least preamble_dbm, SNR against noise and what else is on the air at least preamble_snr_db); it
senses the medium busy while it transmits, while it is locked, or while the energy it hears reaches
energy_dbm; a locked frame is decoded if its SINR stays at least the rate's threshold for its whole
length. No capture by default: a stronger frame arriving later is lost, as the locked one is if
the later one is too strong to decode it beside; with capture, a frame capture_margin_db stronger
takes the receiver over (ns-3's SimpleFrameCaptureModel)."""

from __future__ import annotations

import numpy as np

from geomav.bus.channel.settings import Channel

# why a (frame, receiver) pair ended as it did
DELIVERED, WEAK, FADED, COLLIDED, TRANSMITTING, OVERFLOW = range(6)
CAUSES = ("delivered", "too weak", "faded", "collided", "receiver transmitting", "queue overflow")
_LOCKED, _UNDECIDED = -2, -1

# The SINR (dB) a frame needs to be decoded, by modulation and coding: OFDM by its data bits per
# 20 MHz symbol (the same codes at 10 MHz), DSSS by its rate; about where ns-3's table-based error
# model decodes half the frames of a few hundred bytes.
SINR_DB: dict[str, dict[float, float]] = {
    "ofdm": {24: 1.0, 36: 3.0, 48: 4.0, 72: 6.5, 96: 9.5, 144: 12.5, 192: 17.0, 216: 18.5},
    "dsss": {1.0: -2.0, 2.0: 1.0, 5.5: 4.0, 11.0: 7.0}}


def sinr_threshold_db(channel: Channel, bits_per_symbol: int) -> float:
    """What a frame needs at this channel's rate (bits_per_symbol: 0 for DSSS)."""
    if channel.sinr_db is not None:
        return channel.sinr_db
    return SINR_DB["dsss"][channel.rate_mbps] if bits_per_symbol == 0 else SINR_DB["ofdm"][bits_per_symbol]


def mw(dbm: np.ndarray | float) -> np.ndarray:
    return np.power(10.0, np.asarray(dbm, dtype=float) / 10)


class Radios:
    """Every station's receiver while the MAC runs (frames by index, stations by index): the frame
    it is locked on, the energy it hears, whether it transmits; and what became of each frame at
    each station. rx_dbm[f, s]: frame f's power at station s (its sender's own: -inf)."""

    def __init__(self, channel: Channel, rx_dbm: np.ndarray, noise_dbm: float) -> None:
        self.rx = mw(rx_dbm)
        frames, stations = self.rx.shape
        self.noise = float(mw(noise_dbm))
        self.preamble, self.energy_busy = float(mw(channel.preamble_dbm)), float(mw(channel.energy_dbm))
        self.snr = float(mw(channel.preamble_snr_db))
        self.capture = float(mw(channel.capture_margin_db)) if channel.capture else None
        self.energy = np.zeros(stations)
        self.locked = np.full(stations, -1)
        self.candidate = np.full(stations, -1)  # the frame whose preamble it is detecting
        self.transmitting = np.zeros(stations, dtype=bool)
        self.fate = np.full((frames, stations), _UNDECIDED, dtype=np.int8)
        self.by = np.full((frames, stations), -1)  # the frame that cost it the receiver
        self.on_air: list[int] = []

    def busy(self) -> np.ndarray:
        return self.transmitting | (self.locked >= 0) | (self.energy >= self.energy_busy)

    def arrive(self, f: int) -> None:
        """Frame f reaches every station: its energy adds; an idle receiver starts to detect its
        preamble, or switches to it from a weaker one it had begun to detect (ns-3's preamble
        detection window); a locked one loses it (or, with capture, is taken over by it)."""
        p = self.rx[f]
        self.energy += p
        self.fate[f, self.transmitting] = TRANSMITTING
        strong = (p >= self.preamble) & ~self.transmitting
        self.fate[f, ~strong & ~self.transmitting] = WEAK  # FADED, if its mean was strong enough: see verdicts
        held = strong & (self.locked >= 0)
        if self.capture is not None:
            taken = held & (p >= self.rx[self.locked.clip(0), np.arange(p.size)] * self.capture)
            self._lose(self.locked, taken, f)
            self.locked[taken] = -1
            held &= ~taken
        self._lose(np.full(p.size, f), held, self.locked)
        free = strong & (self.locked < 0)
        switch = free & (self.candidate >= 0) & (p > self.rx[self.candidate.clip(0), np.arange(p.size)])
        self._lose(self.candidate, switch, f)
        start = free & ((self.candidate < 0) | switch)
        self._lose(np.full(p.size, f), free & ~start, self.candidate)
        self.candidate[start] = f
        self.on_air.append(f)

    def detect(self, f: int) -> None:
        """The end of f's preamble detection window: a receiver that was detecting it locks on it if
        its SNR against noise and the other frames on the air reaches preamble_snr_db."""
        mine = self.candidate == f
        p = self.rx[f]
        detected = mine & (p >= self.snr * (self.noise + self.energy - p))
        self.fate[f, detected] = _LOCKED
        self.locked[detected] = f
        lost = mine & ~detected
        if lost.any():
            others = np.asarray([g for g in self.on_air if g != f] or [f])
            self._lose(np.full(p.size, f), lost, others[np.argmax(self.rx[others], axis=0)])
        self.candidate[mine] = -1

    def _lose(self, frames: np.ndarray, where: np.ndarray, by: np.ndarray | int) -> None:
        """The frames (one per station) at the stations where: collided, by these."""
        stations = np.flatnonzero(where)
        self.fate[frames[stations], stations] = COLLIDED
        self.by[frames[stations], stations] = by if isinstance(by, int) else by[stations]

    def end(self, f: int) -> None:
        """Frame f leaves the air."""
        self.energy -= self.rx[f]
        np.maximum(self.energy, 0.0, out=self.energy)
        self.locked[self.locked == f] = -1
        self.candidate[self.candidate == f] = -1
        self.on_air.remove(f)


def verdicts(radios: Radios, start: np.ndarray, end: np.ndarray, mean_dbm: np.ndarray, sinr_db: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Each (frame, station) pair's cause (CAUSES) and the frame that cost it (-1: none), once the
    MAC has run: a locked frame is delivered if its SINR stays above sinr_db against the frames that
    overlap it, else it collided with the strongest of them; a frame never sent overflowed."""
    fate, by = radios.fate.copy(), radios.by.copy()
    fate[(fate == WEAK) & (mean_dbm >= 10 * np.log10(radios.preamble))] = FADED
    need = float(mw(sinr_db))
    sent = np.flatnonzero(~np.isnan(start))
    fate[np.isnan(start)] = OVERFLOW
    for f in sent:
        locked = np.flatnonzero(fate[f] == _LOCKED)
        if locked.size == 0:
            continue
        overlap = sent[(start[sent] < end[f]) & (end[sent] > start[f]) & (sent != f)]
        if overlap.size == 0:
            fate[f, locked] = DELIVERED
            continue
        instants = np.concatenate(([start[f]], start[overlap][start[overlap] > start[f]]))
        active = (start[overlap][None, :] <= instants[:, None]) & (end[overlap][None, :] > instants[:, None])
        powers = radios.rx[np.ix_(overlap, locked)]
        worst = (active.astype(float) @ powers).max(axis=0)
        ok = radios.rx[f, locked] >= need * (radios.noise + worst)
        fate[f, locked[ok]] = DELIVERED
        fate[f, locked[~ok]] = COLLIDED
        by[f, locked[~ok]] = overlap[np.argmax(powers[:, ~ok], axis=0)]
    fate[fate == _UNDECIDED] = WEAK  # never reached (a station that is no receiver of it)
    return fate, by
