"""An excerpt of a recording (`geomav filter`): which of its records pass a filter of steps, MAVs,
kinds, fates and time, decided from the records alone (pure: the verb reads and writes).

A cut by steps or MAVs keeps the recording whole enough to audit and check what it keeps: with the
receptions and decisions of the MAVs kept, it keeps the Sent records of every message they name
(another MAV's too), so each reception still names its message, each decision its inputs, and each
round on the channel its frames. A cut by kind, fate or time keeps what it is asked, no more; the
checks that need what it leaves out say so (see `undecidable`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import get_args

import msgspec

from geomav.bus.io.recording import RawRecord
from geomav.bus.messages import MsgId, carried, kind_of, msg_id
from geomav.bus.records import (
    TOPIC_DECISION,
    TOPIC_EXIT,
    TOPIC_LIFECYCLE,
    TOPIC_MISSED,
    TOPIC_NEMESIS,
    TOPIC_PULL,
    TOPIC_RECEIVED,
    TOPIC_RELAY,
    TOPIC_ROUND,
    TOPIC_ROUTER,
    TOPIC_SENT,
    TOPIC_TELEMETRY,
    TOPIC_WORLD,
    Fate,
    Sent,
)
from geomav.errors import InputError
from geomav.mission import format_ids, ids_of

RECORD_KINDS = {TOPIC_SENT: "sent", TOPIC_RECEIVED: "received", TOPIC_DECISION: "decision",
                TOPIC_LIFECYCLE: "lifecycle", TOPIC_PULL: "pull", TOPIC_MISSED: "missed", TOPIC_RELAY: "relay",
                TOPIC_NEMESIS: "nemesis", TOPIC_EXIT: "exit", TOPIC_ROUTER: "router", TOPIC_ROUND: "round",
                TOPIC_TELEMETRY: "telemetry", TOPIC_WORLD: "world"}
FIX = "fix"  # /mav/<u>/fix: a MAV's positions
MESSAGE_KINDS = ("refpoint", "abstain", "vote", "points")  # the Sent and Received records of those messages
KINDS = (*RECORD_KINDS.values(), FIX, *MESSAGE_KINDS)
# what each check reads: a cut by kind, fate or time leaves the ones it takes from undecidable
NEEDS = {"fates": ("sent", "received", "decision", "lifecycle"), "used": ("sent", "received", "decision"),
         "termination": ("decision", "lifecycle"), "validity": ("decision", "received"),
         "nemesis": ("nemesis", "sent", "lifecycle", "decision"), "channel": ("sent", "received"),
         "fidelity": ("received", "round")}


class Filter(msgspec.Struct, frozen=True, kw_only=True):
    """What an excerpt keeps: steps (first, last; None: to the end), the MAVs, the kinds (KINDS),
    the fates of receptions, and the time span (seconds after the recording's first record)."""

    steps: tuple[int, int | None] | None = None
    mavs: frozenset[int] | None = None
    kinds: frozenset[str] | None = None
    fates: frozenset[str] | None = None
    start_s: float | None = None
    end_s: float | None = None

    def check(self, last_step: int, n: int) -> None:
        """InputError (one line) for what names nothing of this mission."""
        if self.steps is not None and self.steps[0] > last_step:
            raise InputError(f"--steps {self.steps[0]}: past the mission, whose steps are 1 to {last_step}")
        if self.mavs is not None and not self.mavs <= set(range(n)):
            raise InputError(f"--mavs {format_ids(sorted(self.mavs - set(range(n))))}: the mission has MAVs 0 to "
                             f"{n - 1}")
        unknown = sorted((self.kinds or frozenset()) - set(KINDS))
        if unknown:
            raise InputError(f"--kinds {','.join(unknown)}: unknown (one of {', '.join(KINDS)})")
        fates = get_args(Fate)
        unknown = sorted((self.fates or frozenset()) - set(fates))
        if unknown:
            raise InputError(f"--fates {','.join(unknown)}: unknown (one of {', '.join(fates)})")
        if self.start_s is not None and self.end_s is not None and self.end_s < self.start_s:
            raise InputError(f"--end {self.end_s:g} is before --start {self.start_s:g}")

    def note(self) -> dict[str, str]:
        """The filter as a recording's metadata names it."""
        steps = None if self.steps is None else f"{self.steps[0]}:{'' if self.steps[1] is None else self.steps[1]}"
        said = {"steps": steps, "mavs": None if self.mavs is None else format_ids(sorted(self.mavs)),
                "kinds": None if self.kinds is None else ",".join(sorted(self.kinds)),
                "fates": None if self.fates is None else ",".join(sorted(self.fates)),
                "start_s": None if self.start_s is None else f"{self.start_s:g}",
                "end_s": None if self.end_s is None else f"{self.end_s:g}"}
        return {name: value for name, value in said.items() if value is not None}


def undecidable(note: dict[str, str]) -> dict[str, str]:
    """Per check a filtered recording (its note: recording.FILTER_METADATA) leaves undecidable, why."""
    kept = set(RECORD_KINDS.values()) if "kinds" not in note else set(note["kinds"].split(","))
    partial = {"sent", "received"} if kept & set(MESSAGE_KINDS) else set()  # a message kind's: some of them
    cuts = [f"--{flag.replace('_s', '')} {note[flag]}" for flag in ("fates", "start_s", "end_s") if flag in note]
    out = {}
    for check, needs in NEEDS.items():
        missing = sorted(set(needs) - (kept - partial))
        if missing:
            out[check] = f"the filter (--kinds {note['kinds']}) left out {', '.join(missing)} records"
        elif cuts and check != "validity":
            out[check] = f"the filter ({', '.join(cuts)}) keeps only some of what it reads"
    if "steps" in note or "mavs" in note:
        out.setdefault("nemesis", "the filter keeps the strikes of some steps or MAVs only")
    return out


def keeps(note: dict[str, str]) -> Callable[[int, int], bool]:
    """Whether a filtered recording (its note) kept what agent did at step."""
    first, _, last = note.get("steps", "1:").partition(":")
    lo, hi = int(first), int(last) if last else None
    mavs = None if "mavs" not in note else set(ids_of(note["mavs"]))
    return lambda agent, step: lo <= step <= (hi or step) and (mavs is None or agent in mavs)


class _Message(msgspec.Struct, gc=False):
    kind: str = ""
    step: int = 0


class _View(msgspec.Struct, gc=False):
    """What a filter reads of any geomav record (the rest of it is skipped, not decoded)."""

    agent: int | None = None
    step: int | None = None
    fate: str | None = None
    message: _Message | None = None
    id: list[int] | None = None
    copy: int = 0
    points: list[list[int]] = []
    votes: list[list[int]] = []
    abstains: list[list[int]] = []


_view, _sent = msgspec.json.Decoder(_View), msgspec.json.Decoder(Sent)
Key = tuple[MsgId, int]  # a transmission: its message's id and copy


def kept(records: Sequence[RawRecord], f: Filter) -> list[bool]:
    """Which records the filter keeps, in their order."""
    t0 = min((r.log_time for r in records), default=0)  # the recording's first record (not the first in the file)
    if f.steps is None and f.mavs is None and f.kinds is None and f.fates is None:  # by time alone: nothing to read
        return [_in_time(f, r, t0) for r in records]
    sent: dict[Key, int] = {}  # a transmission -> its Sent record
    carrying: dict[MsgId, list[int]] = {}  # a message -> the Sent records that carried it
    views: list[_View | None] = []
    for i, r in enumerate(records):
        if r.topic == TOPIC_SENT:
            s = _sent.decode(r.data)
            sent[(msg_id(s.message), s.message.copy)] = i
            for m in carried(s.message):
                carrying.setdefault(msg_id(m), []).append(i)
            views.append(_View(s.agent, s.message.step, message=_Message(kind_of(s.message), s.message.step)))
        else:
            views.append(_view.decode(r.data) if r.schema.startswith("geomav.") else None)
    keep = [_passes(f, r, v, views, sent) and _in_time(f, r, t0) for r, v in zip(records, views, strict=True)]
    if f.kinds is None:  # what the receptions and decisions kept name, kept too
        for i, v in enumerate(views):
            if keep[i] and v is not None:
                for j in _named(records[i].topic, v, sent, carrying):
                    keep[j] = keep[j] or _in_time(f, records[j], t0)
    if f.steps is not None:
        _fixes_within(records, views, keep)
    return keep


def _passes(f: Filter, r: RawRecord, v: _View | None, views: Sequence[_View | None], sent: dict[Key, int]) -> bool:
    kind = FIX if r.topic.endswith("/fix") and r.topic.startswith("/mav/") else RECORD_KINDS.get(r.topic, "")
    agent = int(r.topic.split("/")[2]) if kind == FIX else None if v is None else v.agent
    step, message_kind = (None, None) if v is None else _of(v, views, sent)
    if f.kinds is not None and kind not in f.kinds and message_kind not in f.kinds:
        return False
    if f.mavs is not None and agent is not None and agent not in f.mavs:
        return False
    if f.steps is not None and step is not None and not f.steps[0] <= step <= (f.steps[1] or step):
        return False
    return not (f.fates is not None and kind == "received" and (v is None or v.fate not in f.fates))


def _of(v: _View, views: Sequence[_View | None], sent: dict[Key, int]) -> tuple[int | None, str | None]:
    """A record's step, and the kind of the message it is about (None: none)."""
    if v.message is None and v.id is not None:  # a reception naming its message by id: its Sent record says
        i = sent.get((tuple(v.id), v.copy))
        v = v if i is None else views[i] or v
    if v.message is not None:
        return v.message.step, v.message.kind
    return v.step, None


def _named(topic: str, v: _View, sent: dict[Key, int], carrying: dict[MsgId, list[int]]) -> list[int]:
    """The Sent records a kept reception or decision names."""
    if topic == TOPIC_RECEIVED and v.id is not None:
        i = sent.get((tuple(v.id), v.copy))
        return [] if i is None else [i]
    if topic == TOPIC_DECISION:
        return [j for ref in v.points + v.votes + v.abstains for j in carrying.get(tuple(ref), [])]
    return []


def _in_time(f: Filter, r: RawRecord, t0: int) -> bool:
    """Whether r was logged within the filter's span (seconds after t0)."""
    since_s = (r.log_time - t0) / 1e9
    return (f.start_s is None or since_s >= f.start_s) and (f.end_s is None or since_s <= f.end_s)


def _fixes_within(records: Sequence[RawRecord], views: list[_View | None], keep: list[bool]) -> None:
    """A cut by steps keeps a MAV's positions while its kept records of those steps span."""
    spans: dict[int, tuple[int, int]] = {}
    for r, v, k in zip(records, views, keep, strict=True):
        if k and v is not None and v.agent is not None and (v.step is not None or v.message is not None):
            lo, hi = spans.get(v.agent, (r.log_time, r.log_time))
            spans[v.agent] = (min(lo, r.log_time), max(hi, r.log_time))
    for i, r in enumerate(records):
        if keep[i] and r.topic.startswith("/mav/") and r.topic.endswith("/fix"):
            lo, hi = spans.get(int(r.topic.split("/")[2]), (1, 0))
            keep[i] = lo <= r.log_time <= hi
