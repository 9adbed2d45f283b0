"""How a swarm's sessions find each other, as configured: the hub (a few routers of the swarm's own,
every agent process their client) and the circulant of agent routers; no session opened here."""

from __future__ import annotations

import json

import pytest

import geomav as api
from geomav.bus.io.topology import DEFAULT_ROUTERS, ROUTER_QUEUE, home_routers, session_config
from geomav.errors import InputError
from geomav.mission import RunParams
from geomav.runtime.layout import SwarmOptions, groups_of, mission_of, ports_needed, topology_of

pytestmark = pytest.mark.fast


def config(*args, **kwargs) -> dict:
    """The parts of a session's config these tests look at, as Zenoh holds them."""
    made = session_config(*args, **kwargs)
    return {part: json.loads(made.get_json(part)) for part in ("mode", "listen", "connect", "scouting", "transport")}


def test_a_client_listens_nowhere_tries_each_router_once_and_scouts_nothing():
    client = config([], ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"], role="client")
    assert client["mode"] == "client" and client["listen"]["endpoints"] == []
    assert client["connect"]["endpoints"] == ["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"]
    assert client["connect"]["timeout_ms"] == 0  # with a wait, Zenoh retries the first router only
    assert client["transport"]["unicast"]["open_timeout"] == 1000  # a frozen router holds it up no longer
    hub = config(["tcp/127.0.0.1:7002"], ["tcp/127.0.0.1:7001"], role="hub")
    agent = config(["tcp/127.0.0.1:7003"], [])
    assert hub["mode"] == agent["mode"] == "router"
    assert hub["transport"]["link"]["tx"]["queue"]["size"]["data"] == ROUTER_QUEUE["size"]["data"] == 16
    assert agent["transport"]["link"]["tx"]["queue"]["size"]["data"] == 2  # Zenoh's own
    for c in (client, hub, agent):
        assert c["scouting"]["multicast"]["enabled"] is False and c["scouting"]["gossip"]["enabled"] is False


def test_each_process_has_a_home_router_and_the_others_to_fall_back_on():
    assert [home_routers(p, 2) for p in range(4)] == [[0, 1], [1, 0], [0, 1], [1, 0]]
    assert home_routers(4, 3) == [1, 0, 2] and home_routers(0, 1) == [0]


def test_the_hub_is_the_default_and_the_circulant_goes_with_loss_below_zenoh():
    world = api.generate(1, 6, 3, api.default_indicators(3))
    base = RunParams("t", 1, api.algorithm(2))
    assert base.check(world).routers == DEFAULT_ROUTERS and base.check(world).survive is None
    below = RunParams("t", 1, api.algorithm(2), loss_layer="transport", transport="udp").check(world)
    assert below.routers == 0 and below.survive is not None
    for bad, why in ((dict(routers=2, loss_layer="transport"), "needs --routers 0"),
                     (dict(routers=2, survive=1), "--survive counts"),
                     (dict(routers=17), "--routers must be in 0..16"), (dict(routers=-1), "--routers must be")):
        with pytest.raises(InputError, match=why):
            RunParams("t", 1, api.algorithm(2), **bad).check(world)


def test_a_hubs_mission_sets_up_its_routers_and_makes_every_agent_their_client(tmp_path):
    world = api.generate(1, 6, 3, api.default_indicators(3))
    params = RunParams("t", 1, api.algorithm(2), routers=2).check(world)
    options = SwarmOptions(listen=["tcp/10.0.0.1:7447"], connect=["tcp/10.0.0.2:7447"], agents_per_process=2)
    groups = groups_of(range(6), 2)
    assert ports_needed(params, len(groups), world.n) == 2  # the routers listen; clients do not
    mission = mission_of(world, params, tmp_path, groups, [9001, 9002], options)
    first, second = mission.routers
    assert first.listen == ["tcp/127.0.0.1:9001", "tcp/10.0.0.1:7447"] and first.connect == ["tcp/10.0.0.2:7447"]
    assert second.listen == ["tcp/127.0.0.1:9002"] and second.connect == ["tcp/127.0.0.1:9001", "tcp/10.0.0.2:7447"]
    for u in range(6):
        setup = mission.setup(u)
        home = (u // 2) % 2  # by process, in turn
        assert setup.listen == [] and setup.connect == [f"tcp/127.0.0.1:{9001 + home}", f"tcp/127.0.0.1:{9002 - home}"]
    assert "hub: 2 router processes, each of the 3 agent processes their client" in \
        topology_of(params, groups, world.n, options)


def test_a_secure_hubs_routers_have_certificates_of_their_own(tmp_path):
    world = api.generate(1, 4, 3, api.default_indicators(3))
    params = RunParams("t", 1, api.algorithm(2), secure=True).check(world)
    mission = mission_of(world, params, tmp_path, groups_of(range(4), 1), [9101, 9102], SwarmOptions())
    assert mission.identities is not None and mission.identities.routers == ["geomav-router-0", "geomav-router-1"]
    assert all(r.secret and r.listen[0].startswith("tls/") for r in mission.routers)
    assert all(mission.setup(u).connect[0].startswith("tls/") for u in range(4))
