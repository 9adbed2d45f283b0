"""The nemesis at work in a swarm: it strikes agent processes, and the hub's routers, as the
schedule says and records it.

A strike at step S hits an agent when it reports the step before done (so it never shares at S),
a router when the first agent does, a strike at a time that many seconds after the mission
started (every agent ready), and nothing before the mission has started: a swarm short of a
member never starts. What the spawner sees of each strike, and of every process's end (a
router's: see runtime.routers), goes on record.
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable
from typing import IO, TYPE_CHECKING

from geomav.bus.io.recording import Recorder
from geomav.bus.nemesis import ON_ROUTERS, RECORDED, Strike
from geomav.bus.records import NOT_CARRIED_OUT, TOPIC_EXIT, TOPIC_NEMESIS, Exit, Nemesis
from geomav.runtime.clock import Clock
from geomav.runtime.forkserver import Forked

if TYPE_CHECKING:  # the spawner's, which imports both
    from geomav.runtime.routers import Routers

RESTART_WAIT_S = 5.0  # how long a crashed process may take to be reaped before its successor starts


class Process:
    """One agent process, of one agent or several (agents), in one incarnation; scheduled: the
    nemesis killed it; exited: each agent's exit code, as it said (see runtime.process.run)."""

    def __init__(self, agents: tuple[int, ...], incarnation: int, popen: subprocess.Popen | Forked) -> None:
        self.agents, self.incarnation, self.popen = agents, incarnation, popen
        self.scheduled = False
        self.exited: dict[int, int] = {}

    @property
    def out(self) -> IO[bytes]:
        """Its progress lines: its stdout, a pipe to the spawner."""
        assert self.popen.stdout is not None  # started with stdout=PIPE, or the fork server's pipe
        return self.popen.stdout


class Chaos:
    """spawn(agents, incarnation, joined_ns) starts a process of agents (and watches it). Only a
    process of one agent is struck: the spawner refuses strikes on processes shared by several."""

    def __init__(self, strikes: list[Strike], n: int, here: int, recorder: Recorder,
                 spawn: Callable[[tuple[int, ...], int, int | None], Process], clock: Clock) -> None:
        """n agents in the swarm, of which this spawner starts `here`; strikes on those only; clock:
        the mission's (a strike's time, a pause's length and the records are on it)."""
        self.strikes, self.n, self.here, self.recorder, self.spawn = list(strikes), n, here, recorder, spawn
        self.clock = clock
        self.current: dict[int, Process] = {}  # each agent's live incarnation
        self.processes: list[Process] = []  # every incarnation ever started
        self.beginning = [1] * n  # the step each agent is beginning, as it reported
        self.ready = 0
        self.started: float | None = None  # monotonic, once every agent here is ready (so all are)
        self.joined_ns: int | None = None  # the same on the wall clock, for restarted agents
        self.resume: list[tuple[float, Process, Strike]] = []  # paused processes, when they wake, and why
        self.routers: Routers | None = None  # the hub's, if this spawner runs them

    def start(self, agents: tuple[int, ...], incarnation: int = 0) -> Process:
        """Start a process of agents in its incarnation (> 0: a restart, told when the mission started)."""
        p = self.spawn(agents, incarnation, self.joined_ns if incarnation else None)
        self.current.update(dict.fromkeys(agents, p))
        self.processes.append(p)
        return p

    def _record(self, strike: Strike, action: str, p: Process | None, detail: str = "") -> None:
        """A strike on record: on an agent's process p, or (None) on a router (its index as the
        agent, the step the swarm was beginning as the step)."""
        at_s = None if self.started is None else self.clock.monotonic() - self.started
        step = self._begun() if p is None else self.beginning[strike.agent]
        record = Nemesis(strike.agent, action, strike.when, step, at_s, 0 if p is None else p.incarnation, detail)
        self.recorder.write(TOPIC_NEMESIS, record, self.clock.time_ns())
        self.recorder.flush()

    def on_event(self, p: Process, agent: int, event: str, step: int | None, code: int | None) -> bool:
        """A progress line of one of p's agents; whether it is the last agent's first "ready" (the
        mission starts)."""
        starts = False
        if event == "exited" and code is not None:
            p.exited[agent] = code
        elif event == "ready" and p.incarnation == 0:
            self.ready += 1
            if self.ready == self.here:
                self.started, self.joined_ns, starts = self.clock.monotonic(), self.clock.time_ns(), True
                for s in [s for s in self.strikes if s.action == "liar"]:
                    self._record(s, "liar", self.current[s.agent], s.strategy or "")
                    self.strikes.remove(s)
        elif event == "step" and step is not None and p is self.current.get(agent):
            self.beginning[agent] = step + 1
        return starts

    def _begun(self) -> int:
        """The step the first of this host's agents is beginning."""
        return max(self.beginning)

    def due_in(self) -> float | None:
        """In how many of the host's seconds the next timed strike or wake-up is due, if any is."""
        if self.started is None:
            return None
        times = [self.started + s.at_s for s in self.strikes if s.at_s is not None] + [x[0] for x in self.resume]
        return None if not times else self.clock.wall_s(max(0.0, min(times) - self.clock.monotonic()))

    def tick(self) -> None:
        """Strike whatever is due now (after every batch of progress lines, and when due_in says)."""
        if self.routers is not None:
            self.routers.watch()
        if self.started is None:
            return
        now = self.clock.monotonic()
        for wake in [x for x in self.resume if x[0] <= now]:
            self.resume.remove(wake)
            _, p, strike = wake
            if p.popen.poll() is None:
                p.popen.send_signal(signal.SIGCONT)
                self._record(strike, "resume", p)
        for s in list(self.strikes):
            begun = self._begun() if s.action in ON_ROUTERS else self.beginning[s.agent]
            if (s.step is not None and begun >= s.step) or (s.at_s is not None and now >= self.started + s.at_s):
                self.strikes.remove(s)
                self._strike(s, now)

    def _strike(self, s: Strike, now: float) -> None:
        if s.action in ON_ROUTERS:
            why = "no router of this spawner's" if self.routers is None else self.routers.kill(s.agent)
            return self._record(s, RECORDED[s.action], None, f"{NOT_CARRIED_OUT}: {why}" if why else "")
        p = self.current[s.agent]
        if p.popen.poll() is not None:
            return self._record(s, RECORDED[s.action], p,
                                f"{NOT_CARRIED_OUT}: the process had exited ({p.popen.returncode})")
        if s.action == "pause":
            p.popen.send_signal(signal.SIGSTOP)
            self._record(s, "pause", p, f"{s.duration_s:g} s")
            assert s.duration_s is not None
            self.resume.append((now + s.duration_s, p, s))
            return None
        p.scheduled = True
        p.popen.kill()
        self._record(s, RECORDED[s.action], p)
        if s.action == "crash-restart":
            try:
                p.popen.wait(RESTART_WAIT_S)
            except subprocess.TimeoutExpired:
                return self._record(s, "restart", p, f"{NOT_CARRIED_OUT}: the crashed process was not reaped")
            self._record(s, "restart", self.start(p.agents, p.incarnation + 1))
        return None

    def exits(self, last_words: Callable[[Process, int], str]) -> list[Exit]:
        """Every agent's end in every process, recorded (its own exit code, else its process's: killed,
        say), and every strike that never came due (call once all are reaped)."""
        for s in self.strikes:
            self._record(s, RECORDED[s.action], None if s.action in ON_ROUTERS else self.current[s.agent],
                         f"{NOT_CARRIED_OUT}: the mission ended first")
        self.strikes = []
        out = []
        for p in self.processes:
            for agent in p.agents:
                code = p.exited.get(agent, p.popen.returncode)
                assert code is not None  # every process is reaped by now
                out.append(Exit(agent, p.incarnation, code, p.scheduled, "" if code == 0 else last_words(p, agent)))
                self.recorder.write(TOPIC_EXIT, out[-1], self.clock.time_ns())
        return out
