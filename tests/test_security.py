"""The --secure mode on real Zenoh routers (loopback only, over TLS): members exchange a run's
messages and liveliness, outsiders without a member's certificate deliver nothing, members nothing
off the run's keys; the certificates; and the Ed25519 signatures."""

import json
import os
import threading
import time

import pytest
import zenoh
from conftest import wait_for
from cryptography import x509
from cryptography.x509.oid import NameOID
from zenoh import ext

from geomav.bus import keys
from geomav.bus.io.security import (
    OBSERVER_FILE,
    Identities,
    Secret,
    Signer,
    Verifier,
    certificates,
    issue,
    load_secret,
    new_keys,
    secure_settings,
    secured,
    tls_settings,
)
from geomav.bus.io.topology import endpoint, free_ports, release_ports, session_config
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


def _identities(folder, names: list[str], members: int):
    """Certificates of one CA for names, the first members of them the run's members; the secrets
    and identities as issue() writes them."""
    ca, issued = certificates(names, [[] for _ in names])
    secrets = [Secret(b"", name, *tls) for name, tls in zip(names, issued, strict=True)]
    return Identities([b""] * members, names[:members], ca), secrets


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    """Secure routers A (listening) and B (connected to A) over TLS, A's subscriber on geomav/** as
    the bus has it; a third certificate of the run's CA, whose name is no member's."""
    identities, secrets = _identities(tmp_path_factory.mktemp("secure"), ["geomav-0", "geomav-1", "geomav-x"], 2)
    ports = free_ports(2)
    sessions: list[zenoh.Session] = []
    try:
        configs = [secured(session_config([endpoint(ports[i], protocol="tls")],
                                          [endpoint(ports[0], protocol="tls")] if i else [], connect_timeout=10),
                           secure_settings(secrets[i], identities, RUN)) for i in range(2)]
        for config in configs:
            sessions.append(zenoh.open(config))
        inbox = Inbox()
        sessions[0].declare_subscriber(keys.ALL, inbox, allowed_origin=zenoh.Locality.REMOTE)
        yield {"a": sessions[0], "b": sessions[1], "inbox": inbox, "secrets": secrets, "ca": identities.ca,
               "port": ports[0]}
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


def _outsider(swarm, mode: str, who: str) -> dict:
    """The config of a session that connects to A over TLS (or plain TCP) as who: a member's
    certificate, another name's of the run's CA, one of another CA, none."""
    protocol = "tcp" if who == "tcp" else "tls"
    config = {"mode": mode, "connect": {"endpoints": [endpoint(swarm["port"], protocol=protocol)], "timeout_ms": 2000},
              "listen": {"endpoints": [endpoint(0, protocol=protocol)] if mode == "router" else []},
              "scouting": SCOUTING}
    if who in ("member", "stranger", "foreign"):
        ca, secret = swarm["ca"], swarm["secrets"][{"member": 1, "stranger": 2}.get(who, 0)]
        if who == "foreign":  # a member's name, signed by another CA
            ca, [(key, certificate)] = certificates(["geomav-1"], [[]])
            secret = Secret(b"", "geomav-1", key, certificate)
        config["transport"] = {"link": {"tls": tls_settings(secret.key, secret.certificate, ca)}}
    return config


@pytest.mark.parametrize("mode", ["client", "router"])
@pytest.mark.parametrize("who", ["tcp", "none", "foreign", "stranger", "member"])
@pytest.mark.swarm
def test_only_a_members_certificate_gets_a_put_through(swarm, mode, who):
    """No certificate (or plain TCP), one of another CA, or one of the run's CA whose name is no
    member's: nothing arrives. A member's: it does."""
    config = _outsider(swarm, mode, who)
    payload = f"outsider {mode} {who}".encode()
    key = f"geomav/{RUN}/x/{mode}-{who}"
    started = time.monotonic()
    try:
        outsider = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    except zenoh.ZError:
        assert who != "member", "a member's certificate was refused"
        print(f"{mode} as {who}: open() raised after {time.monotonic() - started:.2f} s")
        return
    print(f"{mode} as {who}: open() returned after {time.monotonic() - started:.2f} s")
    try:
        end = time.monotonic() + QUIET
        while time.monotonic() < end and (key, payload) not in swarm["inbox"].items():
            outsider.put(key, payload)
            time.sleep(0.1)
    finally:
        outsider.close()
    arrived = (key, payload) in swarm["inbox"].items()
    assert arrived == (who == "member")
    delivered(swarm, key, b"member")  # a member's put on the same key still arrives: A was listening


@pytest.mark.fast
def test_run_ids_with_wildcards_are_refused():
    identities, secrets = _identities(None, ["geomav-0"], 1)
    with pytest.raises(InputError):
        secure_settings(secrets[0], identities, "*")


@pytest.mark.fast
def test_each_agent_and_router_gets_a_certificate_of_the_runs_ca_for_where_it_listens_in_a_file_of_its_own(tmp_path):
    identities, paths, routers = issue(3, tmp_path, [["127.0.0.1"], ["10.213.0.2"], ["127.0.0.1"]], observer=True,
                                       routers=[["10.213.0.9"]])
    assert identities.names == ["geomav-0", "geomav-1", "geomav-2"] and identities.observer == "geomav-observer"
    assert identities.routers == ["geomav-router-0"] and len(routers) == 1
    router = load_secret(routers[0])
    cert = x509.load_pem_x509_certificate(router.certificate)
    assert router.name == "geomav-router-0" and router.private == b"" and os.stat(routers[0]).st_mode & 0o777 == 0o600
    assert "10.213.0.9" in map(str, cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
                               .get_values_for_type(x509.IPAddress))
    ca = x509.load_pem_x509_certificate(identities.ca)
    for u, path in enumerate(paths):
        assert os.stat(path).st_mode & 0o777 == 0o600
        secret = load_secret(path)
        cert = x509.load_pem_x509_certificate(secret.certificate)
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == secret.name == f"geomav-{u}"
        addresses = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert str(addresses.get_values_for_type(x509.IPAddress)[-1]) == ("10.213.0.2" if u == 1 else "127.0.0.1")
    observer = load_secret(tmp_path / OBSERVER_FILE)
    assert observer.name == "geomav-observer" and observer.private == b""
    assert not any("PRIVATE" in p.read_text() for p in tmp_path.iterdir() if "secret" not in p.name)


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
