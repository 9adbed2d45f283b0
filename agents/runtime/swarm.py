"""Spawning a swarm: n agent processes on a loopback Zenoh topology, watched, reaped, merged.

Agents run in their own process group so that a Ctrl-C reaches the spawner first, which then stops
every agent (SIGTERM, then SIGKILL after a bound), merges what they recorded and reports.
"""

from __future__ import annotations

import json
import math
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

from geomav.analysis.history import load
from geomav.analysis.results import RunResult, summarize
from geomav.bus.nemesis import plan
from geomav.bus.netns import PORT, Forwarder, address
from geomav.bus.recording import PROVENANCE_METADATA, RUN_METADATA, Recorder, merge
from geomav.bus.records import TOPIC_RELAY, TOPIC_WORLD, Exit, GeoJSON
from geomav.bus.relay import Relays
from geomav.bus.security import issue
from geomav.bus.topology import (
    circulant_links,
    description,
    endpoint,
    free_ports,
    mesh_links,
    release_ports,
)
from geomav.mission import AgentSetup, Mission, RunParams, metadata_of, record_of, save_mission
from geomav.runtime.chaos import Chaos, Process
from geomav.runtime.forkserver import Forked, ForkServer
from geomav.runtime.mav import SPAWNER_ENV
from geomav.runtime.provenance import provenance
from geomav.worldgen import World
from geomav.worldgen.geojson import world_geojson
from geomav.worldgen.model import encode_world

TERM_GRACE_S = 5.0


def default_timeout(world: World, params: RunParams) -> float:
    """Seconds a whole run may take: the startup (an agent may take one startup timeout to connect,
    then one to see the others), the whole schedule, and slack for a loaded machine (5 s a step,
    30 s to finish), so that an agent's own startup error is what the run reports."""
    steps = len(world.steps)
    return 2 * params.startup_timeout + params.schedule(world).closing_end() + 5 * steps + 30


# the topologies of transport mode, as recordings name them
MESHES = {"udp": "full mesh, every link through a UDP relay",
          "tcp": "full mesh, each agent in a network namespace, IP packets through a forwarder"}


def links_of(params: RunParams, n: int) -> list[tuple[int, int]]:
    """(u, j): agent u connects to agent j. Transport mode: every pair, one relay each (see relay)."""
    if params.loss_layer == "transport":
        return [(u, j) for u in range(n) for j in mesh_links(u)]
    return [(u, j) for u in range(n) for j in circulant_links(u, n, params.survive)]


def mission_of(world: World, params: RunParams, work: Path, ports: list[int], connect: Sequence[str] = (),
               zenoh_config: str | None = None, relay_ports: dict[tuple[int, int], int] | None = None) -> Mission:
    """Agent u listens on its own loopback port, connects to its links (and the user's endpoints)
    and records to work/mav<u>.mcap. Transport mode over UDP: each link through its relay's port
    (relay_ports); over TCP: every agent on its namespace's address (see netns). --secure: fresh
    identities, each agent's secret in its own file in work."""
    proto = params.transport

    def at(u: int) -> str:
        return endpoint(PORT, address(u)) if params.loss_layer == "transport" and proto == "tcp" else \
            endpoint(ports[u], protocol=proto)

    def to(u: int, j: int) -> str:
        return endpoint(relay_ports[(u, j)], protocol=proto) if relay_ports else at(j)

    links = links_of(params, world.n)
    identities, secrets = issue(world.n, work) if params.secure else (None, [None] * world.n)
    agents = [AgentSetup([at(u)], [to(u, j) for (v, j) in links if v == u] + list(connect), str(work / f"mav{u}.mcap"),
                         secrets[u]) for u in range(world.n)]
    return Mission(world, params, agents, zenoh_config, identities)


def _stop(procs: list[subprocess.Popen | Forked]) -> None:
    """SIGTERM every live agent (woken first, if paused), wait a bounded time, SIGKILL the rest, reap all."""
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


def _log(work: Path, u: int, incarnation: int) -> Path:
    return work / (f"mav{u}.log" if not incarnation else f"mav{u}.{incarnation}.log")


def _spawn(mission_file: Path, u: int, incarnation: int, joined_ns: int | None, work: Path,
           forwarder: Forwarder | None, server: ForkServer | None) -> Process:
    """Start agent u's process: forked by the server, or (in a network namespace) a fresh interpreter."""
    args = ["agent", "--mission", str(mission_file), "--id", str(u)]
    if incarnation:
        args += ["--incarnation", str(incarnation), "--joined", str(joined_ns)]
    env = {"RUST_BACKTRACE": "0"}
    with open(_log(work, u, incarnation), "wb") as log:
        if server is not None:
            return Process(u, incarnation, server.fork(args, env, log))
        argv = [sys.executable, "-m", "geomav.cli", *args]
        p = subprocess.Popen(argv if forwarder is None else forwarder.command(u, argv), stdout=subprocess.PIPE,
                             stderr=log, stdin=subprocess.DEVNULL, start_new_session=True,
                             env={**os.environ, **env, SPAWNER_ENV: str(os.getpid())})
    os.set_blocking(p.stdout.fileno(), False)
    return Process(u, incarnation, p)


class Watch:
    """Reads the agents' progress lines (ready, step, finished) until every pipe closes."""

    def __init__(self) -> None:
        self.selector = selectors.DefaultSelector()
        self.buffers: dict[Process, bytes] = {}

    def add(self, p: Process) -> Process:
        self.selector.register(p.popen.stdout, selectors.EVENT_READ, p)
        self.buffers[p] = b""
        return p

    def run(self, timeout: float, on_event: Callable[[Process, str, int | None], None],
            due: Callable[[], float | None], tick: Callable[[], None]) -> str | None:
        """Why the run failed, if it did; on_event for each progress line, tick after each wake, due:
        when to wake next at the latest."""
        deadline = time.monotonic() + timeout
        try:
            while self.buffers:
                now = time.monotonic()
                if now >= deadline:
                    return f"overall timeout of {timeout:g} s passed"
                wake = min(deadline, now + 1.0, due() or math.inf)
                for key, _ in self.selector.select(timeout=max(0.0, wake - now)):
                    p = key.data
                    chunk = key.fileobj.read()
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
                        if isinstance(event, dict) and isinstance(event.get("event"), str):
                            step = event.get("step")
                            on_event(p, event["event"], step if isinstance(step, int) else None)
                tick()
            return None
        finally:
            self.selector.close()


def _last_words(work: Path, p: Process) -> str:
    """The line an agent's stderr says why it failed in, else its last line."""
    log = _log(work, p.agent, p.incarnation).read_text(errors="replace").strip().splitlines()
    said = [line for line in log if line.startswith(("geomav agent", "geomav: error:"))]
    return (said or log or [""])[0 if said else -1][:300]


def _failure(exits: list[Exit]) -> str | None:
    failed = [e for e in exits if e.code != 0 and not e.scheduled]
    if not failed:
        return None
    first = failed[0]
    return f"{len(failed)} agent(s) failed; first: {first.last_words or f'agent {first.agent} exit code {first.code}'}"


def run_swarm(world: World, params: RunParams, out: str | Path, *, timeout: float | None = None,
              connect: Sequence[str] = (), zenoh_config: str | None = None,
              on_progress: Callable[[int, int], None] = lambda done, total: None) -> RunResult:
    """Fly one mission with one process per MAV; the result, from the merged recording.

    on_progress(steps completed by all agents together, total) is called as agents report. A run
    that itself failed (an agent crashed, startup timed out, the timeout passed, Ctrl-C) is merged
    and reaped all the same, and its result says why in `failure`. Bad parameters are an InputError,
    before anything starts.
    """
    params = params.check(world)
    transport = params.loss_layer == "transport"
    relaying = transport and params.transport == "udp"
    forwarder = Forwarder(params.faults, params.seed, world.n) if transport and params.transport == "tcp" else None
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = out.parent / f".{out.stem}.parts"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    steps = len(world.steps)
    timeout = timeout or default_timeout(world, params)
    links = links_of(params, world.n)
    ports = free_ports(world.n + (len(links) if relaying else 0))
    relay_ports = dict(zip(links, ports[world.n:])) if relaying else None
    mission = mission_of(world, params, work, ports[:world.n], connect, zenoh_config, relay_ports)
    save_mission(mission, work / "mission.json")
    relays = Relays(params.faults, params.seed, links, ports[:world.n], ports[world.n:]) if relaying else forwarder
    spawner = Recorder(work / "spawner.mcap")
    server = ForkServer(work / "forkserver.log") if forwarder is None else None  # netns agents exec in theirs
    watch = Watch()
    chaos = Chaos(plan(params.faults.nemesis, world.n, params.seed), world.n, spawner,
                  lambda u, incarnation, joined: watch.add(_spawn(work / "mission.json", u, incarnation, joined, work,
                                                                   forwarder, server)))
    done = 0

    def on_event(p: Process, event: str, step: int | None) -> None:
        nonlocal done
        if event == "step":
            done += 1  # a restarted agent reports steps again: the bar stops at its end
            on_progress(min(done, world.n * steps), world.n * steps)
        if chaos.on_event(p, event, step) and relays is not None:  # loss starts with the mission
            relays.arm()

    started = time.monotonic()
    relayed = []
    try:
        if relays is not None:
            relays.start()
        for u in range(world.n):
            chaos.start(u)
        failure = watch.run(timeout, on_event, chaos.due, chaos.tick)
    except KeyboardInterrupt:
        failure = "interrupted"
    except Exception as exc:  # a bug in the spawner: the agents are still stopped, merged and reported
        traceback.print_exc()
        failure = f"the spawner failed: {type(exc).__name__}: {exc}"
    finally:
        _stop([p.popen for p in chaos.processes])
        if server is not None:
            server.close()
        if relays is not None:
            relayed = relays.close()
        release_ports(ports)
        for p in chaos.processes:
            p.popen.stdout.close()
        exits = chaos.exits(lambda p: _last_words(work, p))
        spawner.close()
    wall = time.monotonic() - started
    failure = failure or _failure(exits)
    topology = MESHES[params.transport] if transport else description(world.n, params.survive)
    metadata = {RUN_METADATA: metadata_of(params, failure or "completed", topology), PROVENANCE_METADATA: provenance()}
    parts = [work / "spawner.mcap"] + [Path(record_of(mission.agents[p.agent], p.incarnation)) for p in chaos.processes]
    warnings = merge(parts, out, metadata, encode_world(world), time.time_ns(),
                     [(TOPIC_WORLD, GeoJSON(world_geojson(world))), *((TOPIC_RELAY, r) for r in relayed)])
    if failure is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        failure = f"{failure} (recording: {out}, agent logs: {work})"
    result = summarize(load(out), wall)
    return msgspec.structs.replace(result, warning="; ".join(warnings) or result.warning, failure=failure)
