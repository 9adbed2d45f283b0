"""The live view: agents' telemetry served over the Foxglove WebSocket protocol by the spawner
(swarm --live), by an outside observer (geomav watch), and from a recording (play --foxglove), to a
real client speaking the protocol as the Foxglove app does."""

import json
import queue
import re
import socket
import struct
import subprocess
import threading
import time
from collections.abc import Callable

import msgspec
import pytest
import zenoh
from conftest import RECORDINGS, cli, command, faithfully, geomav, wait_for
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

import geomav as api
from geomav.analysis.results import StepCounts, summarize
from geomav.bus.io import telemetry
from geomav.bus.io.topology import free_ports
from geomav.bus.records import TOPIC_DECISION, TOPIC_WORLD, Lifecycle, fix_topic
from geomav.present.layout import layout_json
from geomav.present.live import TOPIC_LATEST, TOPIC_STEPS, View, channels, told
from geomav.runtime.live import observer_config

GOLDEN = RECORDINGS / "golden-v9.mcap"
LAYOUT = RECORDINGS / "geomav.foxglove-layout.json"
# flights twenty times slower than by default: a step lasts long enough for a client to see it
FLIGHT = ("--n", "5", "--k", "4", "--m", "3", "--seed", "3", "--time-scale", "120")
STEPS = 3  # k waypoints, k - 1 steps


class Client:
    """A Foxglove WebSocket client: subscribes to every channel advertised, keeps every message
    (topic, log time, JSON) in the order it came."""

    def __init__(self, url: str) -> None:
        # the server answers a close, but now and then leaves the connection open until the client's
        # close_timeout (10 s by default: seen 2 times in 5 in-process, the server serving on)
        self.ws = connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10, close_timeout=0.5).__enter__()
        self.channels: dict[int, dict] = {}
        self.topics: dict[int, str] = {}  # subscription id -> topic
        self.messages: list[tuple[str, int, dict]] = []
        self.closed = False

    def pump(self, until=lambda client: False, timeout: float = 60.0) -> None:
        """Handle what comes until until(self), the server closes, or timeout passes (a failure)."""
        end = time.monotonic() + timeout
        while not self.closed and not until(self):
            if time.monotonic() > end:
                pytest.fail(f"the client waited {timeout:g} s")
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:
                self.closed = True
                break
            if isinstance(frame, str):
                op = json.loads(frame)
                if op["op"] == "advertise":
                    subscriptions = []
                    for channel in op["channels"]:
                        self.channels[channel["id"]] = channel
                        sub = len(self.topics) + 1
                        self.topics[sub] = channel["topic"]
                        subscriptions.append({"id": sub, "channelId": channel["id"]})
                    self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif frame[0] == 1:  # message data: subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                self.messages.append((self.topics[sub], log_time, json.loads(frame[13:])))

    def of(self, topic: str) -> list[dict]:
        return [m for t, _, m in self.messages if t == topic]

    def close(self) -> None:
        self.ws.close()


def _serving(args: list[str]) -> tuple[subprocess.Popen, str]:
    """A geomav command that serves a live view on a free port, and the URL it says it serves on."""
    p = subprocess.Popen(command(*args), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in p.stderr], daemon=True).start()
    end = time.monotonic() + 60
    while time.monotonic() < end:
        try:
            line = lines.get(timeout=max(0.0, end - time.monotonic()))
        except queue.Empty:
            break
        found = re.search(r"ws://127\.0\.0\.1:\d+", line)
        if found:
            return p, found.group(0)
    p.kill()
    pytest.fail(f"no URL said; exit {p.wait()}")


def _served(args: list[str], watch: Callable[[str], None]) -> subprocess.CompletedProcess:
    """A geomav command that serves a live view, watched by watch(url): how it ended."""
    p, url = _serving(args)
    watch(url)
    stdout, stderr = p.communicate(timeout=60)
    return subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr)


def _steps_seen(client: Client) -> set[tuple[int, int]]:
    """(MAV, step) for every fix the client got while the MAV was at that step (after its decision of
    the step before)."""
    at = {}
    seen = set()
    for topic, _, message in client.messages:
        if topic == TOPIC_DECISION:
            at[message["agent"]] = message["step"] + 1
        elif topic.startswith("/mav/"):
            u = int(topic.split("/")[2])
            seen.add((u, at.get(u, 1)))
    return seen


def _decisions(history: api.History) -> list[tuple]:
    return sorted((d.agent, d.step, None if d.adopted is None else tuple(round(x, 7) for x in d.adopted),
                   tuple(map(tuple, d.points)), tuple(map(tuple, d.votes)), d.source) for _, d in history.decisions)


@pytest.mark.parametrize("flags", [(), ("--secure",)], ids=["plain", "secure"])
@pytest.mark.swarm
def test_swarm_live_serves_every_mav_the_world_and_the_steps_as_they_fly(tmp_path, flags):
    out = tmp_path / "live.mcap"
    clients: list[Client] = []

    def watch(url: str) -> None:
        clients.append(Client(url))
        clients[-1].pump(timeout=120)  # until the run ends and the server with it

    flown = faithfully(lambda more: _served(["swarm", *FLIGHT, *flags, "--live", "--live-port", "0", "--out", out,
                                             "--json", "--run", "live", *more], watch))
    assert flown.returncode == 0, flown.stderr
    client = clients[-1]
    advertised = {c["topic"]: c for c in client.channels.values()}
    for u in range(5):
        assert advertised[fix_topic(u)]["schemaName"] == "foxglove.LocationFix"
        assert advertised[fix_topic(u)]["encoding"] == "json"
    assert advertised[TOPIC_WORLD]["schemaName"] == "foxglove.GeoJSON"
    world, = client.of(TOPIC_WORLD)
    assert json.loads(world["geojson"])["type"] == "FeatureCollection"
    assert _steps_seen(client) >= {(u, s) for u in range(5) for s in range(1, STEPS + 1)}  # a position per MAV per step
    result = json.loads(flown.stdout)
    final = client.of(TOPIC_STEPS)[-1]["steps"]  # the result table's numbers, as they came
    assert [(s["step"], s["decided"], s["correct"], s["agreement"], s["delivered"]) for s in final] == \
        [(s["step"], 5, s["correct"], s["agreement"], s["delivered"]) for s in result["steps"]]
    assert sorted(row["agent"] for row in client.of(TOPIC_LATEST)[-1]["rows"]) == list(range(5))
    history = api.load(out)
    assert len(history.telemetry) == 5 and all(t.samples > 0 for _, t in history.telemetry)
    assert {r.round for _, r in history.rounds} == {"share", "vote"}


@pytest.mark.swarm
def test_a_client_that_comes_late_or_leaves_mid_run_changes_nothing(tmp_path):
    def fly(name: str, *flags: str, watch=None) -> api.History:
        out = tmp_path / f"{name}.mcap"
        args = ["swarm", *FLIGHT, "--out", out, "--json", "--run", "same", *flags]
        flown = faithfully(lambda more: geomav(*args, *more) if watch is None else _served([*args, *more], watch))
        assert flown.returncode == 0, flown.stderr
        return api.load(out)

    def come_and_go(url: str) -> None:
        leaving = Client(url)
        leaving.pump(lambda c: c.of(TOPIC_DECISION), timeout=60)  # leaves mid-run, after the first decision
        leaving.close()
        late = Client(url)  # comes late: what it subscribes to is latched
        late.pump(lambda c: c.of(TOPIC_WORLD) and all(c.of(fix_topic(u)) for u in range(5)), timeout=30)
        late.pump(timeout=120)
        assert late.of(TOPIC_STEPS)[-1]["steps"][-1]["step"] == STEPS

    unwatched = fly("unwatched", "--live", "--live-port", "0", watch=lambda url: None)
    watched = fly("watched", "--live", "--live-port", "0", watch=come_and_go)
    plain = fly("plain")
    assert _decisions(watched) == _decisions(unwatched) == _decisions(plain)
    assert watched.topics == unwatched.topics
    fates = [sorted((r.agent, r.message.sender, r.message.step, r.fate) for _, r in h.received)
             for h in (watched, unwatched)]
    assert fates[0] == fates[1]
    assert not plain.telemetry and "/geomav/telemetry" not in plain.topics


@pytest.mark.fast
def test_play_foxglove_serves_the_recordings_positions_in_order():
    history = api.load(GOLDEN)
    p, url = _serving(["play", GOLDEN, "--foxglove", "--live-port", "0", "--rate", "20", "--wait-subscriber", "30",
                       "--json"])
    client = Client(url)
    client.pump(timeout=60)
    stdout, stderr = p.communicate(timeout=30)
    assert p.returncode == 0, stderr
    for u, fixes in history.fixes.items():
        got = [(m["timestamp"]["sec"], m["timestamp"]["nsec"], m["latitude"]) for m in client.of(fix_topic(u))]
        assert got == [(f.timestamp.sec, f.timestamp.nsec, f.latitude) for _, f in fixes]
    assert json.loads(stdout)["republished"] == len(told(history))


@pytest.mark.fast
def test_play_foxglove_follows_the_clients_seek():
    history = api.load(GOLDEN)
    times = sorted(t for fixes in history.fixes.values() for t, _ in fixes)
    seek = times[len(times) * 2 // 3]
    p, url = _serving(["play", GOLDEN, "--foxglove", "--live-port", "0", "--rate", "0.2", "--wait-subscriber", "30",
                       "--json"])
    client = Client(url)
    client.pump(lambda c: any(t.startswith("/mav/") for t, _, _ in c.messages), timeout=30)  # it plays, slowly
    request = b"seek-1"  # playback control: play at 20x from seek (the SDK's binary opcode 3)
    client.ws.send(struct.pack("<BBfBQI", 3, 0, 20.0, 1, seek, len(request)) + request)
    client.pump(timeout=60)
    assert p.wait(timeout=30) == 0
    marker = next(i for i, (_, t, _) in enumerate(client.messages) if t == seek)  # where things stood, at the seek
    after = client.messages[marker:]
    assert all(t >= seek for _, t, _ in after)
    for u, fixes in history.fixes.items():
        before = [f for t, f in fixes if t < seek][-1:]
        expected = [(f.timestamp.sec, f.timestamp.nsec) for f in before + [f for t, f in fixes if t >= seek]]
        assert [(m["timestamp"]["sec"], m["timestamp"]["nsec"])
                for topic, _, m in after if topic == fix_topic(u)] == expected


@pytest.mark.swarm
def test_geomav_watch_observes_a_swarm_from_outside_and_leaves_garbage_out(tmp_path):
    port, = free_ports(1)
    endpoint = f"tcp/127.0.0.1:{port}"
    out = tmp_path / "watched.mcap"
    flown = subprocess.Popen(command("swarm", *FLIGHT, "--telemetry", "--listen", endpoint, "--run", "outside",
                                     "--out", out, "--json"), stdout=subprocess.PIPE, text=True)
    watcher, url = _serving(["watch", "--connect", endpoint, "--run", "outside", "--live-port", "0", "--wait", "60",
                             "--json"])
    garbage = [(telemetry.key("outside", 0, "fix"), b"not json", struct.pack("<q", 0)),
               (telemetry.key("outside", 0, "nonsense"), b"{}", None),
               (telemetry.key("outside", 99, "lifecycle"), *telemetry.sample(Lifecycle(99, "finished"), 0))]
    session = zenoh.open(observer_config([endpoint]))
    try:
        publishers = [session.declare_publisher(key) for key, _, _ in garbage]
        # a put this session makes before it knows of the watcher's subscription goes nowhere
        wait_for(lambda: all(p.matching_status.matching for p in publishers), 30, "the watcher's subscription")
        for publisher, (_, payload, attachment) in zip(publishers, garbage, strict=True):
            publisher.put(payload, attachment=attachment)
        client = Client(url)
        client.pump(timeout=120)
        stdout, _ = watcher.communicate(timeout=60)
    finally:
        session.close()  # once the watcher has ended, not right after the puts
    assert watcher.returncode == 0 and flown.wait(timeout=60) == 0
    report = json.loads(stdout)
    assert report["run"] == "outside" and report["stopped"] == "every MAV ended" and report["ended"] == list(range(5))
    assert report["samples"] > 0 and report["bad"] == 3  # no MAV 99 in the run
    history = api.load(out)
    assert not any(r.key.startswith(telemetry.ROOT) for _, r in history.received)  # not MAV traffic


@pytest.mark.parametrize("name", ["golden-v9.mcap", "golden-v8.mcap", "golden-v4.mcap"])
@pytest.mark.fast
def test_the_view_of_a_recording_ends_with_its_result_table(name):
    history = api.load(RECORDINGS / name)
    view = View(history.world)
    for _, agent, kind, record in told(history):
        view.feed(agent, kind, record)
    result = summarize(history)
    shown = view.steps().steps
    fields = [f.name for f in msgspec.structs.fields(StepCounts)]
    assert [tuple(msgspec.to_builtins(getattr(s, f)) for f in fields) for s in shown] == \
        [tuple(msgspec.to_builtins(getattr(s, f)) for f in fields) for s in result.steps]


@pytest.mark.fast
def test_a_telemetry_sample_round_trips_and_anything_else_is_refused():
    fates = telemetry.Fates(3, 2, [telemetry.LinkFate(2, 1, "delivered", 4)])
    payload, attachment = telemetry.sample(fates, 123)
    assert telemetry.decode(telemetry.key("r", 3, "fates"), payload, attachment) == (3, "fates", fates, 123)
    for key, data, att in ((telemetry.key("r", 3, "fates"), b"{", attachment),
                           (telemetry.key("r", 3, "fates"), payload, None),
                           (telemetry.key("r", "x", "fates"), payload, attachment),
                           (telemetry.key("r", "²", "fates"), payload, attachment),
                           (telemetry.key("r", 3, "what"), payload, attachment)):
        with pytest.raises(telemetry.BadSample):
            telemetry.decode(key, data, att)


@pytest.mark.fast
def test_the_layout_in_the_repository_is_the_one_the_code_makes_and_shows_served_topics():
    assert LAYOUT.read_text() == layout_json()
    served = set(channels(api.load(GOLDEN).world))
    named = set(re.findall(r'"(/[a-z/]+)[".\[]', LAYOUT.read_text()))
    assert named and named <= served


@pytest.mark.fast
def test_live_flags_refuse_what_cannot_be_served(capsys):
    code, _, err = cli(capsys, "swarm", "--live-port", "9000")
    assert code == 2 and "go with --live" in err
    code, _, err = cli(capsys, "swarm", "--live", "--live-port", "70000")
    assert code == 2 and "--live-port must be in 0..65535" in err
    code, _, err = cli(capsys, "play", GOLDEN, "--foxglove", "--kind", "vote")
    assert code == 2 and "--foxglove serves the whole view" in err
    port, = free_ports(1)
    result = geomav("watch", "--connect", f"tcp/127.0.0.1:{port}", "--wait", "1", "--live-port", "0", "--json")
    report = json.loads(result.stdout)
    assert result.returncode == 1 and report["failure"].startswith("no Zenoh router answered")


@pytest.mark.swarm  # the spawner refuses these before it flies, or would fly
def test_the_spawner_refuses_a_live_view_it_cannot_serve(tmp_path):
    result = geomav("swarm", "--telemetry", "--loss-layer", "transport", "--transport", "udp")
    assert result.returncode == 2 and "cannot go with --loss-layer transport" in result.stderr
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = geomav("swarm", "--n", "3", "--k", "2", "--live", "--live-port", port, "--out", tmp_path / "r.mcap")
        assert result.returncode == 2 and "cannot serve Foxglove on 127.0.0.1" in result.stderr
        assert "Traceback" not in result.stderr and not (tmp_path / ".r.parts").exists()
