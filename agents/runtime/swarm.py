"""Spawning a swarm: n agent processes (or fewer, each flying several agents on one session) on a
loopback Zenoh topology, watched, reaped, merged.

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
from geomav.bus.security import OBSERVER_FILE, issue, load_secret
from geomav.bus.topology import (
    circulant_links,
    description,
    endpoint,
    free_ports,
    mesh_links,
    release_ports,
    survivable,
)
from geomav.errors import InputError
from geomav.mission import AgentSetup, Mission, RunParams, format_ids, metadata_of, record_of, save_mission
from geomav.runtime.chaos import Chaos, Process
from geomav.runtime.forkserver import Forked, ForkServer
from geomav.runtime.live import Server, Watching, observer_config
from geomav.runtime.mav import SPAWNER_ENV
from geomav.runtime.provenance import provenance
from geomav.worldgen import World
from geomav.worldgen.geojson import world_geojson
from geomav.worldgen.model import encode_world

TERM_GRACE_S = 5.0
OBSERVE_WITHIN_S = 5.0  # how long the others' start waits for the observer to reach the first process (--live)


def default_timeout(world: World, params: RunParams) -> float:
    """Seconds a whole run may take: the startup (an agent may take one startup timeout to connect,
    then one to see the others), the whole schedule, and slack for a loaded machine (5 s a step,
    30 s to finish), so that an agent's own startup error is what the run reports."""
    steps = len(world.steps)
    return 2 * params.startup_timeout + params.schedule(world).closing_end() + 5 * steps + 30


# the topologies of transport mode, as recordings name them
MESHES = {"udp": "full mesh, every link through a UDP relay",
          "tcp": "full mesh, each agent in a network namespace, IP packets through a forwarder"}


def groups_of(ids: Sequence[int], per_process: int) -> list[tuple[int, ...]]:
    """The agents each process flies: per_process of the ids at a time, in order (the last process
    may have fewer)."""
    return [tuple(ids[first:first + per_process]) for first in range(0, len(ids), per_process)]


def check_layout(params: RunParams, per_process: int, ids: Sequence[int], n: int) -> None:
    """What this host flies (ids, per_process to a process) against what acts on more than that:
    several agents per process share its session and its fate, and a run split across hosts shares
    no machine; what cannot hold is refused (InputError)."""
    if not ids or not set(ids) <= set(range(n)) or len(set(ids)) < len(ids):
        raise InputError(f"--ids takes distinct ids in 0..{n - 1}, got {format_ids(ids) if ids else 'none'}")
    if len(ids) < n and (params.secure or params.loss_layer == "transport"):
        raise InputError(f"--ids {format_ids(ids)} (a part of the swarm) cannot go with "
                         f"{'--secure (its identities are issued by one spawner)' if params.secure else '--loss-layer transport (its relays or namespaces are on one host)'}")
    if not 1 <= per_process <= len(ids):
        raise InputError(f"--agents-per-process must be in 1..{len(ids)}, got {per_process}")
    if per_process == 1:
        return
    struck = sorted({a.action for a in params.faults.nemesis} - {"liar"})
    why = ("--secure (a session authenticates as one agent)" if params.secure else
           "--loss-layer transport (it drops a link's datagrams, and co-resident agents share no link)"
           if params.loss_layer == "transport" else
           f"nemesis {', '.join(struck)} (it strikes a process, which is every agent in it)" if struck else "")
    if why:
        raise InputError(f"--agents-per-process {per_process} cannot go with {why}")


def _survived(params: RunParams, processes: int, n: int) -> int:
    """The deaths the topology of this many processes survives: as asked with a process an agent,
    else as many as by default among that many (several to a process, or a part of the swarm here)."""
    return params.survive if processes == n else survivable(processes)


def links_of(params: RunParams, processes: int, n: int) -> list[tuple[int, int]]:
    """(p, q): process p connects to process q. Transport mode: every pair, one relay each (see
    relay)."""
    if params.loss_layer == "transport":
        return [(p, q) for p in range(processes) for q in mesh_links(p)]
    survive = _survived(params, processes, n)
    return [(p, q) for p in range(processes) for q in circulant_links(p, processes, survive)]


def topology_of(params: RunParams, groups: list[tuple[int, ...]], n: int, listen: Sequence[str],
                connect: Sequence[str]) -> str:
    """The topology as recordings name it."""
    if params.loss_layer == "transport":
        return MESHES[params.transport]
    processes, here = len(groups), [u for group in groups for u in group]
    between = description(processes, _survived(params, processes, n))
    per_process = len(groups[0])
    topology = between if per_process == 1 else f"{per_process} agents to a process and its session; between processes, {between}"
    if len(here) == n:
        return topology
    ends = [f"listening on {', '.join(listen)}"] * bool(listen) + [f"connected to {', '.join(connect)}"] * bool(connect)
    return f"agents {format_ids(here)} of {n} on this host ({'; '.join(ends) or 'no endpoint of its own'}): {topology}"


def mission_of(world: World, params: RunParams, work: Path, groups: list[tuple[int, ...]], ports: list[int],
               connect: Sequence[str] = (), listen: Sequence[str] = (), zenoh_config: str | None = None,
               relay_ports: dict[tuple[int, int], int] | None = None, telemetry: bool = False) -> Mission:
    """Process p listens on its own loopback port (the first also on the user's endpoints), connects
    to its links (and the user's endpoints), and each of its agents u records to work/mav<u>.mcap;
    agents of other hosts have no setup here. Transport mode over UDP: each link through its
    relay's port (relay_ports); over TCP: every agent on its namespace's address (see netns).
    --secure: fresh identities, each agent's secret in its own file in work."""
    proto = params.transport

    def at(p: int) -> str:
        return endpoint(PORT, address(p)) if params.loss_layer == "transport" and proto == "tcp" else \
            endpoint(ports[p], protocol=proto)

    def to(p: int, q: int) -> str:
        return endpoint(relay_ports[(p, q)], protocol=proto) if relay_ports else at(q)

    links = links_of(params, len(groups), world.n)
    identities, secrets = issue(world.n, work, telemetry) if params.secure else (None, [None] * world.n)
    agents: list[AgentSetup | None] = [None] * world.n
    for p, group in enumerate(groups):
        for u in group:
            agents[u] = AgentSetup([at(p)] + list(listen) * (p == 0), [to(p, q) for (v, q) in links if v == p] + list(connect),
                                   str(work / f"mav{u}.mcap"), secrets[u])
    return Mission(world, params, agents, zenoh_config, identities, telemetry)


def observed(mission: Mission, groups: list[tuple[int, ...]]) -> list[str]:
    """Where an observer connects: the first, middle and last processes' own endpoints (it takes the
    first that answers, and the next if that process dies)."""
    firsts = [mission.agents[group[0]].listen[0] for group in groups]
    return list(dict.fromkeys([firsts[0], firsts[len(firsts) // 2], firsts[-1]]))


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


def _log(work: Path, agents: tuple[int, ...], incarnation: int) -> Path:
    """A process's stderr: mav3.log, mav3.1.log after a restart; mav0-9.log for agents 0 to 9."""
    name = f"mav{agents[0]}" if len(agents) == 1 else f"mav{agents[0]}-{agents[-1]}"
    return work / (f"{name}.log" if not incarnation else f"{name}.{incarnation}.log")


def _spawn(mission_file: Path, agents: tuple[int, ...], incarnation: int, joined_ns: int | None, work: Path,
           forwarder: Forwarder | None, server: ForkServer | None) -> Process:
    """Start a process of agents: forked by the server, or (in a network namespace) a fresh interpreter."""
    args = ["agent", "--mission", str(mission_file), "--id", ",".join(map(str, agents))]
    if incarnation:
        args += ["--incarnation", str(incarnation), "--joined", str(joined_ns)]
    env = {"RUST_BACKTRACE": "0"}
    with open(_log(work, agents, incarnation), "wb") as log:
        if server is not None:
            return Process(agents, incarnation, server.fork(args, env, log))
        argv = [sys.executable, "-m", "geomav.cli", *args]
        p = subprocess.Popen(argv if forwarder is None else forwarder.command(agents[0], argv), stdout=subprocess.PIPE,
                             stderr=log, stdin=subprocess.DEVNULL, start_new_session=True,
                             env={**os.environ, **env, SPAWNER_ENV: str(os.getpid())})
    os.set_blocking(p.stdout.fileno(), False)
    return Process(agents, incarnation, p)


class Watch:
    """Reads the agents' progress lines (ready, step, finished, exited) until every pipe closes."""

    def __init__(self) -> None:
        self.selector = selectors.DefaultSelector()
        self.buffers: dict[Process, bytes] = {}

    def add(self, p: Process) -> Process:
        self.selector.register(p.popen.stdout, selectors.EVENT_READ, p)
        self.buffers[p] = b""
        return p

    def run(self, timeout: float, on_event: Callable[[Process, int, str, int | None, int | None], None],
            due: Callable[[], float | None], tick: Callable[[], None]) -> str | None:
        """Why the run failed, if it did; on_event(process, agent, event, step, code) for each progress
        line of one of its agents, tick after each wake, due: when to wake next at the latest."""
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
                        if isinstance(event, dict) and isinstance(event.get("event"), str) and event.get("agent") in p.agents:
                            step, code = event.get("step"), event.get("code")
                            on_event(p, event["agent"], event["event"], step if isinstance(step, int) else None,
                                     code if isinstance(code, int) else None)
                tick()
            return None
        finally:
            self.selector.close()


def _last_words(work: Path, p: Process, agent: int) -> str:
    """The line its process's stderr says why the agent failed in, else the process's last line."""
    log = _log(work, p.agents, p.incarnation).read_text(errors="replace").strip().splitlines()
    said = [line for line in log if line.startswith((f"geomav agent {agent}:", "geomav: error:"))]
    return (said or log or [""])[0 if said else -1][:300]


def _failure(exits: list[Exit]) -> str | None:
    failed = [e for e in exits if e.code != 0 and not e.scheduled]
    if not failed:
        return None
    first = failed[0]
    return f"{len(failed)} agent(s) failed; first: {first.last_words or f'agent {first.agent} exit code {first.code}'}"


def run_swarm(world: World, params: RunParams, out: str | Path, *, timeout: float | None = None,
              connect: Sequence[str] = (), listen: Sequence[str] = (), zenoh_config: str | None = None,
              agents_per_process: int = 1, ids: Sequence[int] | None = None, telemetry: bool = False,
              live: tuple[str, int] | None = None, on_live: Callable[[str], None] = lambda url: None,
              on_progress: Callable[[int, int], None] = lambda done, total: None) -> RunResult:
    """Fly one mission with one process per MAV (or per agents_per_process MAVs, sharing its session);
    the result, from the merged recording.

    ids: the agents flown here, the others flown by other hosts' spawners with the same world and
    parameters, reached through the listen and connect endpoints (see parts); this host's
    recording is its part of the run.

    telemetry: the agents tell what they do on the telemetry key space (see geomav.bus.telemetry);
    live (host, port): and this spawner serves it over the Foxglove WebSocket protocol there (on_live
    gets its URL), from an observer session on the swarm's routers.

    on_progress(steps completed by all agents together, total) is called as agents report. A run
    that itself failed (an agent crashed, startup timed out, the timeout passed, Ctrl-C) is merged
    and reaped all the same, and its result says why in `failure`. Bad parameters are an InputError,
    before anything starts.
    """
    params = params.check(world)
    ids = tuple(range(world.n)) if ids is None else tuple(sorted(ids))
    check_layout(params, agents_per_process, ids, world.n)
    if (telemetry or live is not None) and params.loss_layer == "transport":
        raise InputError("--telemetry and --live cannot go with --loss-layer transport: its loss acts on every "
                         "packet of a link, the telemetry's too, which would change what the MAVs' packets meet")
    transport = params.loss_layer == "transport"
    relaying = transport and params.transport == "udp"
    forwarder = Forwarder(params.faults, params.seed, world.n) if transport and params.transport == "tcp" else None
    viewer = None if live is None else Server(world, *live)  # a port taken: an input error, before anything starts
    try:  # what fails while setting up stops the server
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        work = out.parent / f".{out.stem}.parts"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        steps = len(world.steps)
        timeout = timeout or default_timeout(world, params)
        groups = groups_of(ids, agents_per_process)
        links = links_of(params, len(groups), world.n)
        ports = free_ports(len(groups) + (len(links) if relaying else 0))
        relay_ports = dict(zip(links, ports[len(groups):])) if relaying else None
        mission = mission_of(world, params, work, groups, ports[:len(groups)], connect, listen, zenoh_config, relay_ports,
                             telemetry or live is not None)
        save_mission(mission, work / "mission.json")
        observing = None if viewer is None else observer_config(
            observed(mission, groups), zenoh_config, load_secret(work / OBSERVER_FILE) if params.secure else None)
        relays = Relays(params.faults, params.seed, links, ports[:world.n], ports[world.n:]) if relaying else forwarder
        spawner = Recorder(work / "spawner.mcap")
        server = ForkServer(work / "forkserver.log") if forwarder is None else None  # netns agents exec in theirs
        watch = Watch()
        strikes = [s for s in plan(params.faults.nemesis, world.n, params.seed) if s.agent in ids]  # the others' are theirs
        chaos = Chaos(strikes, world.n, len(ids), spawner,
                      lambda agents, incarnation, joined: watch.add(_spawn(work / "mission.json", agents, incarnation, joined,
                                                                            work, forwarder, server)))
    except BaseException:
        if viewer is not None:
            viewer.close()
        raise
    done = 0

    def on_event(p: Process, agent: int, event: str, step: int | None, code: int | None) -> None:
        nonlocal done
        if event == "step":
            done += 1  # a restarted agent reports steps again: the bar stops at its end
            on_progress(min(done, world.n * steps), world.n * steps)
        if chaos.on_event(p, agent, event, step, code) and relays is not None:  # loss starts with the mission
            relays.arm()

    started = time.monotonic()
    relayed = []
    watching = None
    try:
        if relays is not None:
            relays.start()
        for i, group in enumerate(groups):
            chaos.start(group)
            if i == 0 and viewer is not None and observing is not None:  # before the others start: it sees them all
                watching = Watching(params.run, world, observing, viewer)
                if not watching.connected(OBSERVE_WITHIN_S):  # it keeps trying meanwhile
                    on_live(f"not observed yet: no router answered in {OBSERVE_WITHIN_S:g} s ({watching.error})")
                on_live(viewer.url)
        failure = watch.run(timeout, on_event, chaos.due, chaos.tick)
    except KeyboardInterrupt:
        failure = "interrupted"
    except Exception as exc:  # a bug in the spawner: the agents are still stopped, merged and reported
        traceback.print_exc()
        failure = f"the spawner failed: {type(exc).__name__}: {exc}"
    finally:
        _stop([p.popen for p in chaos.processes])  # observed as they stop
        if watching is not None:
            on_live(f"served {watching.close()[0]} telemetry samples")
        elif viewer is not None:
            viewer.close()
        if server is not None:
            server.close()
        if relays is not None:
            relayed = relays.close()
        release_ports(ports)
        for p in chaos.processes:
            p.popen.stdout.close()
        exits = chaos.exits(lambda p, agent: _last_words(work, p, agent))
        spawner.close()
    wall = time.monotonic() - started
    failure = failure or _failure(exits)
    topology = topology_of(params, groups, world.n, listen, connect)
    metadata = {RUN_METADATA: metadata_of(params, failure or "completed", topology, None if len(ids) == world.n else ids),
                PROVENANCE_METADATA: provenance()}
    parts = [work / "spawner.mcap"] + [Path(record_of(mission.agents[u], p.incarnation))
                                       for p in chaos.processes for u in p.agents]
    warnings = merge(parts, out, metadata, encode_world(world), time.time_ns(),
                     [(TOPIC_WORLD, GeoJSON(world_geojson(world))), *((TOPIC_RELAY, r) for r in relayed)])
    if failure is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        failure = f"{failure} (recording: {out}, agent logs: {work})"
    result = summarize(load(out), wall)
    return msgspec.structs.replace(result, warning="; ".join(warnings) or result.warning, failure=failure)
