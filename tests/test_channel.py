"""The shared 802.11 medium against its closed forms: airtime, a burst whose stations all defer,
saturated broadcast (Bianchi), a burst on an idle medium, PDR against distance with and without
Nakagami fading; and against what ns-3 3.44 measured here for jittered bursts (channel-notes.md)."""

from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
from conftest import cli

from geomav import draws
from geomav.bus.channel.decoding import QUANTILES, decoder
from geomav.bus.channel.phy import PHYS, airtime_us, noise_dbm
from geomav.bus.channel.propagation import gamma_unit, mean_dbm
from geomav.bus.channel.reception import CAUSES, COLLIDED, DELIVERED, FADED, WEAK
from geomav.bus.channel.settings import Channel, ChannelError, channel_of
from geomav.bus.channel.wifi import WifiMedium
from geomav.bus.medium import Listener, Transmission

pytestmark = pytest.mark.fast
W = 16  # CWmin 15 + 1, OFDM


def upper_gamma(a: float, x: float) -> float:
    """Q(a, x) = Gamma(a, x) / Gamma(a), by the series of the lower one."""
    term = total = 1.0 / a
    for k in range(1, 500):
        term *= x / (a + k)
        total += term
    return 1.0 - total * math.exp(-x + a * math.log(x) - math.lgamma(a))


def pdr(air, senders: list[int]) -> float:
    """Delivered (frame, listener) pairs of these senders' frames, listeners other than the sender."""
    rows = [f for f, s in enumerate(senders) if s >= 0]
    mask = np.zeros(air.cause.shape, dtype=bool)
    for f in rows:
        mask[f] = True
        mask[f, senders[f]] = False
    return float(((air.cause == DELIVERED) & mask).sum() / mask.sum())


@pytest.mark.parametrize(("standard", "rate", "payload", "expected"), [
    ("80211a", 6.0, 200, 376.0), ("80211a", 6.0, 136, 292.0),  # channel-notes.md; ns-3 measured 376
    ("80211a", 54.0, 200, 20 + 4 * math.ceil((16 + 8 * 264 + 6) / 216)),
    ("80211p", 6.0, 200, 40 + 8 * math.ceil((16 + 8 * 264 + 6) / 48)),
    ("80211b", 1.0, 200, 192 + 8 * 264), ("80211b", 11.0, 200, 192 + math.ceil(8 * 264 / 11)),
])
def test_airtime_is_the_preamble_then_the_psdu_in_whole_symbols(standard, rate, payload, expected):
    assert airtime_us(PHYS[standard], rate, payload) == expected


def test_timing_and_noise_as_ns3_has_them():
    a = PHYS["80211a"]
    assert (a.slot_us, a.sifs_us, a.difs_us(), a.difs_us(3)) == (9.0, 16.0, 34.0, 43.0)
    assert PHYS["80211p"].difs_us() == 58.0 and PHYS["80211b"].difs_us() == 50.0
    assert noise_dbm(a, 7.0) == pytest.approx(-94.0, abs=0.02)
    # ns-3's defaults reach -82 dBm at 51 m (exponent 3), 369 m at exponent 2
    assert mean_dbm(Channel(), a.frequency_hz, np.array([51.0, 52.0])) == pytest.approx([-81.89, -82.14], abs=0.01)


def _colocated(n: int, ats: list[float], sizes: list[int] | None = None, seed: int = 7, **settings) -> tuple:
    """n stations at one place (every pair hears every other equally: no frame survives a tie)."""
    senders = [i % n for i in range(len(ats))]
    sent = [Transmission(s, 0, (f,), at, (0.0, 0.0), (sizes or [200] * len(ats))[f])
            for f, (s, at) in enumerate(zip(senders, ats, strict=True))]
    return WifiMedium(Channel(**settings), seed).air(sent, [Listener(i, (0.0, 0.0)) for i in range(n)]), senders


def test_a_burst_on_an_idle_medium_is_lost_whole():
    for n in (2, 5, 30):
        air, senders = _colocated(n, [1.0] * n)
        assert pdr(air, senders) == 0.0
        assert np.allclose(air.start_s, 1.0 + 34e-6)  # immediate access: DIFS later, all at once


@pytest.mark.parametrize("access, w", [("dcf", W), ("ac_vo", 4)])
def test_a_burst_in_which_every_station_defers_survives_with_one_minus_one_over_w_to_the_n_minus_1(access, w):
    # a long frame of station 0 holds the medium while the others queue one frame each: all draw
    for n in (5, 10):
        got = []
        for trial in range(150):
            ats = [1.0 + trial] + [1.0 + trial + 1e-4 * (1 + i) for i in range(n)]
            air, senders = _colocated(n + 1, ats, [2000] + [200] * n, seed=trial, access=access)
            senders[0] = -1  # the long frame is not counted
            got.append(pdr(air, senders))
        assert np.mean(got) == pytest.approx((1 - 1 / w) ** (n - 1), abs=0.04)


def test_edcas_access_categories_set_the_contention_window_and_aifs_per_standard():
    def edca(**settings) -> tuple[int, int]:
        channel = Channel(**settings).check()
        return channel.cw, channel.aifs_slots
    assert [edca(access=a) for a in ("dcf", "ac_bk", "ac_be", "ac_vi", "ac_vo")] == [
        (15, 2), (15, 7), (15, 3), (7, 2), (3, 2)]  # IEEE 802.11-2016 Table 9-155, OFDM
    assert [edca(standard="80211p", access=a) for a in ("ac_bk", "ac_be", "ac_vi", "ac_vo")] == [
        (15, 9), (15, 6), (7, 3), (3, 2)]  # Table 9-156: outside a BSS (802.11p)
    assert edca(standard="80211b", rate_mbps=1.0, access="ac_vo") == (7, 2)  # aCWmin 31
    assert edca(access="ac_vo", cw_min=31, aifsn=5) == (31, 5)  # what is set wins
    air, _ = _colocated(3, [1.0] * 3, access="ac_be")
    assert np.allclose(air.start_s, 1.0 + 43e-6)  # AIFS[AC_BE] = SIFS + 3 slots, then all at once
    with pytest.raises(ChannelError, match="access"):
        channel_of({"access": "ac_xx"})


def frozen_dcf(n: int, slots: int = 60_000, seed: int = 0) -> float:
    """Saturated broadcast in virtual slots: whoever's counter is 0 sends (alone, it is delivered),
    then draws again from {0, ..., W - 1}; in an idle slot every counter counts down, in a busy one
    they freeze (DCF, as ns-3 counts: no decrement at the end of DIFS)."""
    rng = np.random.default_rng(seed)
    counters, sent, delivered = rng.integers(0, W, n), 0, 0
    for _ in range(slots):
        now = np.flatnonzero(counters == 0)
        if now.size:
            sent, delivered = sent + now.size, delivered + (now.size == 1)
            counters[now] = rng.integers(0, W, now.size)
        else:
            counters -= 1
    return delivered / sent


@pytest.mark.parametrize("n", [2, 5, 10, 20])
def test_saturated_broadcast_is_the_frozen_counter_dcf_and_near_bianchi_for_few_stations(n):
    ats = [0.0] * (n * 400)  # every station's queue never empties
    air, senders = _colocated(n, ats, seed=1, max_delay_ms=1e6, queue_frames=10_000)
    senders[:n] = [-1] * n  # the first frames go at once, together: not the steady state
    assert pdr(air, senders) == pytest.approx(frozen_dcf(n), abs=0.02)
    if n <= 5:  # Bianchi's decoupling, (1 - tau)^(n - 1) with tau = 2 / (W + 1), holds for few stations
        assert pdr(air, senders) == pytest.approx((1 - 2 / (W + 1)) ** (n - 1), abs=0.02)


def _pair(distance: float, count: int, **settings):
    """One sender, one receiver at distance, a broadcast every 10 ms."""
    sent = [Transmission(0, 0, (k,), 0.01 * k, (0.0, 0.0), 200) for k in range(count)]
    return WifiMedium(channel_of(settings), seed=3).air(sent, [Listener(1, (distance, 0.0))])


def test_without_fading_the_preamble_threshold_is_a_hard_step():
    assert (_pair(51.0, 20).cause == DELIVERED).all()
    assert (_pair(52.0, 20).cause == WEAK).all()


@pytest.mark.parametrize(("distance", "m"), [(40.0, 1.5), (51.5, 1.5), (60.0, 1.5), (100.0, 0.75)])
def test_with_nakagami_fading_pdr_is_the_regularised_upper_incomplete_gamma(distance, m):
    air = _pair(distance, 4000, fading="nakagami")
    mean = float(mean_dbm(Channel(), PHYS["80211a"].frequency_hz, np.array([distance]))[0])
    expected = upper_gamma(m, m * 10 ** ((-82.0 - mean) / 10))
    assert float((air.cause == DELIVERED).mean()) == pytest.approx(expected, abs=0.025)
    lost = air.cause[air.cause != DELIVERED]
    assert set(lost.tolist()) <= {FADED, WEAK} and (FADED in lost.tolist()) == (mean >= -82.0)


def test_gamma_draws_have_the_shape_asked_and_repeat():
    keys = draws.hash64(1, 2, draws.words(np.arange(20000)))
    for shape in (0.75, 1.0, 1.5, 3.0):
        g = gamma_unit(keys, np.full(keys.shape, shape))
        assert g.mean() == pytest.approx(shape, rel=0.03) and g.var() == pytest.approx(shape, rel=0.08)
        assert np.array_equal(g, gamma_unit(keys, np.full(keys.shape, shape)))


def _disc_burst(n: int, seed: int, jitter_s: float = 0.005) -> float:
    """ns-3's burst scenario: n stations uniform in a disc of 10 m, one 200 B broadcast each at
    1 s + U[0, jitter]."""
    rng = np.random.default_rng(seed)
    r, a = 10 * np.sqrt(rng.random(n)), 2 * math.pi * rng.random(n)
    pos = [(float(x), float(y)) for x, y in zip(r * np.cos(a), r * np.sin(a), strict=True)]
    at = 1.0 + jitter_s * rng.random(n)
    sent = [Transmission(i, 0, (0,), float(at[i]), pos[i], 200) for i in range(n)]
    return WifiMedium(Channel(), seed).air(sent, [Listener(i, pos[i]) for i in range(n)]).pdr()


@pytest.mark.parametrize(("n", "ns3"), [(10, 0.954), (20, 0.775), (30, 0.584), (60, 0.300)])
def test_jittered_bursts_deliver_what_ns3_measured(n, ns3):
    # ns-3 3.44 here (tests/benchmarks/ns3_oracle.py), 802.11a 6 Mb/s: the mean of 100 runs
    # (standard error 0.002-0.009); channel-notes.md's 10 runs gave 0.953, 0.759, 0.603, 0.303
    assert np.mean([_disc_burst(n, seed) for seed in range(20)]) == pytest.approx(ns3, abs=0.03)


def _crossing(distances: np.ndarray, pdrs: list[float], level: float = 0.5) -> float:
    """Where a line fitted to the points between 0.2 and 0.8 crosses level (noise-proof)."""
    y = np.asarray(pdrs)
    near = (y > 0.2) & (y < 0.8)
    slope, intercept = np.polyfit(distances[near], y[near], 1)
    return float((level - intercept) / slope)


@pytest.mark.parametrize(("fading", "ns3_m", "around", "count"), [
    ("none", 131.4, np.arange(122.0, 142.0, 2.0), 400), ("nakagami", 110.5, np.arange(98.0, 124.0, 3.0), 1500)])
def test_without_preamble_detection_pdr_crosses_half_where_ns3_does(fading, ns3_m, around, count):
    # ns-3 3.44 here, 2 nodes, 1000 broadcasts of 200 B: the decoding curve alone, and with fading
    pdrs = [float((_pair(d, count, preamble_detection=False, fading=fading).cause == DELIVERED).mean())
            for d in around]
    assert _crossing(around, pdrs) == pytest.approx(ns3_m, rel=0.03)


@pytest.mark.parametrize(("sir_db", "ns3"), [(-1.0, 0.07), (-0.5, 0.36), (0.0, 0.76), (0.5, 0.92), (1.0, 0.97)])
def test_an_overlapping_frame_is_interference_as_ns3_counts_it(sir_db, ns3):
    # ns-3 3.44 here: two senders that cannot hear each other (60 m apart, -84 dBm), frames 100 us
    # apart; the receiver between them decodes the first with the chance of its chunks, never the second
    near = 60 / (1 + 10 ** (sir_db / 30))  # the first sender's distance: SIR = 30 log10(far / near)
    got = []
    for trial in range(300):
        sent = [Transmission(0, trial, (0,), 1.0, (-near, 0.0), 200), Transmission(1, trial, (0,), 1.0001,
                                                                                (60 - near, 0.0), 200)]
        air = WifiMedium(Channel(), 1).air(sent, [Listener(2, (0.0, 0.0))])
        assert air.cause[1, 0] == COLLIDED and air.start_s[1] - air.start_s[0] == pytest.approx(1e-4)
        got.append(air.cause[0, 0] == DELIVERED)
    assert np.mean(got) == pytest.approx(ns3, abs=0.08)


def test_the_decoding_curve_passes_through_what_ns3_measured():
    for rate, bits in ((6.0, 24), (54.0, 216), (1.0, 0)):
        curve = decoder(rate, bits)
        assert curve.success(curve.snr) == pytest.approx(QUANTILES, abs=1e-9)
        assert curve.success(np.array([-30.0]))[0] < 1e-6 and curve.success(np.array([40.0]))[0] > 1 - 1e-6
    assert decoder(6.0, 24, threshold_db=3.0).success(np.array([2.9, 3.0])).tolist() == [0.0, 1.0]


def test_the_medium_is_a_pure_function_of_the_seed_and_the_transmissions():
    rng = np.random.default_rng(5)
    pos = [(float(x), float(y)) for x, y in rng.uniform(-40, 40, (12, 2))]
    sent = [Transmission(i, 2, (i, 1), 3.0 + 0.002 * float(rng.random()), pos[i], 150) for i in range(12)]
    to = [Listener(i, pos[i]) for i in range(12)]
    medium = WifiMedium(Channel(fading="nakagami"), 11)
    first = medium.air(sent, to)
    again = WifiMedium(Channel(fading="nakagami"), 11).air(list(reversed(sent)), to)
    assert np.array_equal(first.cause, again.cause[::-1]) and np.allclose(first.start_s, again.start_s[::-1])
    fates = medium.fates(sent, to)
    assert all(fates[i][i].delays_ms == (0.0,) for i in range(12))
    for f, row in enumerate(fates):
        for j, passage in enumerate(row):
            if j != f:
                assert (passage.dropped is None) == (first.cause[f, j] == DELIVERED)
                cause = int(first.cause[f, j])
                named = f" with {sent[first.by[f, j]].sender}" if cause == COLLIDED and first.by[f, j] >= 0 else ""
                assert passage.dropped is None or passage.dropped == CAUSES[cause] + named
                if passage.dropped is None:  # queueing, access, airtime and propagation
                    assert passage.delays_ms[0] >= (34 + medium.airtime_us(150)) / 1e3


def test_a_collision_names_the_frame_that_cost_it():
    sent = [Transmission(s, 0, (0,), 1.0, (0.0, 0.0), 200) for s in (0, 1)]  # on an idle medium, together
    air = WifiMedium(Channel(), 1).air(sent, [Listener(a, (0.0, 0.0)) for a in (0, 1, 2)])
    assert air.cause[:, 2].tolist() == [COLLIDED, COLLIDED] and air.by[:, 2].tolist() == [1, 0]
    assert air.cause[0, 1] == air.cause[1, 0] == CAUSES.index("receiver transmitting")


@pytest.mark.parametrize(("table", "said"), [
    ({"standard": "80211n"}, "unknown standard"), ({"rate_mbps": 7.0}, "no rate 7"),
    ({"exponent": 0.5}, "exponent must be >= 1"), ({"nakagami_m": [0.4, 1, 1]}, "Nakagami m must be >= 0.5"),
    ({"cw_min": 0}, "cw_min >= 1"), ({"tx_power_dbm": math.inf}, "must be finite"),
    ({"reference_distance_m": 0.0}, "must be positive"), ({"preset": "mars"}, "unknown preset"),
    ({"fading": "rayleigh"}, "fading"), ({"bogus": 1}, "bogus"),
])
def test_a_bad_channel_is_one_line(table, said):
    with pytest.raises(ChannelError, match=said) as caught:
        channel_of(table)
    assert "\n" not in str(caught.value)


def test_the_uav_preset_reaches_further_and_fades():
    uav = channel_of({"preset": "uav"})
    assert uav.exponent == 2.0 and uav.fading == "nakagami"
    assert channel_of({"preset": "uav", "exponent": 2.3}).exponent == 2.3
    assert (_pair(300.0, 50, preset="uav", fading="none").cause == DELIVERED).all()


def test_the_probe_verb_gives_one_object_with_every_cause_and_a_curve(capsys):
    code, out, _ = cli(capsys, "channel", "--n", "20", "--bursts", "5", "--json")
    report = json.loads(out)
    assert code == 0 and report["kind"] == "channel" and report["frames"] == 100
    assert set(report["by_cause"]) == set(CAUSES) and sum(report["by_cause"].values()) == pytest.approx(1.0)
    assert report["pdr"] == report["by_cause"]["delivered"] < 1 and report["channel"]["cw_min"] is None
    assert report["airtime_us"] == 376.0 and 0 < report["busy_s"] <= 5 * 20 * 376e-6 + 1e-9
    code, out, _ = cli(capsys, "channel", "--distance-m", "30,51,52", "--bursts", "50", "--json")
    assert [p["pdr"] for p in json.loads(out)["curve"]] == [1.0, 1.0, 0.0]
    code, out, _ = cli(capsys, "channel", "--n", "8", "--jitter-ms", "0")
    assert code == 0 and "pdr 0.000" in out  # all at once on an idle medium: every frame lost


@pytest.mark.parametrize("flags", [["--standard", "80211n"], ["--rate", "7"], ["--n", "1"], ["--exponent", "0.5"],
                                   ["--fading", "rayleigh"], ["--config", "/nonexistent.toml"],
                                   ["--distance-m", "-1"], ["--rate", "fast"]])
def test_a_bad_probe_is_a_one_line_usage_error(capsys, flags):
    code, out, err = cli(capsys, "channel", *flags, "--json")
    assert code == 2 and len(err.strip().splitlines()) == 1 and json.loads(out)["exit_code"] == 2


def test_after_a_frame_it_could_not_decode_a_station_waits_eifs():
    # C locks on A's long frame; B's short one, hidden from A, lands inside it and spoils it; C, which
    # queued a frame meanwhile, counts down from EIFS (DIFS + SIFS + an ACK at 6 Mb/s: 94 us) after A's end
    sent = [Transmission(0, 0, (0,), 1.0, (-32.0, 0.0), 1000), Transmission(1, 0, (0,), 1.0001, (22.0, 0.0), 100),
            Transmission(2, 0, (0,), 1.00015, (0.0, 0.0), 200)]
    medium = WifiMedium(Channel(), 1)
    air = medium.air(sent, [Listener(a, pos) for a, pos in ((0, (-32.0, 0.0)), (1, (22.0, 0.0)), (2, (0.0, 0.0)))])
    assert air.cause[0, 2] == COLLIDED and air.by[0, 2] == 1 and air.end_s[1] < air.end_s[0]
    assert medium.eifs_us == 94.0
    waited = (air.start_s[2] - air.end_s[0]) * 1e6 - 94.0
    assert waited >= -1e-6 and waited / 9 == pytest.approx(round(waited / 9), abs=1e-6)


def test_transmissions_at_one_instant_have_the_same_fates_in_any_order():
    pos = [(0.0, 0.0), (3.0, 0.0), (0.0, 4.0), (8.0, 8.0)]
    sent = [Transmission(s, 0, (0,), 1.0, pos[s], 200) for s in range(3)]
    to = [Listener(a, p) for a, p in enumerate(pos)]
    first, again = (WifiMedium(Channel(), 2).air(order, to) for order in (sent, sent[::-1]))
    assert np.array_equal(first.cause, again.cause[::-1])
    assert np.array_equal(first.by, np.where(again.by[::-1] >= 0, 2 - again.by[::-1], -1))


# -- the engine on the shared channel ------------------------------------------------------------


def _engine(**table):
    from geomav import default_indicators, generate
    from geomav.core.algorithms import algorithm
    from geomav.sim.engine import fly

    world = generate(1, 10, 4, default_indicators(3, p=0.0, q=1.0))
    return fly(world, algorithm(2), 1, channel=channel_of(table))


def test_the_engine_flies_on_the_channel_and_synchronised_rounds_lose_what_jitter_saves():
    jittered = _engine(preset="uav")
    assert jittered.success and all(s.correct == 10 for s in jittered.steps)
    synchronised = _engine(preset="uav", send_jitter_ms=0)  # every MAV hands its point over at once: all lost
    assert not synchronised.success and synchronised.steps[0].correct == 0
    slotted = _engine(preset="uav", send_jitter_ms=0, tdma_slot_ms=1.0)  # or at once, each in its own slot
    assert slotted.success and all(s.correct == 10 for s in slotted.steps)
    assert not _engine().success  # ns-3's defaults: heard to 51 m, and the MAVs' places lie further apart


def test_the_channel_replaces_the_link_model_and_says_so(capsys):
    from geomav import Faults, Link, default_indicators, generate
    from geomav.core.algorithms import algorithm
    from geomav.errors import InputError
    from geomav.sim.engine import fly

    world = generate(1, 5, 3, default_indicators(3))
    with pytest.raises(InputError, match="replaces the link model"):
        fly(world, algorithm(2), 1, Faults(Link(loss=0.2)), channel=Channel())
    code, out, err = cli(capsys, "montecarlo", "--n", "5", "--iterations", "2", "--jobs", "1", "--channel", "wifi",
                         "--loss", "0.2", "--json")
    assert code == 2 and "give no --loss" in err and json.loads(out)["exit_code"] == 2
    code, _, err = cli(capsys, "montecarlo", "--n", "5", "--iterations", "2", "--jobs", "1", "--channel-config",
                       "/nonexistent.toml")
    assert code == 2 and "--channel wifi" in err


def test_a_montecarlo_study_on_the_channel_reports_its_missions(capsys, tmp_path):
    config = tmp_path / "uav.toml"
    config.write_text('[channel]\npreset = "uav"\n')
    code, out, _ = cli(capsys, "montecarlo", "--algorithms", "2", "--n", "6", "--iterations", "3", "--jobs", "1",
                       "--channel", "wifi", "--channel-config", config, "-o", tmp_path / "mc.png", "--json")
    report = json.loads(out)
    assert code == 0 and report["setup"]["channel"]["exponent"] == 2.0
    assert [p["n"] for p in report["points"]] == [6] and 0 <= report["points"][0]["success"] <= 1


def test_a_tdma_slot_puts_each_mav_in_its_own_and_a_signature_costs_airtime():
    medium = WifiMedium(Channel(send_jitter_ms=0.0, tdma_slot_ms=2.5), 1)
    assert [medium.launch_s(u, 1, (1,)) for u in range(3)] == pytest.approx([0.0, 0.0025, 0.005])
    signed = WifiMedium(Channel(signature_bytes=104), 1)
    assert signed.airtime_us(200) == WifiMedium(Channel(), 1).airtime_us(304)


def test_a_study_on_the_channel_flies_each_send_jitter_and_says_what_the_air_cost(capsys, tmp_path):
    out, uav = tmp_path / "air.png", tmp_path / "uav.toml"
    uav.write_text('[channel]\npreset = "uav"\n')
    code, text, _ = cli(capsys, "montecarlo", "--algorithms", "2", "--n", "6", "--iterations", "3", "--k", "3",
                        "--m", "3", "--p", "0.2", "--jobs", "1", "--channel", "wifi", "--channel-config", uav,
                        "--send-jitter", "0,tdma:1",
                        "--recovery", "none,repeat:2,pull", "-o", out, "--json")
    assert code == 0 and out.stat().st_size > 10_000
    points = {(p["recovery"], p["send"]): p for p in json.loads(text)["points"]}
    assert sorted(points) == [(r, s) for r in ("none", "pull", "repeat:2") for s in ("0", "tdma:1")]
    pulled = points[("pull", "0")]
    assert pulled["requests_per_step"] > 0  # what every share lost, asked for again
    # the queries and replies are frames on the air too: they cost airtime, and contend (queued at one
    # instant, each requester's first query collides with the others')
    assert pulled["airtime_s_per_step"] > 5 * points[("none", "0")]["airtime_s_per_step"]
    assert 0 < pulled["share_delivery"] < 1
    at_once, slotted = points[("none", "0")], points[("none", "tdma:1")]
    assert at_once["share_delivery"] == 0.0 and at_once["success"] == 0.0  # synchronised: every share lost
    # all at once, every MAV is transmitting when the others' frames come: lost to half-duplex
    assert at_once["transmitting_per_step"] > 0
    assert slotted["transmitting_per_step"] == slotted["collided_per_step"] == 0
    assert slotted["share_delivery"] > 0.8 and slotted["channel_exact"] > at_once["channel_exact"]
    assert points[("repeat:2", "tdma:1")]["airtime_s_per_step"] == pytest.approx(2 * slotted["airtime_s_per_step"],
                                                                                  rel=0.1)  # a copy costs its air
    code, _, err = cli(capsys, "montecarlo", "--n", "5", "--iterations", "2", "--jobs", "1", "--send-jitter", "2",
                       "-o", tmp_path / "x.png")
    assert code == 2 and "give --channel wifi" in err


def test_a_lone_frame_is_decided_without_the_mac_as_the_mac_decides_it():
    """WifiMedium.alone (pulls' queries and replies, many at once) against air() on one frame."""
    rng = random.Random(3)
    for trial in range(400):
        standard, rate = rng.choice([("80211a", 6.0), ("80211b", 1.0), ("80211p", 3.0), ("80211g", 54.0)])
        channel = Channel(standard=standard, rate_mbps=rate, fading=rng.choice(["none", "nakagami"]),
                          exponent=rng.choice([2.0, 3.0]), preamble_detection=rng.random() < 0.7,
                          sinr_db=rng.choice([None, 4.0]), preamble_snr_db=rng.choice([4.0, 20.0]))
        medium = WifiMedium(channel, trial)
        sent = Transmission(rng.randrange(5), 1, (rng.randrange(9), 1), 10.0, (0.0, 0.0), rng.choice([50, 200, 800]))
        to = Listener(5 + rng.randrange(5), (rng.uniform(0, 300), rng.uniform(0, 300)))
        [alone] = medium.alone([(sent, to)])
        [on_air] = medium.air([sent], [to]).passages([sent.at], 0)
        assert alone.dropped == on_air.dropped
        assert alone.delays_ms == pytest.approx(on_air.delays_ms, abs=1e-9)
        assert all(type(x) is float for x in alone.delays_ms)  # what a study's cells store as JSON
