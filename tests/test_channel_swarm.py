"""The process swarm on the shared channel: each receiver decides its frames' fates itself, from
what it hears, and they all agree with the pure medium, the in-process engine and the checker,
which recomputes every fate from the recording alone."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import msgspec
import pytest
from conftest import RECORDINGS, cli, swarm, tamper

from geomav.analysis.check import check
from geomav.analysis.history import load
from geomav.bus.channel.reception import CAUSES, LOSSES, cause_of
from geomav.bus.records import TOPIC_RECEIVED, Received
from geomav.sim.ground import against_engine

GOLDEN = RECORDINGS / "golden-v14.mcap"  # 6 MAVs, algorithm 3, repeat:2, on the uav channel


def _uav(tmp_path: Path) -> Path:
    path = tmp_path / "uav.toml"
    path.write_text('[channel]\npreset = "uav"\n')
    return path


@pytest.mark.swarm
def test_a_swarm_on_the_channel_decides_every_fate_as_the_engine_and_the_checker_do(tmp_path):
    result, history = swarm(tmp_path, "on-air", "--n", "6", "--k", "3", "--m", "3", "--algorithm", "3", "--seed", "2",
                            "--recovery", "repeat:2", "--deadline", "1", "--channel", "wifi", "--channel-config",
                            str(_uav(tmp_path)))
    assert result["success"] and result["channel"]["nakagami_m"] == [1.5, 1.5, 1.5]  # the uav preset
    assert sum(result["lost_by"].values()) > 0  # the channel lost frames: the agreement below is not vacuous
    report = check(history)
    assert report.ok, report.findings
    assert report.invariants["channel"].checked == sum(r.fate in ("delivered", "dropped", "duplicate")
                                                       for _, r in history.received)
    engine = against_engine(history)
    assert engine.compared == 6 * len(history.world.steps) and engine.ok, engine.differences


def _delivered(got: Received) -> Received | None:
    """A frame the channel lost, recorded as delivered instead."""
    return msgspec.structs.replace(got, fate="delivered", reason="", delay_ms=1.0) if got.fate == "dropped" else None


@pytest.mark.fast
def test_the_checker_recomputes_the_channels_fates_and_finds_one_recorded_otherwise(tmp_path):
    golden = check(load(GOLDEN))
    assert golden.ok and golden.invariants["channel"].checked > 500
    assert tamper(GOLDEN, tmp_path / "tampered.mcap", _delivered, TOPIC_RECEIVED, Received)
    report = check(load(tmp_path / "tampered.mcap"))
    assert not report.ok and report.invariants["channel"].violated == 1
    [finding] = [f for f in report.findings if f.invariant == "channel"]
    assert "recorded delivered after 1.0 ms, the channel has it " in finding.what


@pytest.mark.fast
def test_the_engine_and_the_what_if_fly_the_golden_on_its_channel(capsys):
    engine = against_engine(load(GOLDEN))
    assert engine.compared == 18 and engine.ok
    code, out, err = cli(capsys, "whatif", GOLDEN, "--loss", "0.1")
    assert code == 2 and "shared channel replaces the link model" in err and len(err.strip().splitlines()) == 1


@pytest.mark.swarm
def test_a_sweep_flies_its_swarms_on_the_channel(capsys, tmp_path):
    code, out, err = cli(capsys, "sweep", "--algorithms", "2", "--loss", "0", "--runs", "1", "--n", "5", "--k", "3",
                         "--m", "3", "--channel", "wifi", "--channel-config", _uav(tmp_path), "-o", tmp_path / "sweep",
                         "--json")
    assert code == 0, err
    [cell] = json.loads(out)["cells"]
    assert cell["runs"] == 1 and cell["success"] == 1.0
    [run] = [p for p in (tmp_path / "sweep").rglob("*.mcap")]
    history = load(run)
    assert history.params.channel is not None
    # the channel's losses by cause, per step, as the recording has them
    lost = Counter(cause_of(r.reason) for _, r in history.received if r.fate == "dropped")
    assert sum(lost.values()) > 0
    for field, cause in zip(LOSSES, CAUSES[1:], strict=True):
        assert cell[f"{field}_per_step"] == pytest.approx(lost[cause] / len(history.world.steps))


@pytest.mark.fast
def test_a_sweep_on_the_channel_takes_no_loss(capsys, tmp_path):
    code, _, err = cli(capsys, "sweep", "--loss", "0,0.1", "--channel", "wifi", "-o", tmp_path / "s")
    assert code == 2 and "sweep it with --loss 0" in err


@pytest.mark.fast
@pytest.mark.parametrize("flags, why", [
    (("--loss", "0.1"), "replaces the link model"),
    (("--loss-layer", "transport", "--loss", "0"), "cannot go with --loss-layer transport"),
    (("--liar", "1:mimic"), "liars put frames on the air"),
    (("--recovery", "pull"), "flies in the engine only"),
])
def test_what_cannot_fly_on_the_channel_is_refused_before_anything_starts(capsys, tmp_path, flags, why):
    code, out, err = cli(capsys, "swarm", "--n", "5", "--channel", "wifi", "--out", tmp_path / "x.mcap", *flags)
    assert code == 2 and why in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.fast
def test_the_channels_flags_its_fault_file_table_and_secure_frames(tmp_path):
    from geomav.cli import build_parser as parser
    from geomav.cli.medium import channel_from
    from geomav.core.algorithms import algorithm
    from geomav.mission import SIGNATURE_BYTES, RunParams
    from geomav.worldgen import default_indicators, generate

    faults = tmp_path / "faults.toml"
    faults.write_text('[link]\nloss = 0.0\n\n[channel]\npreset = "uav"\nsend_jitter_ms = 4.0\n')
    args = parser().parse_args(["swarm", "--channel", "wifi", "--faults", str(faults)])
    assert channel_from(args).send_jitter_ms == 4.0 and channel_from(args).exponent == 2.0
    args = parser().parse_args(["swarm", "--channel", "wifi", "--faults", str(faults), "--send-jitter", "tdma:1.5"])
    assert (channel_from(args).tdma_slot_ms, channel_from(args).send_jitter_ms) == (1.5, 0.0)
    world = generate(1, 5, 3, default_indicators(3))
    params = RunParams("r", 1, algorithm(2), channel=channel_from(args), secure=True).check(world)
    assert params.channel.signature_bytes == SIGNATURE_BYTES > 64  # base64 in JSON, as the agents send it
    assert params.check(world) == params


@pytest.mark.fast
@pytest.mark.parametrize("flags, why", [
    (("--send-jitter", "tdma:0"), "not a jitter in ms"),
    (("--send-jitter", "-1"), "not a jitter in ms"),
    (("--send-jitter", "3", "--channel", "links"), "give --channel wifi with them"),
])
def test_bad_channel_flags_are_one_line(capsys, tmp_path, flags, why):
    code, _, err = cli(capsys, "swarm", "--n", "5", "--out", tmp_path / "x.mcap",
                       *(flags if "--channel" in flags else ("--channel", "wifi", *flags)))
    assert code == 2 and why in err and len(err.strip().splitlines()) == 1
