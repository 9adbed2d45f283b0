"""The report's pages in a real browser (the browser tier): Debian's Chromium, headless, driven by
Playwright (no browser download: launched from the system's executable). A page loads from its file
with no console error and no network request, shows the numbers the recording holds, redraws on a
filter, and is not blank."""

from __future__ import annotations

import io
import shutil
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from geomav.analysis.history import load
from geomav.present.web import page, runview, studyview

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = [pytest.mark.browser, pytest.mark.skipif(CHROMIUM is None, reason="no chromium on the PATH")]
RECORDINGS = Path(__file__).parent.parent / "recordings"
GOLDEN = RECORDINGS / "golden-v14.mcap"  # the shared channel, repeat:2: losses by cause, recoveries
LOAD_S = 30


class Opened:
    """A page open in the browser, with what it logged and asked the network for."""

    def __init__(self, browser, path: Path) -> None:
        self.page = browser.new_page(viewport={"width": 1280, "height": 900})
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.resolve().as_uri())
        self.page.wait_for_selector(f"body[{page.READY}], body[{page.FAILED}]", timeout=LOAD_S * 1000)
        assert self.page.get_attribute("body", page.FAILED) is None, self.page.get_attribute("body", page.FAILED)

    def count(self, name: str) -> int:
        return int(self.page.inner_text(f'[data-count="{name}"]').replace(",", ""))

    def drawn(self, selector: str) -> int:
        return int(self.page.get_attribute(selector, "data-drawn") or -1)

    def offline(self, path: Path) -> None:
        assert self.errors == []
        assert self.requests == [path.resolve().as_uri()]


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield chromium
        chromium.close()


def _written(tmp_path: Path, view: dict, script: str) -> Path:
    out = tmp_path / "page.html"
    page.write(out, page.render(view["title"], script, view))
    return out


def shown(browser, tmp_path: Path, view: dict, script: str) -> Opened:
    """The page of view written and open, having drawn offline: no error, no request but its file."""
    path = _written(tmp_path, view, script)
    opened = Opened(browser, path)
    opened.offline(path)
    return opened


def not_blank(png: bytes) -> int:
    """How many colours a screenshot holds (a blank page: one)."""
    from PIL import Image

    return len(Image.open(io.BytesIO(png)).convert("RGB").getcolors(1 << 24) or ())


def test_a_run_page_opens_offline_and_shows_what_the_recording_holds(browser, tmp_path):
    history = load(GOLDEN)
    opened = shown(browser, tmp_path, runview.run_view(history), "run.js")
    named = [r for _, r in history.received if r.message is not None]
    assert opened.count("mavs") == history.world.n
    assert opened.count("steps") == len(history.world.steps)
    assert opened.count("decisions") == len(history.decisions)
    assert opened.count("receptions") == len(named)
    for outcome, n in Counter(runview.outcome(r) for r in named).items():
        assert opened.count(f"outcome:{outcome}") == n
    assert not_blank(opened.page.screenshot(full_page=True)) > 50


@pytest.mark.parametrize("version", [1, 5, 6, 11], ids=lambda v: f"v{v}")
def test_the_oldest_and_the_most_varied_recordings_draw_without_an_error(browser, tmp_path, version):
    """v1 (no inliers, no flights), v5 (pulls), v6 (the nemesis, --secure), v11 (recovered from its parts)."""
    history = load(RECORDINGS / f"golden-v{version}.mcap")
    opened = shown(browser, tmp_path, runview.run_view(history), "run.js")
    assert opened.count("decisions") == len(history.decisions)
    assert opened.drawn("#timeline-plot") == sum(1 for _, r in history.received if r.message is not None)


def test_the_map_shows_one_step_at_a_time(browser, tmp_path):
    history = load(GOLDEN)
    path = _written(tmp_path, runview.run_view(history), "run.js")
    opened = Opened(browser, path)
    everything = opened.drawn("#map")
    opened.page.select_option("#f-map-step", "2")
    one = opened.drawn("#map")
    places = sum(len(s.places) + sum(len(p.decoys) for p in s.places) for s in history.world.steps if s.index == 2)
    assert places < one < everything
    opened.page.select_option("#f-map-step", "all")
    assert opened.drawn("#map") == everything


def test_a_filter_redraws_the_timeline(browser, tmp_path):
    history = load(GOLDEN)
    path = _written(tmp_path, runview.run_view(history), "run.js")
    opened = Opened(browser, path)
    named = [r for _, r in history.received if r.message is not None]
    assert opened.drawn("#timeline-plot") == len(named)  # every step at once: a small run
    opened.page.select_option("#f-step", "2")
    at_step = [r for r in named if r.message is not None and r.message.step == 2]
    assert opened.drawn("#timeline-plot") == len(at_step)
    opened.page.uncheck('#f-fates input[data-outcome="delivered"]')
    assert opened.drawn("#timeline-plot") == sum(runview.outcome(r) != "delivered" for r in at_step)
    opened.page.select_option("#f-mav", "3")
    assert opened.drawn("#timeline-plot") == sum(runview.outcome(r) != "delivered" and r.agent == 3 for r in at_step)
    assert opened.errors == []


def test_a_large_run_is_drawn_per_round_and_says_so(browser, tmp_path, monkeypatch):
    history = load(GOLDEN)
    monkeypatch.setattr(runview, "DETAIL", 100)
    opened = shown(browser, tmp_path, runview.run_view(history), "run.js")
    assert "drawn per round and per MAV" in opened.page.inner_text("#aggregated")
    assert opened.drawn("#timeline-plot") == sum(1 for _, r in history.received if r.message is not None)
    assert opened.page.locator("#timeline-heat .main-svg").count() > 0


FIGURES = RECORDINGS / "figures"


def _rows(csv_path: Path) -> list[dict]:
    import csv

    with open(csv_path, newline="") as f:
        return list(csv.DictReader(f))


def _y_title(opened: Opened) -> str:
    return opened.page.text_content("#study-plot .g-ytitle") or ""


def test_a_montecarlo_study_page_opens_offline_and_redraws_another_measure(browser, tmp_path):
    source = FIGURES / "channel-study.csv"
    opened = shown(browser, tmp_path, studyview.study_view(source), "study.js")
    rows = _rows(source)
    assert opened.count("points") == len(rows)
    series = {(r["algorithm"], r["recovery"], r["send"]) for r in rows}
    assert opened.count("series") == len(series)
    assert opened.drawn("#study-plot") > len(series)  # the series, then the models beside them
    assert "success" in _y_title(opened)
    opened.page.select_option("#f-metric", "airtime_s_per_step")
    assert "airtime" in _y_title(opened)
    assert opened.drawn("#study-plot") == len(series)  # the models are of success alone
    assert opened.errors == [] and not_blank(opened.page.screenshot(full_page=True)) > 50


def test_a_sweep_and_the_published_figure_7_open_offline(browser, tmp_path):
    sweep = FIGURES / "sweep.csv"
    opened = shown(browser, tmp_path, studyview.study_view(sweep), "study.js")
    rows = _rows(sweep)
    assert opened.count("runs") == len(rows)
    assert opened.count("cells") == len({(r["algorithm"], r["loss"], r["vote"]) for r in rows})
    authors = FIGURES / "fig7_authors.json"
    opened = shown(browser, tmp_path, studyview.study_view(authors), "study.js")
    assert opened.count("points") == len(msgspec.json.decode(authors.read_bytes())["points"])
    assert opened.page.locator("#study-plot .boxlayer .trace").count() > 0  # the published box plots
