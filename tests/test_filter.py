"""geomav filter: an excerpt of a recording is a whole recording of its own, holding what the filter
asks and what its kept records name; audit and check judge what it keeps and say what it cannot
tell; bad input is one line and never damages the input."""

import hashlib
import json
import shutil
import subprocess

import pytest
from conftest import RECORDINGS, cli
from mcap.reader import make_reader

from geomav.analysis.history import load
from geomav.bus.io.recording import FILTER_METADATA
from geomav.bus.messages import msg_id

pytestmark = pytest.mark.fast

GOLDEN = RECORDINGS / "golden-v15.mcap"  # 6 MAVs, 3 steps, on the shared channel


def _filtered(capsys, tmp_path, *flags: str, source=GOLDEN):
    out = tmp_path / "cut.mcap"
    code, text, err = cli(capsys, "filter", source, "-o", out, "--json", *flags)
    assert code == 0, err
    return json.loads(text), load(out), out


def _judged(capsys, out) -> tuple[dict, dict]:
    audit, check = (json.loads(cli(capsys, verb, out, "--json")[1]) for verb in ("audit", "check"))
    return audit, check


def test_a_cut_by_steps_and_mavs_keeps_them_and_the_messages_they_name_and_still_audits_and_checks(capsys, tmp_path):
    whole = load(GOLDEN)
    report, cut, out = _filtered(capsys, tmp_path, "--steps", "2:3", "--mavs", "0-2")
    assert {(d.agent, d.step) for _, d in cut.decisions} == {(a, s) for a in range(3) for s in (2, 3)}
    assert {r.agent for _, r in cut.received} == {0, 1, 2} and {r.message.step for _, r in cut.received} == {2, 3}
    # the others' messages are there as far as MAVs 0-2 received them: each reception names its message
    assert all(r.message is not None for _, r in cut.received)
    named = {(msg_id(r.message), r.message.copy) for _, r in cut.received}
    assert {(msg_id(s.message), s.message.copy) for _, s in cut.sent} == named | {
        (msg_id(s.message), s.message.copy) for _, s in whole.sent if s.agent in (0, 1, 2) and s.message.step >= 2}
    assert cut.filtered == {"steps": "2:3", "mavs": "0-2", "source": "golden-v15.mcap",
                            "kept": f"{report['records']} of {report['of']}"} and report['of'] == 359
    audit, check = _judged(capsys, out)
    assert audit["ok"] and audit["reproduced"] == 6 and audit["undecidable"] == 0
    assert check["ok"] and check["invariants"]["channel"]["checked"] == 60  # every frame's fate at MAVs 0-2, again
    assert check["invariants"]["termination"]["checked"] == 6
    assert check["not_checked"] == ["nemesis: undecidable here: the filter keeps the strikes of some steps or MAVs "
                                    "only"]


def test_mcaps_own_reader_reads_an_excerpt_whole(capsys, tmp_path):
    report, cut, out = _filtered(capsys, tmp_path, "--steps", "2")
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == report["records"]
        assert {m.name for m in reader.iter_metadata()} >= {"geomav.run", "geomav.provenance", FILTER_METADATA}
        assert [a.name for a in reader.iter_attachments()] == ["world.json"]
        topics = [channel.topic for _, channel, _ in reader.iter_messages()]
    assert len(topics) == report["records"] and {t: topics.count(t) for t in set(topics)} == report["by_topic"]
    assert cut.provenance == load(GOLDEN).provenance and cut.params == load(GOLDEN).params


@pytest.mark.parametrize("flags, kept", [
    (("--kinds", "vote"), lambda h: not h.decisions and {type(s.message).__name__ for _, s in h.sent} == {"Vote"}
     and {type(r.message).__name__ for _, r in h.received} == {"Vote"}),
    (("--fates", "dropped"), lambda h: {r.fate for _, r in h.received} == {"dropped"} and len(h.decisions) == 18),
    (("--kinds", "decision,round"), lambda h: not h.sent and not h.received and len(h.rounds) == 36),
])
def test_a_cut_by_kind_or_fate_keeps_what_it_asks_and_the_checks_say_what_they_cannot_tell(capsys, tmp_path, flags,
                                                                                           kept):
    _, cut, out = _filtered(capsys, tmp_path, *flags)
    assert kept(cut)
    audit, check = _judged(capsys, out)
    assert audit["ok"] and check["ok"] and audit["reproduced"] + audit["undecidable"] == audit["decisions"]
    said = {line.split(":")[0] for line in check["not_checked"]}
    assert {"fates", "used", "channel"} <= said  # each needs every message and its outcomes
    assert all(check["invariants"][i]["checked"] == 0 for i in said)


def test_a_cut_by_time_keeps_what_was_logged_then(capsys, tmp_path):
    whole = load(GOLDEN)
    start = min(c.first_ns for c in whole.channels.values())
    _, cut, out = _filtered(capsys, tmp_path, "--start", "1", "--end", "3.5")
    times = [t for kind in (cut.sent, cut.received, cut.decisions, cut.rounds) for t, _ in kind]
    assert times and all(start + 1e9 <= t <= start + 3.5e9 for t in times)
    assert len(times) == sum(start + 1e9 <= t <= start + 3.5e9
                             for kind in (whole.sent, whole.received, whole.decisions, whole.rounds) for t, _ in kind)


def test_an_old_recording_is_cut_too(capsys, tmp_path):
    _, cut, out = _filtered(capsys, tmp_path, "--mavs", "1", source=RECORDINGS / "golden-v4.mcap")
    assert cut.records_version == 4 and {d.agent for _, d in cut.decisions} == {1}
    audit, check = _judged(capsys, out)
    assert audit["ok"] and audit["reproduced"] == len(cut.decisions) > 0 and check["ok"]


@pytest.mark.parametrize("flags, why", [
    (("--steps", "4:5"), "past the mission, whose steps are 1 to 3"),
    (("--mavs", "2,9"), "--mavs 9: the mission has MAVs 0 to 5"),
    (("--kinds", "vote,sends"), "--kinds sends: unknown"),
    (("--fates", "droped"), "--fates droped: unknown (one of delivered, dropped"),
    (("--start", "3", "--end", "1"), "--end 1 is before --start 3"),
    (("--steps", "x"), "expected steps A:B"),
    (("--start", "-2"), "expected seconds"),
])
def test_bad_filters_are_one_line_exit_2_and_write_nothing(capsys, tmp_path, flags, why):
    out = tmp_path / "cut.mcap"
    code, _, err = cli(capsys, "filter", GOLDEN, "-o", out, *flags)
    assert code == 2 and why in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.iterdir())


def test_an_output_that_is_the_input_or_not_a_recording_is_refused_and_the_input_is_untouched(capsys, tmp_path):
    copy = tmp_path / "run.mcap"
    shutil.copy(GOLDEN, copy)
    before = hashlib.sha256(copy.read_bytes()).hexdigest()
    code, _, err = cli(capsys, "filter", copy, "-o", copy, "--steps", "2")
    assert code == 2 and "is the input" in err and hashlib.sha256(copy.read_bytes()).hexdigest() == before
    (tmp_path / "not.mcap").write_text("hello")
    for source, why in ((tmp_path / "not.mcap", "is not an MCAP file"), (tmp_path / "none.mcap", "cannot read")):
        code, _, err = cli(capsys, "filter", source, "-o", tmp_path / "out.mcap")
        assert code == 2 and why in err and len(err.strip().splitlines()) == 1


def test_a_truncated_input_is_filtered_as_far_as_it_reads_and_says_so(capsys, tmp_path):
    cut_short = tmp_path / "short.mcap"
    data = GOLDEN.read_bytes()
    cut_short.write_bytes(data[: len(data) * 2 // 3])
    code, text, err = cli(capsys, "filter", cut_short, "-o", tmp_path / "out.mcap", "--json", "--mavs", "0")
    report = json.loads(text)
    assert code == 0 and "truncated or damaged" in report["warning"] and "filtered what it holds" in err
    assert 0 < report["records"] < report["of"] and load(tmp_path / "out.mcap").decisions


def test_a_full_disk_is_one_line_exit_1_and_leaves_no_part(capsys, tmp_path):
    disk = tmp_path / "small"
    disk.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=12k", "tmpfs", disk], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here (not root?)")
    try:
        code, _, err = cli(capsys, "filter", GOLDEN, "-o", disk / "cut.mcap")
        assert code == 1 and "No space left on device" in err and len(err.strip().splitlines()) == 1
        assert list(disk.iterdir()) == []
    finally:
        subprocess.run(["umount", "-l", disk])
