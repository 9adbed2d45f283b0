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
from collections.abc import Callable
from pathlib import Path

import msgspec

from geomav.core.algorithms import Algorithm
from geomav.worldgen.geojson import world_geojson
from geomav.analysis.history import load
from geomav.runtime.provenance import provenance
from geomav.analysis.results import RunResult, summarize
from geomav.bus.links import Faults
from geomav.bus.recording import PROVENANCE_METADATA, RUN_METADATA, merge, params_json
from geomav.bus.records import RECORDS_VERSION, TOPIC_WORLD, GeoJSON
from geomav.bus.topology import endpoint, free_ports, release_ports, ring_links
from geomav.worldgen import World, save_world

TERM_GRACE_S = 5.0


class SwarmOptions(msgspec.Struct, frozen=True):
    run: str
    seed: int
    algorithm: Algorithm
    faults: Faults
    deadline: float
    startup_timeout: float
    timeout: float
    out: str
    connect: list[str] = []
    zenoh_config: str | None = None


class SwarmFailed(Exception):
    """The run itself failed (an agent crashed, startup timed out, the overall timeout passed)."""


def agent_argv(work: Path, agent: int, opts: SwarmOptions, record: Path, listen: str, connect: list[str]) -> list[str]:
    alg = opts.algorithm
    argv = [
        sys.executable, "-m", "geomav.cli", "agent", "--world", str(work / "world.json"),
        "--faults", str(work / "faults.json"), "--id", str(agent),
        "--run", opts.run, "--seed", str(opts.seed), "--algorithm", str(alg.number),
        "--indicator", str(alg.indicator), "--threshold", str(alg.threshold),
        "--deadline", str(opts.deadline), "--startup-timeout", str(opts.startup_timeout), "--record", str(record),
    ]
    if alg.members is not None:
        argv += ["--members", ",".join(map(str, alg.members))]
    if alg.indicators is not None:
        argv += ["--subset", ",".join(map(str, alg.indicators))]
    if opts.zenoh_config:  # the user's settings, with the swarm's own endpoints inserted
        argv += ["--zenoh-config", opts.zenoh_config]
    argv += ["--listen", listen]
    for ep in connect:
        argv += ["--connect", ep]
    return argv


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


def run_swarm(world: World, opts: SwarmOptions, on_progress: Callable[[int, int], None] = lambda done, total: None) -> RunResult:
    """Fly one mission with one process per MAV; the result, from the merged recording.

    on_progress(steps completed by all agents together, total) is called as agents report.
    Raises SwarmFailed (after merging and reaping) if the run itself failed.
    """
    out = Path(opts.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    work = out.parent / f".{out.stem}.parts"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    world_path = work / "world.json"
    save_world(world, world_path)
    (work / "faults.json").write_bytes(msgspec.json.encode(opts.faults))
    n, total = world.n, world.n * len(world.steps)
    ports = free_ports(n)
    procs: list[subprocess.Popen] = []
    parts = [work / f"mav{u}.mcap" for u in range(n)]
    started = time.monotonic()
    failure: str | None = None
    selector = selectors.DefaultSelector()
    try:
        for u in range(n):
            connect = [endpoint(ports[j]) for j in ring_links(u)] + list(opts.connect)
            argv = agent_argv(work, u, opts, parts[u], endpoint(ports[u]), connect)
            with open(work / f"mav{u}.log", "wb") as log:
                p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=log, stdin=subprocess.DEVNULL,
                                     start_new_session=True, env={**os.environ, "RUST_BACKTRACE": "0"})
            procs.append(p)
            os.set_blocking(p.stdout.fileno(), False)
            selector.register(p.stdout, selectors.EVENT_READ, u)
        done, buffers, open_pipes = 0, [b""] * n, n
        deadline = started + opts.timeout
        while open_pipes:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                failure = f"overall timeout of {opts.timeout:g} s passed"
                break
            for key, _ in selector.select(timeout=min(remaining, 1.0)):
                u = key.data
                chunk = key.fileobj.read()
                if not chunk:
                    selector.unregister(key.fileobj)
                    open_pipes -= 1
                    continue
                buffers[u] += chunk
                *lines, buffers[u] = buffers[u].split(b"\n")
                for line in lines:
                    try:
                        event = json.loads(line)
                    except ValueError:
                        continue
                    if isinstance(event, dict) and event.get("event") == "step":
                        done += 1
                        on_progress(done, total)
    except KeyboardInterrupt:
        failure = "interrupted"
    finally:
        selector.close()
        _stop(procs)
        release_ports(ports)
        for p in procs:
            p.stdout.close()
    wall = time.monotonic() - started
    if failure is None:
        codes = {u: p.returncode for u, p in enumerate(procs) if p.returncode != 0}
        if codes:
            first = min(codes)
            log = (work / f"mav{first}.log").read_text(errors="replace").strip().splitlines()
            reason = next((line for line in log if line.startswith("geomav agent")), f"exit code {codes[first]}")
            failure = f"{len(codes)} agent(s) failed; first: {reason}"
    params = {
        "run": opts.run, "seed": opts.seed, "algorithm": opts.algorithm.number,
        "algorithm_options": msgspec.to_builtins(opts.algorithm), "n": n, "m": world.m, "k": world.k,
        "deadline": opts.deadline, "faults": msgspec.to_builtins(opts.faults), "layout": world.layout,
        "topology": "router chain with chords (i-1, i//2)", "outcome": failure or "completed",
        "records_version": RECORDS_VERSION,
    }
    extra = [(TOPIC_WORLD, GeoJSON(world_geojson(world)))]
    metadata = {RUN_METADATA: params_json(params), PROVENANCE_METADATA: provenance()}
    warnings = merge(parts, out, metadata, world_path.read_bytes(), time.time_ns(), extra)
    if failure is None:
        shutil.rmtree(work, ignore_errors=True)
    result = summarize(load(out), wall)
    if warnings:
        result = msgspec.structs.replace(result, warning="; ".join(warnings))
    if failure is not None:
        raise SwarmFailed(f"{failure} (recording: {out}, agent logs: {work})")
    return result
