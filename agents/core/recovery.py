"""Recovery strategies for lost messages, and when in a round each of them acts.

The paper's models assume every point and vote arrives; a strategy is how a swarm gets close to
that on a lossy link, at a price in messages, bytes and time:

- none: each message is sent once, a drop is final.
- repeat:r: each message is sent r times, copy c at c * REPEAT_SPAN * deadline / r into the round;
  each copy meets the link on its own (its draws are keyed by the copy), the receiver counts the
  first one that arrives.
- zenoh: Zenoh's own recovery (zenoh.ext advanced publishers and subscribers: a cache per
  sender, sample-miss detection, periodic recovery queries); it only sees losses below Zenoh, at
  the transport layer.
- pull: at the soft deadline SOFT * deadline into a round, a MAV that misses a live member's share
  (it knows what is missing: every live member shares points, which carry their count, or an
  abstain) or a vote it expects asks for it: attempt 0 from its origin, attempts 1.. (every RETRY
  * deadline) from every MAV, each of which serves the copy it received directly from the origin.
  The requester names what it holds, so only the rest comes back. A responder that does not hold
  it yet (the origin has not sent it, a holder has not received it) keeps the query open and
  answers as soon as it does, until its step is over: what a pull brings then depends on the
  link's draws, not on which MAV happened to be quicker. Queries and replies meet the link as
  messages do, their draws keyed by (requester, responder, what, attempt).

The times are fractions of the round so that the process agents (on their clocks) and the engine
(in logical time) act at the same points of a round, and a round can end as soon as nothing is
missing: long before its deadline once the pulls are answered. What a strategy sends (the copies'
offsets), asks (of whom, for what) and serves is said here once: the agents (runtime.outbox,
runtime.pulls) and the engine (sim.engine) only drive it, on a clock or in logical time.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable
from typing import Literal

import msgspec

from geomav.bus.messages import Message, MsgId, Request, msg_id
from geomav.errors import InputError

REPEAT_SPAN = 0.5  # the copies of a message go out in the first half of its round
SOFT = 0.25  # the first pull, as a fraction of the round
RETRY = 0.125  # between pull attempts
ATTEMPTS = 3  # origin, then holders twice
STRATEGIES = ("none", "repeat", "pull", "zenoh")
_BARE: tuple[Literal["none", "pull", "zenoh"], ...] = ("none", "pull", "zenoh")  # the ones that take no argument
MAX_COPIES = 16


class Recovery(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A run's recovery strategy; copies is repeat's r (1 otherwise)."""

    strategy: Literal["none", "repeat", "pull", "zenoh"] = "none"
    copies: int = 1

    @property
    def label(self) -> str:
        return f"repeat:{self.copies}" if self.strategy == "repeat" else self.strategy

    def copy_offsets_s(self, deadline_s: float) -> list[float]:
        """When each transmission of a message goes out, seconds after the first."""
        return [c * REPEAT_SPAN * deadline_s / self.copies for c in range(self.copies)]

    @property
    def shortest_round(self) -> float:
        """The fraction of a deadline a round lasts at least, for an agent behind the schedule:
        a quarter, or long enough for every pull attempt to be answered."""
        return SOFT + ATTEMPTS * RETRY if self.strategy == "pull" else 0.25

    def attempt_offsets_s(self, deadline_s: float) -> list[float]:
        """When each pull attempt is made, seconds into a round (none unless pull)."""
        if self.strategy != "pull":
            return []
        return [(SOFT + a * RETRY) * deadline_s for a in range(ATTEMPTS)]


NONE = Recovery()


class Ask(msgspec.Struct, frozen=True):
    """A pull as its requester asked it: the request, and when (on its clock) it first asked for
    what it asks (a later attempt's replies are timed from the first)."""

    request: Request
    since: float


def wanted(expected: Iterable[int], me: int, whole: Callable[[int], bool]) -> list[int]:
    """The origins a MAV pulls from at an attempt: the members it expects (their shares, or their
    votes), but itself and those it holds whole, in order."""
    return [s for s in sorted(expected) if s != me and not whole(s)]


def responder(attempt: int, origin: int) -> int | None:
    """Whom an attempt asks: the origin itself first, then every holder (None)."""
    return origin if attempt == 0 else None


def responders(attempt: int, origin: int, requester: int, n: int) -> list[int]:
    """The MAVs an attempt's query reaches (see responder)."""
    if responder(attempt, origin) is not None:
        return [origin]
    return [origin, *(r for r in range(n) if r not in (requester, origin))]


def fresh(held: Iterable[Message], have: Collection[MsgId]) -> list[Message]:
    """What a holder sends back to a pull: what it holds of the origin but what the requester has
    (or was sent already), in id order."""
    return [m for m in sorted(held, key=msg_id) if msg_id(m) not in have]


def recovery(text: str) -> Recovery:
    """none, repeat:R (2 <= R <= MAX_COPIES), pull or zenoh; InputError (one line) otherwise."""
    name, _, arg = text.strip().partition(":")
    if name in _BARE and not arg:
        return Recovery(name)
    if name == "repeat":
        try:
            copies = int(arg)
        except ValueError:
            copies = 0
        if 2 <= copies <= MAX_COPIES:
            return Recovery("repeat", copies)
        raise InputError(f"repeat:R needs 2 <= R <= {MAX_COPIES} copies, got {text!r}")
    raise InputError(f"unknown recovery strategy {text!r} (none, repeat:R, pull, zenoh)")


def in_logical_time(strategy: Recovery) -> Recovery:
    """The strategy, if the engine can fly it; InputError for zenoh, which acts below the application."""
    if strategy.strategy == "zenoh":
        raise InputError("the engine and what-if work on messages: the zenoh strategy acts below them "
                         "(geomav swarm --loss-layer transport --recovery zenoh)")
    return strategy
