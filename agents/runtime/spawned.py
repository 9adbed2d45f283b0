"""An agent's side of its spawner's handshake: the spawner's pid in the environment it is started
with, and the progress lines it writes back on stdout (ready, step, finished, exited: see
runtime.swarm.Watch), one JSON object a line."""

from __future__ import annotations

import json
import sys
import threading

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
