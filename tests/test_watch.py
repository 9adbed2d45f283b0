"""geomav watch's loop (runtime.watch), on a stand-in session: why it stops, what it reports, and that
it closes the observer, the server and the session, in that order, however it stops."""

import signal
from types import SimpleNamespace

import msgspec
import pytest
from conftest import cli

import geomav.runtime.watch as watching
from geomav.bus.io import telemetry
from geomav.errors import EXIT_INTERRUPTED, InputError
from geomav.worldgen import default_indicators, generate
from geomav.worldgen.model import encode_world

pytestmark = pytest.mark.fast

WORLD = generate(seed=2, n=3, k=2, indicators=default_indicators(2))
OPTIONS = watching.WatchOptions(connect=["tcp/127.0.0.1:7447"], wait=1.0, live=("127.0.0.1", 0))


@pytest.fixture
def swarm(monkeypatch):
    """A stand-in for the swarm's routers: runs telemetry.worlds answers, routers() what the session
    sees; closed logs what the watch closed."""
    state = SimpleNamespace(closed=[], runs={"r1": encode_world(WORLD)}, routers=lambda: ["a router"])
    session = SimpleNamespace(info=SimpleNamespace(routers_zid=lambda: state.routers()),
                              declare_subscriber=lambda key, callback: SimpleNamespace(
                                  undeclare=lambda: state.closed.append("observer")))
    monkeypatch.setattr(watching, "open_observer", lambda config, stop, until: (session, None))
    monkeypatch.setattr(telemetry, "worlds", lambda session, run, timeout: dict(state.runs))
    monkeypatch.setattr(watching, "close_session", lambda s: state.closed.append("session"))

    class Server(watching.Server):
        def close(self):
            state.closed.append("server")
            super().close()

    monkeypatch.setattr(watching, "Server", Server)
    monkeypatch.setattr(watching, "GONE_S", 0.2)
    return state


def test_it_stops_when_the_routers_are_gone_and_closes_in_order(swarm):
    swarm.routers = lambda: []
    served = []
    report = watching.watch(OPTIONS, lambda run, n, url: served.append((run, n, url)))
    assert report.stopped == "the swarm's routers were gone for 0.2 s" and report.failure is None
    assert served == [("r1", 3, report.url)] and report.url.startswith("ws://127.0.0.1:")
    assert swarm.closed == ["observer", "server", "session"]


def test_it_stops_after_its_duration(swarm):
    report = watching.watch(msgspec.structs.replace(OPTIONS, duration=0.3))
    assert report.stopped == "--for 0.3 s passed" and report.run == "r1"
    assert swarm.closed == ["observer", "server", "session"]


def test_ctrl_c_while_serving_reports_what_was_served(swarm):
    def interrupted():
        raise KeyboardInterrupt

    swarm.routers = interrupted
    report = watching.watch(OPTIONS)
    assert (report.stopped, report.run, report.samples) == ("interrupted", "r1", 0) and report.url is not None
    assert swarm.closed == ["observer", "server", "session"]


def test_several_runs_are_an_input_error_and_the_session_is_closed(swarm):
    swarm.runs["r2"] = swarm.runs["r1"]
    with pytest.raises(InputError, match=r"several runs answer \(r1, r2\)"):
        watching.watch(OPTIONS)
    assert swarm.closed == ["session"]


def test_no_run_fails_in_one_line(swarm):
    swarm.runs.clear()
    report = watching.watch(OPTIONS)
    assert report.stopped == "failed" and report.failure.startswith("no agent told a run in 1 s")
    assert swarm.closed == ["session"]


def test_the_cli_stops_on_sigterm_as_on_ctrl_c_and_exits_as_the_watch_stopped(swarm, capsys, monkeypatch):
    def interrupted(config, stop, until):
        raise KeyboardInterrupt

    handlers = []
    monkeypatch.setattr(signal, "signal", lambda signum, handler: handlers.append((signum, handler)))
    swarm.runs.clear()
    code, out, _ = cli(capsys, "watch", "--wait", "1", "--live-port", "0")
    assert code == 1 and "stopped: no agent told a run" in out
    monkeypatch.setattr(watching, "open_observer", interrupted)
    code, out, _ = cli(capsys, "watch", "--wait", "1", "--live-port", "0")
    assert code == EXIT_INTERRUPTED and "stopped: interrupted" in out
    assert [signum for signum, _ in handlers] == [signal.SIGTERM] * 2
    with pytest.raises(KeyboardInterrupt):
        handlers[0][1](signal.SIGTERM, None)
