"""The broadcast MAC: when each station's frames go on the air, as 802.11's DCF sends broadcasts
(IEEE 802.11-2016 10.3.4, as ns-3 3.44's ChannelAccessManager and Txop do): no ACK, no retry, the
contention window stays at CWmin.

A frame queued at a station whose queue was empty and whose backoff counter is 0 goes at once if the
medium is idle: DIFS later, if the medium stays idle that long (immediate access). Otherwise the
station draws a backoff uniform in {0, ..., CW} slots; it counts them down while the medium has been
idle for DIFS (EIFS after a frame it locked on but could not decode), frozen while it is busy, and
sends when it reaches 0. After each transmission it draws a new backoff (post-backoff), which counts
down whether it has frames or not. Each station senses the medium through its own receiver
(reception.Radios), a frame only PREAMBLE_US after it reaches it, as ns-3 does: a station whose wait
ends within those 4 µs of another's start sends too (an EIFS, 60 µs past DIFS, ends 3 µs before a
DIFS slot boundary: both go). (Sensing "energy", before records version 15: a strong frame at once.)
A frame queued behind queue_frames others, or still queued max_delay_ms after it was, is dropped.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Callable

import numpy as np

from geomav.bus.channel.reception import Radios

PREAMBLE_US = 4.0  # ns-3's preamble detection duration: when a receiver locks on a frame
# at one instant: frames leave, are queued, are sent, then reach the others (no station senses a
# frame that starts at the instant it starts its own), and end their preamble detection windows
_END, _ENQUEUE, _ACCESS, _ARRIVE, _DETECT = range(5)
_EPS = 1e-9
ON_ENQUEUE, AFTER_SENDING = 0, 1  # the two backoffs a frame may draw


class Access:
    """A station's channel access: its queue, its backoff counter and where its count starts."""

    __slots__ = ("count_from", "queue", "sending", "slots", "version")

    def __init__(self) -> None:
        self.queue: deque[int] = deque()
        self.slots = 0
        self.count_from = -math.inf  # the backoff start (ns-3's), never before DIFS of idle
        self.sending = False
        self.version = 0  # bumped whenever its next access time changes


class Mac:
    """The DCF of every station, run over one set of frames: frame f is sent by station sender[f],
    queued at enqueue_us[f] and airtime_us[f] long; backoff(f, purpose) is the uniform in [0, 1) that
    frame's backoffs draw. After run(): start_us[f] (NaN: dropped), end_us[f]."""

    def __init__(self, sender: np.ndarray, enqueue_us: np.ndarray, airtime_us: np.ndarray,
                 backoff: Callable[[int, int], float], radios: Radios, *, slot_us: float, difs_us: float,
                 eifs_us: float, cw: int, queue_frames: int, max_delay_us: float) -> None:
        self.sender, self.enqueue, self.airtime, self.backoff = sender, enqueue_us, airtime_us, backoff
        self.radios = radios
        self.slot, self.difs, self.eifs, self.cw = slot_us, difs_us, eifs_us, cw
        self.queue_frames, self.max_delay = queue_frames, max_delay_us
        self.stations = [Access() for _ in range(radios.energy.size)]
        self.idle_since = np.full(radios.energy.size, -math.inf)  # inf while the medium is busy to it
        self.active = np.zeros(radios.energy.size, dtype=bool)  # queued, sending or counting a backoff
        self.start_us = np.full(sender.size, np.nan)
        self.end_us = np.full(sender.size, np.nan)
        self._events: list[tuple[float, int, int, int]] = []

    def run(self) -> Mac:
        for f in np.argsort(self.enqueue, kind="stable"):
            self._push(float(self.enqueue[f]), _ENQUEUE, int(f))
        busy = self.radios.busy()
        while self._events:
            t, kind, a, version = heapq.heappop(self._events)
            if kind == _ACCESS:
                if version == self.stations[a].version:
                    self._access(a, t)
            elif kind == _ENQUEUE:
                self._enqueue(a, t)
            elif kind == _ARRIVE:
                self.radios.arrive(a)
            elif kind == _DETECT:
                self.radios.detect(a)
            else:
                self._end(a, t)
            now = self.radios.busy()
            if (now != busy).any():
                self._turned(t, busy, now)
            busy = now
        return self

    def _push(self, t: float, kind: int, a: int, version: int = 0) -> None:
        heapq.heappush(self._events, (t, kind, a, version))

    def _begin(self, s: int) -> float:
        """When station s counts down from: DIFS after the medium went idle, EIFS after a reception
        it could not decode, never before its backoff start."""
        station = self.stations[s]
        return max(station.count_from, self.idle_since[s] + self.difs, self.radios.failed_at[s] + self.eifs)

    def _count(self, s: int, t: float) -> None:
        """Take the whole slots the station has counted down by t (it has been idle since idle_since)."""
        station = self.stations[s]
        begin = self._begin(s)
        if t > begin and station.slots:
            done = min(station.slots, int((t - begin) / self.slot + _EPS))
            station.slots -= done
            station.count_from = begin + done * self.slot
            self._mark(s)

    def _mark(self, s: int) -> None:
        station = self.stations[s]
        self.active[s] = bool(station.queue) or station.sending or station.slots > 0

    def _schedule(self, s: int) -> None:
        """The station's next access, if it has a frame and the medium is idle to it."""
        station = self.stations[s]
        station.version += 1
        if station.queue and not station.sending and self.idle_since[s] < math.inf:
            self._push(self._begin(s) + station.slots * self.slot, _ACCESS, s, station.version)

    def _turned(self, t: float, before: np.ndarray, now: np.ndarray) -> None:
        """The stations the medium turned busy to count what they had counted down and wait; those it
        turned idle to, once DIFS has passed, count on (only stations with something to count matter)."""
        busy, idle = now & ~before, before & ~now
        for s in np.flatnonzero(busy & self.active).tolist():
            self._count(s, t)
            self.stations[s].version += 1
        self.idle_since[busy] = math.inf
        self.idle_since[idle] = t
        for s in np.flatnonzero(idle & self.active).tolist():
            self._schedule(s)

    def _enqueue(self, f: int, t: float) -> None:
        s = int(self.sender[f])
        station = self.stations[s]
        if len(station.queue) >= self.queue_frames:
            return  # dropped: start_us stays NaN
        idle = self.idle_since[s] <= t
        if idle:
            self._count(s, t)
        first = not station.queue and not station.sending
        station.queue.append(f)
        self.active[s] = True
        if first and station.slots == 0:
            if idle:
                station.count_from = max(station.count_from, t + self.difs)
            else:
                station.slots = self._draw(f, ON_ENQUEUE)
        if idle and first:
            self._schedule(s)

    def _draw(self, f: int, purpose: int) -> int:
        return int(self.backoff(f, purpose) * (self.cw + 1))

    def _access(self, s: int, t: float) -> None:
        station = self.stations[s]
        while station.queue and t - self.enqueue[station.queue[0]] > self.max_delay:
            station.queue.popleft()  # expired: dropped
        if not station.queue:
            self._mark(s)
            return
        f = station.queue.popleft()
        station.slots, station.sending = 0, True
        self.start_us[f], self.end_us[f] = t, t + self.airtime[f]
        self.radios.transmitting[s] = True
        self._push(t, _ARRIVE, f)
        self._push(t + PREAMBLE_US, _DETECT, f)
        self._push(t + self.airtime[f], _END, f)

    def _end(self, f: int, t: float) -> None:
        self.radios.end(f, self.start_us, self.end_us)
        s = int(self.sender[f])
        station = self.stations[s]
        station.sending = False
        self.radios.transmitting[s] = False
        station.slots = self._draw(f, AFTER_SENDING)
        station.count_from = t
        self._mark(s)
