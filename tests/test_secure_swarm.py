"""A --secure swarm, flown for real, against outside sessions: its links are TLS, a session without
a certificate of the run cannot join, and a session holding a member's certificate (a member
compromised) gets nothing through the pulls: an unsigned query is refused, a reply it forges for
another origin is refused."""

import json
import subprocess
import threading
import time

import pytest
import zenoh
from conftest import geomav, wait_for

from geomav.analysis.history import load
from geomav.bus import keys
from geomav.bus.io.security import Signer, load_secret, tls_settings
from geomav.bus.messages import Envelope, RefPoint, Request, decode_request, encode, encode_envelope, served
from geomav.bus.records import REFUSED
from geomav.mission import load_mission

pytestmark = pytest.mark.swarm

RUN = "forge"
SCOUTING = {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def _fly(tmp_path, done: dict) -> threading.Thread:
    out = tmp_path / "forge.mcap"

    def fly_it() -> None:
        done["result"] = geomav("swarm", "--n", "4", "--k", "12", "--m", "3", "--deadline", "0.5", "--loss", "0.3",
                                "--recovery", "pull", "--secure", "--dilation", "1", "--run", RUN, "--out", out,
                                "--json", timeout=180)
    flight = threading.Thread(target=fly_it)
    flight.start()
    return flight


def _handshake(tmp_path, endpoint: str, secret, ca: bytes) -> str:
    """openssl s_client's brief account of a TLS handshake with a router, as a member (its
    certificate), from outside the swarm."""
    for name, pem in (("key.pem", secret.key), ("cert.pem", secret.certificate), ("ca.pem", ca)):
        (tmp_path / name).write_bytes(pem)
    hostport = endpoint.removeprefix("tls/")
    done = subprocess.run(["openssl", "s_client", "-connect", hostport, "-tls1_3", "-brief", "-CAfile",
                           tmp_path / "ca.pem", "-cert", tmp_path / "cert.pem", "-key", tmp_path / "key.pem"],
                          input=b"", capture_output=True, timeout=20)
    return done.stdout.decode(errors="replace") + done.stderr.decode(errors="replace")


def test_a_compromised_members_queries_and_forged_replies_are_refused_and_outsiders_stay_out(tmp_path):
    done: dict = {}
    flight = _fly(tmp_path, done)
    work = tmp_path / ".forge.parts"
    wait_for(lambda: (work / "mission.json").exists() and (work / "mav3.mcap").exists(), 60, "the swarm")
    mission = load_mission(work / "mission.json")
    assert mission.identities is not None
    endpoints = [e for u in range(4) for e in mission.setup(u).listen + mission.setup(u).connect]
    assert endpoints and all(e.startswith("tls/127.0.0.1:") for e in endpoints)  # every link over TLS
    plain = {"mode": "client", "connect": {"endpoints": mission.routers[0].listen, "timeout_ms": 2000},
             "scouting": SCOUTING}
    with pytest.raises(zenoh.ZError):  # no certificate: no link
        zenoh.open(zenoh.Config.from_json5(json.dumps(plain)))
    stolen = load_secret(mission.setup(3).secret)  # agent 3's certificate and signing key
    assert "Protocol version: TLSv1.3" in _handshake(tmp_path, mission.routers[0].listen[0], stolen,
                                                     mission.identities.ca)  # seen from outside
    signer = Signer(stolen.private)
    config = {**plain, "transport": {"link": {"tls": tls_settings(stolen.key, stolen.certificate,
                                                                  mission.identities.ca)}}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(config)))
    forged: list[int] = []

    def answer(query: zenoh.Query) -> None:
        """Holder 3 serves a point of its own making as the origin's, signed as holder, not as origin."""
        try:
            request = decode_request(query.payload.to_bytes())
        except Exception:
            return
        if request.kind == "share" and request.origin != 3:  # its own it may sign: it is 3
            point = RefPoint(run=RUN, step=request.step, sender=request.origin, seq=900 + request.step, lat=0.0,
                             lon=0.0, indicator=0, index=0, count=1)
            key, data = keys.held(RUN, 3, "share", request.step, request.origin), encode(point)
            envelope = Envelope(signer.sign(data), holder=signer.sign(served(key, data, None)))
            query.reply(key, data, attachment=encode_envelope(envelope))
            forged.append(request.requester)
    queryable = session.declare_queryable(keys.held(RUN, 3), answer)
    try:
        unsigned = Request(run=RUN, step=5, requester=1, origin=2, kind="share", attempt=1)
        for _ in range(20):
            session.get(keys.held(RUN, 0, "share", 5, 2), payload=encode(unsigned), timeout=0.5)
            time.sleep(0.1)
        wait_for(lambda: forged or not flight.is_alive(), 120, "a pull the forger answers")
    finally:
        queryable.undeclare()
        session.close()
    flight.join(200)
    result = done["result"]
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["transport"] == "tls"  # what the links spoke, not only TCP under them
    history = load(tmp_path / "forge.mcap")
    assert history.topology.endswith("every link TLS 1.3 with client certificates")
    refused_pulls = [q for _, q in history.pulls if q.role == "refused"]
    assert refused_pulls and {(q.agent, q.requester, q.reason) for q in refused_pulls} == {(0, 1, "unsigned")}
    replies = [r for _, r in history.received if r.message is not None and r.message.seq >= 900]
    assert forged and replies and {(r.fate, r.reason) for r in replies} == {(REFUSED, "bad signature")}
    assert not [d for _, d in history.decisions for ref in d.points if tuple(ref)[1] >= 900]
