"""Recovery strategies for lost messages (repeat, pull, zenoh) on real process swarms and on the
engine, and loss below Zenoh: the UDP relays and the IP forwarder."""

import contextlib
import json
import socket
import subprocess
from collections import defaultdict

import pytest
import zenoh
from conftest import cli, command, swarm, wait_for

from geomav.analysis.audit import audit
from geomav.analysis.history import load
from geomav.analysis.stats import Z99, wilson
from geomav.bus import keys
from geomav.bus.io import netns
from geomav.bus.io.relay import Relays
from geomav.bus.io.topology import endpoint, free_ports, session_config
from geomav.bus.links import Faults, Link, LinkModel, query_id, reply_id
from geomav.bus.messages import RefPoint, Request, encode
from geomav.core.algorithms import algorithm
from geomav.core.recovery import ATTEMPTS, recovery
from geomav.errors import InputError
from geomav.sim.engine import fly
from geomav.worldgen import default_indicators, generate

SMALL = ["--n", "5", "--k", "4", "--m", "3", "--p", "0.3", "--deadline", "1"]


@pytest.mark.swarm
def test_repeat_3_delivers_at_least_one_copy_as_often_as_one_minus_loss_cubed(tmp_path):
    summary, history = swarm(tmp_path, "repeat3", *SMALL, "--seed", "4", "--loss", "0.3", "--recovery", "repeat:3")
    assert summary["recovery"] == "repeat:3"
    firsts = [s.message for _, s in history.sent if s.message.copy == 0]
    assert len([s for _, s in history.sent]) == 3 * len(firsts)  # every message went out three times
    delivered = {(r.agent, r.message.sender, r.message.seq) for _, r in history.received if r.fate == "delivered"}
    pairs = [(u, m.sender, m.seq) for m in firsts for u in range(5) if u != m.sender]
    low, high = wilson(sum(p in delivered for p in pairs), len(pairs), Z99)
    assert low <= 1 - 0.3 ** 3 <= high
    by_copy = defaultdict(int)
    for _, r in history.received:
        if r.fate == "delivered" and r.recovered is not None:
            assert r.recovered.strategy == "repeat" and r.recovered.source == r.message.sender
            assert r.recovered.after_ms >= r.recovered.attempt * 500 / 3  # copy c leaves c * deadline / 2r in
            by_copy[r.recovered.attempt] += 1
    assert by_copy[1] > 0 and sum(by_copy.values()) == sum(s["recovered"] for s in summary["steps"])
    assert audit(history).ok


@pytest.mark.fast
def test_repeat_copies_meet_the_link_on_their_own_draws():
    links, n = LinkModel(Faults(Link(loss=0.3)), seed=9, copies=3), 20_000
    lost = [[links.fate(0, 1, seq, 1, copy=c).dropped is not None for c in range(3)] for seq in range(1, n + 1)]
    all_lost = sum(all(x) for x in lost)
    low, high = wilson(all_lost, n, Z99)
    assert low <= 0.3 ** 3 <= high
    assert [x[0] for x in lost] == [LinkModel(Faults(Link(loss=0.3)), 9).fate(0, 1, s, 1).dropped is not None
                                    for s in range(1, n + 1)]  # the first copy is the send of a run without recovery


@pytest.mark.fast
def test_queries_and_replies_draw_apart_from_messages_and_from_each_other():
    links = LinkModel(Faults(Link(loss=0.5, latency_ms=10, jitter_ms=5, distribution="uniform")), seed=3)
    idents = [(7,), reply_id(2, 7, 0), reply_id(2, 7, 1), reply_id(3, 7, 0),
              query_id(2, 3, 1, 0), query_id(2, 3, 1, 1), query_id(2, 3, 2, 0)]
    draws = [links.uniforms(2, 4, *ident)(0) for ident in idents]
    assert len(set(draws)) == len(draws)
    again = LinkModel(links.faults, 3)
    assert [links.exchange(2, 4, i, 3) for i in idents] == [again.exchange(2, 4, i, 3) for i in idents]  # by ids alone


@pytest.mark.swarm
def test_pull_brings_every_point_of_a_live_member_unless_its_requests_were_all_dropped(tmp_path):
    summary, history = swarm(tmp_path, "pull", *SMALL, "--seed", "6", "--algorithm", "3", "--loss", "0.3",
                             "--recovery", "pull")
    assert summary["recovery"] == "pull" and summary["agents_finished"] == 5
    held = {(r.agent, r.message.sender, r.message.seq) for _, r in history.received if r.fate == "delivered"}
    asked = defaultdict(int)
    first_asked = set()  # (requester, origin, step) asked of the origin itself
    dropped_queries = set()  # (requester, origin, step, attempt) whose query the origin's link dropped
    for _, q in history.pulls:
        if q.role == "asked":
            asked[(q.requester, q.origin, q.step)] += 1
            if q.attempt == 0:
                first_asked.add((q.requester, q.origin, q.step))
        elif q.role == "dropped" and q.responder == q.origin:
            dropped_queries.add((q.requester, q.origin, q.step, q.attempt))
    dropped_replies = {(r.agent, r.message.sender, r.message.seq, r.recovered.source, r.recovered.attempt)
                       for _, r in history.received if r.recovered is not None and r.fate == "dropped"}
    missed = 0
    for _, s in history.sent:
        m = s.message
        if not isinstance(m, RefPoint):
            continue
        for u in set(range(5)) - {m.sender}:
            if (u, m.sender, m.seq) in held:
                continue
            missed += 1
            assert (u, m.sender, m.step) in first_asked, (
                f"agent {u} never asked {m.sender} for its share of step {m.step}")
            # the origin holds its own points: asked, it answers, unless the query or the reply was dropped
            assert ((u, m.sender, m.step, 0) in dropped_queries
                    or (u, m.sender, m.seq, m.sender, 0) in dropped_replies), (
                f"{m.sender}'s point {m.seq} never reached {u}")
    pulled = [r for _, r in history.received if r.fate == "delivered" and r.recovered is not None]
    assert pulled and all(r.recovered.strategy == "pull" and 0 <= r.recovered.attempt < ATTEMPTS for r in pulled)
    assert all(r.recovered.after_ms is not None and r.recovered.after_ms >= 0 for r in pulled)
    assert missed < len(pulled)  # most losses were recovered
    assert sum(s["requests"] for s in summary["steps"]) == sum(asked.values())
    complete = sum(d.share_end == "complete" for _, d in history.decisions)
    assert complete > len(history.decisions) / 2  # rounds end once nothing is missing, not at their deadline
    assert audit(history).ok


@pytest.mark.swarm
def test_same_seed_same_recovery_decisions(tmp_path):
    runs = [swarm(tmp_path, f"again{i}", *SMALL, "--seed", "8", "--loss", "0.3", "--recovery", "pull")[1]
            for i in range(2)]

    def fates(history):
        """Each transmission's fate by its identifiers: first sends, replies (by responder and attempt), queries."""
        out = {}
        for _, r in history.received:
            if r.message is not None and r.fate in ("dropped", "delivered", "duplicate", "late"):
                how = None if r.recovered is None else (r.recovered.source, r.recovered.attempt)
                out[(r.agent, r.message.sender, r.message.seq, how)] = r.fate == "dropped"
        for _, q in history.pulls:
            if q.role in ("served", "dropped"):
                out[("query", q.requester, q.responder, q.origin, q.kind, q.step, q.attempt)] = q.role == "dropped"
        return out

    a, b = (fates(h) for h in runs)
    common = a.keys() & b.keys()
    assert len(common) > 0.8 * len(a) and any(k[0] == "query" for k in common)
    assert {k: a[k] for k in common} == {k: b[k] for k in common}
    decisions = [{(d.agent, d.step): d.adopted for _, d in h.decisions} for h in runs]
    assert decisions[0] == decisions[1]


@pytest.mark.parametrize("strategy", ["repeat:2", "pull"])
@pytest.mark.swarm
def test_total_loss_with_recovery_ends_every_round_by_its_deadline(tmp_path, strategy):
    summary, history = swarm(tmp_path, f"deaf-{strategy}".replace(":", ""), *SMALL, "--k", "3", "--loss", "1",
                             "--recovery", strategy)
    assert summary["agents_finished"] == 5 and summary["failure"] is None
    ready = min(t for t, e in history.lifecycle if e.event == "ready")
    sched = history.schedule(history.params.deadline)
    for t, d in history.decisions:
        assert d.share_end == d.vote_end == "deadline"
        assert (t - ready) / 1e9 < sched.vote_end(d.step) + 0.5  # the deadline, give or take the machine's load
    assert all(s["delivered"] == 0 and s["recovered"] == 0 for s in summary["steps"])


@pytest.mark.parametrize("strategy", ["none", "repeat:2", "pull"])
@pytest.mark.fast
def test_engine_repeats_itself_and_recovery_only_helps(strategy):
    world = generate(12, 9, 6, default_indicators(3, 0.3, 1.0), "coherent")
    faults = Faults(Link(loss=0.4))
    flights = [fly(world, algorithm(2), 12, faults, recovery=recovery(strategy)) for _ in range(2)]
    assert flights[0] == flights[1]
    base = fly(world, algorithm(2), 12, faults)
    flown = flights[0]
    if strategy == "none":
        assert flown == base and all(s.recovered == s.requests == 0 for s in flown.steps)
    else:
        assert sum(s.delivered for s in flown.steps) > sum(s.delivered for s in base.steps)
        assert sum(s.recovered for s in flown.steps) > 0
        assert sum(s.bytes_sent for s in flown.steps) > sum(s.bytes_sent for s in base.steps)
    if strategy == "pull":  # rounds end once nothing is missing
        assert sum(s.rounds_s for s in flown.steps) < sum(s.rounds_s for s in base.steps)


@pytest.mark.parametrize("text, said", [("repeat:1", "2 <= R"), ("repeat:x", "2 <= R"), ("resend", "unknown recovery"),
                                        ("pull:3", "unknown recovery")])
@pytest.mark.fast
def test_bad_recovery_flags_exit_2_and_start_nothing(tmp_path, capsys, text, said):
    out = tmp_path / "never.mcap"
    code, _, err = cli(capsys, "swarm", "--out", out, "--recovery", text)
    assert code == 2 and len(err.strip().splitlines()) == 1 and said in err
    assert not out.exists()


@pytest.mark.fast
def test_engine_pulls_votes_of_a_round_nobody_voted_in():
    # algorithm 4 with t = m: no MAV gets more than t replies, so nobody votes, yet each expects the
    # votes of the members whose share it lost
    world = generate(3, 7, 4, default_indicators(3, 0.3, 1.0), "coherent")
    flown = fly(world, algorithm(4, threshold=3), 3, Faults(Link(loss=0.5)), recovery=recovery("pull"))
    assert all(s.voters == 0 for s in flown.steps) and sum(s.requests for s in flown.steps) > 0


# -- loss below Zenoh: the transport relays ------------------------------------------------------------------

def _through_relay(loss: float, seed: int, count: int = 2000) -> int:
    """count datagrams from a client through one armed relay to a server; how many arrived."""
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    relay_port = free_ports(1)[0]
    relays = Relays(Faults(Link(loss=loss)), seed, [(1, 0)], [server.getsockname()[1], 0], [relay_port])
    relays.start()
    relays.arm()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    got = 0

    def drain(wait_s: float) -> int:
        server.settimeout(wait_s)
        n = 0
        with contextlib.suppress(socket.timeout):
            while True:
                server.recv(64)
                n += 1
        return n

    try:
        for i in range(count):
            client.sendto(i.to_bytes(4, "little"), ("127.0.0.1", relay_port))
            if i % 50 == 49:  # read as it goes, within the socket buffers
                got += drain(0.01)
        got += drain(0.5)
    finally:
        client.close()
        server.close()
        counts = relays.close()
    forth = next(c for c in counts if (c.sender, c.receiver) == (1, 0))
    assert forth.datagrams == count and forth.dropped == count - got
    return got


@pytest.mark.fast
def test_relay_drops_the_datagrams_its_loss_says_and_the_same_ones_by_seed():
    got = _through_relay(0.2, seed=7)
    low, high = wilson(2000 - got, 2000, Z99)
    assert low <= 0.2 <= high
    assert _through_relay(0.2, seed=7) == got  # by (seed, link, datagram counter)


@pytest.mark.swarm
def test_transport_loss_over_udp_completes_and_zenoh_recovers_misses(tmp_path):
    args = [*SMALL, "--k", "3", "--seed", "4", "--loss", "0.2", "--loss-layer", "transport", "--transport", "udp"]
    plain, plain_history = swarm(tmp_path, "udp-plain", *args)
    assert plain["agents_finished"] == 5 and plain["failure"] is None
    assert plain["loss_layer"] == "transport" and plain["datagrams"] > 0
    low, high = wilson(plain["datagrams_dropped"], plain["datagrams"], Z99)
    assert low <= 0.2 <= high
    assert sum(s["dropped"] for s in plain["steps"]) == 0  # nothing dropped above Zenoh: the relays did it
    assert ({(r.sender, r.receiver) for _, r in plain_history.relayed}
            == {(a, b) for a in range(5) for b in range(5) if a != b})
    recovered, history = swarm(tmp_path, "udp-zenoh", *args, "--recovery", "zenoh")
    assert recovered["agents_finished"] == 5 and recovered["recovery"] == "zenoh"
    came_back = [r for _, r in history.received if r.fate == "delivered" and r.recovered is not None]
    assert came_back and all(r.recovered.strategy == "zenoh" for r in came_back)
    assert sum(s["recovered"] for s in recovered["steps"]) == len(came_back)
    assert sum(s["delivered"] for s in recovered["steps"]) > sum(s["delivered"] for s in plain["steps"])


@pytest.mark.swarm
def test_total_transport_loss_ends_every_round_by_its_deadline(tmp_path):
    summary, history = swarm(tmp_path, "udp-deaf", *SMALL, "--k", "3", "--loss", "1", "--loss-layer", "transport",
                             "--transport", "udp", "--recovery", "zenoh")
    assert summary["agents_finished"] == 5 and summary["failure"] is None
    ready = min(t for t, e in history.lifecycle if e.event == "ready")
    sched = history.schedule(history.params.deadline)
    for t, d in history.decisions:
        assert (t - ready) / 1e9 < sched.vote_end(d.step) + 0.5
    assert all(s["delivered"] == 0 for s in summary["steps"]) and summary["datagrams_dropped"] == summary["datagrams"]


@pytest.mark.parametrize("args, faults, said", [
    (["--recovery", "zenoh"], "", "needs --loss-layer transport"),
    (["--loss-layer", "transport", "--transport", "udp"], "[range]\nrange_m = 500\n",
     "distance-based loss needs --loss-layer app"),
    (["--loss-layer", "transport"], "[[overrides]]\nreceiver = 1\nfrom_step = 2\nlink = { loss = 1.0 }\n",
     "an override with steps needs --loss-layer app"),
])
@pytest.mark.fast
def test_layers_that_do_not_fit_exit_2(tmp_path, capsys, args, faults, said):
    path = tmp_path / "faults.toml"
    path.write_text(faults)
    out = tmp_path / "never.mcap"
    code, _, err = cli(capsys, "swarm", "--out", out, *args, *(["--faults", str(path)] if faults else []))
    assert code == 2 and said in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


@pytest.mark.skipif(netns.usable() is not None, reason=f"agents in network namespaces: {netns.usable()}")
@pytest.mark.netns
def test_tcp_under_packet_loss_delivers_everything_late_and_leaves_no_namespace(tmp_path):
    # a 2 s deadline: a segment lost three times running waits out 0.2 + 0.4 + 0.8 s of retransmission
    # timeouts, past a 1 s round (CI saw 48 of 68 deliveries in their rounds, once)
    summary, history = swarm(tmp_path, "tcp-lossy", *SMALL, "--k", "3", "--seed", "4", "--loss", "0.3",
                             "--loss-layer", "transport", "--transport", "tcp", "--deadline", "2")
    assert summary["agents_finished"] == 5 and summary["failure"] is None and summary["transport"] == "tcp"
    low, high = wilson(summary["datagrams_dropped"], summary["datagrams"], Z99)
    assert low <= 0.3 <= high  # IP packets, dropped by the forwarder
    sent = [s for _, s in history.sent]
    assert not [r for _, r in history.received if r.fate == "dropped"]  # TCP lost no message: it retransmitted
    assert sum(s["delivered"] for s in summary["steps"]) >= 0.8 * 4 * len(sent)  # most of them within their round
    assert netns.stale() == []  # the spawner removed its namespaces (those of spawners still flying are others')


@pytest.mark.fast
def test_the_engine_refuses_the_zenoh_strategy_it_cannot_fly(capsys):
    world = generate(1, 5, 3, default_indicators(3, 0.3, 1.0), "coherent")
    with pytest.raises(InputError, match="zenoh strategy acts below"):
        fly(world, algorithm(2), 1, recovery=recovery("zenoh"))
    code, _, err = cli(capsys, "montecarlo", "--recovery", "none,zenoh", "--n", "5", "--iterations", "1")
    assert code == 2 and "zenoh strategy acts below" in err


@pytest.mark.swarm
def test_garbage_copies_and_pulls_on_the_bus_are_recorded_and_change_nothing(tmp_path):
    port = free_ports(1)[0]
    outside = zenoh.open(session_config([endpoint(port)], []))
    out = tmp_path / "garbage.mcap"
    try:
        heard = set()  # who flies step 1 already, the routes between the routers settled
        points = outside.declare_subscriber(f"{keys.ROOT}/garbage/refpoint/**",
                                            lambda s: heard.add(keys.sender_of(str(s.key_expr))))
        proc = subprocess.Popen(
            command("swarm", "--n", "3", "--k", "3", "--m", "3", "--deadline", "1", "--recovery", "pull", "--loss",
                    "0.2", "--run", "garbage", "--connect", endpoint(port), "--out", out, "--json"),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # not their tokens: while the routers' routes converge, a put may miss an agent or reach one twice
        wait_for(lambda: len(heard) == 3, 60, "the three agents' points")
        forged = RefPoint(run="garbage", step=1, sender=1, seq=1, copy=-2, lat=43.6, lon=1.44, indicator=0, index=0,
                          count=1)
        outside.put(keys.message("garbage", "refpoint", 1, 1), encode(forged))
        beyond = Request(run="garbage", step=99, requester=1, origin=0, kind="share", attempt=0)
        for step, payload in ((1, b"junk"), (99, encode(beyond))):
            outside.get(keys.held("garbage", None, "share", step, 0), lambda reply: None, payload=payload, timeout=1.0,
                        target=zenoh.QueryTarget.ALL)
        stdout, stderr = proc.communicate(timeout=120)
        points.undeclare()
    finally:
        outside.close()
    assert proc.returncode == 0, stderr
    assert json.loads(stdout)["agents_finished"] == 3
    history = load(out)
    forged_seen = [r for _, r in history.received if r.fate == "malformed" and "no such transmission" in r.reason]
    assert sorted(r.agent for r in forged_seen) == [0, 1, 2], [(r.agent, r.reason) for r in forged_seen]  # each, once
    refused = [q for _, q in history.pulls if q.role == "malformed"]
    assert len(refused) == 2 * 3 and any("step 99" in q.reason for q in refused)
    assert audit(history).ok
