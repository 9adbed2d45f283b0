"""Benchmark: `geomav report` of a run, its size and how long it takes to write, and how long the page
takes to open in Chromium (its load event, then drawn), against the aims of the report's issue: the
run of `swarm --n 30 --algorithm 3 --k 8` in <= 5 MB and <= 5 s; the n = 90 run (450 000 records)
in <= 20 s and <= 25 MB, opening in <= 5 s.

    python tests/benchmarks/bench_report.py [--n 30,90] [--recording RUN.mcap ...] [--screenshot PNG] [--smoke]

Without --recording it flies each `geomav swarm --n N --algorithm 3` first (k 8 at 30, m 5 and k 11 at
90: a minute or two). --smoke reports the golden v14 recording instead. --screenshot saves the
first page's timeline as Chromium shows it (the README's picture, recordings/figures/report.png: the
README's demo run, `--recording recordings/demo.mcap`).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _smoke import check, parse

GOLDEN = Path(__file__).resolve().parents[2] / "recordings" / "golden-v14.mcap"
SWARMS = {30: ["--k", "8"], 90: ["--m", "5", "--k", "11"]}
AIMS = {"n30": (5e6, 5.0), "n90": (25e6, 20.0)}  # the flown runs' page: at most these bytes and seconds
OPEN_AIM_S = 5.0  # to the load event


def aim(name: str, value: float, most: float, unit: str) -> str:
    return f"{value:.2f} {unit} (aim <= {most:g}: {'met' if value <= most else 'NOT MET'})" if name in AIMS \
        else f"{value:.2f} {unit}"


def flown(n: int, where: Path) -> Path:
    out = where / f"n{n}.mcap"
    subprocess.run([sys.executable, "-m", "geomav.cli", "swarm", "--n", str(n), "--algorithm", "3",
                    *SWARMS.get(n, []), "--out", str(out)], check=True, capture_output=True, timeout=900)
    return out


def written(recording: Path, where: Path) -> tuple[Path, float, int]:
    out = where / (recording.stem + ".html")
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "geomav.cli", "report", str(recording), "-o", str(out)], check=True,
                   capture_output=True, timeout=600)
    return out, time.perf_counter() - started, out.stat().st_size


def opened(browser, page: Path, screenshot: Path | None) -> tuple[float, float, list[str]]:
    """Seconds to the load event, then to drawn; the console's errors."""
    tab = browser.new_page(viewport={"width": 1280, "height": 900})
    errors: list[str] = []
    tab.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    tab.on("pageerror", lambda e: errors.append(str(e)))
    started = time.perf_counter()
    tab.goto(page.as_uri(), wait_until="load")
    loaded = time.perf_counter() - started
    tab.wait_for_selector("body[data-ready], body[data-failed]", timeout=60_000)
    drawn = time.perf_counter() - started
    failed = tab.get_attribute("body", "data-failed")
    if screenshot is not None:
        tab.locator("#timeline").screenshot(path=str(screenshot))
    tab.close()
    return loaded, drawn, errors + ([failed] if failed else [])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", default="30,90", help="swarm sizes to fly and report (without --recording)")
    parser.add_argument("--recording", type=Path, nargs="*", help="report these instead of flying swarms")
    parser.add_argument("--screenshot", type=Path, help="save the first page's timeline as Chromium shows it")
    args = parse(parser, recording=[GOLDEN])
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    with tempfile.TemporaryDirectory() as tmp:
        where = Path(tmp)
        recordings = args.recording or [flown(int(n), where) for n in args.n.split(",")]
        pages = []
        for recording in recordings:
            page, took, size = written(recording, where)
            check(size, f"no page written for {recording}")
            name, (most_bytes, most_s) = recording.stem, AIMS.get(recording.stem, (0, 0))
            print(f"{recording.name}: {recording.stat().st_size / 1e6:.1f} MB recording -> page "
                  f"{aim(name, size / 1e6, most_bytes / 1e6, 'MB')} in {aim(name, took, most_s, 's')}")
            pages.append(page)
        if chromium is None:
            print("  no chromium on the PATH: the pages were not opened")
            return
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
            for i, page in enumerate(pages):
                loaded, drawn, errors = opened(browser, page, args.screenshot if i == 0 else None)
                check(not errors, f"{page.name} did not draw cleanly: {errors[:3]}")
                print(f"{page.name}: load event {aim(page.stem, loaded, OPEN_AIM_S, 's')}, drawn {drawn:.2f} s in "
                      "Chromium")
            browser.close()


if __name__ == "__main__":
    main()
