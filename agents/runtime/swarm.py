"""Spawning a swarm: n agent processes on a loopback Zenoh topology, watched, reaped, merged.

Agents run in their own process group so that a Ctrl-C reaches the spawner first, which then stops
every agent (SIGTERM, then SIGKILL after a bound), merges what they recorded and reports.
"""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

from geomav.analysis.history import load
from geomav.analysis.results import RunResult, summarize
from geomav.bus.netns import PORT, Forwarder, address
from geomav.bus.recording import PROVENANCE_METADATA, RUN_METADATA, merge
from geomav.bus.records import TOPIC_RELAY, TOPIC_WORLD, GeoJSON
from geomav.bus.relay import Relays
from geomav.bus.topology import (
    DESCRIPTION,
    endpoint,
    free_ports,
    mesh_links,
    release_ports,
    ring_links,
)
from geomav.mission import AgentSetup, Mission, RunParams, metadata_of, save_mission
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
    earlier = mesh_links if params.loss_layer == "transport" else ring_links
    return [(u, j) for u in range(n) for j in earlier(u)]


def mission_of(world: World, params: RunParams, work: Path, ports: list[int], connect: Sequence[str] = (),
               zenoh_config: str | None = None, relay_ports: dict[tuple[int, int], int] | None = None) -> Mission:
    """Agent u listens on its own loopback port, connects to its links (and the user's endpoints)
    and records to work/mav<u>.mcap. Transport mode over UDP: each link through its relay's port
    (relay_ports); over TCP: every agent on its namespace's address (see netns)."""
    proto = params.transport

    def at(u: int) -> str:
        return endpoint(PORT, address(u)) if params.loss_layer == "transport" and proto == "tcp" else \
            endpoint(ports[u], protocol=proto)

    def to(u: int, j: int) -> str:
        return endpoint(relay_ports[(u, j)], protocol=proto) if relay_ports else at(j)

    links = links_of(params, world.n)
    agents = [AgentSetup([at(u)], [to(u, j) for (v, j) in links if v == u] + list(connect), str(work / f"mav{u}.mcap"))
              for u in range(world.n)]
    return Mission(world, params, agents, zenoh_config)


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGTERM every live agent, wait a bounded time, SIGKILL the rest, reap all."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    end = time.monotonic() + TERM_GRACE_S
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
    for p in procs:
        p.wait()


def _spawn(mission_file: Path, u: int, log_path: Path, forwarder: Forwarder | None) -> subprocess.Popen:
    argv = [sys.executable, "-m", "geomav.cli", "agent", "--mission", str(mission_file), "--id", str(u)]
    if forwarder is not None:
        argv = forwarder.command(u, argv)
    with open(log_path, "wb") as log:
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL,
                             start_new_session=True, env={**os.environ, "RUST_BACKTRACE": "0"})
    os.set_blocking(p.stdout.fileno(), False)
    return p


def _watch(procs: list[subprocess.Popen], timeout: float, on_event: Callable[[str], None]) -> str | None:
    """Read the agents' progress lines (ready, step, finished) until every pipe closes; why the run
    failed, if it did."""
    selector = selectors.DefaultSelector()
    for u, p in enumerate(procs):
        selector.register(p.stdout, selectors.EVENT_READ, u)
    buffers, open_pipes = [b""] * len(procs), len(procs)
    deadline = time.monotonic() + timeout
    try:
        while open_pipes:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return f"overall timeout of {timeout:g} s passed"
            for key, _ in selector.select(timeout=min(remaining, 1.0)):
                chunk = key.fileobj.read()
                if not chunk:
                    selector.unregister(key.fileobj)
                    open_pipes -= 1
                    continue
                buffers[key.data] += chunk
                *lines, buffers[key.data] = buffers[key.data].split(b"\n")
                for line in lines:
                    try:
                        event = json.loads(line)
                    except ValueError:
                        continue
                    if isinstance(event, dict) and isinstance(event.get("event"), str):
                        on_event(event["event"])
        return None
    finally:
        selector.close()


def _agent_failure(procs: list[subprocess.Popen], work: Path) -> str | None:
    codes = {u: p.returncode for u, p in enumerate(procs) if p.returncode != 0}
    if not codes:
        return None
    first = min(codes)
    log = (work / f"mav{first}.log").read_text(errors="replace").strip().splitlines()
    said = (line for line in log if line.startswith(("geomav agent", "geomav: error:")))
    reason = next(said, f"exit code {codes[first]}")
    return f"{len(codes)} agent(s) failed; first: {reason}"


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
    procs: list[subprocess.Popen] = []
    relays = Relays(params.faults, params.seed, links, ports[:world.n], ports[world.n:]) if relaying else forwarder
    done = ready = 0

    def on_event(event: str) -> None:
        nonlocal done, ready
        if event == "step":
            done += 1
            on_progress(done, world.n * steps)
        elif event == "ready":
            ready += 1
            if relays is not None and ready == world.n:  # loss starts with the mission
                relays.arm()

    started = time.monotonic()
    relayed = []
    try:
        if relays is not None:
            relays.start()
        for u in range(world.n):
            procs.append(_spawn(work / "mission.json", u, work / f"mav{u}.log", forwarder))
        failure = _watch(procs, timeout, on_event)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        _stop(procs)
        if relays is not None:
            relayed = relays.close()
        release_ports(ports)
        for p in procs:
            p.stdout.close()
    wall = time.monotonic() - started
    failure = failure or _agent_failure(procs, work)
    topology = MESHES[params.transport] if transport else DESCRIPTION
    metadata = {RUN_METADATA: metadata_of(params, failure or "completed", topology), PROVENANCE_METADATA: provenance()}
    warnings = merge([a.record for a in mission.agents], out, metadata, encode_world(world), time.time_ns(),
                     [(TOPIC_WORLD, GeoJSON(world_geojson(world))), *((TOPIC_RELAY, r) for r in relayed)])
    if failure is None:
        shutil.rmtree(work, ignore_errors=True)
    else:
        failure = f"{failure} (recording: {out}, agent logs: {work})"
    result = summarize(load(out), wall)
    return msgspec.structs.replace(result, warning="; ".join(warnings) or result.warning, failure=failure)
