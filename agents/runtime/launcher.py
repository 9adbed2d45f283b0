"""Starting and stopping a swarm's agent processes: forked by the fork server, or, in a network
namespace, a fresh interpreter; each with its log (its stderr) and the progress lines the spawner
watches; stopped with SIGTERM, then SIGKILL after a bound, and reaped."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from geomav.bus.io.netns import Forwarder
from geomav.runtime.chaos import Process
from geomav.runtime.forkserver import ForkServer
from geomav.runtime.spawned import SPAWNER_ENV, Watch

TERM_GRACE_S = 5.0


def stop(processes: list[Process]) -> None:
    """SIGTERM every live agent process (woken first, if paused), wait a bounded time, SIGKILL the
    rest, reap all."""
    procs = [p.popen for p in processes]
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGCONT)
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + TERM_GRACE_S
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
    for p in procs:
        p.wait()


def log_of(work: Path, agents: tuple[int, ...], incarnation: int) -> Path:
    """A process's stderr: mav3.log, mav3.1.log after a restart; mav0-9.log for agents 0 to 9."""
    name = f"mav{agents[0]}" if len(agents) == 1 else f"mav{agents[0]}-{agents[-1]}"
    return work / (f"{name}.log" if not incarnation else f"{name}.{incarnation}.log")


class Launcher:
    """Starts a process of agents for the nemesis's chaos, and watches it: forked by the fork server,
    or, in a network namespace, a fresh interpreter. Chaos holds it before the fork server starts
    (the server closes before the ports, the processes' pipes after them): prepare sets the server."""

    def __init__(self, work: Path, forwarder: Forwarder | None, watch: Watch) -> None:
        self.work, self.forwarder, self.watch = work, forwarder, watch
        self.server: ForkServer | None = None

    def __call__(self, agents: tuple[int, ...], incarnation: int, joined_ns: int | None) -> Process:
        mission = str(self.work / "mission.json")
        args = ["agent", "--mission", mission, "--id", ",".join(map(str, agents))]
        if incarnation:
            args += ["--incarnation", str(incarnation), "--joined", str(joined_ns)]
        env = {"RUST_BACKTRACE": "0"}
        with open(log_of(self.work, agents, incarnation), "wb") as log:
            if self.server is not None:
                flight = {"mission_file": mission, "ids": list(agents), "incarnation": incarnation,
                          "joined_ns": joined_ns}
                return self.watch.add(Process(agents, incarnation, self.server.fork("agent", flight, args, env, log)))
            argv = [sys.executable, "-m", "geomav.cli", *args]
            p = subprocess.Popen(argv if self.forwarder is None else self.forwarder.command(agents[0], argv),
                                 stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL, start_new_session=True,
                                 env={**os.environ, **env, SPAWNER_ENV: str(os.getpid())})
        assert p.stdout is not None  # stdout=PIPE
        os.set_blocking(p.stdout.fileno(), False)
        return self.watch.add(Process(agents, incarnation, p))


def last_words(work: Path, p: Process, agent: int) -> str:
    """The line its process's stderr says why the agent failed in, else the process's last line."""
    try:
        log = log_of(work, p.agents, p.incarnation).read_text(errors="replace").strip().splitlines()
    except OSError:  # its folder removed, or a disk that took nothing
        return ""
    said = [line for line in log if line.startswith((f"geomav agent {agent}:", "geomav: error:"))]
    return (said or log or [""])[0 if said else -1][:300]
