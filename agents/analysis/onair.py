"""The shared channel's fates again, from a recording alone (`geomav check`'s channel invariant):
every round's frames rebuilt from the Sent records (sender, message, copy, size, place) and put on
the air as core.air puts them, then each receiver's recorded fate of each frame set beside the
medium's. No receiver asked any other: where they all agree with the pure function, the swarm
decided its channel alike without a central medium.
"""

from __future__ import annotations

from collections import defaultdict

from geomav.analysis.history import History
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.links import Passage, transmission_id
from geomav.bus.medium import Listener, Transmission
from geomav.bus.messages import msg_id, round_of
from geomav.bus.records import DELIVERED, DROPPED, DUPLICATE, Received
from geomav.core.air import Group, frame, handed_s
from geomav.worldgen import Vec
from geomav.worldgen.frame import to_local

DELAY_TOLERANCE_MS = 1e-3  # the receivers' floats and the checker's, on other machines
Frame = tuple[int, tuple[int, ...]]  # (sender, ident)


RoundFrames = dict[Group, dict[Frame, tuple[Transmission, float]]]  # per round, each frame and when it was handed over


def _frames(history: History, medium: WifiMedium) -> tuple[RoundFrames, dict[tuple[int, int], Vec]]:
    """Per round, every frame sent (its transmission and when it was handed over); per (agent,
    step), where the agent was: where it sent from."""
    p, origin = history.params, history.world.origin
    schedule, offsets = history.schedule(p.deadline), p.recovery.copy_offsets_s(p.deadline)
    frames: RoundFrames = defaultdict(dict)
    places: dict[tuple[int, int], Vec] = {}
    for _, s in history.sent:
        m = s.message
        if s.agent != m.sender or m.pos is None:  # a forgery: refused with liars on the channel
            continue
        place = places.setdefault((m.sender, m.step), to_local(origin, m.pos))
        t = frame(medium, schedule, offsets, m, s.size, place)
        frames[round_of(m)][(t.sender, t.ident)] = (t, handed_s(schedule, offsets, m))
    return frames, places


def recomputed(history: History) -> tuple[int, list[tuple[int, int, str]]]:
    """How many recorded fates of frames the channel decided were set beside its own, and those it
    decides otherwise: (receiver, step, what)."""
    assert history.params.channel is not None
    medium = WifiMedium(history.params.channel, history.params.seed)
    frames, places = _frames(history, medium)
    passages: dict[tuple[Group, int], dict[Frame, Passage]] = {}
    checked, wrong = 0, []
    for _, r in history.received:
        m = r.message
        pulled = r.recovered is not None and r.recovered.strategy == "pull"  # (records v14) decided alone
        if m is None or r.fate not in (DELIVERED, DROPPED, DUPLICATE) or pulled or (r.agent, m.step) not in places:
            continue
        group, key = round_of(m), (m.sender, transmission_id(m.seq, r.copy, m.incarnation))
        if key not in frames[group]:
            continue
        if (group, r.agent) not in passages:
            sent = list(frames[group].values())
            air = medium.air([t for t, _ in sent], [Listener(r.agent, places[(r.agent, m.step)])])
            passages[(group, r.agent)] = dict(zip(frames[group], air.passages([h for _, h in sent], 0), strict=True))
        checked += 1
        what = _differs(r, passages[(group, r.agent)][key])
        if what:
            wrong.append((r.agent, m.step, f"message {list(msg_id(m))} copy {r.copy}: {what}"))
    return checked, wrong


def busy_s(history: History) -> dict[Group, float]:
    """Per round, how long the channel was busy: the union of its frames' time on the air (the MAC
    schedules a round's frames alike whoever listens)."""
    assert history.params.channel is not None
    medium = WifiMedium(history.params.channel, history.params.seed)
    out = {}
    for group, frames in _frames(history, medium)[0].items():
        sent = [t for t, _ in frames.values()]
        out[group] = float(medium.air(sent, [Listener(sent[0].sender, sent[0].pos)]).busy_s)
    return out


def _differs(r: Received, expected: Passage) -> str:
    """What the recorded fate says that the channel does not ("": they agree)."""
    recorded = r.reason if r.fate == DROPPED else f"delivered after {r.delay_ms} ms"
    if expected.dropped is not None:
        return "" if r.fate == DROPPED and r.reason == expected.dropped else \
            f"recorded {recorded}, the channel has it {expected.dropped}"
    if r.fate == DROPPED or r.delay_ms is None or abs(r.delay_ms - expected.delays_ms[0]) > DELAY_TOLERANCE_MS:
        return f"recorded {recorded}, the channel delivers it after {expected.delays_ms[0]:.3f} ms"
    return ""


