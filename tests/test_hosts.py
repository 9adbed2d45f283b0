"""A run across hosts: each host's spawner flies a part of the swarm (--ids), reached through
--listen / --connect or a geomav router, and the parts join into the whole run."""

import subprocess
from pathlib import Path

import pytest
from conftest import cli, command, geomav

import geomav as api
from geomav.bus.io.topology import free_ports

FLIGHT = ("--n", "6", "--k", "3", "--m", "3", "--algorithm", "3", "--seed", "4")


def _cli(*args: object, netns: str | None = None) -> list[str]:
    argv = command(*args)
    return argv if netns is None else ["ip", "netns", "exec", netns, *argv]


def _fly_in_parts(tmp_path: Path, run: str, hosts: list[tuple[str | None, str, tuple[str, ...]]]) -> list[Path]:
    """Fly the run's parts at once, one spawner per (namespace, ids, endpoint flags); their recordings."""
    outs = [tmp_path / f"part{i}.mcap" for i in range(len(hosts))]
    procs = [subprocess.Popen(_cli("swarm", *FLIGHT, "--run", run, "--ids", ids, *flags, "--out", out, "--json",
                                   netns=ns),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for (ns, ids, flags), out in zip(hosts, outs, strict=True)]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        assert "dilation 1 (auto: a run split across hosts goes by the --dilation it is given" in err  # hosts alike
    return outs


def _joins_into_the_whole_run(tmp_path: Path, parts: list[Path]) -> api.History:
    joined, again = tmp_path / "run.mcap", tmp_path / "again.mcap"
    result = geomav("merge", *parts, "-o", joined, "--json")
    assert result.returncode == 0, result.stderr
    assert geomav("merge", *reversed(parts), "-o", again).returncode == 0
    assert joined.read_bytes() == again.read_bytes()  # whatever the order of the parts
    history = api.load(joined)
    assert {(d.agent, d.step) for _, d in history.decisions} == {(u, i) for u in range(6) for i in (1, 2)}
    assert all(d.share_end == "complete" and d.members == 6 for _, d in history.decisions)
    assert api.audit(history).ok and api.check(history).ok
    assert history.outcome == "completed" and history.topology.count("of 6 on this host") == len(parts)
    return history


@pytest.mark.swarm
def test_a_run_flown_in_two_parts_joins_into_the_whole_run(tmp_path, capsys):
    port = free_ports(1)[0]
    parts = _fly_in_parts(tmp_path, "halves", [(None, "0-2", ("--listen", f"tcp/127.0.0.1:{port}")),
                                               (None, "3-5", ("--connect", f"tcp/127.0.0.1:{port}"))])
    assert [api.load(p).agents for p in parts] == [[0, 1, 2], [3, 4, 5]]
    refused = geomav("audit", parts[0])  # its decisions used what the other part holds
    assert refused.returncode == 2 and "a part of run halves" in refused.stderr
    _joins_into_the_whole_run(tmp_path, parts)
    # what is not a part of this run, or holds its agents twice, is refused
    for others, said in (([parts[0], parts[0]], "both hold agents 0-2"),
                         ([parts[0], Path(__file__).parent.parent / "recordings" / "golden-v7.mcap"],
                          "not a part of the run")):
        result = geomav("merge", *others, "-o", tmp_path / "bad.mcap")
        assert result.returncode == 2 and said in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "bad.mcap").exists()
    # a part cut short (its host died, say) joins as far as it goes, and the join says so
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(parts[1].read_bytes()[:30_000])
    result = geomav("merge", parts[0], cut, "-o", tmp_path / "partial.mcap")
    assert result.returncode == 0 and "cut.mcap is truncated or damaged" in result.stderr
    assert {d.agent for _, d in api.load(tmp_path / "partial.mcap").decisions} >= {0, 1, 2}


@pytest.mark.parametrize("through", ["listen", "router"])
@pytest.mark.netns
def test_two_hosts_fly_one_run_and_join_it(tmp_path, two_hosts, through):
    (a, at_a), (b, _) = two_hosts
    hub = f"tcp/{at_a}:7447"
    router = None
    if through == "router":
        router = subprocess.Popen(_cli("router", "--listen", hub, netns=a), stdout=subprocess.PIPE, text=True)
        assert "listening on" in router.stdout.readline()
        hosts = [(a, "0-2", ("--connect", hub)), (b, "3-5", ("--connect", hub))]
    else:
        hosts = [(a, "0-2", ("--listen", hub)), (b, "3-5", ("--connect", hub))]
    try:
        parts = _fly_in_parts(tmp_path, f"hosts-{through}", hosts)
    finally:
        if router is not None:
            router.terminate()
            assert router.wait(timeout=15) == 0
    history = _joins_into_the_whole_run(tmp_path, parts)
    assert hub in history.topology


@pytest.mark.parametrize("args", [("swarm", "--n", "3", "--connect", "bogus"), ("swarm", "--n", "3", "--listen", "tcp"),
                                  ("router", "--listen", "nowhere", "--for", "1")])
@pytest.mark.fast
def test_an_endpoint_zenoh_does_not_take_is_an_input_error(tmp_path, capsys, args):
    code, _, err = cli(capsys, *args)
    assert code == 2 and err.startswith("geomav: error: bad Zenoh endpoint") and len(err.strip().splitlines()) == 1
    assert " at /" not in err  # Zenoh's Rust source locations are not the user's business


@pytest.mark.swarm
def test_a_router_on_a_taken_port_is_an_input_error(capsys):
    hub = f"tcp/127.0.0.1:{free_ports(1)[0]}"
    first = subprocess.Popen(_cli("router", "--listen", hub), stdout=subprocess.PIPE, text=True)
    try:
        assert "listening on" in first.stdout.readline()
        code, _, err = cli(capsys, "router", "--listen", hub, "--for", "1")
        assert code == 2 and "Address already in use" in err and len(err.strip().splitlines()) == 1
    finally:
        first.terminate()
        assert first.wait(timeout=15) == 0
