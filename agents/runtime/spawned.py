"""The handshake between a spawner and its agents: the spawner's pid in the environment an agent is
started with, and the progress lines (ready, step, finished, exited) the agent writes back on
stdout, one JSON object a line (say), which the spawner reads (Watch)."""

from __future__ import annotations

import json
import math
import selectors
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the spawner's; an agent imports this module too
    from geomav.runtime.chaos import Process

SPAWNER_ENV = "GEOMAV_SPAWNER"  # the spawner's pid, as it starts an agent
_saying = threading.Lock()


def say(**event: object) -> None:
    """A progress line, whole whichever of a process's agents says it (and to nobody once the
    spawner is gone)."""
    with _saying:
        try:
            sys.stdout.write(json.dumps(event) + "\n")
            sys.stdout.flush()
        except OSError:  # the pipe closed with the spawner: this agent is being stopped with it
            pass


class Watch:
    """Reads the agents' progress lines (ready, step, finished, exited) until every pipe closes."""

    def __init__(self) -> None:
        self.selector = selectors.DefaultSelector()
        self.buffers: dict[Process, bytes] = {}

    def add(self, p: Process) -> Process:
        self.selector.register(p.out, selectors.EVENT_READ, p)
        self.buffers[p] = b""
        return p

    def run(self, timeout: float, on_event: Callable[[Process, int, str, int | None, int | None], None],
            due_in: Callable[[], float | None], tick: Callable[[], None]) -> str | None:
        """Why the run failed, if it did; on_event(process, agent, event, step, code) for each progress
        line of one of its agents, tick after each wake, due_in: the host's seconds until it must wake."""
        deadline = time.monotonic() + timeout
        while self.buffers:
            now = time.monotonic()
            if now >= deadline:
                return f"overall timeout of {timeout:g} s passed"
            due = due_in()
            wake = min(deadline, now + 1.0, math.inf if due is None else now + due)
            for key, _ in self.selector.select(timeout=max(0.0, wake - now)):
                p: Process = key.data
                chunk = p.out.read()
                if not chunk:
                    self.selector.unregister(key.fileobj)
                    del self.buffers[p]
                    continue
                *lines, self.buffers[p] = (self.buffers[p] + chunk).split(b"\n")
                for line in lines:
                    try:
                        event = json.loads(line)
                    except ValueError:
                        continue
                    if (isinstance(event, dict) and isinstance(event.get("event"), str)
                            and event.get("agent") in p.agents):
                        step, code = event.get("step"), event.get("code")
                        on_event(p, event["agent"], event["event"], step if isinstance(step, int) else None,
                                 code if isinstance(code, int) else None)
            tick()
        return None

    def close(self) -> None:
        self.selector.close()
