"""The --secure mode: who may join a run's Zenoh network, what they may say there, who wrote what.

Every link runs over Zenoh's TLS transport with mutual authentication: the spawner makes a
certificate authority for the run (its key never leaves its memory) and a certificate per agent
and for the observer. A session without a certificate of the run's CA cannot open a link to the
swarm. Access control confines every link to the run's keys, naming its subjects by the common
names of their certificates, which the handshake proved (not ids a session claims). Ed25519
signatures tell a receiver which agent wrote a message, whatever routers relayed it (a relay could
otherwise rewrite it).
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import os
from pathlib import Path

import msgspec
import zenoh
from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from geomav.bus import keys
from geomav.bus.io import telemetry
from geomav.errors import InputError, read_file

# every message kind a run's agents exchange, as Zenoh 1.x access control names them
MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
            "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def new_keys(n: int) -> list[tuple[bytes, bytes]]:
    """n fresh (private, public) raw Ed25519 key pairs, 32 bytes each, one per agent."""
    pairs = [Ed25519PrivateKey.generate() for _ in range(n)]
    return [(key.private_bytes_raw(), key.public_key().public_bytes_raw()) for key in pairs]


class Signer:
    """Signs what one agent sends, with its private key."""

    def __init__(self, private: bytes) -> None:
        self._key = Ed25519PrivateKey.from_private_bytes(private)

    def sign(self, data: bytes) -> bytes:
        """The 64-byte signature of data."""
        return self._key.sign(data)


class Verifier:
    """Checks messages against the public keys of a run's agents, indexed by agent id.

    The keys are loaded once: check runs for every message received.
    """

    def __init__(self, public_keys: list[bytes]) -> None:
        self._keys = [Ed25519PublicKey.from_public_bytes(key) for key in public_keys]

    def check(self, sender: int, data: bytes, signature: bytes | None) -> str | None:
        """None if signature is sender's over data, else why not."""
        if not 0 <= sender < len(self._keys):
            return f"unknown sender {sender}"
        if signature is None:
            return "unsigned"
        try:
            self._keys[sender].verify(signature, data)
        except InvalidSignature:
            return "bad signature"
        return None


OBSERVER = "geomav-observer"  # the name of a live view's observer (swarm --live --secure)
CA_NAME = "geomav-run-ca"
BOTH_WAYS = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]  # each agent listens and connects
VALID_DAYS = 7  # a run's certificates: far longer than any run, and useless after (their CA is gone)


def name_of(agent: int) -> str:
    """An agent's name: its certificate's common name, which access control names it by."""
    return f"geomav-{agent}"


def router_name(index: int) -> str:
    """A hub router's name, likewise."""
    return f"geomav-router-{index}"


def _pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def certificates(names: list[str], hosts: list[list[str]]) -> tuple[bytes, list[tuple[bytes, bytes]]]:
    """A fresh certificate authority (its key kept in memory only: nobody can issue more) and, per
    name, a P-256 key and a certificate it signed (PEM): the name as its common name, valid for TLS
    servers and clients (each agent listens and connects with one), for the addresses and DNS names
    in hosts (plus loopback), which a connecting side verifies its peer's endpoint against."""
    now = datetime.datetime.now(datetime.timezone.utc)
    since, until = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=VALID_DAYS)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(since).not_valid_after(until)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    issued = []
    for name, where in zip(names, hosts, strict=True):
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = []
        for host in dict.fromkeys(["127.0.0.1", "localhost", *where]):
            try:
                sans.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                sans.append(x509.DNSName(host))
        cert = (x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(since).not_valid_after(until)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.ExtendedKeyUsage(BOTH_WAYS), critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .sign(ca_key, hashes.SHA256()))
        issued.append((_pem(key), cert.public_bytes(serialization.Encoding.PEM)))
    return ca.public_bytes(serialization.Encoding.PEM), issued


def host_of(endpoint: str) -> str:
    """The address or name of a Zenoh endpoint (tls/127.0.0.1:7447 -> 127.0.0.1)."""
    return endpoint.split("/", 1)[-1].rsplit(":", 1)[0].strip("[]")


def tls_settings(key: bytes, certificate: bytes, ca: bytes) -> dict[str, object]:
    """Zenoh's TLS transport with mutual authentication: this side proves itself with its key and
    certificate, and takes only peers whose certificate the run's CA signed (both ways: a router
    asks every session for one, and checks the endpoint it connects to against its peer's)."""
    def b64(data: bytes) -> str:
        return base64.b64encode(data).decode()
    return {"root_ca_certificate_base64": b64(ca), "listen_private_key_base64": b64(key),
            "listen_certificate_base64": b64(certificate), "connect_private_key_base64": b64(key),
            "connect_certificate_base64": b64(certificate), "enable_mtls": True, "verify_name_on_connect": True}


def secure_settings(secret: Secret, identities: Identities, run: str) -> dict[str, object]:
    """What to merge into an agent's router config (see secured): TLS with its certificate, and
    access control with default deny whose subjects are the certificates' common names, which the
    TLS handshake proved (on links a router accepted and those it opened alike).

    Every agent relays for the others, so each may carry every key of the run; the advanced
    publishers' and subscribers' keys (@adv chunks, which ** does not match) are added, and the
    subscription to all of geomav/** (data of other runs is still denied). The run's telemetry
    (see geomav.bus.io.telemetry) is allowed too; the observer, if any, may only subscribe to it and
    ask for the world, and be sent samples and the answer.
    """
    telemetry_keys = [f"{telemetry.ROOT}/{run}/**"]
    root = f"{keys.ROOT}/{keys.check_run_id(run)}"  # a wildcard in run would widen the rules
    flows = ["ingress", "egress"]
    observer = identities.observer
    return {
        "transport/link/tls": tls_settings(secret.key, secret.certificate, identities.ca),
        "access_control": {
            "enabled": True,
            "default_permission": "deny",
            "rules": [
                {"id": "run", "permission": "allow", "flows": flows, "messages": MESSAGES,
                 "key_exprs": [f"{root}/**", f"{root}/**/@adv/**"]},
                {"id": "watch", "permission": "allow", "flows": flows, "messages": ["declare_subscriber"],
                 "key_exprs": [keys.ALL]},
                {"id": "telemetry", "permission": "allow", "flows": flows,
                 "messages": ["put", "declare_subscriber", "query", "declare_queryable", "reply"],
                 "key_exprs": telemetry_keys},
                {"id": "observe", "permission": "allow", "flows": ["ingress"],
                 "messages": ["declare_subscriber", "query"], "key_exprs": telemetry_keys},
                {"id": "observed", "permission": "allow", "flows": ["egress"], "messages": ["put", "reply"],
                 "key_exprs": telemetry_keys},
            ],
            "subjects": [{"id": "members", "cert_common_names": [*identities.names, *identities.routers]},
                         *([{"id": "observer", "cert_common_names": [observer]}] if observer else [])],
            "policies": [{"rules": ["run", "watch", "telemetry"], "subjects": ["members"]},
                         *([{"rules": ["observe", "observed"], "subjects": ["observer"]}] if observer else [])],
        },
    }


def router_settings(secret: Secret, identities: Identities, run: str) -> dict[str, object]:
    """A hub router's: as an agent's router (see secure_settings), for it carries every member's
    traffic alike."""
    return secure_settings(secret, identities, run)


def secured(config: zenoh.Config, settings: dict[str, object]) -> zenoh.Config:
    """config with settings (by key path) merged in, key by key (a whole "transport" would replace
    the transport settings already there)."""
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


class Identities(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What every agent of a secure run knows of the others: their public signing keys and names
    (by agent id), the run's CA certificate (PEM), and the name of its observer, if any, which may
    only watch its telemetry."""

    public_keys: list[bytes]
    names: list[str]
    ca: bytes
    observer: str | None = None
    routers: list[str] = []  # the hub's routers' names, which relay for every member


OBSERVER_FILE = "observer.secret"


class Secret(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What only one agent (or the observer) knows: its private signing key, its name, and its TLS
    key and certificate (PEM)."""

    private: bytes
    name: str
    key: bytes
    certificate: bytes


def _private_file(path: Path, data: bytes) -> None:
    with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "wb") as out:
        out.write(data)


def issue(n: int, folder: Path, hosts: list[list[str]], observer: bool = False,
          routers: list[list[str]] | None = None) -> tuple[Identities, list[str], list[str]]:
    """Fresh identities for a run of n agents in folder, agent u's certificate valid for hosts[u]
    (where it listens): one secret file per agent (its path returned), readable by its owner only;
    observer: and OBSERVER_FILE, the observer's (no signing key: it signs nothing); routers: and
    one per router of the hub, valid for the hosts it listens on (their paths returned too)."""
    routers = routers or []
    names = [name_of(u) for u in range(n)] + [router_name(r) for r in range(len(routers))] + [OBSERVER] * observer
    ca, issued = certificates(names, hosts + routers + [[]] * observer)
    pairs = new_keys(n)
    if observer:
        _private_file(folder / OBSERVER_FILE, msgspec.json.encode(Secret(b"", OBSERVER, *issued[-1])))
    paths, routing = [], []
    for u, ((private, _), tls) in enumerate(zip(pairs, issued[:n], strict=True)):
        paths.append(str(folder / f"mav{u}.secret"))
        _private_file(Path(paths[-1]), msgspec.json.encode(Secret(private, names[u], *tls)))
    for r in range(len(routers)):
        routing.append(str(folder / f"router{r}.secret"))
        _private_file(Path(routing[-1]), msgspec.json.encode(Secret(b"", names[n + r], *issued[n + r])))
    identities = Identities([public for _, public in pairs], names[:n], ca, OBSERVER if observer else None,
                            names[n:n + len(routers)])
    return identities, paths, routing


def load_secret(path: str | Path) -> Secret:
    try:
        return msgspec.json.decode(read_file(path, "secret file"), type=Secret)
    except msgspec.DecodeError as exc:
        raise InputError(f"{path}: malformed secret file: {exc}") from None
