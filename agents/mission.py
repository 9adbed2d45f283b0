"""What a run is asked to do: its parameters, which every recording keeps, and the mission file the
spawner hands each agent process (the world, the parameters, every agent's endpoints).

What a user gives is checked by one function, RunParams.check, before any process starts; each
agent reads one typed file (and runs the same check on it) instead of re-parsing flags.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import msgspec

from geomav.bus.channel.settings import CHANNEL_ALONE, Channel
from geomav.bus.io.recording import RecordingError
from geomav.bus.io.security import Identities
from geomav.bus.io.topology import DEFAULT_ROUTERS, survivable
from geomav.bus.keys import check_run_id
from geomav.bus.links import PERFECT, Faults, check_transport
from geomav.bus.messages import Envelope, encode_envelope
from geomav.bus.nemesis import liars
from geomav.bus.records import RECORDS_VERSION
from geomav.core.algorithms import Algorithm
from geomav.core.flight import SPEED_M_S, TIME_SCALE
from geomav.core.recovery import NONE, Recovery, recovery
from geomav.core.rounds import Schedule, schedule
from geomav.errors import InputError, read_file
from geomav.worldgen import World
from geomav.worldgen.model import validate

MISSION_VERSION = 1
# what the two Ed25519 signatures (of the message, of its time) add to its envelope as the agents send it (--secure)
SIGNATURE_BYTES = (len(encode_envelope(Envelope(bytes(64), timed=bytes(64))) or b"")
                   - len(encode_envelope(Envelope()) or b""))
MOST_ROUTERS = 16


class RunParams(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """One run: its id, the seed of its draws, the algorithm, the link model, the round deadline
    and how long agents wait for each other at the start (seconds); the MAVs' cruise speed (m/s)
    and how many mission seconds a wall second of flight stands for; what they do about lost
    messages (before records version 5: nothing); where the link model drops them (app: at the
    receiver, per message; transport: in relays, per datagram, below Zenoh) and over which Zenoh
    transport the agents' links run; how many router processes the agents are clients of (routers,
    the hub; 0: every agent a router, in the circulant; before records version 13: 0) or, in the
    circulant, how many agent deaths it survives (None: as many as a majority outlives, see
    topology); whether the agents sign what they send and authenticate
    their Zenoh sessions (see security); whether each sends its points of a step in one message
    (before records version 8: one message a point); how many times slower than the wall clock the
    mission's clock ran (time dilation, before records version 10: 1; see runtime.clock); the shared
    802.11 channel the MAVs talk on, which replaces the link model (from records version 14; None:
    the link model)."""

    run: str
    seed: int
    algorithm: Algorithm
    faults: Faults = PERFECT
    deadline: float = 3.0
    startup_timeout: float = 60.0
    speed: float = SPEED_M_S
    time_scale: float = TIME_SCALE
    recovery: Recovery = NONE
    loss_layer: Literal["app", "transport"] = "app"
    transport: Literal["tcp", "udp"] = "tcp"
    survive: int | None = None
    secure: bool = False
    batch: bool = False
    dilation: float = 1.0
    routers: int | None = None
    channel: Channel | None = None

    @property
    def protocol(self) -> str:
        """The protocol the links speak: TLS 1.3 with client certificates under --secure (over TCP),
        else the transport."""
        return "tls" if self.secure else self.transport

    @property
    def app_faults(self) -> Faults:
        """What the agents' own link model applies: the faults, unless relays apply them below Zenoh."""
        return self.faults if self.loss_layer == "app" else PERFECT

    def check(self, world: World) -> "RunParams":
        """These parameters for the world, defaults resolved; InputError (one line) unless they fit."""
        check_run_id(self.run)
        self.faults.check(world.n)
        for name, value in (("deadline", self.deadline), ("startup timeout", self.startup_timeout),
                            ("speed", self.speed), ("time scale", self.time_scale)):
            if not (math.isfinite(value) and value > 0):
                raise InputError(f"the {name} must be a positive finite number, got {value}")
        if not (math.isfinite(self.dilation) and self.dilation >= 1):
            raise InputError(f"--dilation must be a finite number >= 1, got {self.dilation}")
        if recovery(self.recovery.label) != self.recovery:  # a hand-written mission file, judged as the flag is
            raise InputError(f"recovery {self.recovery.strategy} takes no copies ({self.recovery.copies} given)")
        for action in self.faults.nemesis:
            action.check(world.n, len(world.steps), self.routers)
        channel = self._checked_channel(world)
        if channel != self.channel:
            return msgspec.structs.replace(self, channel=channel).check(world)
        if self.routers is None:  # the hub, unless the loss acts below Zenoh on every link of the circulant
            return msgspec.structs.replace(self, routers=0 if self.loss_layer == "transport" else DEFAULT_ROUTERS
                                           ).check(world)
        if not 0 <= self.routers <= MOST_ROUTERS:
            raise InputError(f"--routers must be in 0..{MOST_ROUTERS}, got {self.routers}")
        if self.routers and self.loss_layer == "transport":
            raise InputError("--loss-layer transport drops a link's datagrams between agent routers: it needs "
                             "--routers 0")
        if self.routers and self.survive is not None:
            raise InputError("--survive counts the deaths the circulant of agent routers survives (--routers 0); "
                             "the hub survives any agent's death, and all routers' but one")
        if not self.routers and self.survive is None:
            return msgspec.structs.replace(self, survive=survivable(world.n)).check(world)
        if self.survive is not None and not 0 <= self.survive < world.n:
            raise InputError(f"--survive must be in 0..{world.n - 1}, got {self.survive}")
        if self.secure and self.transport == "udp":
            raise InputError("--secure runs every link over TLS, which needs TCP: it cannot go with --transport udp")
        if self.loss_layer == "transport":
            check_transport(self.faults)
        elif self.recovery.strategy == "zenoh":
            raise InputError("--recovery zenoh recovers what Zenoh lost: it needs --loss-layer transport")
        if self.batch and self.recovery.strategy == "pull":
            raise InputError("--batch cannot go with --recovery pull, which asks for a share's points by their seqs "
                             "(use repeat:R or zenoh)")
        return msgspec.structs.replace(self, algorithm=self.algorithm.check(world.n, world.m))

    def _checked_channel(self, world: World) -> Channel | None:
        """The shared channel, once judged with what it cannot go with (one line each); under
        --secure its frames carry their signatures."""
        if self.channel is None:
            return None
        self.channel.check()
        if not self.faults.perfect:
            raise InputError(CHANNEL_ALONE)
        if self.loss_layer == "transport":
            raise InputError("--channel wifi is decided by each receiver above Zenoh, from what every MAV sends: "
                             "it cannot go with --loss-layer transport, which drops datagrams between routers")
        if liars(self.faults.nemesis, world.n, self.seed):
            raise InputError("liars put frames on the air that no round expects: they cannot fly on the shared "
                             "channel yet")
        if self.recovery.strategy == "pull":
            raise InputError("--recovery pull on the shared channel flies in the engine only (geomav montecarlo): "
                             "the agents do not hear each other's queries and replies on the bus yet")
        return msgspec.structs.replace(self.channel, signature_bytes=SIGNATURE_BYTES if self.secure else 0)

    def schedule(self, world: World) -> Schedule:
        return schedule(world.clues(), self.deadline, self.speed, self.time_scale)


def format_ids(ids: Sequence[int]) -> str:
    """Ids as ranges: 0-5,8."""
    runs: list[list[int]] = []
    for u in sorted(ids):
        if runs and u == runs[-1][-1] + 1:
            runs[-1].append(u)
        else:
            runs.append([u])
    return ",".join(str(r[0]) if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in runs)


MAX_IDS = 100_000  # more than any swarm holds: a range wider names no MAVs of a mission


def ids_of(text: str) -> tuple[int, ...]:
    """Ids as format_ids writes them, or as a user gives them (0-5 or 0,2,4-6); ValueError if not."""
    out: list[int] = []
    for part in filter(None, (x.strip() for x in text.split(","))):
        first, _, last = part.partition("-")
        ids = range(int(first), int(last or first) + 1)
        if len(ids) > MAX_IDS:
            raise ValueError(f"{part}: more than {MAX_IDS:,} ids")
        out += ids
    return tuple(out)


class AgentSetup(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where one agent listens, which endpoints it connects to, the file it records to, and (--secure)
    the file of its secret."""

    listen: list[str]
    connect: list[str]
    record: str
    secret: str | None = None


def record_of(setup: AgentSetup, incarnation: int) -> str:
    """The file an agent's incarnation records to: mav3.mcap, then mav3.1.mcap after a restart."""
    if not incarnation:
        return setup.record
    path = Path(setup.record)
    return str(path.with_name(f"{path.stem}.{incarnation}{path.suffix}"))


class RouterSetup(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Where one of the hub's routers listens, which endpoints it connects to (the routers before it,
    and the user's), and (--secure) the file of its secret."""

    listen: list[str]
    connect: list[str]
    secret: str | None = None


class Mission(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    world: World
    params: RunParams
    agents: list[AgentSetup | None]  # by id; None: an agent another host flies
    zenoh_config: str | None = None  # a Zenoh config file, taken as it is, with the endpoints added
    identities: Identities | None = None  # --secure
    telemetry: bool = False  # the agents tell a live view what they do (see geomav.bus.io.telemetry)
    epoch_ns: int = 0  # the wall clock at which a dilated run's modelled clock starts (see runtime.clock)
    flush_s: float = 1.0  # the host's seconds an agent's records may wait in its buffer (see runtime.parts)
    recording: str = ""  # the recording its parts are merged into (said by each part: see runtime.recover)
    routers: list[RouterSetup] = []  # the hub's routers this host runs (see params.routers)
    version: int = MISSION_VERSION

    def check(self) -> "Mission":
        if self.version != MISSION_VERSION:
            raise InputError(f"mission version {self.version} (this geomav reads version {MISSION_VERSION})")
        validate(self.world)
        if not (math.isfinite(self.flush_s) and self.flush_s > 0):
            raise InputError(f"--flush-s must be a positive finite number of seconds, got {self.flush_s}")
        if len(self.agents) != self.world.n:
            raise InputError(f"the mission sets up {len(self.agents)} agents for a world of {self.world.n} MAVs")
        if self.params.secure != (self.identities is not None) or any(
                a is not None and (a.secret is None) == self.params.secure for a in self.agents):
            raise InputError("a secure mission gives identities and every agent its secret, and only a secure one")
        return msgspec.structs.replace(self, params=self.params.check(self.world))

    def setup(self, agent: int) -> AgentSetup:
        """The setup of an agent this host flies; InputError for one another host flies."""
        setup = self.agents[agent]
        if setup is None:
            raise InputError(f"agent {agent} is flown by another host: the mission file sets it up no endpoints")
        return setup


def save_mission(mission: Mission, path: str | Path) -> None:
    Path(path).write_bytes(msgspec.json.encode(mission))


def load_mission(path: str | Path) -> Mission:
    data = read_file(path, "mission file")
    try:
        return msgspec.json.decode(data, type=Mission).check()
    except msgspec.DecodeError as exc:
        raise InputError(f"{path}: malformed mission: {exc}") from None


class Recorded(msgspec.Struct, frozen=True):
    """A recording's run metadata: the parameters, how the run ended, the version of its records, and
    the topology of the agents' sessions."""

    params: RunParams
    outcome: str
    records_version: int
    topology: str = ""
    agents: list[int] | None = None  # a part of a run: the agents it holds


def metadata_of(params: RunParams, outcome: str, topology: str, agents: Sequence[int] | None = None,
                version: int = RECORDS_VERSION) -> dict[str, str]:
    """The run metadata of a recording: each field as JSON (MCAP metadata holds strings); agents:
    the ones it holds, if not all (a host's part of a run)."""
    fields = {**msgspec.to_builtins(params), "outcome": outcome, "topology": topology, "records_version": version}
    if agents is not None:
        fields["agents"] = sorted(agents)
    return {name: json.dumps(value) for name, value in fields.items()}


def recorded(meta: dict[str, str], path: str | Path) -> Recorded:
    """The run metadata read back, from records version 1 on; RecordingError if it is not."""
    try:
        values = {name: json.loads(value) for name, value in meta.items()}
        version = values.get("records_version", 1)  # version 1 did not write it
        if not isinstance(version, int) or not 1 <= version <= RECORDS_VERSION:
            raise RecordingError(f"{path} holds records of version {version!r}; this geomav reads versions 1 to "
                                 f"{RECORDS_VERSION}")
        if version < 3:  # the algorithm's number and its options were two entries, beside copies of n, m, k
            values["algorithm"] = values.pop("algorithm_options")
        if version < 4:  # every MAV voted
            values["algorithm"] = {**values["algorithm"], "vote": "all"}
        if version < 13:  # every agent was a router, in the circulant
            values.setdefault("routers", 0)
        if version < 15 and values.get("channel") is not None:  # the air sensed busy by energy, from a frame's start
            values["channel"] = {**values["channel"], "sensing": "energy"}
        params = msgspec.convert({f: values[f] for f in RunParams.__struct_fields__ if f in values}, RunParams)
        agents = values.get("agents")
        if agents is not None and not (isinstance(agents, list) and all(isinstance(u, int) for u in agents)):
            raise ValueError(f"agents {agents!r} is not a list of ids")
    except (ValueError, KeyError, msgspec.ValidationError) as exc:
        raise RecordingError(f"{path}: bad run description: {exc}") from None
    return Recorded(params, str(values.get("outcome", "")), version, str(values.get("topology", "")), agents)
