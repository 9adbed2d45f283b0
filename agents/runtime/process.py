"""An agent process: the harness around one MAV, or several sharing the process's Zenoh session.

It owns what a process has: its signals (SIGTERM and SIGINT end the flights, the recordings stay
readable), its death with the spawner (PDEATHSIG), the threads of co-resident agents, the freeze
watchdog, and the exit codes each agent reports to the spawner.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path

import zenoh

from geomav.bus.io.recording import Recorder
from geomav.bus.io.security import Signer, Verifier, load_secret, secure_settings, secured
from geomav.bus.io.topology import AGENT_RUNTIME, connect_client, lease_s, session_config, zenoh_reason
from geomav.bus.io.zenoh_bus import ZenohBus, close_session
from geomav.bus.records import TOPIC_LIFECYCLE, Lifecycle, Milestone
from geomav.core.recovery import RETRY
from geomav.errors import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_STARTUP,
    InputError,
    Interrupted,
    StartupTimeout,
    WriteError,
)
from geomav.mission import Mission, load_mission, record_of
from geomav.runtime.away import REOPEN_AFTER_S
from geomav.runtime.clock import Clock, clock_of
from geomav.runtime.mav import Mav
from geomav.runtime.recover import begin_part
from geomav.runtime.spawned import SPAWNER_ENV, say
from geomav.worldgen.model import encode_world

TICK_S = 0.05  # the watchdog's tick: a longer silence of the clock is a freeze
STOP_WITHIN_S = 3.0  # how long a process's agents may take to stop on their threads (the spawner waits 5 s)


def watchdog(mav: Mav, lease: float) -> None:
    """Close a MAV's session the moment its process wakes from a freeze (the clock jumped by more
    than 3/4 of the lease while this thread slept too), before Zenoh's own reconnection can lose its
    race; the MAV's loop then opens a new one. Closing from the loop came too late in tests."""
    last = time.monotonic()
    while True:
        time.sleep(TICK_S)
        now = time.monotonic()
        if now - last > 0.75 * lease and not mav.away.thawed.is_set():
            mav.away.woke()
        last = now


def _raise_interrupted(signum: int, frame: object) -> None:
    raise Interrupted(signal.Signals(signum).name)


def _ignore_signals() -> None:
    """From here on the agent tidies up: a second signal must not cut that short."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _die_with_parent() -> None:
    """Ask Linux to SIGTERM this agent if its spawner dies, even by SIGKILL: no orphans."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the spawner's own teardown still reaps agents
        pass


def _ended(me: int, recorder: Recorder, exc: Exception, mav: Mav | None = None) -> int:
    """The exit code of an agent whose flight raised exc; why, on record, told (mav: if it flew) and
    (failed) on stderr."""
    def milestone(event: Milestone, detail: str) -> None:
        if recorder.error is not None:  # a write failed: nothing more goes on record
            return
        if mav is None:
            recorder.write(TOPIC_LIFECYCLE, Lifecycle(me, event, detail), time.time_ns())
        else:
            mav.journal.milestone(event, detail)

    if isinstance(exc, Interrupted):
        milestone("interrupted", str(exc))
        return EXIT_INTERRUPTED
    if isinstance(exc, WriteError):  # its recording is what it flies for; the others fly on without it
        print(f"geomav agent {me}: {exc}; it stopped flying", file=sys.stderr)
        return EXIT_FAILED
    if isinstance(exc, StartupTimeout):
        milestone("failed", str(exc))
        print(f"geomav agent {me}: {exc}", file=sys.stderr)
        return EXIT_STARTUP
    # a bug: the recording must survive it; one line for the spawner, then the traceback
    milestone("failed", f"{type(exc).__name__}: {exc}")
    print(f"geomav agent {me}: {type(exc).__name__}: {exc}", file=sys.stderr)
    traceback.print_exception(exc)
    return 1


def _told(mission: Mission) -> bytes | None:
    """The world the agents serve to observers as they tell their telemetry (None: they tell none)."""
    return encode_world(mission.world) if mission.telemetry else None


def _config(mission: Mission, me: int, lease: float, wait_for_links: bool = True) -> zenoh.Config:
    """The Zenoh config of agent me's session: a hub's client, or a router of the circulant."""
    setup, params = mission.setup(me), mission.params
    return session_config(setup.listen, setup.connect, mission.zenoh_config, params.startup_timeout, lease,
                          wait_for_links, "client" if params.routers else "router")


def _open(config: zenoh.Config, client_within_s: float | None = None) -> zenoh.Session:
    """A new session, opened aside, so that a SIGTERM (the spawner gone, say) interrupts the wait for
    its links; a hub's client (client_within_s: how long it tries its routers); StartupTimeout if
    Zenoh cannot open it."""
    opened: list[zenoh.Session | zenoh.ZError] = []
    interrupted = threading.Event()

    def open_it() -> None:
        try:
            opened.append(zenoh.open(config) if client_within_s is None else
                          connect_client(config, client_within_s, interrupted.is_set))
        except zenoh.ZError as exc:
            opened.append(exc)

    opener = threading.Thread(target=open_it, daemon=True)
    opener.start()
    try:
        while opener.is_alive():
            opener.join(0.1)
    finally:
        interrupted.set()
    if isinstance(opened[0], zenoh.ZError):
        if client_within_s is not None:
            raise StartupTimeout(f"reached none of its routers within {client_within_s:g} s: "
                                 f"{zenoh_reason(opened[0])}")
        raise StartupTimeout(f"cannot open the Zenoh session: {zenoh_reason(opened[0])}")
    return opened[0]


def agent(mission_file: str, ids: list[int], incarnation: int = 0, joined_ns: int | None = None) -> int:
    """The agent process's entry point (the `agent` verb's, and the fork server's for each agent it
    forks): fly agents ids of the mission file in this process (see run); InputError for ids it
    does not hold, or a restart that is not one agent's."""
    mission = load_mission(mission_file)
    if not ids or not all(0 <= u < mission.world.n for u in ids) or len(set(ids)) < len(ids):
        raise InputError(f"--id takes distinct ids in 0..{mission.world.n - 1}, got {','.join(map(str, ids))}")
    if incarnation < 0 or (incarnation > 0) != (joined_ns is not None):
        raise InputError("--incarnation N > 0 (a restart) goes with --joined, and only it does")
    for u in ids:
        mission.setup(u)  # InputError for an agent another host flies
    if incarnation and len(ids) > 1:
        raise InputError("a restart (--incarnation) is of one agent's process: give one --id")
    return run(mission, ids, incarnation, joined_ns)


def run(mission: Mission, ids: list[int], incarnation: int = 0, joined_ns: int | None = None) -> int:
    """Fly the parts of agents ids in this process, in their incarnation (> 0: restarted after a crash,
    the mission having started at joined_ns); one agent alone, on the main thread with a session of
    its own, or several, each on its thread, sharing one. Each agent's exit code goes on stdout
    ("exited"), and the process's is the first that is not 0: 0 done, 3 startup timed out, 130
    interrupted, 1 failed."""
    signal.signal(signal.SIGTERM, _raise_interrupted)
    signal.signal(signal.SIGINT, _raise_interrupted)
    os.environ.setdefault("ZENOH_RUNTIME", AGENT_RUNTIME)  # read as Zenoh first runs, when a session opens
    parent = int(os.environ.get(SPAWNER_ENV, os.getppid()))  # the spawner may be gone before this runs
    _die_with_parent()
    if os.getppid() != parent:  # the parent died before the request took effect
        return EXIT_INTERRUPTED
    recorders: dict[int, Recorder] = {}
    codes = dict.fromkeys(ids, EXIT_FAILED)  # what an agent whose flight never told ends with
    flusher = None
    try:
        for u in ids:
            recorders[u] = _part(mission, u, incarnation)
        flusher = Flusher(list(recorders.values()), mission.flush_s)
        if len(ids) == 1:
            codes[ids[0]] = _alone(mission, ids[0], recorders[ids[0]], incarnation, joined_ns)
        else:
            codes = _together(mission, recorders)
    except WriteError as exc:  # a part could not begin: no agent here flies
        print(f"geomav agent {ids[0]}: {exc}", file=sys.stderr)
    finally:
        _ignore_signals()
        if flusher is not None:
            flusher.stop()
        for u in ids:
            if u in recorders:
                recorders[u].close()
            say(agent=u, event="exited", code=codes[u])
    return next((c for c in codes.values() if c), 0)


def _part(mission: Mission, me: int, incarnation: int) -> Recorder:
    """An agent's part of the run, a recording from its first bytes (see runtime.recover)."""
    record = Path(record_of(mission.setup(me), incarnation))
    try:
        record.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WriteError(f"cannot write {record}: {exc.strerror}") from None
    recorder = Recorder(record)
    begin_part(recorder, mission, [me], incarnation)
    return recorder


class Flusher:
    """Hands each recorder's buffer to the OS every every_s of the host's seconds, whatever its agent
    is doing (a round waiting for the network writes nothing for seconds): a SIGKILL of every
    process then costs each agent at most that much. A write that fails is raised by the agent's
    next one."""

    def __init__(self, recorders: list[Recorder], every_s: float) -> None:
        self._stopped = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(recorders, every_s), daemon=True)
        self._thread.start()

    def _run(self, recorders: list[Recorder], every_s: float) -> None:
        while not self._stopped.wait(every_s):
            for recorder in recorders:
                try:
                    recorder.flush()
                except WriteError:  # kept by the recorder, raised on the agent's thread
                    pass

    def stop(self) -> None:
        self._stopped.set()
        self._thread.join(STOP_WITHIN_S)


def _keys(mission: Mission, me: int) -> tuple[dict[str, object] | None, Signer | None, Verifier | None]:
    """Under --secure: the agent's access-control settings for its session, its signer and the
    swarm's verifier (None, None, None without)."""
    setup = mission.setup(me)
    if setup.secret is None or mission.identities is None:
        return None, None, None
    secret, ids = load_secret(setup.secret), mission.identities
    return secure_settings(secret, ids, mission.params.run), Signer(secret.private), Verifier(ids.public_keys)


def _client_within(mission: Mission) -> float | None:
    """How long a hub's client tries its routers (the host's seconds); None: not a client."""
    params = mission.params
    return params.startup_timeout * params.dilation if params.routers else None


def _mission_time(mission: Mission) -> tuple[Clock, float]:
    """The clock the mission goes by (--dilation), and Zenoh's lease on it (in the host's seconds)."""
    params = mission.params
    return clock_of(params.dilation, mission.epoch_ns), lease_s(params.deadline) * params.dilation


def _alone(mission: Mission, me: int, recorder: Recorder, incarnation: int, joined_ns: int | None) -> int:
    """One agent with a session of its own, which a watchdog reopens as it wakes from a freeze."""
    world, params, setup = mission.world, mission.params, mission.setup(me)
    told = _told(mission)
    clock, lease = _mission_time(mission)
    bus = mav = None
    try:
        secure, signer, verifier = _keys(mission, me)

        def open_bus(wait_for_links: bool) -> ZenohBus:
            """The agent's bus; in the circulant, a first incarnation opens it only once its links are
            up, a restarted or thawed agent at once, since a link's other end may be dead."""
            config = _config(mission, me, lease, wait_for_links)
            recovery_s = params.deadline * params.dilation * RETRY if params.recovery.strategy == "zenoh" else None
            session = _open(config if secure is None else secured(config, secure), _client_within(mission))
            return ZenohBus(session, params.run, me, recovery_s, world=told, now_ns=clock.time_ns)

        if incarnation:  # as a woken MAV does: the others drop the dead process's links first (see away.reconnect)
            time.sleep(REOPEN_AFTER_S)
        bus = open_bus(not incarnation)
        mav = Mav(world, params, me, bus, recorder, clock=clock, incarnation=incarnation, signer=signer,
                  verifier=verifier, reopen=lambda: open_bus(False))
        threading.Thread(target=watchdog, args=(mav, lease), daemon=True).start()
        mav.fly_mission(joined_ns, [Path(record_of(setup, i)) for i in range(incarnation)])
        return 0
    except Exception as exc:
        return _ended(me, recorder, exc, mav)
    finally:
        _ignore_signals()
        if mav is not None:
            mav.journal.told_so_far()
        recorder.flush()
        if mav is not None:
            mav.membership.close()
        elif bus is not None:
            bus.close()


def _together(mission: Mission, recorders: dict[int, Recorder]) -> dict[int, int]:
    """Agents sharing this process's session (the first's endpoints), each flying on its own thread
    with its own bus, state, link model and recording; no watchdog, since a reopened session would be
    every agent's (and no nemesis freezes such a process). A SIGTERM stops them all."""
    world, params = mission.world, mission.params
    codes = dict.fromkeys(recorders, EXIT_INTERRUPTED)  # an agent's thread that never ends
    session = None
    try:
        clock, lease = _mission_time(mission)
        session = _open(_config(mission, next(iter(recorders)), lease), _client_within(mission))
        told = _told(mission)
        mavs = [Mav(world, params, u, ZenohBus(session, params.run, u, owned=False, world=told, now_ns=clock.time_ns),
                    recorder, clock=clock) for u, recorder in recorders.items()]

        def fly(mav: Mav) -> None:
            try:
                mav.fly_mission()
                codes[mav.me] = 0
            except Exception as exc:
                codes[mav.me] = _ended(mav.me, mav.journal.recorder, exc, mav)
            finally:
                mav.journal.told_so_far()
                mav.journal.flush()
                mav.membership.close()

        threads = [threading.Thread(target=fly, args=(mav,), daemon=True) for mav in mavs]
        for thread in threads:
            thread.start()
        try:
            for thread in threads:
                while thread.is_alive():
                    thread.join(0.1)
        except Interrupted:
            _ignore_signals()
            for mav in mavs:
                mav.membership.stop()
            end = time.monotonic() + STOP_WITHIN_S
            for thread in threads:
                thread.join(max(0.0, end - time.monotonic()))
    except Exception as exc:  # before any agent flies: the session did not open
        for u, recorder in recorders.items():
            codes[u] = _ended(u, recorder, exc)
    finally:
        if session is not None:
            close_session(session)
    return codes
