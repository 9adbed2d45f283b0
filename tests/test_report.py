"""geomav report: a run's page made from the recording alone (every golden's), what it counts, the
narrowing flags, the large-run mode and bad input; the page in a browser is tests/test_browser.py's."""

from __future__ import annotations

import base64
import gzip
import json
import re
import sys
from collections import Counter
from pathlib import Path

import msgspec
import pytest

from geomav import whole
from geomav.analysis.history import load
from geomav.bus.io import recording
from geomav.bus.records import Received, Recovered
from geomav.cli import main
from geomav.errors import WriteError
from geomav.present.web import page, runview

pytestmark = pytest.mark.fast
RECORDINGS = Path(__file__).parent.parent / "recordings"
GOLDENS = sorted(RECORDINGS.glob("golden-v*.mcap"), key=lambda p: int(p.stem.split("v")[1]))


def embedded(html: str) -> dict:
    """The data a page carries, unpacked as its script unpacks it."""
    packed = re.search(r'<script type="application/gzip" id="geomav-data">([^<]*)</script>', html)
    assert packed is not None
    return json.loads(gzip.decompress(base64.b64decode(packed.group(1))))


def report(capsys, *argv: str) -> tuple[int, dict]:
    code = main(["report", *argv, "--json"])
    return code, json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("fate, reason, recovered, model_late, expected", [
    ("delivered", "", None, None, "delivered"),
    ("delivered", "", Recovered("repeat", 1, 3), None, "by repeat"),
    ("delivered", "", Recovered("pull", 0, 2), None, "by pull"),
    ("late", "round over", None, False, "late: host lag"),
    ("late", "round over", None, True, "late"),
    ("dropped", "collided with 4", None, None, "collided"),
    ("dropped", "too weak", None, None, "too weak"),
    ("dropped", "loss", None, None, "dropped by the link"),
    ("duplicate", "", None, None, "duplicate"),
    ("refused", "over the caps", None, None, "refused"),
])
def test_each_fate_is_drawn_by_its_outcome_and_cause(fate, reason, recovered, model_late, expected):
    r = Received(agent=1, key="k", size=10, fate=fate, reason=reason, recovered=recovered, model_late=model_late)
    assert runview.outcome(r) == expected
    assert expected in runview.OUTCOMES


@pytest.mark.parametrize("golden", GOLDENS, ids=lambda p: p.stem)
def test_every_golden_gets_a_page_whose_numbers_are_the_recordings(tmp_path, capsys, golden):
    code, out = report(capsys, str(golden), "-o", str(tmp_path / "run.html"))
    assert code == 0 and out["kind"] == "report" and out["page"] == "run"
    html = (tmp_path / "run.html").read_text()
    assert out["bytes"] == len(html.encode())
    data = embedded(html)
    history = load(golden)
    named = [r for _, r in history.received if r.message is not None]
    assert data["timeline"]["kept"] == len(named) == out["summary"]["receptions"]
    expected = {o: c for o, c in Counter(runview.outcome(r) for r in named).items()}
    assert out["summary"]["by_outcome"] == expected
    assert out["summary"]["decisions"] == len(history.decisions)
    assert data["mission"]["n"] == history.world.n and data["mission"]["records_version"] == history.records_version
    assert len(data["timeline"]["received"]["t"]) == len(named)
    assert len(data["timeline"]["sent"]["t"]) == len(history.sent)
    assert len(data["world"]["circles"]) == len(history.world.steps)
    assert "error" not in data["check"] or data["check"]["error"]


def test_the_page_is_self_contained(tmp_path):
    history = load(GOLDENS[-1])
    view = runview.run_view(history)
    html = page.render(view["title"], "run.js", view)
    assert not re.search(r'<(script|link|img)[^>]+(src|href)=', html)  # nothing fetched
    assert "https://" not in html.split('id="geomav-library">')[0]
    library = re.search(r'id="geomav-library">([^<]*)<', html)
    assert library is not None and b"plotly" in gzip.decompress(base64.b64decode(library.group(1)))[:2000].lower()


def test_mav_and_step_keep_every_record_of_those_alone(tmp_path, capsys):
    golden = GOLDENS[-1]
    code, out = report(capsys, str(golden), "-o", str(tmp_path / "p.html"), "--mav", "0-1", "--step", "2")
    assert code == 0
    data = embedded((tmp_path / "p.html").read_text())
    received = data["timeline"]["received"]
    assert set(received["to"]) <= {0, 1} and set(received["step"]) == {2}
    history = load(golden)
    assert out["summary"]["receptions"] == sum(1 for _, r in history.received if r.message is not None
                                               and r.agent in (0, 1) and r.message.step == 2)
    assert data["timeline"]["focus"] == {"mavs": [0, 1], "steps": [2]}


def test_past_its_detail_the_timeline_is_drawn_per_round_and_says_so(monkeypatch):
    history = load(GOLDENS[-1])
    monkeypatch.setattr(runview, "DETAIL", 100)
    view = runview.run_view(history)
    timeline = view["timeline"]
    assert not timeline["detail"] and "received" not in timeline
    assert "drawn per round and per MAV" in timeline["note"] and "--mav" in timeline["note"]
    named = [r for _, r in history.received if r.message is not None]
    assert sum(map(sum, timeline["rounds"]["counts"])) == len(named)
    per_mav = {(a, s, k): share for a, s, k, share in timeline["rounds"]["delivered"]}
    assert all(0 <= share <= 1 for share in per_mav.values())
    assert runview.summary(view)["detail"] is False


def _versioned(src: Path, dst: Path, version: int) -> None:
    contents = recording.read(src)
    rec = recording.Recorder(dst, chunked=True)
    meta = dict(contents.metadata[recording.RUN_METADATA], records_version=str(version))
    rec.metadata(recording.RUN_METADATA, meta)
    rec.attach(recording.WORLD_ATTACHMENT, contents.attachments[recording.WORLD_ATTACHMENT], 0)
    for r in contents.records:
        rec.write_raw(rec.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
    rec.close()


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    golden = GOLDENS[-1]
    (tmp_path / "not.mcap").write_text("garbage")
    _versioned(golden, tmp_path / "future.mcap", 99)
    cases = [
        ([str(tmp_path / "missing.mcap")], "no such file"),
        ([str(tmp_path / "not.mcap")], "is not an MCAP file"),
        ([str(tmp_path / "future.mcap"), "-o", str(tmp_path / "f.html")], "version"),
        ([str(golden), "-o", str(golden)], "overwrite its input"),
        ([str(golden), "-o", str(tmp_path / "dir")], "directory"),
        ([str(golden), "--mav", "99", "-o", str(tmp_path / "m.html")], "--mav 99"),
        ([str(golden), "--step", "40", "-o", str(tmp_path / "s.html")], "--step 40"),
    ]
    (tmp_path / "dir").mkdir()
    for argv, said in cases:
        code, out = report(capsys, *argv)
        assert code == 2 and out["kind"] == "error" and said in out["error"], (argv, out)
        assert "\n" not in out["error"]
    assert not (tmp_path / "f.html").exists() and not (tmp_path / "m.html").exists()


def test_a_recording_cut_short_gets_the_page_of_what_it_holds_and_says_what_it_lost(tmp_path, capsys):
    golden = GOLDENS[-1]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(golden.read_bytes()[: golden.stat().st_size // 2])  # within the receptions' chunks
    code, out = report(capsys, str(cut), "-o", str(tmp_path / "cut.html"))
    assert code == 0 and "truncated" in out["warning"]
    data = embedded((tmp_path / "cut.html").read_text())
    assert "truncated" in data["mission"]["warning"]
    assert 0 < out["summary"]["receptions"] < load(golden).received.__len__()


@pytest.mark.parametrize("stop", [OSError(28, "No space left on device"), KeyboardInterrupt()], ids=["full", "ctrl-c"])
def test_a_page_is_written_whole_or_not_at_all(tmp_path, monkeypatch, stop):
    target = tmp_path / "run.html"
    target.write_text("the page before")

    def stopped(*args: object) -> None:
        raise stop

    monkeypatch.setattr(whole.os, "fsync", stopped)  # as the page goes to the disk
    with pytest.raises(WriteError if isinstance(stop, OSError) else KeyboardInterrupt):
        page.write(target, "<html>the new page</html>")
    assert target.read_text() == "the page before"
    assert [p.name for p in tmp_path.iterdir()] == ["run.html"]


def test_a_study_gets_its_page_and_open_opens_it(tmp_path, capsys, monkeypatch):
    opened: list[str] = []
    monkeypatch.setattr("webbrowser.open", opened.append)
    study = RECORDINGS / "figures" / "fig7.csv"
    code, out = report(capsys, str(study), "-o", str(tmp_path / "fig7.html"), "--open")
    assert code == 0 and out["page"] == "study" and out["summary"]["kind"] == "montecarlo"
    assert opened == [(tmp_path / "fig7.html").resolve().as_uri()]
    assert embedded((tmp_path / "fig7.html").read_text())["rows"] == out["summary"]["rows"] == 36
    code, out = report(capsys, str(study), "--mav", "1", "-o", str(tmp_path / "no.html"))
    assert code == 2 and "narrow a run's page" in out["error"]


@pytest.mark.parametrize("verb", ["montecarlo", "sweep"])
def test_a_verb_will_not_write_the_file_its_stdout_goes_to(tmp_path, monkeypatch, verb):
    """`montecarlo --json -o fig.png > fig.json` (and a sweep's folder): refused before anything runs,
    which for a sweep means before it flies (the fast tier would fail the case if it flew)."""
    argv, out = {"montecarlo": (["--n", "5", "--iterations", "2", "-o", str(tmp_path / "fig.png")],
                                tmp_path / "fig.json"),
                 "sweep": (["--runs", "1", "-o", str(tmp_path / "sw")], tmp_path / "sw" / "sweep.json")}[verb]
    out.parent.mkdir(exist_ok=True)
    with open(out, "w") as stdout:
        monkeypatch.setattr(sys, "stdout", stdout)
        code = main([verb, *argv, "--json"])
    assert code == 2
    error = msgspec.json.decode(out.read_bytes())  # one whole object: the error, not two outputs in one file
    assert error["kind"] == "error" and "redirected to it" in error["error"]
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


def test_narrowing_to_nothing_or_to_too_much_is_bad_input(tmp_path, capsys):
    golden = GOLDENS[-1]
    for flag, value, said in (("--mav", "3-1", "names none"), ("--step", ",", "names none"),
                              ("--mav", "0-99999999999", "ids")):
        code, out = report(capsys, str(golden), flag, value, "-o", str(tmp_path / "p.html"))
        assert code == 2 and said in out["error"], out
    assert not (tmp_path / "p.html").exists()


def test_an_unreadable_input_is_one_line(tmp_path, capsys, monkeypatch):
    import builtins

    locked = tmp_path / "locked.mcap"
    locked.write_bytes(GOLDENS[-1].read_bytes())
    real = builtins.open

    def refusing(file, *args, **kwargs):  # as chmod 000 does for anyone but root
        if str(file) == str(locked):
            raise PermissionError(13, "Permission denied")
        return real(file, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refusing)
    code, out = report(capsys, str(locked), "-o", str(tmp_path / "p.html"))
    assert code == 2 and out["error"] == f"cannot read {locked}: Permission denied"


def test_a_page_written_through_a_link_lands_where_it_points(tmp_path, capsys):
    target, link = tmp_path / "pages" / "run.html", tmp_path / "run.html"
    target.parent.mkdir()
    target.write_text("old")
    link.symlink_to(target)
    code, _ = report(capsys, str(GOLDENS[-1]), "-o", str(link))
    assert code == 0 and link.is_symlink() and "geomav-data" in target.read_text()
