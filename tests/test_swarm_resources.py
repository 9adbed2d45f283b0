"""run_swarm's phases own what they open on one ExitStack: whatever fails where, every resource opened
is closed, in the order the spawner always closes them (the agents, the live view, the fork server,
the relays, the pipes, the exits, the spawner's recorder, and last the ports, claimed first, so that
no other run takes one while something here may still listen on it), and no agent is left behind."""

import socket

import pytest
from conftest import agents_of

import geomav as api
import geomav.runtime.swarm as swarm
from geomav.errors import InputError
from geomav.mission import RunParams

pytestmark = pytest.mark.swarm

EVERYTHING = ["agents", "live", "fork server", "relays", "pipes", "exits", "spawner", "ports"]


class Opened:
    """What a run opened, and the order it closed it in."""

    def __init__(self) -> None:
        self.closed: list[str] = []
        self.servers: list[swarm.ForkServer] = []
        self.views: list[swarm.Server] = []
        self.relays: list[swarm.Relays] = []
        self.ports: list[int] = []


@pytest.fixture
def opened(monkeypatch) -> Opened:
    log = Opened()
    for name, label, keep in [("ForkServer", "fork server", log.servers), ("Server", "live", log.views),
                              ("Relays", "relays", log.relays), ("Recorder", "spawner", [])]:
        base = getattr(swarm, name)

        def init(self, *args, base=base, keep=keep, **kwargs):
            base.__init__(self, *args, **kwargs)
            keep.append(self)

        logging = type(name, (base,), {"__init__": init, "close": _logged(log, label, base.close)})
        monkeypatch.setattr(swarm, name, logging)
    for name, label in [("stop", "agents"), ("release_ports", "ports"), ("_close_pipes", "pipes"), ("_reap", "exits")]:
        monkeypatch.setattr(swarm, name, _logged(log, label, getattr(swarm, name)))
    free_ports = swarm.free_ports
    monkeypatch.setattr(swarm, "free_ports", lambda count: log.ports.extend(free_ports(count)) or list(log.ports))
    return log


def _logged(log: Opened, label: str, function):
    """function, logging label as it is called (a close, or a step of closing)."""
    def wrapper(*args, **kwargs):
        log.closed.append(label)
        return function(*args, **kwargs)
    return wrapper


def _world():
    return api.generate(seed=3, n=3, k=2, indicators=api.default_indicators(2))


def _params(run: str, **changes) -> RunParams:
    return RunParams(run, 3, api.algorithm(2), deadline=0.5, **changes)


def _port_free(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def _all_closed(log: Opened, tmp_path, out: str) -> None:
    """Every fork server reaped with its socket closed, every view's port free, every relay loop
    closed, every port handed back, and no agent process of the run left."""
    assert all(s.process.poll() is not None and s.sock.fileno() == -1 for s in log.servers)
    assert all(_port_free(v.host, v.port) for v in log.views)
    assert all(r.loop.is_closed() for r in log.relays)
    assert log.ports and "ports" in log.closed
    assert agents_of(tmp_path / f".{out}.parts") == []


@pytest.mark.parametrize("layer", ["live", "relays"])
def test_a_flown_swarm_closes_what_it_opened_in_order(tmp_path, opened, layer):
    if layer == "live":
        result = swarm.run_swarm(_world(), _params("live"), tmp_path / "run.mcap", live=("127.0.0.1", 0))
    else:
        result = swarm.run_swarm(_world(), _params("relays", loss_layer="transport", transport="udp"),
                                 tmp_path / "run.mcap")
    assert result.failure is None and len(result.steps) == 1  # flown to its end
    assert opened.closed == [label for label in EVERYTHING if label != {"live": "relays", "relays": "live"}[layer]]
    _all_closed(opened, tmp_path, "run")


def test_keywords_and_options_say_the_same(tmp_path):
    options = swarm.SwarmOptions(agents_per_process=3, timeout=120.0)
    by_options = swarm.run_swarm(_world(), _params("options"), tmp_path / "options.mcap", options)
    by_keywords = swarm.run_swarm(_world(), _params("keywords"), tmp_path / "keywords.mcap", agents_per_process=3,
                                  timeout=120.0)
    assert by_options.failure is None and by_keywords.failure is None
    assert [s.correct for s in by_options.steps] == [s.correct for s in by_keywords.steps]
    assert api.load(tmp_path / "options.mcap").topology.startswith("3 agents to a process")
    with pytest.raises(TypeError, match="no field 'bogus'"):
        swarm.run_swarm(_world(), _params("bogus"), tmp_path / "bogus.mcap", bogus=1)


@pytest.mark.parametrize("where", ["observer config", "end of prepare"])
def test_a_failing_preparation_closes_what_it_had_opened(tmp_path, opened, monkeypatch, where):
    def fail(*args, **kwargs):
        raise InputError("bad Zenoh endpoint or config: made up")

    monkeypatch.setattr(swarm, "observer_config" if where == "observer config" else "_Prepared", fail)
    with pytest.raises(InputError, match="made up"):  # itself, not what closing met
        swarm.run_swarm(_world(), _params("prepare"), tmp_path / "run.mcap", live=("127.0.0.1", 0))
    opened_by_then = ["live", "pipes", "exits", "spawner", "ports"]
    if where == "end of prepare":
        opened_by_then.insert(1, "fork server")
    assert opened.closed == opened_by_then and len(opened.servers) == (where == "end of prepare")
    _all_closed(opened, tmp_path, "run")


@pytest.mark.parametrize("failure", [RuntimeError("made up"), KeyboardInterrupt()])
def test_a_failing_flight_stops_every_agent_and_merges_what_it_has(tmp_path, opened, monkeypatch, failure):
    def watched(self, *args):
        assert len(self.buffers) == 3  # every process was started
        raise failure

    monkeypatch.setattr(swarm.Watch, "run", watched)
    result = swarm.run_swarm(_world(), _params("fly"), tmp_path / "run.mcap", live=("127.0.0.1", 0))
    said = "the spawner failed: RuntimeError: made up" if isinstance(failure, RuntimeError) else "interrupted"
    assert result.failure.startswith(said) and api.load(tmp_path / "run.mcap").outcome == said
    assert opened.closed == [label for label in EVERYTHING if label != "relays"]
    _all_closed(opened, tmp_path, "run")


def test_a_process_that_cannot_start_stops_the_others(tmp_path, opened, monkeypatch):
    fork = swarm.ForkServer.fork
    forks = []

    def failing(self, *args):
        forks.append(args)
        if len(forks) == 2:
            raise OSError("the fork server did not start an agent (made up)")
        return fork(self, *args)

    monkeypatch.setattr(swarm.ForkServer, "fork", failing)
    result = swarm.run_swarm(_world(), _params("start"), tmp_path / "run.mcap")
    assert result.failure.startswith("the spawner failed: OSError: the fork server did not start an agent (made up)")
    assert opened.closed == [label for label in EVERYTHING if label not in ("live", "relays")]
    _all_closed(opened, tmp_path, "run")
