"""The key-expression scheme.

    geomav/<run>/<kind>/<step>/<sender>   a message (kind: refpoint, abstain, vote)
    geomav/<run>/alive/<sender>/<step>/<session>
                                          liveliness token: the MAV is in the swarm, at step (0: starting)
    geomav/<run>/done/<sender>            liveliness token: the MAV has finished its mission
    geomav/<run>/stream/<sender>          every message of a sender, under the zenoh recovery strategy
    geomav/<run>/held/<holder>/<kind>/<step>/<origin>
                                          queryable: what holder holds of origin's share or vote (pull)
    geomav/<run>/hello/<sender>           a MAV's greeting as its mission starts (see messages.Hello)

Agents subscribe to geomav/** so that messages of other runs are seen, and recorded as ignored.
"""

from __future__ import annotations

import functools

from geomav.errors import InputError

ROOT = "geomav"
ALL = f"{ROOT}/**"


def message(run: str, kind: str, step: int, sender: int) -> str:
    return f"{ROOT}/{run}/{kind}/{step}/{sender}"


def alive(run: str, sender: int | None = None, step: int | None = None, session: str = "*") -> str:
    """A MAV's token at a step from one of its sessions; sender None: every MAV's tokens, step None:
    every token of the sender."""
    if sender is None:
        return f"{ROOT}/{run}/alive/**"
    return f"{ROOT}/{run}/alive/{sender}/" + ("**" if step is None else f"{step}/{session}")


def alive_of(key: str) -> tuple[int, int]:
    """(sender, step) of an alive token's key."""
    sender, step = key.rsplit("/", 3)[1:3]
    return int(sender), int(step)


def done(run: str, sender: int | None = None) -> str:
    return f"{ROOT}/{run}/done/{'*' if sender is None else sender}"


def stream(run: str, sender: int | None = None) -> str:
    """The one key a sender publishes on through a Zenoh advanced publisher (the zenoh strategy)."""
    return f"{ROOT}/{run}/stream/{'*' if sender is None else sender}"


def held(run: str, holder: int | None, kind: str = "**", step: int | None = None, origin: int | None = None) -> str:
    """A pull's key: holder None asks every holder; kind "**" is a holder's whole queryable."""
    where = f"{ROOT}/{run}/held/{'*' if holder is None else holder}/{kind}"
    return where if step is None else f"{where}/{step}/{origin}"


def hello(run: str, sender: int) -> str:
    return f"{ROOT}/{run}/hello/{sender}"


@functools.lru_cache(maxsize=4096)  # asked of every arrival
def is_hello(key: str) -> bool:
    """Whether key is a greeting's, of any run."""
    parts = key.split("/")
    return len(parts) == 4 and parts[0] == ROOT and parts[2] == "hello"


def holder_of(key: str) -> int:
    """The holder in a pull's reply key."""
    return int(key.split("/")[3])


@functools.lru_cache(maxsize=4096)  # a swarm's message keys repeat: each sender's, per kind and step
def message_of(key: str) -> tuple[str, str, int | None, int] | None:
    """(run, kind, step, sender) of a message's key as `message` writes it, or (run, "stream", None,
    sender) of a stream's; None for any other key."""
    parts = key.split("/")
    try:
        if len(parts) == 5 and parts[0] == ROOT:
            named = parts[1], parts[2], int(parts[3]), int(parts[4])
            return named if message(*named) == key else None
        if len(parts) == 4 and parts[0] == ROOT and parts[2] == "stream":
            sender = int(parts[3])
            return (parts[1], "stream", None, sender) if stream(parts[1], sender) == key else None
    except ValueError:
        pass
    return None


def sender_of(key: str) -> int:
    """The sender id at the end of a liveliness or message key."""
    return int(key.rsplit("/", 1)[1])


def check_run_id(run: str) -> str:
    """Run ids become key chunks: no '/', no wildcards, no '$'."""
    if not run or any(ch in run for ch in "/*$?#") or run != run.strip():
        raise InputError(f"run id {run!r} may not be empty or contain / * $ ? # or spaces at its ends")
    return run
