"""Spawning a swarm: n agent processes (or fewer, each flying several agents on one session) on a
loopback Zenoh topology, watched, reaped, merged.

Agents run in their own process group so that a Ctrl-C reaches the spawner first, which then stops
every agent (SIGTERM, then SIGKILL after a bound), merges what they recorded and reports; SIGTERM and
SIGHUP do the same. Each process records its part in the parts folder (see runtime.recover), so a
spawner that dies leaves a run that `geomav recover` rebuilds.

A run has three phases: prepare (check, then the parts folder, the ports, the mission file, the
relays or forwarder, the fork server, the live view), fly (start the processes, watch them, strike
them as the nemesis says) and merge (the exits, the metadata, the merged recording, its summary).
What prepare and fly open is on one ExitStack, which closes whatever was opened, whatever failed
where, in this order: the agents, the live view, the fork server, the relays, the ports, the pipes,
the exits, the spawner's recorder.
"""

from __future__ import annotations

import shutil
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import msgspec
import zenoh

from geomav.analysis.history import load
from geomav.analysis.results import RunResult, summarize
from geomav.bus.io.merge import merge
from geomav.bus.io.netns import Forwarder
from geomav.bus.io.recording import PROVENANCE_METADATA, RUN_METADATA, Recorder
from geomav.bus.io.relay import Relays
from geomav.bus.io.security import OBSERVER_FILE, load_secret
from geomav.bus.io.topology import free_ports, release_ports
from geomav.bus.nemesis import ON_ROUTERS, plan
from geomav.bus.records import TOPIC_RELAY, TOPIC_WORLD, Exit, GeoJSON, Relayed
from geomav.errors import InputError, WriteError
from geomav.mission import Mission, RunParams, metadata_of, record_of, save_mission
from geomav.runtime.chaos import Chaos, Process
from geomav.runtime.clock import SPLIT_EPOCH_NS, clock_of
from geomav.runtime.forkserver import ForkServer
from geomav.runtime.launcher import Launcher, last_words, stop
from geomav.runtime.layout import (
    SwarmOptions,
    check_layout,
    default_timeout,
    groups_of,
    links_of,
    mission_of,
    observed,
    ports_needed,
    topology_of,
)
from geomav.runtime.live import Server, Watching, observer_config
from geomav.runtime.provenance import provenance
from geomav.runtime.recover import begin_part, parts_folder, save_world
from geomav.runtime.routers import Routers
from geomav.runtime.spawned import Watch
from geomav.worldgen import World
from geomav.worldgen.geojson import world_geojson
from geomav.worldgen.model import encode_world

STOPPING = (signal.SIGTERM, signal.SIGHUP)  # besides SIGINT: they stop a run as Ctrl-C does
OBSERVE_WITHIN_S = 5.0  # how long the others' start waits for the observer to reach the first process (--live)


class _LiveView:
    """--live: the Foxglove server (opened before anything starts: a port taken is an input error),
    then the observer that feeds it from the swarm's routers."""

    def __init__(self, world: World, where: tuple[str, int], on_live: Callable[[str], None]) -> None:
        self.world, self.on_live = world, on_live
        self.server = Server(world, *where)
        self.watching: Watching | None = None

    def observe(self, run: str, config: zenoh.Config) -> None:
        """Observe, once the first process is started and before the others are (so that it sees them all)."""
        self.watching = Watching(run, self.world, config, self.server)
        if not self.watching.connected(OBSERVE_WITHIN_S):  # it keeps trying meanwhile
            self.on_live(f"not observed yet: no router answered in {OBSERVE_WITHIN_S:g} s ({self.watching.error})")
        self.on_live(self.server.url)

    def close(self) -> None:
        if self.watching is not None:
            self.on_live(f"served {self.watching.close()[0]} telemetry samples")
        else:
            self.server.close()


def _failure(exits: list[Exit]) -> str | None:
    failed = [e for e in exits if e.code != 0 and not e.scheduled]
    if not failed:
        return None
    first = failed[0]
    return f"{len(failed)} agent(s) failed; first: {first.last_words or f'agent {first.agent} exit code {first.code}'}"


@dataclass
class _Prepared:
    """A swarm set up to fly; exits and relayed are filled in as its ExitStack closes."""

    world: World
    params: RunParams
    options: SwarmOptions
    ids: tuple[int, ...]
    out: Path
    work: Path
    groups: list[tuple[int, ...]]
    mission: Mission
    watch: Watch
    chaos: Chaos
    routers: Routers | None  # the hub's
    relays: Relays | Forwarder | None
    live: _LiveView | None
    observing: zenoh.Config | None  # where the live view's observer connects
    exits: list[Exit]
    relayed: list[Relayed]


def _checked(world: World, params: RunParams, options: SwarmOptions) -> tuple[RunParams, tuple[int, ...]]:
    """The parameters checked against the world, and the agents flown here; InputError for what
    cannot be flown."""
    params = params.check(world)
    ids = tuple(range(world.n)) if options.ids is None else tuple(sorted(options.ids))
    check_layout(params, options.agents_per_process, ids, world.n)
    if options.tells and params.loss_layer == "transport":
        raise InputError("--telemetry and --live cannot go with --loss-layer transport: its loss acts on every "
                         "packet of a link, the telemetry's too, which would change what the MAVs' packets meet")
    return params, ids


def _parts_folder(out: Path) -> Path:
    """Where the spawner and the agents record their parts of the run: emptied."""
    work = parts_folder(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
    except OSError as exc:
        raise WriteError(f"cannot write {work}: {exc.strerror}") from None
    return work


def _close_pipes(watch: Watch, processes: list[Process]) -> None:
    """Stop watching the processes' progress lines, and close their pipes."""
    watch.close()
    for p in processes:
        p.out.close()


def _reap(chaos: Chaos, work: Path, exits: list[Exit]) -> None:
    """Every agent's exit, recorded once all are reaped, into exits (none if no process started)."""
    if chaos.processes:
        exits.extend(chaos.exits(lambda p, agent: last_words(work, p, agent)))


def _prepare(world: World, params: RunParams, out: Path, options: SwarmOptions, stack: ExitStack,
             on_live: Callable[[str], None]) -> _Prepared:
    """Check, then set up the run, each resource on stack as it opens, in the reverse of the order it
    closes in (the live view, opened first, is moved up once the rest is set up); InputError for
    bad parameters, before anything starts."""
    params, ids = _checked(world, params, options)
    groups = groups_of(ids, options.agents_per_process)
    links = links_of(params, len(groups), world.n)
    ports = free_ports(ports_needed(params, len(groups), world.n))  # HostExhausted: nothing started, no folder
    stack.callback(release_ports, ports)
    transport = params.loss_layer == "transport"
    relaying = transport and params.transport == "udp"
    forwarder = Forwarder(params.faults, params.seed, world.n) if transport and params.transport == "tcp" else None
    with ExitStack() as viewing:
        live = None if options.live is None else _LiveView(world, options.live, on_live)
        if live is not None:
            viewing.callback(live.close)
        work = _parts_folder(out)
        spawner = Recorder(work / "spawner.mcap", lenient=True)  # it must stop, reap and report all the same
        stack.callback(spawner.close)
        exits: list[Exit] = []
        relayed: list[Relayed] = []
        watch = Watch()
        launcher = Launcher(work, forwarder, watch)
        strikes = [s for s in plan(params.faults.nemesis, world.n, params.seed)
                   if s.agent in ids or s.action in ON_ROUTERS]  # others' agents: theirs; the routers: this host's
        epoch_ns = time.time_ns() if options.ids is None else SPLIT_EPOCH_NS  # see runtime.clock
        clock = clock_of(params.dilation, epoch_ns)
        chaos = Chaos(strikes, world.n, len(ids), spawner, launcher, clock)
        stack.callback(_reap, chaos, work, exits)
        stack.callback(_close_pipes, watch, chaos.processes)  # every process started, when it closes
        mission = mission_of(world, params, work, groups, ports, options,
                             dict(zip(links, ports[len(groups):], strict=True)) if relaying else None, epoch_ns,
                             str(out))
        save_mission(mission, work / "mission.json")
        save_world(work, mission)
        begin_part(spawner, mission, ids, None, topology_of(params, groups, world.n, options), provenance())
        login = load_secret(work / OBSERVER_FILE) if params.secure and live is not None else None
        ca = None if mission.identities is None else mission.identities.ca
        observing = None if live is None else observer_config(observed(mission, groups), options.zenoh_config,
                                                              login, ca)
        relays = Relays(params.faults, params.seed, links, ports[:world.n], ports[world.n:]) if relaying else forwarder
        if relays is not None:
            stack.callback(lambda: relayed.extend(relays.close()))
        if forwarder is None:  # netns agents exec in theirs
            launcher.server = ForkServer(work / "forkserver.log")
            stack.callback(launcher.server.close)
        routers = None if not mission.routers or launcher.server is None else \
            Routers(launcher.server, work / "mission.json", work, spawner, clock)
        chaos.routers = routers
        stack.enter_context(viewing.pop_all())  # it closes right after the agents
    return _Prepared(world, params, options, ids, out, work, groups, mission, watch, chaos, routers, relays, live,
                     observing, exits, relayed)


def _fly(swarm: _Prepared, stack: ExitStack, on_progress: Callable[[int, int], None]) -> str | None:
    """Start the processes, watch them and strike them as the nemesis says until every pipe closes;
    why the run failed, if it did (Ctrl-C, the timeout, a bug in the spawner: the agents are still
    stopped, merged and reported)."""
    world, chaos, relays = swarm.world, swarm.chaos, swarm.relays
    total, done = world.n * len(world.steps), 0

    def on_event(p: Process, agent: int, event: str, step: int | None, code: int | None) -> None:
        nonlocal done
        if event == "step":
            done += 1  # a restarted agent reports steps again: the bar stops at its end
            on_progress(min(done, total), total)
        if chaos.on_event(p, agent, event, step, code) and relays is not None:  # loss starts with the mission
            relays.arm()

    if swarm.routers is not None:  # stopped once the agents are (they carry the agents' last words)
        stack.callback(swarm.routers.stop)
    stack.callback(stop, chaos.processes)  # every process started, when it closes (observed as they stop)
    try:
        if relays is not None:
            relays.start()
        if swarm.routers is not None:
            why = swarm.routers.start([r.listen[0] for r in swarm.mission.routers], swarm.params.startup_timeout)
            if why is not None:
                return why
        for i, group in enumerate(swarm.groups):
            chaos.start(group)
            if i == 0 and swarm.live is not None and swarm.observing is not None:
                swarm.live.observe(swarm.params.run, swarm.observing)
        return swarm.watch.run(swarm.options.timeout or default_timeout(world, swarm.params), on_event, chaos.due_in,
                               chaos.tick)
    except KeyboardInterrupt as exc:
        return f"interrupted by {exc}" if str(exc) else "interrupted"
    except Exception as exc:  # a bug in the spawner
        traceback.print_exc()
        return f"the spawner failed: {type(exc).__name__}: {exc}"


def _merged(swarm: _Prepared, failure: str | None, wall: float) -> RunResult:
    """The result, from the spawner's and the agents' parts merged (their folder removed unless the
    run failed or the parts are to be kept)."""
    world, params, out, work = swarm.world, swarm.params, swarm.out, swarm.work
    parts = [work / "spawner.mcap"] + [Path(record_of(swarm.mission.setup(u), p.incarnation))
                                       for p in swarm.chaos.processes for u in p.agents]
    lost = [p.name for p in parts if not p.exists()]  # the folder removed as the run flew, say
    failure = (failure or _failure(swarm.exits)
               or (None if swarm.chaos.recorder.error is None else f"the spawner's part: {swarm.chaos.recorder.error}")
               or (f"{work} lost {', '.join(lost)} as the run flew" if lost else None))
    topology = topology_of(params, swarm.groups, world.n, swarm.options)
    metadata = {RUN_METADATA: metadata_of(params, failure or "completed", topology,
                                          None if len(swarm.ids) == world.n else swarm.ids),
                PROVENANCE_METADATA: provenance()}
    try:
        warnings = merge(parts, out, metadata, encode_world(world), swarm.chaos.clock.time_ns(),
                         [(TOPIC_WORLD, GeoJSON(world_geojson(world))), *((TOPIC_RELAY, r) for r in swarm.relayed)])
    except WriteError as exc:  # the parts are whole: a merge once there is room gives the run
        out.unlink(missing_ok=True)
        raise WriteError(f"{exc}; the parts are kept in {work}: geomav recover {out} merges them") from None
    if failure is not None:
        failure = f"{failure} (recording: {out}, agent logs: {work})"
    elif not swarm.options.keep_parts:
        shutil.rmtree(work, ignore_errors=True)
    result = summarize(load(out), wall)
    return msgspec.structs.replace(result, warning="; ".join(warnings) or result.warning, failure=failure)


def run_swarm(world: World, params: RunParams, out: str | Path, options: SwarmOptions | None = None, *,
              on_live: Callable[[str], None] = lambda url: None,
              on_progress: Callable[[int, int], None] = lambda done, total: None,
              on_parts: Callable[[Path], None] = lambda folder: None, **settings: object) -> RunResult:
    """Fly one mission with one process per MAV (or per agents_per_process MAVs, sharing its session);
    the result, from the merged recording.

    options (see SwarmOptions), or its fields as keywords (timeout=..., ids=...; over options):
    ids, the agents flown here, the others flown by other hosts' spawners with the same world and
    parameters, reached through the listen and connect endpoints (see parts); this host's
    recording is its part of the run. telemetry: the agents tell what they do on the telemetry key
    space (see geomav.bus.io.telemetry); live (host, port): and this spawner serves it over the
    Foxglove WebSocket protocol there (on_live gets its URL), from an observer session on the
    swarm's routers.

    on_parts(folder) is told where the parts are recorded before any agent starts (see
    runtime.recover), on_progress(steps completed by all agents together, total) as agents report.
    A run that itself failed (an agent crashed or could not write, startup timed out, the timeout
    passed, Ctrl-C, SIGTERM or SIGHUP) is merged and reaped all the same, and its result says why in
    `failure`. Bad parameters are an InputError, before anything starts, and so is HostExhausted (no
    free ports for it); a recording that cannot be written, a WriteError (its parts are kept).
    """
    options = msgspec.structs.replace(options or SwarmOptions(), **settings)
    with _stopped_by_signals() as calm:
        with ExitStack() as stack:
            swarm = _prepare(world, params, Path(out), options, stack, on_live)
            on_parts(swarm.work)
            started = time.monotonic()
            failure = _fly(swarm, stack, on_progress)
            calm()
        return _merged(swarm, failure, time.monotonic() - started)


@contextmanager
def _stopped_by_signals() -> Iterator[Callable[[], None]]:
    """SIGTERM and SIGHUP (a CI job's timeout, a terminal closed) stop a run as Ctrl-C does, until
    calm() is called; from then on (the agents being stopped, the merge) they are ignored, so that
    the recording is merged and the result told. Outside the main thread (a sweep's jobs): nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield lambda: None
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(signal.Signals(signum).name)

    def calm() -> None:
        for s in STOPPING:
            signal.signal(s, signal.SIG_IGN)

    before = {s: signal.signal(s, interrupt) for s in STOPPING}
    try:
        yield calm
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
