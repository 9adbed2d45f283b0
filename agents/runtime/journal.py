"""What an agent records and tells: each record goes to its recording, and, when its bus tells
telemetry, a sample of it to a live view (see geomav.bus.io.telemetry).

The recording is the history the audit and the checker read, so a Sent record is on disk before its
message goes out (a receiver's record names it), and a milestone as it happens.
"""

from __future__ import annotations

import msgspec

from geomav.bus.bus import Arrival, Bus, Replied
from geomav.bus.io import telemetry
from geomav.bus.io.recording import Recorder
from geomav.bus.messages import Message, Vote, msg_id
from geomav.bus.records import (
    TOPIC_DECISION,
    TOPIC_LIFECYCLE,
    TOPIC_MISSED,
    TOPIC_PULL,
    TOPIC_RECEIVED,
    TOPIC_ROUND,
    TOPIC_SENT,
    TOPIC_TELEMETRY,
    Decision,
    Fate,
    Lifecycle,
    LocationFix,
    Milestone,
    Missed,
    Pull,
    Received,
    Round,
    Sent,
    Telemetry,
    Time,
    fix_topic,
)
from geomav.core.receive import Incoming, Rejected
from geomav.runtime.clock import Clock


class Journal:
    """One agent's recording and telemetry, told on its bus."""

    def __init__(self, me: int, recorder: Recorder, bus: Bus, clock: Clock) -> None:
        self.me, self.recorder, self.bus, self.clock = me, recorder, bus, clock
        self.telling = bus.telling  # whether it tells a live view (a bus reopened after a freeze tells alike)
        self.tally = telemetry.Tally()  # the fates of its next telemetry sample of them
        self.told = (0, 0)  # telemetry samples and bytes

    def flush(self) -> None:
        self.recorder.flush()

    def sent(self, key: str, size: int, msg: Message) -> int:
        """A transmission, on disk before it goes out (the receivers' records name it, records v7);
        when it was recorded."""
        now = self.clock.time_ns()
        self.recorder.write(TOPIC_SENT, Sent(self.me, key, size, msg), now)
        self.recorder.flush()
        return now

    def went(self, msg: Message, time_ns: int) -> None:
        """A transmission went out: a vote's first is told."""
        if isinstance(msg, Vote) and msg.copy == 0:
            self._tell("vote", msg, time_ns)

    def received(self, incoming: Incoming, fate: Fate, reason: str = "", delay_ms: float | None = None,
                 time_ns: int | None = None, lag_ms: float | None = None, model_late: bool | None = None) -> None:
        """What became of one transmission of a message here (time_ns: when, if not as it arrived;
        lag_ms and model_late: see Received); its Sent record holds the message."""
        msg, came = incoming.msg, incoming.came
        self.recorder.write(TOPIC_RECEIVED, Received(self.me, came.key, len(came.data), fate, reason, None, None,
                                                     delay_ms, incoming.recovered, msg_id(msg), msg.copy, lag_ms,
                                                     model_late), time_ns or came.time_ns)
        if self.telling:
            self.tally.add(msg.step, msg.sender, fate)

    def rejected(self, came: Arrival | Replied, rejected: Rejected) -> None:
        """Bytes that are no message to offer (malformed, ignored, refused): its message or what
        arrived is kept, since it may have no Sent record or not be what it claims."""
        self.recorder.write(TOPIC_RECEIVED, Received(self.me, came.key, len(came.data), rejected.fate, rejected.reason,
                                                     rejected.msg, rejected.raw), came.time_ns)
        if rejected.msg is not None and self.telling:
            self.tally.add(rejected.msg.step, rejected.msg.sender, rejected.fate)

    def pull(self, record: Pull, time_ns: int | None = None) -> None:
        self.recorder.write(TOPIC_PULL, record, time_ns or self.clock.time_ns())

    def missed(self, source: str, count: int, time_ns: int) -> None:
        self.recorder.write(TOPIC_MISSED, Missed(self.me, source, count), time_ns)

    def round(self, step: int, kind: str, end: str, held: int, awaited: int) -> None:
        record, now = Round(self.me, step, kind, end, held, awaited), self.clock.time_ns()
        self.recorder.write(TOPIC_ROUND, record, now)
        self._tell("round", record, now)

    def decision(self, record: Decision) -> None:
        now = self.clock.time_ns()
        self.recorder.write(TOPIC_DECISION, record, now)
        self._tell("decision", record, now)

    def fix(self, lat: float, lon: float, sigma: float) -> None:
        """Where the agent is (foxglove.LocationFix, the GPS noise as its covariance)."""
        now, sigma2 = self.clock.time_ns(), sigma ** 2
        fix = LocationFix(Time.of(now), f"mav{self.me}", lat, lon, 0.0, [sigma2, 0, 0, 0, sigma2, 0, 0, 0, 0], 2)
        self.recorder.write(fix_topic(self.me), fix, now)
        self._tell("fix", fix, now)

    def milestone(self, event: Milestone, detail: str = "", step: int | None = None, told: bool = False) -> None:
        """Record a milestone, on disk at once, and tell it (told: it was told before, see Mav.finish)."""
        record, now = Lifecycle(self.me, event, detail, step), self.clock.time_ns()
        if not told:
            if event == "skipped":
                self.tell_fates(step)
            self._tell("lifecycle", record, now)
        self.recorder.write(TOPIC_LIFECYCLE, record, now)
        self.recorder.flush()

    def tell_milestone(self, event: Milestone) -> None:
        """Tell a milestone now and record it later (see Mav.finish)."""
        self._tell("lifecycle", Lifecycle(self.me, event), self.clock.time_ns())

    def tell_fates(self, step: int | None) -> None:
        """The fates recorded since the last such sample, as the agent ends a step (or, None, the mission)."""
        fates = self.tally.take(self.me, step)
        if fates is not None:
            self._tell("fates", fates, self.clock.time_ns())

    def told_so_far(self) -> None:
        """Record what the agent told, if it tells any, as it ends."""
        if self.telling and self.recorder.error is None:
            self.recorder.write(TOPIC_TELEMETRY, Telemetry(self.me, *self.told), self.clock.time_ns())

    def _tell(self, kind: str, record: msgspec.Struct, time_ns: int) -> None:
        if self.telling:
            payload, attachment = telemetry.sample(record, time_ns)
            if self.bus.tell(kind, payload, attachment):
                self.told = (self.told[0] + 1, self.told[1] + len(payload))
