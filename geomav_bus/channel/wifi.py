"""The shared 802.11 medium, composed: positions to powers (propagation), enqueue instants to
on-air intervals (mac) while every station's receiver follows the air (reception), then each
(transmission, listener) pair's verdict and delivery time. A pure function of the seed and the
transmissions (sender, step and ident, instant, position, size): every receiver that knows the same
transmissions computes the same schedule, so the swarm needs no central medium."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from geomav import draws
from geomav.bus.channel.decoding import decoder
from geomav.bus.channel.mac import Mac
from geomav.bus.channel.phy import PHYS, Phy, airtime_us, noise_dbm
from geomav.bus.channel.propagation import SPEED_OF_LIGHT_M_S, received_dbm
from geomav.bus.channel.reception import CAUSES, COLLIDED, DELIVERED, FADED, WEAK, Radios, reason, verdicts
from geomav.bus.channel.settings import CHANNEL_ALONE, Channel, ChannelError
from geomav.bus.links import OWN, Faults, Passage
from geomav.bus.medium import Listener, Medium, Transmission, medium_of

CHANNEL = 0xC4A77E1  # the stream of the medium's draws: fading and backoffs
_FADE, _BACKOFF, _DECODE, _JITTER = 0, 1, 2, 3
ACK_BYTES = 14  # what EIFS leaves time for: SIFS and an ACK, after a frame a station could not decode
MAX_MSDU = 2304  # the largest frame an 802.11 station sends, for the horizon


class Air:
    """What the medium made of a set of transmissions (frames) at its listeners: cause[f, l] (an
    index into CAUSES; own frames: delivered), by[f, l] the frame that cost it (-1: none),
    delivered_s[f, l] (model seconds; NaN if lost), each frame's start_s and end_s on the air (NaN:
    never sent) and airtime_us, the frames' senders and the listeners (agent ids), and the time the
    medium was busy, busy_s."""

    def __init__(self, cause: np.ndarray, by: np.ndarray, delivered_s: np.ndarray, start_s: np.ndarray,
                 end_s: np.ndarray, airtime: np.ndarray, senders: np.ndarray, listeners: np.ndarray) -> None:
        self.cause, self.by, self.delivered_s = cause, by, delivered_s
        self.start_s, self.end_s, self.airtime_us = start_s, end_s, airtime
        self.senders, self.listeners = senders, listeners
        self.busy_s = _union(start_s, end_s)

    def reordered(self, order: np.ndarray) -> Air:
        """This air of frames taken in order (frame i here is order[i] of the caller's), as the caller
        gave them."""
        back = np.argsort(order)
        by = np.where(self.by >= 0, order[self.by.clip(0)], -1)
        return Air(self.cause[back], by[back], self.delivered_s[back], self.start_s[back], self.end_s[back],
                   self.airtime_us[back], self.senders[back], self.listeners)

    @property
    def others(self) -> np.ndarray:
        """The (frame, listener) pairs that count: every listener but the frame's sender."""
        return self.senders[:, None] != self.listeners[None, :]

    def counts(self) -> list[int]:
        """Of the pairs that count, how many ended by each cause (CAUSES)."""
        others = self.others
        return [int(((self.cause == i) & others).sum()) for i in range(len(CAUSES))]

    def pdr(self) -> float:
        """The share of the pairs that count delivered."""
        return self.counts()[DELIVERED] / max(1, int(self.others.sum()))

    def passages(self, handed_s: Sequence[float], listener: int) -> list[Passage]:
        """Each frame's passage at one listener: why it was lost (a collision names the sender that
        cost it), or its delay since its sender handed it over (handed_s: model seconds, per frame)."""
        out = []
        for f, handed in enumerate(handed_s):
            cause, by = int(self.cause[f, listener]), int(self.by[f, listener])
            if cause == DELIVERED:
                out.append(Passage(None, (float(self.delivered_s[f, listener] - handed) * 1e3,)))
            else:
                out.append(Passage(reason(cause, int(self.senders[by]) if by >= 0 else None)))
        return out


def _union(start: np.ndarray, end: np.ndarray) -> float:
    """The length of the union of the intervals (NaN ones left out)."""
    sent = ~np.isnan(start)
    busy, reach = 0.0, -np.inf
    for s, e in sorted(zip(start[sent], end[sent], strict=True)):
        busy += max(0.0, e - max(s, reach))
        reach = max(reach, e)
    return busy


class WifiMedium:
    """802.11 broadcast on one shared channel (settings.Channel), drawn from seed."""

    def __init__(self, channel: Channel, seed: int) -> None:
        self.channel, self.seed = channel.check(), seed
        self.phy: Phy = PHYS[channel.standard]
        self.decoder = decoder(channel.rate_mbps, self.phy.rates[channel.rate_mbps], channel.sinr_db)
        ack = airtime_us(self.phy, min(self.phy.rates), ACK_BYTES, 0)  # at the lowest basic rate
        self.eifs_us = self.phy.difs_us(channel.aifs_slots) + self.phy.sifs_us + ack
        self.horizon_s = (channel.max_delay_ms * 1e3 + self.airtime_us(MAX_MSDU)) / 1e6

    def launch_s(self, sender: int, step: int, ident: tuple[int, ...]) -> float:
        """When the MAV hands this transmission to its radio, after it is due: in its TDMA slot (if
        any), then U[0, send_jitter] later."""
        slot_s = 0.0 if self.channel.tdma_slot_ms is None else sender * self.channel.tdma_slot_ms / 1e3
        return slot_s + self.channel.send_jitter_ms / 1e3 * draws.uniform(self.seed, CHANNEL, _JITTER, sender, step,
                                                                          *ident)

    def airtime_us(self, size: int) -> float:
        """A frame of size bytes of payload (a message), with the MAC's, LLC's, IP's and UDP's
        overheads and its signature (--secure)."""
        channel = self.channel
        return airtime_us(self.phy, channel.rate_mbps, size, channel.overhead_bytes + channel.signature_bytes)

    def air(self, sent: Sequence[Transmission], to: Sequence[Listener]) -> Air:
        """Run the medium over these transmissions: each one's fate at each listener. The order they
        are given in changes nothing: the medium takes them by instant, sender, step and ident."""
        if any(t.at is None or t.pos is None for t in sent) or any(lst.pos is None for lst in to):
            raise ValueError("the wifi medium needs when and where each transmission went and where each "
                             "listener is")
        order = sorted(range(len(sent)), key=lambda f: (sent[f].at, sent[f].sender, sent[f].step, sent[f].ident))
        return self._air([sent[f] for f in order], to).reordered(np.asarray(order, dtype=np.int64))

    def _air(self, sent: list[Transmission], to: Sequence[Listener]) -> Air:
        ids = sorted({t.sender for t in sent} | {lst.agent for lst in to})
        station = {a: i for i, a in enumerate(ids)}
        where = {t.sender: t.pos for t in reversed(sent)} | {lst.agent: lst.pos for lst in to}
        positions = np.array([where[a] for a in ids], dtype=float)
        sender = np.array([station[t.sender] for t in sent], dtype=np.int64)
        origin = np.array([t.pos for t in sent], dtype=float).reshape(len(sent), 2)
        d = np.linalg.norm(origin[:, None, :] - positions[None, :, :], axis=2)
        keys = draws.words([draws.hash64(self.seed, CHANNEL, t.sender, t.step, *t.ident) for t in sent])
        mean, rx = received_dbm(self.channel, self.phy.frequency_hz, d,
                                draws.extend(keys[:, None], _FADE, draws.words(ids)[None, :]))
        own = sender[:, None] == np.arange(len(ids))[None, :]
        rx[own] = mean[own] = -np.inf
        t0 = min((t.at for t in sent if t.at is not None), default=0.0)
        enqueue = np.array([(t.at or 0.0) - t0 for t in sent]) * 1e6
        airtime = np.array([self.airtime_us(t.size) for t in sent])
        u = draws.to_unit(draws.extend(keys[:, None], _DECODE, draws.words(ids)[None, :]))
        radios = Radios(self.channel, rx, noise_dbm(self.phy, self.channel.noise_figure_db), self.decoder, u)
        mac = self._mac(sender, enqueue, airtime, keys, radios)
        cause, by = verdicts(radios, mac.start_us, mean)
        cause[own] = DELIVERED
        listeners = [station[lst.agent] for lst in to]
        arrive = t0 + (mac.end_us[:, None] + d / SPEED_OF_LIGHT_M_S * 1e6) / 1e6
        delivered = np.where(cause == DELIVERED, arrive, np.nan)[:, listeners]
        delivered[own[:, listeners]] = np.array([t.at for t in sent])[:, None].repeat(len(to), 1)[own[:, listeners]]
        return Air(cause[:, listeners], by[:, listeners], delivered, t0 + mac.start_us / 1e6, t0 + mac.end_us / 1e6,
                   airtime, np.array([t.sender for t in sent]), np.array([lst.agent for lst in to]))

    def _mac(self, sender: np.ndarray, enqueue: np.ndarray, airtime: np.ndarray, keys: np.ndarray,
             radios: Radios) -> Mac:
        """The MAC run over the frames, each backoff drawn from its frame's key."""
        channel = self.channel
        return Mac(sender, enqueue, airtime, lambda f, p: float(draws.to_unit(draws.extend(int(keys[f]), _BACKOFF, p))),
                   radios, slot_us=self.phy.slot_us, difs_us=self.phy.difs_us(channel.aifs_slots), eifs_us=self.eifs_us,
                   cw=channel.cw, queue_frames=channel.queue_frames, max_delay_us=channel.max_delay_ms * 1e3).run()

    def alone(self, pairs: Sequence[tuple[Transmission, Listener]]) -> list[Passage]:
        """Each frame alone on an idle channel, at its listener: what air() makes of it (on the air
        after DIFS, detected if strong enough, decoded at its SNR), for many pairs at once."""
        if any(t.at is None or t.pos is None or lst.pos is None for t, lst in pairs):
            raise ValueError("the wifi medium needs when and where each transmission went and where each listener is")
        channel, noise = self.channel, noise_dbm(self.phy, self.channel.noise_figure_db)
        keys = draws.words([draws.hash64(self.seed, CHANNEL, t.sender, t.step, *t.ident) for t, _ in pairs])
        agents = draws.words([lst.agent for _, lst in pairs])
        d = np.array([math.dist(t.pos, lst.pos) for t, lst in pairs])  # type: ignore[arg-type]  # checked above
        mean, rx = received_dbm(channel, self.phy.frequency_hz, d, draws.extend(keys, _FADE, agents))
        weakest = channel.preamble_dbm if channel.preamble_detection else channel.sensitivity_dbm
        lost_preamble = channel.preamble_detection & (rx - noise < channel.preamble_snr_db)
        decoded = draws.to_unit(draws.extend(keys, _DECODE, agents)) < self.decoder.success(rx - noise)
        difs = self.phy.difs_us(channel.aifs_slots)
        out = []
        for j, (t, lst) in enumerate(pairs):
            if lst.agent == t.sender:
                out.append(OWN)
            elif rx[j] < weakest or not (lost_preamble[j] or decoded[j]):
                out.append(Passage(reason(FADED if mean[j] >= weakest else WEAK)))
            elif lost_preamble[j]:  # its preamble lost in the noise: as ns-3 has it, it collides with itself
                out.append(Passage(reason(COLLIDED, t.sender)))
            else:
                out.append(Passage(None, ((difs + self.airtime_us(t.size) + float(d[j]) / SPEED_OF_LIGHT_M_S * 1e6)
                                          / 1e3,)))
        return out

    def fates(self, sent: Sequence[Transmission], to: Sequence[Listener]) -> list[list[Passage]]:
        """Per transmission, per listener, what becomes of it there (OWN at its own sender); a lone
        one as alone() has it (the same, sooner)."""
        if len(sent) == 1:
            return [self.alone([(sent[0], lst) for lst in to])]
        air, went = self.air(sent, to), [t.at or 0.0 for t in sent]
        by_listener = [air.passages(went, j) for j in range(len(to))]
        return [[OWN if lst.agent == t.sender else by_listener[j][f] for j, lst in enumerate(to)]
                for f, t in enumerate(sent)]


def run_medium(faults: Faults, seed: int, copies: int, channel: Channel | None, *, blake2b: bool = False) -> Medium:
    """The medium a run flies on: its shared channel, which replaces the link model (ChannelError if
    the faults would have the link lose, delay or cut too), or else its link model (see medium_of)."""
    if channel is None:
        return medium_of(faults, seed, copies, blake2b=blake2b)
    if not faults.perfect:
        raise ChannelError(CHANNEL_ALONE)
    return WifiMedium(channel, seed)
