"""The link model alone: rates inside their confidence intervals, determinism, every knob."""

import math

import pytest

from geomav.bus.links import (
    FaultError,
    Faults,
    Link,
    LinkModel,
    Override,
    Partition,
    Range,
    parse_duration_ms,
)
from geomav.cli.args import load_faults

pytestmark = pytest.mark.fast

N = 20_000


def binomial_interval(p: float, n: int, z: float = 3.29) -> tuple[float, float]:
    """99.9 % normal-approximation interval of an observed rate."""
    half = z * math.sqrt(p * (1 - p) / n)
    return p - half, p + half


def drops(model: LinkModel, sender=0, receiver=1, count=N, step=1):
    return [model.fate(sender, receiver, seq, step).dropped for seq in range(1, count + 1)]


@pytest.mark.parametrize("rate", [0.05, 0.2, 0.5])
def test_bernoulli_drop_ratio_in_binomial_interval(rate):
    lost = sum(d == "loss" for d in drops(LinkModel(Faults(Link(loss=rate)), seed=3)))
    low, high = binomial_interval(rate, N)
    assert low <= lost / N <= high


def test_gilbert_elliott_rate_and_mean_burst_length():
    rate, burst = 0.2, 4.0
    fates = [d is not None for d in drops(LinkModel(Faults(Link(loss=rate, burst=burst)), seed=5), count=100_000)]
    runs, current = [], 0
    for lost in fates:
        if lost:
            current += 1
        elif current:
            runs.append(current)
            current = 0
    # burst lengths are geometric with mean `burst`: standard deviation sqrt(burst * (burst - 1))
    mean = sum(runs) / len(runs)
    half = 3.29 * math.sqrt(burst * (burst - 1) / len(runs))
    assert burst - half <= mean <= burst + half
    # the loss rate of a Markov chain converges more slowly than a binomial one: a wider interval
    assert abs(sum(fates) / len(fates) - rate) < 0.02


def test_fates_are_a_function_of_the_identifiers_only():
    faults = Faults(Link(loss=0.3, burst=3, latency_ms=20, jitter_ms=5, distribution="normal", duplicate=0.1))
    a, b = LinkModel(faults, seed=9), LinkModel(faults, seed=9)
    forward = [a.fate(2, 5, seq, 1) for seq in range(1, 500)]
    # the other model is asked in another order, with other links in between
    backward = {}
    for seq in reversed(range(1, 500)):
        b.fate(5, 2, seq, 1)
        backward[seq] = b.fate(2, 5, seq, 1)
    assert forward == [backward[seq] for seq in range(1, 500)]
    assert forward != [LinkModel(faults, seed=10).fate(2, 5, seq, 1) for seq in range(1, 500)]


@pytest.mark.parametrize("distribution", ["constant", "uniform", "normal", "pareto"])
def test_latency_distributions_have_their_mean(distribution):
    model = LinkModel(Faults(Link(latency_ms=30, jitter_ms=10, distribution=distribution)), seed=1)
    delays = [model.fate(0, 1, seq, 1).delays_ms[0] for seq in range(1, N + 1)]
    assert min(delays) >= 0
    assert abs(sum(delays) / N - 30) < 0.5
    if distribution == "constant":
        assert set(delays) == {30}
    if distribution == "uniform":
        assert 20 <= min(delays) and max(delays) <= 40
    if distribution == "pareto":
        assert max(delays) > 30 + 5 * 10  # the heavy tail


def test_duplication_and_reordering():
    model = LinkModel(Faults(Link(latency_ms=5, duplicate=0.25, reorder=0.1, reorder_ms=80)), seed=2)
    fates = [model.fate(0, 1, seq, 1) for seq in range(1, N + 1)]
    dup = sum(len(f.delays_ms) == 2 for f in fates) / N
    held = sum(f.delays_ms[0] == 85 for f in fates) / N
    assert binomial_interval(0.25, N)[0] <= dup <= binomial_interval(0.25, N)[1]
    assert binomial_interval(0.1, N)[0] <= held <= binomial_interval(0.1, N)[1]


def test_overrides_agent_deaf_from_step_2_and_lossy_link():
    faults = Faults(overrides=[
        Override(Link(loss=1.0), receiver=3, from_step=2),
        Override(Link(loss=0.6), sender=2, receiver=5),
    ])
    model = LinkModel(faults, seed=4)
    assert all(d is None for d in drops(model, 0, 3, 100, step=1))
    assert all(d == "loss" for d in drops(model, 0, 3, 100, step=2))
    lost = sum(d is not None for d in drops(model, 2, 5))
    assert binomial_interval(0.6, N)[0] <= lost / N <= binomial_interval(0.6, N)[1]
    assert all(d is None for d in drops(model, 5, 2, 100))


def test_partitions_by_step_and_time_window():
    model = LinkModel(Faults(partitions=[
        Partition([[0, 1], [2, 3]], from_step=2, to_step=3),
        Partition([[4]], start_s=1.0, end_s=2.0),
    ]), seed=0)
    assert model.fate(0, 2, 1, 1).dropped is None
    assert model.fate(0, 2, 1, 2).dropped == "partition" and model.fate(0, 1, 1, 2).dropped is None
    assert model.fate(0, 5, 1, 2).dropped == "partition"  # 5 is in no group: the rest
    assert model.fate(0, 2, 1, 4).dropped is None
    assert model.fate(4, 6, 1, 9, elapsed_s=1.5).dropped == "partition"
    assert model.fate(4, 6, 1, 9, elapsed_s=2.5).dropped is None


def test_distance_based_loss():
    model = LinkModel(Faults(range=Range(range_m=500, reliable_m=100, exponent=2)), seed=8)
    at = lambda d: sum(model.fate(0, 1, s, 1, distance_m=d).dropped == "distance" for s in range(1, N + 1)) / N  # noqa: E731
    assert at(50) == 0 and at(600) == 1
    expected = ((300 - 100) / 400) ** 2
    assert binomial_interval(expected, N)[0] <= at(300) <= binomial_interval(expected, N)[1]


@pytest.mark.parametrize("faults, message", [
    (Faults(Link(loss=1.5)), "loss must lie in"),
    (Faults(Link(latency_ms=-1)), "latency_ms must be >= 0"),
    (Faults(Link(burst=0.5)), "burst"),
    (Faults(partitions=[Partition([[0, 9]])]), "agent 9"),
    (Faults(overrides=[Override(Link(loss=0.1), receiver=-1)]), "agent -1"),
    (Faults(range=Range(range_m=10, reliable_m=20)), "range"),
])
def test_bad_fault_specifications(faults, message):
    with pytest.raises(FaultError, match=message):
        faults.check(n=5)


def test_fault_files(tmp_path):
    good = tmp_path / "f.toml"
    good.write_text(
        '[link]\nloss = 0.1\nlatency_ms = 30\ndistribution = "pareto"\n\n'
        '[[overrides]]\nreceiver = 3\nfrom_step = 2\nlink = { loss = 1.0 }\n\n'
        '[[partitions]]\ngroups = [[0, 1], [2, 3]]\nfrom_step = 2\n\n[range]\nrange_m = 800\n'
    )
    faults = load_faults(good)
    assert faults.link.distribution == "pareto" and faults.overrides[0].receiver == 3 and faults.range.range_m == 800
    for text, expected in [('[link]\ndistribution = "zipf"\n', "zipf"), ("[link\n", "f.toml|bad.toml"),
                           ("[link]\nspeed = 3\n", "speed")]:
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(FaultError, match=expected):
            load_faults(bad)
    with pytest.raises(FaultError):
        load_faults(tmp_path / "missing.toml")


def test_durations():
    assert parse_duration_ms("30ms") == 30 and parse_duration_ms("0.2s") == 200 and parse_duration_ms("5") == 5
    for bad in ("fast", "-3ms"):
        with pytest.raises(FaultError):
            parse_duration_ms(bad)
