"""The Zenoh bus of agents that share a process's session: each hears its co-residents through
Zenoh's local delivery, never what it published or asked itself (the echo a swarm test cannot
tell from Zenoh carrying a sample back while its routes settle). One session, in this process."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import zenoh

from geomav.bus import keys
from geomav.bus.bus import Arrival, Asked, Event, Replied
from geomav.bus.io.topology import endpoint, free_ports, release_ports, session_config
from geomav.bus.io.zenoh_bus import ZenohBus, close_session

pytestmark = pytest.mark.fast

RUN = "echo"


@pytest.fixture
def session():
    ports = free_ports(1)
    opened = zenoh.open(session_config([endpoint(ports[0])], [], lease=2.0))
    yield opened
    close_session(opened)
    release_ports(ports)


def events(bus: ZenohBus, within_s: float = 0.5) -> list[Event]:
    """What reaches the bus within the time (after the first event, only what follows at once)."""
    got, end = [], time.monotonic() + within_s
    while time.monotonic() < end:
        event = bus.next_event(0.05)
        if event is not None:
            got.append(event)
    return got


def test_a_co_resident_hears_what_another_publishes_and_the_publisher_does_not(session):
    a, b = ZenohBus(session, RUN, 0, owned=False), ZenohBus(session, RUN, 1, owned=False)
    key = keys.message(RUN, "vote", 1, 0)
    a.publish(key, b"a's vote")
    heard_by_b = [e for e in events(b) if isinstance(e, Arrival)]
    heard_by_a = [e for e in events(a, 0.2) if isinstance(e, Arrival)]
    assert [(e.key, e.data) for e in heard_by_b] == [(key, b"a's vote")]
    assert heard_by_a == []
    a.close(), b.close()


def test_a_pull_reaches_a_co_residents_queryable_not_its_own_and_the_reply_comes_back(session):
    a, b = ZenohBus(session, RUN, 0, owned=False), ZenohBus(session, RUN, 1, owned=False)
    a.ask(keys.held(RUN, None, "share", 1, 2), b"a's request", 1.0, "tag")
    asked = [e for e in events(b) if isinstance(e, Asked)]
    assert [e.data for e in asked] == [b"a's request"]
    assert not [e for e in events(a, 0.2) if isinstance(e, Asked)]
    assert asked[0].query.reply(keys.held(RUN, 1, "share", 1, 2), b"b's copy", None)
    asked[0].query.drop()
    replies = [e for e in events(a) if isinstance(e, Replied)]
    assert [(r.tag, r.data) for r in replies] == [("tag", b"b's copy")]
    a.close(), b.close()


def test_a_plain_put_on_a_stream_key_is_handed_over_once_to_be_judged(session):
    """--recovery zenoh: a sample on a member's stream key that its advanced publisher did not send
    (a forgery under the victim's key) reaches the receive path once, to be judged and recorded,
    beside the victim's own samples."""
    ports = free_ports(1)
    listening = session_config([endpoint(ports[0])], [], lease=2.0)
    peer = zenoh.open(listening)
    connected = session_config([], [endpoint(ports[0])], lease=2.0)
    try:
        victim, receiver = ZenohBus(peer, RUN, 0, 0.5), ZenohBus(zenoh.open(connected), RUN, 1, 0.5)
        forger = zenoh.open(connected)
        time.sleep(1.0)  # the advanced subscriber finds the publisher
        victim.publish(keys.stream(RUN, 0), b"genuine")
        forger.put(keys.stream(RUN, 0), b"forged", attachment=b"{}")
        heard = [(e.data, e.streamed) for e in events(receiver, 2.0) if isinstance(e, Arrival)]
        assert sorted(heard) == [(b"forged", False), (b"genuine", True)]
        forger.close()
        receiver.close(), victim.close()
    finally:
        release_ports(ports)


def test_a_port_handed_out_is_claimed_on_the_host_until_released():
    """Another spawner (another process) never picks a port this one holds for an agent yet to listen."""
    ports = free_ports(4)
    probe = ("import sys; from geomav.bus.io.topology import _claim; "
             "print(sum(_claim(int(p)) is None for p in sys.argv[1:]))")
    try:
        held = subprocess.run([sys.executable, "-c", probe, *map(str, ports)], capture_output=True, text=True,
                              timeout=60)
        assert held.stdout.strip() == "4", held.stderr
    finally:
        release_ports(ports)
    freed = subprocess.run([sys.executable, "-c", probe, *map(str, ports)], capture_output=True, text=True, timeout=60)
    assert freed.stdout.strip() == "0", freed.stderr
