"""The hub's routers: a few Zenoh router processes of the swarm's own, which every agent process
is a client of (see geomav.bus.io.topology).

A router process (serve) opens its router session as the mission file sets it up, linked to the
routers before it, says it is ready, and carries the swarm's traffic until it is told to stop. The
spawner's side (Routers) forks them before any agent, each once the one before it is ready,
watches them as the swarm flies (a router that dies is recorded, and its clients carry on through
the others), strikes them as the nemesis says, and stops them once the agents are gone.
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from geomav.bus.io.recording import Recorder
from geomav.bus.io.security import load_secret, router_settings, secured
from geomav.bus.io.topology import lease_s, session_config, zenoh_reason
from geomav.bus.io.zenoh_bus import close_session
from geomav.bus.records import TOPIC_ROUTER, Router
from geomav.errors import EXIT_STARTUP
from geomav.mission import load_mission
from geomav.runtime.clock import Clock
from geomav.runtime.forkserver import Forked, ForkServer
from geomav.runtime.spawned import say

STOP_WITHIN_S = 5.0  # how long a router may take to close its session once told to stop


def serve(mission_file: str, index: int) -> int:
    """A router process: router `index` of the mission's hub, until SIGTERM (0) or until its session
    cannot open (3, one line on stderr)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: stop.set())
    mission = load_mission(mission_file)
    setup, params = mission.routers[index], mission.params
    config = session_config(setup.listen, setup.connect, mission.zenoh_config, params.startup_timeout,
                            lease_s(params.deadline) * params.dilation, role="hub")
    if setup.secret is not None and mission.identities is not None:
        config = secured(config, router_settings(load_secret(setup.secret), mission.identities, params.run))
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        print(f"geomav router {index}: cannot open its Zenoh session: {zenoh_reason(exc)}", flush=True,
              file=sys.stderr)
        return EXIT_STARTUP
    say(router=index, event="ready")
    while not stop.wait(1.0):
        pass
    close_session(session)
    return 0


class Routers:
    """The hub's router processes as the spawner runs them, forked by its fork server; each one's
    ups and downs go on the spawner's record."""

    def __init__(self, server: ForkServer, mission_file: Path, work: Path, recorder: Recorder, clock: Clock) -> None:
        self.server, self.mission_file, self.work = server, mission_file, work
        self.recorder, self.clock = recorder, clock
        self.processes: list[Forked] = []
        self.endpoints: list[str] = []
        self.down: set[int] = set()  # routers whose end is on record
        self.struck: set[int] = set()  # routers the nemesis killed

    def log(self, index: int) -> Path:
        return self.work / f"router{index}.log"

    def start(self, endpoints: list[str], within_s: float) -> str | None:
        """Start a router for each endpoint (its first listening one), each once the one before is
        ready (it links to those before it); why they could not all start within within_s, if not."""
        end = time.monotonic() + within_s
        for index, listening in enumerate(endpoints):
            with open(self.log(index), "wb") as log:
                p = self.server.fork("router", {"mission_file": str(self.mission_file), "index": index},
                                     ["router", "--mission", str(self.mission_file), "--index", str(index)],
                                     {"RUST_BACKTRACE": "0"}, log)
            self.processes.append(p)
            self.endpoints.append(listening)
            if not _ready(p, end):
                return f"router {index} did not start within {within_s:g} s ({self._last_words(index) or 'no word'})"
            self._record(Router(index, "up", listening))
        return None

    def kill(self, index: int) -> str:
        """The nemesis's kill of a router; "" if it was carried out, else why not."""
        p = self.processes[index]
        if p.poll() is not None:
            return f"the router had exited ({p.returncode})"
        self.struck.add(index)
        p.kill()
        return ""

    def watch(self) -> None:
        """Record each router that has ended since the last look."""
        for index, p in enumerate(self.processes):
            if index not in self.down and p.poll() is not None:
                self._ended(index)

    def stop(self) -> None:
        """SIGTERM every live router (the agents are gone), SIGKILL what is left after a bound; reap
        and record each."""
        alive = [p for p in self.processes if p.poll() is None]
        for p in alive:
            p.send_signal(signal.SIGTERM)
        end = time.monotonic() + STOP_WITHIN_S
        for p in alive:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for p in self.processes:
            p.stdout.close()
        self.watch()

    def _ended(self, index: int) -> None:
        self.down.add(index)
        code = self.processes[index].returncode
        self._record(Router(index, "down", self.endpoints[index], code, index in self.struck,
                            "" if code == 0 else self._last_words(index)))

    def _record(self, record: Router) -> None:
        self.recorder.write(TOPIC_ROUTER, record, self.clock.time_ns())
        self.recorder.flush()

    def _last_words(self, index: int) -> str:
        try:
            lines = self.log(index).read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return (lines or [""])[-1][:300]


def _ready(p: Forked, end: float) -> bool:
    """Whether router process p said it is ready before end (monotonic), or ended first."""
    buffer = b""
    while time.monotonic() < end and p.poll() is None:
        readable, _, _ = select.select([p.stdout], [], [], min(0.2, max(0.0, end - time.monotonic())))
        if readable:
            chunk = os.read(p.stdout.fileno(), 4096)
            if not chunk:
                return False
            buffer += chunk
            for line in buffer.split(b"\n"):
                try:
                    said = json.loads(line)
                except ValueError:
                    continue
                if isinstance(said, dict) and said.get("event") == "ready":
                    return True
    return False

