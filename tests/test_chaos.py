"""Chaos over real processes: loss, latency and partitions injected on every link."""


import pytest
from conftest import cli, swarm

from geomav.analysis.audit import audit

SMALL = ["--n", "5", "--k", "3", "--m", "3", "--deadline", "0.5"]


def fates(history):
    """(receiver, sender, seq) -> its fates other than duplicate copies."""
    out = {}
    for _, r in history.received:
        if r.fate != "duplicate" and r.message is not None:
            out.setdefault((r.agent, r.message.sender, r.message.seq), []).append(r.fate)
    return out


@pytest.mark.parametrize("algorithm", [1, 2, 3, 4])
@pytest.mark.swarm
def test_every_message_receiver_pair_has_exactly_one_fate_at_30_percent_loss(tmp_path, algorithm):
    summary, history = swarm(tmp_path, f"chaos{algorithm}", *SMALL, "--loss", "0.3", "--duplicate", "0.1",
                             "--latency", "5ms", "--jitter", "5ms", "--algorithm", str(algorithm), "--seed", "3")
    assert summary["agents_finished"] == 5
    pairs = {(u, s.message.sender, s.message.seq) for _, s in history.sent for u in range(5) if u != s.message.sender}
    seen = fates(history)
    assert set(seen) == pairs
    assert all(len(f) == 1 for f in seen.values())
    dropped = sum(f == ["dropped"] for f in seen.values()) / len(pairs)
    assert 0.1 < dropped < 0.5
    assert sum(s["dropped"] for s in summary["steps"]) == sum(f == ["dropped"] for f in seen.values())
    assert summary["faults"]["link"]["loss"] == 0.3
    report = audit(history)  # the audit reproduces every decision made under loss
    assert report.ok and report.reproduced == report.decisions == 5 * 2


@pytest.mark.swarm
def test_same_seed_same_drops_same_decisions(tmp_path):
    runs = [swarm(tmp_path, f"same{i}", *SMALL, "--loss", "0.3", "--seed", "5") for i in range(2)]

    def dropped(history):
        return {(r.agent, r.message.sender, r.message.seq, r.reason) for _, r in history.received
                if r.fate == "dropped"}

    def decisions(history):
        return {(d.agent, d.step): (d.points, d.votes, d.adopted) for _, d in history.decisions}

    (_, a), (_, b) = runs
    assert dropped(a) and dropped(a) == dropped(b)
    assert decisions(a) == decisions(b)


@pytest.mark.swarm
def test_observed_delay_is_at_least_the_injected_latency(tmp_path):
    _, history = swarm(tmp_path, "delay", *SMALL, "--latency", "40ms", "--jitter", "10ms", "--distribution", "uniform")
    sent_at = {(s.message.sender, s.message.seq): t for t, s in history.sent}
    delivered = [(t, r) for t, r in history.received if r.fate == "delivered"]
    assert delivered
    for t, r in delivered:
        assert 30 <= r.delay_ms <= 50
        assert (t - sent_at[(r.message.sender, r.message.seq)]) / 1e6 >= r.delay_ms


@pytest.mark.swarm
def test_total_loss_every_agent_decides_alone_by_its_deadlines(tmp_path):
    summary, history = swarm(tmp_path, "deaf", *SMALL, "--loss", "1")
    assert summary["agents_finished"] == 5 and not summary["success"]
    decisions = [d for _, d in history.decisions]
    assert len(decisions) == 5 * 2
    for d in decisions:
        assert d.share_end == d.vote_end == "deadline"
        assert [sender for sender, _ in d.votes] == [d.agent]
        assert all(sender == d.agent for sender, _ in d.points)
    assert all(s["delivered"] == 0 and s["dropped"] == s["received"] > 0 for s in summary["steps"])


@pytest.mark.swarm
def test_a_partition_splits_the_swarm(tmp_path):
    faults = tmp_path / "split.toml"
    faults.write_text("[[partitions]]\ngroups = [[0, 1]]\n")
    summary, history = swarm(tmp_path, "split", "--n", "6", "--k", "2", "--p", "0", "--q", "1", "--deadline", "0.5",
                             "--faults", str(faults))
    step = summary["steps"][0]
    # agents 0 and 1 hear only each other: two points make no circle; the other four find S
    assert {c["label"]: c["agents"] for c in step["choices"]} == {"true": 4, "none": 2}
    for _, d in history.decisions:
        heard = {sender for sender, _ in d.points}
        assert heard == ({0, 1} if d.agent in (0, 1) else {2, 3, 4, 5})


@pytest.mark.parametrize("args", [
    ["--loss", "1.5"], ["--latency", "-5ms"], ["--distribution", "zipf"], ["--latency", "soon"],
    ["--faults", "/nonexistent.toml"],
])
@pytest.mark.fast
def test_bad_fault_flags_exit_2_and_start_nothing(tmp_path, capsys, args):
    out = tmp_path / "never.mcap"
    code, _, err = cli(capsys, "swarm", "--out", out, *args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("geomav: error: ")
    assert not out.exists() and not (tmp_path / ".never.parts").exists()


@pytest.mark.fast
def test_unknown_agent_in_a_partition_file(tmp_path, capsys):
    faults = tmp_path / "f.toml"
    faults.write_text("[[partitions]]\ngroups = [[0, 42]]\n")
    code, _, err = cli(capsys, "swarm", "--n", "5", "--faults", faults, "--out", tmp_path / "never.mcap")
    assert code == 2 and "partition names agent 42, but the swarm has agents 0..4" in err
