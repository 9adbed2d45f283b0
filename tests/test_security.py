"""The --secure mode on real Zenoh routers (loopback only): members exchange a run's messages and
liveliness, outsiders without the run's credentials deliver nothing, members nothing off the run's
keys; and the Ed25519 signatures."""

import json
import os
import threading
import time

import pytest
import zenoh
from conftest import wait_for
from zenoh import ext

from geomav.bus import keys
from geomav.bus.security import Signer, Verifier, credentials, new_keys, secure_settings, secured, write_dictionary
from geomav.bus.topology import endpoint, free_ports, release_ports, session_config
from geomav.errors import InputError

RUN = "sec"
QUIET = 2.0  # how long an outsider's puts are given to arrive (they must not)
SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


class Inbox:
    """What a subscriber received, as (key, payload), thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def items(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._items)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    """Secure routers A (listening) and B (connected to A), A's subscriber on geomav/** as the bus has it."""
    creds = credentials(2)
    dictionary = tmp_path_factory.mktemp("secure") / "users.txt"
    write_dictionary(dictionary, creds)
    users = [user for user, _ in creds]
    ports = free_ports(2)
    sessions: list[zenoh.Session] = []
    try:
        configs = [secured(session_config([endpoint(ports[i])], [endpoint(ports[0])] if i else [], connect_timeout=10),
                           secure_settings(*creds[i], dictionary, users, RUN)) for i in range(2)]
        for config in configs:
            sessions.append(zenoh.open(config))
        inbox = Inbox()
        sessions[0].declare_subscriber(keys.ALL, inbox, allowed_origin=zenoh.Locality.REMOTE)
        yield {"a": sessions[0], "b": sessions[1], "inbox": inbox, "creds": creds, "port": ports[0]}
    finally:
        for session in reversed(sessions):
            session.close()
        release_ports(ports)


def delivered(swarm, key: str, payload: bytes, timeout: float = 5.0) -> None:
    """B puts payload on key (again every 0.1 s, while the subscription propagates) until A has it."""
    def arrived():
        swarm["b"].put(key, payload)
        return (key, payload) in swarm["inbox"].items()
    wait_for(arrived, timeout, f"{payload!r} on {key} from B at A")


@pytest.mark.swarm
def test_members_exchange_puts_queries_and_liveliness(swarm):
    delivered(swarm, f"geomav/{RUN}/x", b"from B")  # through A's subscription to all of geomav/**, as the bus has it
    inbox = Inbox()
    subscriber = swarm["b"].declare_subscriber(f"geomav/{RUN}/**", inbox)  # the other way: B opened the link
    queryable = swarm["b"].declare_queryable(keys.held(RUN, 1), lambda query: query.reply(query.key_expr, b"held"))
    try:
        wait_for(lambda: (swarm["a"].put(f"geomav/{RUN}/x", b"from A")
                          or (f"geomav/{RUN}/x", b"from A") in inbox.items()),
                 5, "A's put at B")
        key = keys.held(RUN, 1, "vote", 3, 0)
        wait_for(lambda: [r.ok.payload.to_bytes() for r in swarm["a"].get(key, timeout=1)
                          if r.ok is not None] == [b"held"],
                 5, "B's reply to A's query")
    finally:
        queryable.undeclare()
        subscriber.undeclare()

    seen = Inbox()
    watcher = swarm["a"].liveliness().declare_subscriber(keys.alive(RUN), seen, history=True)
    token = swarm["b"].liveliness().declare_token(keys.alive(RUN, 1))
    try:
        wait_for(lambda: keys.alive(RUN, 1) in [key for key, _ in seen.items()], 5, "B's liveliness token at A")
        replies = swarm["a"].liveliness().get(keys.alive(RUN), timeout=2)
        assert keys.alive(RUN, 1) in [str(r.ok.key_expr) for r in replies if r.ok is not None]
    finally:
        token.undeclare()
        watcher.undeclare()


@pytest.mark.swarm
def test_a_late_advanced_subscriber_gets_the_history(swarm):
    """The zenoh recovery strategy's keys carry @adv chunks, which geomav/<run>/** does not cover."""
    got = Inbox()
    publisher = ext.declare_advanced_publisher(swarm["b"], keys.stream(RUN, 1), cache=ext.CacheConfig(max_samples=10),
                                               publisher_detection=True)
    subscriber = None
    try:
        for k in range(3):
            publisher.put(f"early {k}".encode())
        subscriber = ext.declare_advanced_subscriber(swarm["a"], keys.stream(RUN), got,
                                                     history=ext.HistoryConfig(detect_late_publishers=True))
        wait_for(lambda: [payload for _, payload in got.items()] == [b"early 0", b"early 1", b"early 2"], 5,
                 "B's history at A")
    finally:
        if subscriber is not None:
            subscriber.undeclare()
        publisher.undeclare()


@pytest.mark.swarm
def test_a_member_puts_nothing_off_the_run_s_keys(swarm):
    swarm["b"].put("geomav/other-run/x", b"off the run")
    swarm["b"].put("elsewhere/x", b"off the run")
    delivered(swarm, f"geomav/{RUN}/after-off-run", b"on the run")  # A's subscriber would have seen them first
    assert all(payload != b"off the run" for _, payload in swarm["inbox"].items())


@pytest.mark.parametrize("mode", ["client", "router"])
@pytest.mark.parametrize("password", [None, "wrong", "right"])
@pytest.mark.swarm
def test_only_credentials_get_a_put_through(swarm, mode, password):
    user, right = swarm["creds"][1]
    config = {"mode": mode, "connect": {"endpoints": [endpoint(swarm["port"])], "timeout_ms": 2000},
              "listen": {"endpoints": [endpoint(0)] if mode == "router" else []}, "scouting": SCOUTING}
    if password is not None:
        config["transport"] = {"auth": {"usrpwd": {"user": user,
                                                   "password": right if password == "right" else password}}}
    payload = f"outsider {mode} {password}".encode()
    key = f"geomav/{RUN}/x/{mode}-{password}"
    started = time.monotonic()
    try:
        outsider = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError:
        assert password != "right", "the right credentials were refused"
        print(f"{mode} with password {password}: open() raised after {time.monotonic() - started:.2f} s")
        return
    print(f"{mode} with password {password}: open() returned after {time.monotonic() - started:.2f} s")
    try:
        end = time.monotonic() + QUIET
        while time.monotonic() < end and (key, payload) not in swarm["inbox"].items():
            outsider.put(key, payload)
            time.sleep(0.1)
    finally:
        outsider.close()
    arrived = (key, payload) in swarm["inbox"].items()
    assert arrived == (password == "right")
    delivered(swarm, key, b"member")  # a member's put on the same key still arrives: A was listening


@pytest.mark.fast
def test_run_ids_with_wildcards_are_refused():
    with pytest.raises(InputError):
        secure_settings("geomav-0", "pw", "users.txt", ["geomav-0"], "*")


@pytest.mark.fast
def test_dictionary_is_one_user_password_a_line_for_its_owner_only(tmp_path):
    creds = credentials(3)
    assert len({user for user, _ in creds}) == 3 and len({pw for _, pw in creds}) == 3
    path = tmp_path / "users.txt"
    write_dictionary(path, creds)
    assert path.read_text().splitlines() == [f"{user}:{pw}" for user, pw in creds]
    assert os.stat(path).st_mode & 0o777 == 0o600


@pytest.mark.fast
def test_signatures():
    pairs = new_keys(3)
    assert all(len(private) == 32 and len(public) == 32 for private, public in pairs)
    assert len({public for _, public in pairs}) == 3
    verifier = Verifier([public for _, public in pairs])
    data = bytes(range(250))
    signature = Signer(pairs[1][0]).sign(data)
    assert len(signature) == 64
    assert verifier.check(1, data, signature) is None
    flipped = bytes([signature[0] ^ 1]) + signature[1:]
    assert verifier.check(1, data, flipped) == "bad signature"
    assert verifier.check(1, data[:-1] + b"\0", signature) == "bad signature"
    assert verifier.check(1, data, signature[:32]) == "bad signature"
    assert verifier.check(1, data, None) == "unsigned"
    assert verifier.check(1, data, Signer(pairs[2][0]).sign(data)) == "bad signature"  # another agent's key
    assert verifier.check(3, data, signature) == "unknown sender 3"
    assert verifier.check(-1, data, signature) == "unknown sender -1"
