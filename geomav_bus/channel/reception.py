"""The receivers' side of the medium, as ns-3's PHY judges a frame: a receiver that is idle (not
transmitting, not locked on another frame) locks on a frame whose preamble it detects (power at
least preamble_dbm, SNR against noise and what else is on the air at least preamble_snr_db); it
senses the medium busy while it transmits, while it is locked, or while the energy of the frames whose
preamble detection window has ended there reaches cca_sensitivity_dbm (or energy_dbm, if lower): ns-3
flags CCA busy only as that 4 µs window ends, whatever the energy, and from then on for as long as the
air holds that much (a station whose wait ends inside the window sends, and its reception is lost).
(Sensing "energy", as geomav did before records version 15: busy from a frame's start while the
energy reaches energy_dbm.) A locked frame is decoded, as it ends, with the chance its SINR gives it chunk by chunk
(decoding), and a receiver that could not decode it waits EIFS. No capture by default: a stronger
frame arriving later is lost, as the locked one is if the later one is too strong to decode it
beside; with capture, a frame capture_margin_db stronger takes the receiver over (ns-3's
SimpleFrameCaptureModel)."""

from __future__ import annotations

import numpy as np

from geomav.bus.channel.decoding import Decoder
from geomav.bus.channel.settings import Channel

# why a (frame, receiver) pair ended as it did
DELIVERED, WEAK, FADED, COLLIDED, TRANSMITTING, OVERFLOW = range(6)
CAUSES = ("delivered", "too weak", "faded", "collided", "receiver transmitting", "queue overflow")
LOSSES = ("weak", "faded", "collided", "transmitting", "overflow")  # CAUSES[1:] as a study's columns name them
_BY = " with "  # a collision's reason names the sender that cost it: "collided with 3"


def reason(cause: int, by: int | None = None) -> str:
    """Why a frame was lost, as a record says it: its cause, and for a collision who cost it."""
    return CAUSES[cause] + (f"{_BY}{by}" if cause == COLLIDED and by is not None else "")


def cause_of(why: str) -> str:
    """The cause a lost frame's reason names (CAUSES)."""
    return why.split(_BY)[0]
_LOCKED, _UNDECIDED = -2, -1


def mw(dbm: np.ndarray | float) -> np.ndarray:
    return np.power(10.0, np.asarray(dbm, dtype=float) / 10)


class Radios:
    """Every station's receiver while the MAC runs (frames by index, stations by index): the frame
    it is locked on, the energy it hears, whether it transmits; and what became of each frame at
    each station. rx_dbm[f, s]: frame f's power at station s (its sender's own: -inf)."""

    def __init__(self, channel: Channel, rx_dbm: np.ndarray, noise_dbm: float, decoder: Decoder,
                 u: np.ndarray) -> None:
        self.rx = mw(rx_dbm)
        self.decoder, self.u = decoder, u
        frames, stations = self.rx.shape
        self.noise = float(mw(noise_dbm))
        detecting = channel.preamble_detection  # without, ns-3 syncs on whatever reaches its sensitivity
        self.preamble = float(mw(channel.preamble_dbm if detecting else channel.sensitivity_dbm))
        self.snr = float(mw(channel.preamble_snr_db)) if detecting else 0.0
        self.windowed = channel.sensing == "ns3"  # ns-3 applies CcaSensitivity to every Wi-Fi frame it heard
        self.energy_busy = float(mw(min(channel.energy_dbm, channel.cca_sensitivity_dbm) if self.windowed
                                    else channel.energy_dbm))
        self.capture = float(mw(channel.capture_margin_db)) if channel.capture else None
        self.energy = np.zeros(stations)
        self.heard = np.zeros(stations)  # the energy of the frames whose detection window has ended there
        self.locked = np.full(stations, -1)
        self.candidate = np.full(stations, -1)  # the frame whose preamble it is detecting
        self.transmitting = np.zeros(stations, dtype=bool)
        self.fate = np.full((frames, stations), _UNDECIDED, dtype=np.int8)
        self.by = np.full((frames, stations), -1)  # the frame that cost it the receiver
        self.on_air: list[int] = []
        self.failed_at = np.full(stations, -np.inf)  # when its last reception ended, if it failed (EIFS)

    def busy(self) -> np.ndarray:
        return self.transmitting | (self.locked >= 0) | ((self.heard if self.windowed else self.energy)
                                                         >= self.energy_busy)

    def arrive(self, f: int) -> None:
        """Frame f reaches every station: its energy adds; an idle receiver starts to detect its
        preamble, or switches to it from a weaker one it had begun to detect (ns-3's preamble
        detection window); a locked one loses it (or, with capture, is taken over by it). Its sender,
        which began to send inside the window of a frame it was detecting, loses that one (ns-3's
        SIGNAL_DETECTION_ABORTED_BY_TX)."""
        p = self.rx[f]
        self.energy += p
        self.fate[f, self.transmitting] = TRANSMITTING
        if self.windowed:
            aborted = np.flatnonzero(self.transmitting & (self.candidate >= 0))
            self.fate[self.candidate[aborted], aborted] = TRANSMITTING
            self.candidate[aborted] = -1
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
        its SNR against noise and the other frames on the air reaches preamble_snr_db; every station
        senses its energy from now on (ns-3's PhyEntity::EndPreambleDetectionPeriod)."""
        mine = self.candidate == f
        p = self.rx[f]
        self.heard += p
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

    def end(self, f: int, start: np.ndarray, end: np.ndarray) -> None:
        """Frame f leaves the air: the stations locked on it decode it or not (start and end: every
        frame's on the air so far, NaN for those not yet sent)."""
        locked = np.flatnonzero(self.locked == f)
        if locked.size:
            self._decode(f, locked, start, end)
        self.energy -= self.rx[f]
        self.heard -= self.rx[f]
        np.maximum(self.energy, 0.0, out=self.energy)
        np.maximum(self.heard, 0.0, out=self.heard)
        self.locked[locked] = -1
        self.candidate[self.candidate == f] = -1
        self.on_air.remove(f)

    def _decode(self, f: int, locked: np.ndarray, start: np.ndarray, end: np.ndarray) -> None:
        """A locked frame is decoded if u[f, s] falls below its chance (decoding: the product over its
        chunks of the curve at each chunk's SINR); if not, it collided with the strongest frame that
        overlapped it, unless noise alone would have lost it (too weak). A station whose reception
        failed waits EIFS, not DIFS, before it counts down (as ns-3's ChannelAccessManager does)."""
        overlap = np.flatnonzero((start < end[f]) & (end > start[f]))
        overlap = overlap[overlap != f]
        alone = self.decoder.success(10 * np.log10(self.rx[f, locked] / self.noise))
        chance = alone if overlap.size == 0 else _chance(self, f, overlap, locked, start, end)
        ok, quiet = self.u[f, locked] < chance, self.u[f, locked] < alone
        self.fate[f, locked] = np.where(ok, DELIVERED, np.where(quiet, COLLIDED, WEAK))
        if overlap.size:
            hit = ~ok & quiet
            self.by[f, locked[hit]] = overlap[np.argmax(self.rx[np.ix_(overlap, locked[hit])], axis=0)]
        self.failed_at[locked] = np.where(ok, -np.inf, end[f])


def verdicts(radios: Radios, start: np.ndarray, mean_dbm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each (frame, station) pair's cause (CAUSES) and the frame that cost it (-1: none), once the
    MAC has run: a frame too weak by its mean as well as faded is too weak; one never sent overflowed."""
    fate = radios.fate.copy()
    fate[(fate == WEAK) & (mean_dbm >= 10 * np.log10(radios.preamble))] = FADED
    fate[np.isnan(start)] = OVERFLOW
    fate[fate == _UNDECIDED] = WEAK  # never reached (a station that is no receiver of it)
    return fate, radios.by.copy()


def _chance(radios: Radios, f: int, overlap: np.ndarray, locked: np.ndarray, start: np.ndarray,
            end: np.ndarray) -> np.ndarray:
    """Frame f's chance at each locked station, chunk by chunk against the frames that overlap it."""
    edges = np.concatenate((start[overlap], end[overlap]))
    instants = np.unique(np.concatenate(([start[f]], edges[(edges > start[f]) & (edges < end[f])])))
    share = np.diff(np.append(instants, end[f])) / (end[f] - start[f])
    active = (start[overlap][None, :] <= instants[:, None]) & (end[overlap][None, :] > instants[:, None])
    interference = active.astype(float) @ radios.rx[np.ix_(overlap, locked)]  # chunks x stations
    sinr = radios.rx[f, locked][None, :] / (radios.noise + interference)
    success = radios.decoder.success(10 * np.log10(sinr))
    return np.exp((share[:, None] * np.log(np.maximum(success, 1e-300))).sum(axis=0))
