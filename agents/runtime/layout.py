"""How a swarm is laid out on this host: the options of a spawner beside the world and the
parameters, which agents each process flies, who connects to whom, and the mission file that
tells each process where it listens, connects and records."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import msgspec

from geomav.bus.io.netns import PORT, address
from geomav.bus.io.security import Identities, host_of, issue
from geomav.bus.io.topology import (
    circulant_links,
    description,
    endpoint,
    home_routers,
    hub_description,
    mesh_links,
    survivable,
)
from geomav.bus.nemesis import ON_ROUTERS
from geomav.errors import InputError
from geomav.mission import AgentSetup, Mission, RouterSetup, RunParams, format_ids
from geomav.worldgen import World


class SwarmOptions(msgspec.Struct, frozen=True, kw_only=True):
    """How this host flies its part of a swarm (see run_swarm); plain data, the same for every run of
    a study."""

    timeout: float | None = None  # overall seconds (None: default_timeout)
    connect: Sequence[str] = ()  # endpoints every process connects to, besides its links
    listen: Sequence[str] = ()  # endpoints the first process listens on, besides its own
    zenoh_config: str | None = None  # a Zenoh config file for every session
    agents_per_process: int = 1  # agents flown by each process, on its one session
    ids: Sequence[int] | None = None  # the agents flown here (None: all; the others by other hosts' spawners)
    telemetry: bool = False  # the agents tell what they do on the telemetry key space
    live: tuple[str, int] | None = None  # (host, port): and the spawner serves it there over Foxglove's protocol
    flush_s: float = 1.0  # the host's seconds an agent's records may wait in its buffer (--flush-s)
    keep_parts: bool = False  # keep the parts folder after the merge (--keep-parts; a failed run keeps it anyway)

    @property
    def tells(self) -> bool:
        """Whether the agents tell a live view what they do."""
        return self.telemetry or self.live is not None


def default_timeout(world: World, params: RunParams) -> float:
    """Seconds a whole run may take: the startup (an agent may take one startup timeout to connect,
    then one to see the others), the whole schedule, and slack for a loaded machine (5 s a step,
    30 s to finish), so that an agent's own startup error is what the run reports; under --dilation,
    that many mission seconds."""
    steps = len(world.steps)
    return (2 * params.startup_timeout + params.schedule(world).closing_end() + 5 * steps + 30) * params.dilation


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
        why = ("--secure (its identities are issued by one spawner)" if params.secure else
               "--loss-layer transport (its relays or namespaces are on one host)")
        raise InputError(f"--ids {format_ids(ids)} (a part of the swarm) cannot go with {why}")
    if not 1 <= per_process <= len(ids):
        raise InputError(f"--agents-per-process must be in 1..{len(ids)}, got {per_process}")
    if per_process == 1:
        return
    struck = sorted({a.action for a in params.faults.nemesis} - {"liar", *ON_ROUTERS})
    why = ("--secure (a session authenticates as one agent)" if params.secure else
           "--loss-layer transport (it drops a link's datagrams, and co-resident agents share no link)"
           if params.loss_layer == "transport" else
           f"nemesis {', '.join(struck)} (it strikes a process, which is every agent in it)" if struck else "")
    if why:
        raise InputError(f"--agents-per-process {per_process} cannot go with {why}")


def _survived(params: RunParams, processes: int, n: int) -> int:
    """The deaths the topology of this many processes survives: as asked with a process an agent,
    else as many as by default among that many (several to a process, or a part of the swarm here)."""
    if processes != n:
        return survivable(processes)
    assert params.survive is not None  # RunParams.check sets it
    return params.survive


def ports_needed(params: RunParams, processes: int, n: int) -> int:
    """The loopback ports this host's swarm listens on: the hub's routers', or each agent process's
    in the circulant, and a relay's a link in transport mode over UDP."""
    if params.routers:
        return params.routers
    relaying = params.loss_layer == "transport" and params.transport == "udp"
    return processes + (len(links_of(params, processes, n)) if relaying else 0)


def links_of(params: RunParams, processes: int, n: int) -> list[tuple[int, int]]:
    """(p, q): process p connects to process q, in the circulant (none in the hub: each process
    is a client of the routers). Transport mode: every pair, one relay each (see relay)."""
    if params.routers:
        return []
    if params.loss_layer == "transport":
        return [(p, q) for p in range(processes) for q in mesh_links(p)]
    survive = _survived(params, processes, n)
    return [(p, q) for p in range(processes) for q in circulant_links(p, processes, survive)]


def topology_of(params: RunParams, groups: list[tuple[int, ...]], n: int, options: SwarmOptions) -> str:
    """The topology as recordings name it."""
    if params.loss_layer == "transport":
        return MESHES[params.transport]
    processes, here = len(groups), [u for group in groups for u in group]
    between = (hub_description(params.routers, processes) if params.routers else
               description(processes, _survived(params, processes, n)))
    per_process = len(groups[0])
    topology = (between if per_process == 1 else
                f"{per_process} agents to a process and its session; between processes, {between}")
    if params.secure:
        topology += "; every link TLS 1.3 with client certificates"
    if len(here) == n:
        return topology
    listen, connect = options.listen, options.connect
    ends = [f"listening on {', '.join(listen)}"] * bool(listen) + [f"connected to {', '.join(connect)}"] * bool(connect)
    return f"agents {format_ids(here)} of {n} on this host ({'; '.join(ends) or 'no endpoint of its own'}): {topology}"


def mission_of(world: World, params: RunParams, work: Path, groups: list[tuple[int, ...]], ports: list[int],
               options: SwarmOptions, relay_ports: dict[tuple[int, int], int] | None = None,
               epoch_ns: int = 0, recording: str = "") -> Mission:
    """The hub: router r listens on ports[r] (the first also on the user's endpoints) and connects
    to the routers before it (and the user's endpoints); process p is a client of its home router,
    then the others (see topology.home_routers). The circulant: process p listens on ports[p] (the
    first also on the user's endpoints), connects to its links (and the user's endpoints). Each
    agent u records to work/mav<u>.mcap; agents of other hosts have no setup here. Transport mode
    over UDP: each link through its relay's port (relay_ports); over TCP: every agent on its
    namespace's address (see netns). --secure: every link over TLS, fresh identities, each agent's
    and router's secret in its own file in work."""
    if params.routers:
        return _hub(world, params, work, groups, ports, options, epoch_ns, recording)
    proto, listen = params.protocol, options.listen

    def at(p: int) -> str:
        return endpoint(PORT, address(p)) if params.loss_layer == "transport" and proto == "tcp" else \
            endpoint(ports[p], protocol=proto)

    def to(p: int, q: int) -> str:
        return endpoint(relay_ports[(p, q)], protocol=proto) if relay_ports else at(q)

    links = links_of(params, len(groups), world.n)
    heard = {u: [at(p)] + list(listen) * (p == 0) for p, group in enumerate(groups) for u in group}
    identities, secrets, _ = _identities(params, world.n, work, [[host_of(e) for e in heard.get(u, [])]
                                                                 for u in range(world.n)], options.tells, [])
    agents: list[AgentSetup | None] = [None] * world.n
    for p, group in enumerate(groups):
        for u in group:
            agents[u] = AgentSetup(heard[u], [to(p, q) for (v, q) in links if v == p] + list(options.connect),
                                   str(work / f"mav{u}.mcap"), secrets[u])
    return Mission(world, params, agents, options.zenoh_config, identities, options.tells, epoch_ns, options.flush_s,
                   recording)


def _identities(params: RunParams, n: int, work: Path, hosts: list[list[str]], observer: bool,
                routers: list[list[str]]) -> tuple[Identities | None, list[str | None], list[str | None]]:
    """--secure: fresh identities and the secret files of the agents and the routers (see
    security.issue); without: none."""
    if not params.secure:
        return None, [None] * n, [None] * len(routers)
    identities, agents, routing = issue(n, work, hosts, observer, routers)
    secrets: list[str | None] = list(agents)
    return identities, secrets, list(routing)


def _hub(world: World, params: RunParams, work: Path, groups: list[tuple[int, ...]], ports: list[int],
         options: SwarmOptions, epoch_ns: int, recording: str) -> Mission:
    """The mission of a hub (see mission_of)."""
    proto, routers = params.protocol, params.routers or 0
    ends = [endpoint(ports[r], protocol=proto) for r in range(routers)]
    listening = [[ends[r]] + list(options.listen) * (r == 0) for r in range(routers)]
    identities, secrets, routing = _identities(params, world.n, work, [[] for _ in range(world.n)], options.tells,
                                               [[host_of(e) for e in ends] for ends in listening])
    agents: list[AgentSetup | None] = [None] * world.n
    for p, group in enumerate(groups):
        for u in group:
            agents[u] = AgentSetup([], [ends[r] for r in home_routers(p, routers)], str(work / f"mav{u}.mcap"),
                                   secrets[u])
    hub = [RouterSetup(listening[r], ends[:r] + list(options.connect), routing[r]) for r in range(routers)]
    return Mission(world, params, agents, options.zenoh_config, identities, options.tells, epoch_ns, options.flush_s,
                   recording, hub)


def observed(mission: Mission, groups: list[tuple[int, ...]]) -> list[str]:
    """Where an observer connects: the hub's routers, or in the circulant the first, middle and
    last processes' own endpoints (it takes the first that answers, and the next if it dies)."""
    if mission.routers:
        return [router.listen[0] for router in mission.routers]
    firsts = [mission.setup(group[0]).listen[0] for group in groups]
    return list(dict.fromkeys([firsts[0], firsts[len(firsts) // 2], firsts[-1]]))
