"""The --secure mode: who may join a run's Zenoh network, what they may say there, who wrote what.

Zenoh's usrpwd authentication keeps every session without the run's credentials out of its
routers; access control confines every link to the run's keys; Ed25519 signatures tell a receiver
which agent wrote a message, whatever routers relayed it (a relay could otherwise rewrite it).
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
from pathlib import Path

import msgspec
import zenoh
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from geomav.bus import keys, telemetry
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


OBSERVER = "geomav-observer"  # the user of a live view's observer (swarm --live --secure)


def credentials(n: int) -> list[tuple[str, str]]:
    """A (user, password) per agent, the passwords fresh for each run."""
    return [(f"geomav-{u}", secrets.token_hex(16)) for u in range(n)]


def write_dictionary(path: str | Path, creds: list[tuple[str, str]]) -> None:
    """The file of every user:password a router accepts, one a line as Zenoh reads it.

    Readable by its owner only: it holds every agent's password.
    """
    with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "w") as out:
        out.writelines(f"{user}:{password}\n" for user, password in creds)


def router_id(run: str, user: str) -> str:
    """The Zenoh id of user's router in run, so that the other routers' access control can name it."""
    return "1" + hashlib.sha256(f"{run}/{user}".encode()).hexdigest()[:31]  # Zenoh refuses ids with a leading 0


def secure_settings(user: str, password: str, dictionary_file: str | Path, users: list[str],
                    run: str, observer: str | None = None) -> dict:
    """What to merge into user's router config (keys id, transport/auth, access_control).

    The router proves itself as user to the routers it connects to, and accepts only the users of
    dictionary_file. usrpwd authenticates the connecting side only: a router knows the user behind
    a link it accepted but not behind one it opened, so access control names the latter by the
    Zenoh id of a run's router (claimed, not proven; authentication is what keeps outsiders out).
    Every agent relays for the others, so each may carry every key of the run; the advanced
    publishers' and subscribers' keys (@adv chunks, which ** does not match) are added, and the
    subscription to all of geomav/** (data of other runs is still denied). The run's telemetry
    (see geomav.bus.telemetry) is allowed too; the observer user, if any, may only subscribe to it
    and ask for the world, and be sent samples and the answer.
    """
    telemetry_keys = [f"{telemetry.ROOT}/{run}/**"]
    root = f"{keys.ROOT}/{keys.check_run_id(run)}"  # a wildcard in run would widen the rules
    flows = ["ingress", "egress"]
    return {
        "id": router_id(run, user),
        "transport": {"auth": {"usrpwd": {"user": user, "password": password,
                                          "dictionary_file": str(dictionary_file)}}},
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
            "subjects": [{"id": "members", "usernames": list(users)},
                         {"id": "routers", "zids": [router_id(run, u) for u in users]},
                         *([{"id": "observer", "usernames": [observer]}] if observer else [])],
            "policies": [{"rules": ["run", "watch", "telemetry"], "subjects": ["members", "routers"]},
                         *([{"rules": ["observe", "observed"], "subjects": ["observer"]}] if observer else [])],
        },
    }


def secured(config: zenoh.Config, settings: dict) -> zenoh.Config:
    """config with secure_settings merged in, key by key (a whole "transport" would replace the
    transport settings already there)."""
    config.insert_json5("id", json.dumps(settings["id"]))
    config.insert_json5("transport/auth", json.dumps(settings["transport"]["auth"]))
    config.insert_json5("access_control", json.dumps(settings["access_control"]))
    return config


class Identities(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What every agent of a secure run knows of the others: their public keys and Zenoh users (by
    agent id), and the file of every user's password its router accepts."""

    public_keys: list[bytes]
    users: list[str]
    dictionary: str
    observer: str | None = None  # the user of the run's observer, which may only watch its telemetry


OBSERVER_FILE = "observer.secret"


class Secret(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """What only one agent knows: its private key and its Zenoh password."""

    private: bytes
    user: str
    password: str


def _private_file(path: Path, data: bytes) -> None:
    with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "wb") as out:
        out.write(data)


def issue(n: int, folder: Path, observer: bool = False) -> tuple[Identities, list[str]]:
    """Fresh identities for a run of n agents in folder: the dictionary, and one secret file per
    agent (its path returned), each readable by its owner only; observer: and OBSERVER_FILE, the
    credentials of the run's observer (no key: it signs nothing)."""
    creds, pairs = credentials(n), new_keys(n)
    dictionary = folder / "users.txt"
    watcher = (OBSERVER, secrets.token_hex(16))
    write_dictionary(dictionary, creds + [watcher] * observer)
    if observer:
        _private_file(folder / OBSERVER_FILE, msgspec.json.encode(Secret(b"", *watcher)))
    paths = []
    for u, ((user, password), (private, _)) in enumerate(zip(creds, pairs, strict=True)):
        paths.append(str(folder / f"mav{u}.secret"))
        _private_file(Path(paths[-1]), msgspec.json.encode(Secret(private, user, password)))
    return Identities([public for _, public in pairs], [user for user, _ in creds], str(dictionary),
                      OBSERVER if observer else None), paths


def load_secret(path: str | Path) -> Secret:
    try:
        return msgspec.json.decode(read_file(path, "secret file"), type=Secret)
    except msgspec.DecodeError as exc:
        raise InputError(f"{path}: malformed secret file: {exc}") from None
