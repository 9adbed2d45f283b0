"""Looking inside recordings: info, the decision audit, what-if, republishing, pictures, bad files."""

import json
import shutil
import threading
from collections import Counter

import msgspec
import pytest
import zenoh
from conftest import RECORDINGS, cli, faithfully, geomav, tamper
from mcap.reader import make_reader

from geomav.analysis.history import load
from geomav.bus.io import merge, recording
from geomav.bus.io.topology import endpoint, free_ports, session_config
from geomav.bus.records import RECORDS_VERSION, Decision


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run.mcap"
    result = faithfully(lambda more: geomav("swarm", "--n", "5", "--k", "3", "--m", "3", "--p", "0.2", "--loss", "0.2",
                                            "--deadline", "0.5", "--seed", "4", "--out", str(out), "--json", "--run",
                                            "inspected", *more))
    assert result.returncode == 0, result.stderr
    return out, json.loads(result.stdout)


# One golden recording per records version; v1 was made on another machine than the one testing it.
@pytest.mark.parametrize("name, run, decisions, records, version", [
    ("golden-v1.mcap", "golden", 6, 61, 1),  # geomav 0.1.0, by its README's command; no provenance
    ("golden-v2.mcap", "golden-v2", 8, 157, 2),  # inliers recorded; its provenance names the machine
    ("golden-v3.mcap", "golden-v3", 8, 157, 3),  # run parameters as RunParams
    ("golden-v4.mcap", "golden-v4", 8, 93, 4),  # MAVs fly; non-voters, missed quorums, look-alikes, conditions
    ("golden-v5.mcap", "golden-v5", 8, 190, 5),  # recovery by pull: queries, replies, recovered messages
    ("golden-v6.mcap", "golden-v6", 29, 1479, 6),  # the nemesis: a kill, a crash-restart, a mimic; --secure
    ("golden-v7.mcap", "golden-v7", 15, 372, 7),  # messages named by id and copy; repeat:2 and a crash-restart
    ("golden-v8.mcap", "golden-v8", 15, 386, 8),  # --batch: a step's points in one message; repeat:2 at 20 % loss
    ("golden-v9.mcap", "golden-v9", 15, 271, 9),  # rounds' ends; what each agent told a live view (--telemetry)
    ("golden-v10.mcap", "golden-v10", 15, 266, 10),  # the host's lag; late fates the model has (latency 400±200 ms)
    ("golden-v11.mcap", "golden-v11", 30, 530, 11),  # recovered after its spawner was SIGKILLed midway
    ("golden-v12.mcap", "golden-v12", 15, 266, 12),  # each MAV its own p; algorithm 4's t picked by Eq. 5
    ("golden-v13.mcap", "golden-v13", 25, 431, 13),  # the hub: two routers of the swarm's, one killed at step 3
    ("golden-v14.mcap", "golden-v14", 18, 923, 14),  # on the shared 802.11 channel (uav), repeat:2
    ("golden-v15.mcap", "golden-v15", 18, 359, 15),  # EDCA's voice category on the channel (uav), 5 ms jitter
])
@pytest.mark.fast
def test_golden_recordings_still_read_audit_and_check(capsys, name, run, decisions, records, version):
    code, out, _ = cli(capsys, "audit", RECORDINGS / name)
    assert code == 0 and f"{decisions}/{decisions} decisions reproduced" in out
    code, out, _ = cli(capsys, "check", RECORDINGS / name)
    assert code == 0 and out.startswith(("check: ok", "not checked"))
    code, out, _ = cli(capsys, "info", RECORDINGS / name, "--json")
    info = json.loads(out)
    assert info["run"] == run and info["messages"] == records and info["topics"]["/geomav/decision"] == decisions
    assert info["records_version"] == version and bool(info["provenance"]) == (version > 1)
    assert cli(capsys, "replay", RECORDINGS / name)[0] == 0  # replay: the audit's other name


def _radius(delta_m: float):
    def change(d: Decision) -> Decision | None:
        if d.estimate is None:
            return None
        estimate = msgspec.structs.replace(d.estimate, radius=d.estimate.radius + delta_m)
        return msgspec.structs.replace(d, estimate=estimate)
    return change


@pytest.mark.fast
def test_audit_names_the_field_that_differs_and_ignores_the_last_bits(tmp_path):
    golden = RECORDINGS / "golden-v2.mcap"
    assert tamper(golden, tmp_path / "bits.mcap", _radius(1e-9))
    assert geomav("audit", str(tmp_path / "bits.mcap")).returncode == 0
    assert tamper(golden, tmp_path / "radius.mcap", _radius(0.01))
    result = geomav("audit", str(tmp_path / "radius.mcap"))
    assert result.returncode == 1 and "radius not reproduced" in result.stdout and "7/8 decisions" in result.stdout
    assert tamper(golden, tmp_path / "inliers.mcap", lambda d: msgspec.structs.replace(d, inliers=d.inliers[1:]))
    report = json.loads(geomav("audit", str(tmp_path / "inliers.mcap"), "--json").stdout)
    assert [f["what"] for f in report["findings"]] == ["inliers"] and report["tolerance_m"] == 0.001


@pytest.mark.parametrize("change, finding", [
    (lambda d: msgspec.structs.replace(d, voter=not d.voter), "voter"),
    (lambda d: msgspec.structs.replace(d, expected_votes=d.expected_votes + 1), "expected points and votes"),
    (lambda d: msgspec.structs.replace(d, alive=d.alive[1:]), "expected points and votes"),
    (lambda d: None if d.lacking else msgspec.structs.replace(d, lacking=["votes"]), "quorums missed"),
    (lambda d: msgspec.structs.replace(d, source="own" if d.source == "votes" else "votes"), "adopted from"),
    (lambda d: msgspec.structs.replace(d, n_prime=[0, 1, 2]), "N' and I'"),
])
@pytest.mark.fast
def test_the_audit_checks_what_a_flying_mav_decided_with(tmp_path, change, finding):
    # records version 4: whether it voted, what its quorums expected, where its waypoint came from
    assert tamper(RECORDINGS / "golden-v4.mcap", tmp_path / "tampered.mcap", change)
    report = json.loads(geomav("audit", str(tmp_path / "tampered.mcap"), "--json").stdout)
    assert not report["ok"] and finding in [f["what"] for f in report["findings"]]


@pytest.mark.swarm
def test_info_counts_what_the_mcap_file_holds(run, capsys):
    out, _ = run
    code, text, _ = cli(capsys, "info", out, "--json")
    info = json.loads(text)
    assert code == 0 and info["kind"] == "info" and info["version"] == 1
    # what the swarm was asked (see the run fixture)
    assert ((info["run"], info["algorithm"], info["n"], info["m"], info["k"], info["seed"])
            == ("inspected", 2, 5, 3, 3, 4))
    assert (info["faults"]["link"] == {"loss": 0.2} and info["params"]["deadline"] == 0.5
            and info["outcome"] == "completed")
    # counted with the mcap library itself, not with geomav's reader
    with open(out, "rb") as f:
        read = [(schema.name, channel.topic, message) for schema, channel, message in make_reader(f).iter_messages()]
    raw = [(topic, json.loads(message.data)) for _, topic, message in read]
    assert info["messages"] == len(raw) and info["topics"] == dict(Counter(topic for topic, _ in raw))
    # every channel with its schema, its records and when its first and last were logged, as mcap reads them
    start = min(message.log_time for _, _, message in read)
    assert info["start_ns"] == start and info["end_ns"] == max(message.log_time for _, _, message in read)
    assert [c["topic"] for c in info["channels"]] == sorted(info["topics"])
    for c in info["channels"]:
        times = [message.log_time for _, topic, message in read if topic == c["topic"]]
        assert c["records"] == len(times) and {name for name, topic, _ in read if topic == c["topic"]} == {c["schema"]}
        assert c["first_s"] == pytest.approx((min(times) - start) / 1e9) and c["last_s"] == pytest.approx(
            (max(times) - start) / 1e9)
    for step in info["steps"]:
        sent = [m for topic, m in raw if topic == "/geomav/sent" and m["message"]["step"] == step["step"]]
        assert step["sent"] == len(sent) and step["bytes_sent"] == sum(m["size"] for m in sent)
    assert (info["topics"]["/geomav/decision"] == 10 and "/world/geojson" in info["topics"]
            and "/mav/4/fix" in info["topics"])


@pytest.mark.swarm
def test_info_table_is_printed_whole_through_a_pipe(run):
    out, summary = run
    result = geomav("info", str(out))
    assert result.returncode == 0 and "/geomav/sent" in result.stdout and "received by fate" in result.stdout
    header = next(line for line in result.stdout.splitlines() if "true waypoint" in line)
    assert all(word in header
               for word in ("step", "adopted", "correct", "agree", "sent", "recv", "deliv", "drop", "late", "dup"))
    assert "…" not in result.stdout and "\x1b[" not in result.stdout  # nothing cut, no terminal codes
    assert f"{summary['steps'][0]['true_lat']:.5f},{summary['steps'][0]['true_lon']:.5f}" in result.stdout
    assert "made with cpu:" in result.stdout and "made with blas:" in result.stdout


@pytest.mark.swarm
def test_every_record_validates_against_its_channels_schema(run):
    jsonschema = pytest.importorskip("jsonschema")
    out, _ = run
    contents = recording.read(out)
    validators = {}
    for r in contents.records:
        if r.schema not in validators:
            schema = json.loads(r.schema_data)
            assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
            cls = jsonschema.validators.validator_for(schema)
            assert cls is jsonschema.Draft202012Validator
            cls.check_schema(schema)
            validators[r.schema] = cls(schema)
        validators[r.schema].validate(json.loads(r.data))
    assert {"geomav.Sent", "geomav.Received", "geomav.Decision", "geomav.Lifecycle", "foxglove.LocationFix",
            "foxglove.GeoJSON"} <= set(validators)
    with pytest.raises(jsonschema.ValidationError):
        validators["geomav.Sent"].validate({"agent": "zero", "key": "k", "size": 1, "message": {"kind": "vote"}})


@pytest.mark.swarm
def test_audit_finds_a_tampered_decision(run, tmp_path):
    out, _ = run
    tampered = tmp_path / "tampered.mcap"
    assert tamper(out, tampered, lambda d: None if d.adopted is None else
                  msgspec.structs.replace(d, adopted=(d.adopted[0] + 0.01, d.adopted[1])))
    result = geomav("audit", str(tampered), "--json")
    report = json.loads(result.stdout)
    assert result.returncode == 1 and not report["ok"]
    assert [f["what"] for f in report["findings"]] == ["adopted waypoint"]


@pytest.mark.swarm
def test_what_if_another_link_model_and_another_algorithm(run):
    out, summary = run
    same = json.loads(geomav("whatif", str(out), "--loss", "0.2", "--json").stdout)
    assert (same["source"] == "recorded messages"
            and [s["correct"] for s in same["steps"]] == [s["correct"] for s in summary["steps"]])
    total = json.loads(geomav("whatif", str(out), "--loss", "1", "--json").stdout)
    assert all(s["correct"] == 0 for s in total["steps"]) and not total["success"]
    other = json.loads(geomav("whatif", str(out), "--algorithm", "3", "--json").stdout)
    assert other["source"] == "re-flown from world and seed" and "does not hold" in other["note"]


@pytest.mark.swarm
def test_what_if_from_a_flat_recording_derives_other_algorithms(tmp_path):
    out = tmp_path / "flat.mcap"
    assert faithfully(lambda more: geomav("swarm", "--n", "5", "--k", "3", "--m", "3", "--p", "0", "--q", "1",
                                          "--algorithm", "3", "--out", str(out), "--json", *more)).returncode == 0
    report = json.loads(geomav("whatif", str(out), "--algorithm", "1", "--json").stdout)
    assert report["source"] == "recorded messages" and report["success"] and report["reached"] == 5


@pytest.mark.swarm
def test_bus_republishing_reaches_a_subscriber_in_order(run):
    out, _ = run
    history = load(out)
    expected = [s.key for _, s in sorted(history.sent, key=lambda x: x[0])]
    port = free_ports(1)[0]
    session = zenoh.open(session_config([endpoint(port)], []))
    got, lock, done = [], threading.Lock(), threading.Event()

    def on_sample(sample):
        with lock:
            got.append(str(sample.key_expr))
            if len(got) == len(expected):
                done.set()

    sub = session.declare_subscriber("geomav/**", on_sample)
    try:
        result = geomav("play", str(out), "--rate", "20", "--connect", endpoint(port),
                        "--listen", endpoint(0), "--wait-subscriber", "10")
        assert result.returncode == 0, result.stderr
        assert done.wait(10), f"the subscriber got {len(got)} of {len(expected)} messages in 10 s"
        assert got == expected
        votes = geomav("play", str(out), "--rate", "50", "--kind", "vote", "--connect", endpoint(port),
                       "--listen", endpoint(0), "--wait-subscriber", "10")
        assert (votes.returncode == 0
                and f"republished {sum(k.split('/')[2] == 'vote' for k in expected)}" in votes.stdout)
        second = geomav("play", str(out), "--rate", "50", "--steps", "2:2", "--connect", endpoint(port),
                        "--listen", endpoint(0), "--wait-subscriber", "10")
        assert (second.returncode == 0
                and f"republished {sum(s.message.step == 2 for _, s in history.sent)}" in second.stdout)
    finally:
        sub.undeclare()
        session.close()


@pytest.mark.fast
def test_play_starts_at_an_offset_and_keeps_the_steps_asked(capsys):
    from geomav.errors import InputError
    from geomav.runtime.play import stream

    history = load(RECORDINGS / "golden-v15.mcap")
    sent = sorted(history.sent, key=lambda x: x[0])
    assert [t for t, _, _ in stream(history)] == [t for t, _ in sent]
    assert {s.message.step for t, s in sent if t in {t for t, _, _ in stream(history, steps=(2, 2))}} == {2}
    assert len(stream(history, steps=(2, None))) == sum(s.message.step >= 2 for _, s in sent)
    start = min(c.first_ns for c in history.channels.values())
    middle = sent[len(sent) // 2][0]  # from there on, as geomav info times it
    assert [t for t, _, _ in stream(history, start_offset_s=(middle - start) / 1e9)] == [
        t for t, _ in sent if t >= middle]
    with pytest.raises(InputError, match="past the mission, whose steps are 1 to 3"):
        stream(history, steps=(4, None))
    with pytest.raises(InputError, match="no recorded message passes"):
        stream(history, start_offset_s=3600.0)
    for flags, why in ((["--steps", "3:1"], "expected steps A:B"), (["--start-offset", "-1"], "expected seconds"),
                       (["--foxglove", "--steps", "1"], "drop --kind")):
        code, _, err = cli(capsys, "play", RECORDINGS / "golden-v15.mcap", *flags)
        assert code == 2 and why in err and len(err.strip().splitlines()) == 1


@pytest.mark.swarm
def test_plot_draws_a_map(run, tmp_path):
    out, _ = run
    png = tmp_path / "run.png"
    result = geomav("plot", str(out), "-o", str(png))
    assert result.returncode == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.swarm
def test_foxglove_schemas(run):
    out, _ = run
    contents = recording.read(out)
    schemas = {r.topic: (r.schema, json.loads(r.schema_data)) for r in contents.records}
    name, schema = schemas["/mav/0/fix"]
    assert name == "foxglove.LocationFix"
    assert {"timestamp", "frame_id", "latitude", "longitude", "altitude", "position_covariance",
            "position_covariance_type"} <= set(schema["properties"])
    name, schema = schemas["/world/geojson"]
    assert name == "foxglove.GeoJSON" and set(schema["properties"]) == {"geojson"}
    geo = json.loads(json.loads(next(r.data for r in contents.records if r.topic == "/world/geojson"))["geojson"])
    assert geo["type"] == "FeatureCollection" and any(f["properties"]["name"] == "true path" for f in geo["features"])


@pytest.mark.swarm
def test_a_truncated_recording_is_read_up_to_where_it_is_valid(run, tmp_path):
    out, _ = run
    cut = tmp_path / "cut.mcap"
    data = out.read_bytes()
    full = json.loads(geomav("info", str(out), "--json").stdout)["messages"]
    for fraction in (0.9, 0.5):  # past the data (summary lost), then into the data itself
        cut.write_bytes(data[: int(len(data) * fraction)])
        result = geomav("info", str(cut), "--json")
        assert result.returncode == 0 and "truncated" in result.stderr and "lost" in result.stderr
        assert json.loads(result.stdout)["messages"] <= full
    assert geomav("audit", str(cut)).returncode == 0  # what is left still audits


@pytest.mark.swarm
def test_a_killed_agents_file_is_read_with_a_warning(run, tmp_path):
    # an agent's own file, cut mid-record as a SIGKILL or a full disk would leave it
    out, _ = run
    part = tmp_path / "agent.mcap"
    rec = recording.Recorder(part)
    for r in recording.read(out).records[:50]:
        rec.write_raw(rec.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
    rec.flush()
    size = part.stat().st_size
    shutil.copy(part, tmp_path / "whole.mcap")
    with open(part, "r+b") as f:
        f.truncate(size - 7)
    contents = recording.read(part)
    assert contents.warning and len(contents.records) == 49


@pytest.mark.parametrize("content", [b"not an mcap file at all", b""])
@pytest.mark.fast
def test_not_mcap_exits_2(tmp_path, capsys, content):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    for command in ("info", "audit", "whatif", "play", "plot"):
        code, _, err = cli(capsys, command, bad)
        assert code == 2 and err.strip() == f"geomav: error: {bad} is not an MCAP file"


@pytest.mark.fast
def test_mcap_that_is_not_a_geomav_recording_exits_2(tmp_path, capsys):
    other = tmp_path / "other.mcap"
    rec = recording.Recorder(other)
    rec.close()
    code, _, err = cli(capsys, "info", other)
    assert code == 2 and "not a geomav recording" in err


@pytest.mark.fast
def test_missing_file_exits_2_and_json_still_gives_one_object(capsys):
    code, out, err = cli(capsys, "audit", "/nonexistent/run.mcap", "--json")
    assert code == 2 and "cannot read" in err
    assert json.loads(out) == {"kind": "error", "version": 1, "exit_code": 2,
                               "error": "cannot read /nonexistent/run.mcap: No such file or directory"}


@pytest.mark.fast
def test_foreign_records_versions_are_named(tmp_path, capsys):
    future = tmp_path / "future.mcap"
    contents = recording.read(RECORDINGS / "golden-v3.mcap")
    rec = recording.Recorder(future)
    rec.metadata(recording.RUN_METADATA, {**contents.metadata[recording.RUN_METADATA], "records_version": "99"})
    rec.close()
    code, _, err = cli(capsys, "info", future)
    assert code == 2 and "records of version 99" in err and f"versions 1 to {RECORDS_VERSION}" in err



@pytest.mark.fast
def test_what_if_of_a_run_the_nemesis_struck_says_it_cannot_replay_it(capsys):
    code, _, err = cli(capsys, "whatif", RECORDINGS / "golden-v6.mcap", "--algorithm", "3")
    assert code == 2 and "no processes to crash-restart, kill" in err


@pytest.mark.parametrize("version", [1, 2, 3, 4, 5])
@pytest.mark.fast
def test_what_if_with_nothing_changed_replays_what_happened(capsys, version):
    # the recording's own link draws (blake2b before version 3) drop again what its run dropped
    code, text, _ = cli(capsys, "whatif", RECORDINGS / f"golden-v{version}.mcap", "--json")
    report = json.loads(text)
    assert code == 0 and report["source"] == "recorded messages"
    assert [s["correct"] for s in report["steps"]] == [s["recorded_correct"] for s in report["steps"]]
    assert report["reached"] == report["recorded_reached"]


@pytest.mark.fast
def test_what_if_derives_each_indicator_of_algorithm_1_from_a_flat_recording(capsys):
    import geomav as api

    history = load(RECORDINGS / "golden-v3.mcap")
    for indicator in range(history.world.m):
        _, text, _ = cli(capsys, "whatif", RECORDINGS / "golden-v3.mcap", "--algorithm", "1", "--indicator", indicator,
                         "--json")
        flown = api.fly(history.world, api.Algorithm(1, indicator=indicator), history.params.seed,
                        history.params.faults, history.params.deadline * 1000)
        assert json.loads(text)["steps"][0]["correct"] == flown.steps[0].correct  # step 1: everyone still on course


@pytest.mark.fast
def test_a_received_record_names_its_message_which_its_sent_record_holds():
    # records version 7: the message is on record once, in its Sent record
    raw = [json.loads(r.data) for r in recording.read(RECORDINGS / "golden-v7.mcap").records
           if r.topic == "/geomav/received"]
    assert raw and all(r["message"] is None and r["id"] for r in raw)
    assert {r["copy"] for r in raw} == {0, 1} and any(len(r["id"]) == 3 for r in raw)  # repeat copies; incarnation 1
    history = load(RECORDINGS / "golden-v7.mcap")
    sent = {(s.message.sender, s.message.seq, s.message.incarnation, s.message.copy): s.message
            for _, s in history.sent}
    for _, r in history.received:
        m = r.message
        assert m is not None and sent[(m.sender, m.seq, m.incarnation, m.copy)] == m and r.copy == m.copy


@pytest.mark.fast
def test_a_merge_is_the_same_whatever_the_order_of_its_parts(tmp_path):
    contents = recording.read(RECORDINGS / "golden-v7.mcap")
    by_agent: dict[int, list[recording.RawRecord]] = {}
    for r in contents.records:  # log times to 10 ms: records of different agents tie
        tied = msgspec.structs.replace(r, log_time=r.log_time // 10_000_000 * 10_000_000)
        by_agent.setdefault(json.loads(r.data).get("agent", -1), []).append(tied)
    parts = []
    for agent, records in by_agent.items():
        parts.append(tmp_path / f"part{agent}.mcap")
        rec = recording.Recorder(parts[-1])
        for r in records:
            rec.write_raw(rec.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
        rec.close()
    merged = []
    for order in (parts, parts[::-1], parts[1:] + parts[:1]):
        out = tmp_path / f"merged{len(merged)}.mcap"
        assert merge.merge(order, out, {recording.RUN_METADATA: contents.metadata[recording.RUN_METADATA]},
                               contents.attachments[recording.WORLD_ATTACHMENT], 0) == []
        merged.append(out.read_bytes())
    assert merged[0] == merged[1] == merged[2]
    records = recording.read(tmp_path / "merged0.mcap").records
    assert (sorted((r.log_time, r.data) for r in records)
            == sorted((r.log_time, r.data) for rs in by_agent.values() for r in rs))
    assert [r.log_time for r in records] == sorted(r.log_time for r in records)
