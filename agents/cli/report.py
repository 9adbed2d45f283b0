"""geomav report: a run (a recording) or a study (montecarlo, sweep, Figure 7) as one self-contained
HTML page, to read in a browser offline (geomav.present.web)."""

from __future__ import annotations

import argparse
import sys
import time
import webbrowser
from pathlib import Path
from typing import Any

from geomav.cli.args import add_json, id_ranges, writable
from geomav.cli.info import history_of
from geomav.errors import InputError
from geomav.output import Output, dumps

MCAP_MAGIC = b"\x89MCAP0\r\n"


class Report(Output, frozen=True, tag="report"):
    """What `geomav report --json` prints: the page written (page "run" or "study"), its size, how
    long it took, what it shows (summary: as the page counts it) and what the input could not give
    (warning: a recording cut short, say)."""

    input: str
    output: str
    page: str
    bytes: int
    seconds: float
    plotly: str  # the plotly.js the page embeds
    summary: dict[str, Any]
    warning: str | None = None


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write a run or a study as a self-contained HTML page",
                       description="Write one HTML page that opens offline in any browser: for a recording, the "
                                   "mission, a timeline of every message's fate at every receiver (filter by MAV, "
                                   "step, round and fate; zoom; hover for the record), the result beside the "
                                   "paper's model, the fidelity verdict and the check's invariants; for a study "
                                   "(montecarlo or sweep CSV or JSON, Figure 7), its curves and box plots with the "
                                   "exact model beside the emulation.")
    p.add_argument("input", help="a recording (.mcap) or a study's .csv or .json")
    p.add_argument("-o", "--out", help="the page (default: the input's name with .html)")
    p.add_argument("--mav", type=id_ranges, metavar="IDS",
                   help="keep every record of these receiving MAVs only (0-4,7): a large run's full detail")
    p.add_argument("--step", type=id_ranges, metavar="STEPS", help="keep every record of these steps only")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.present.web import page

    source = Path(args.input)
    out = Path(args.out) if args.out else source.with_suffix(".html")
    if not source.is_file():
        raise InputError(f"{'not a file' if source.exists() else 'no such file'}: {source}")
    if out.resolve() == source.resolve():
        raise InputError(f"the page would overwrite its input {source}: give another -o")
    writable(out)
    started = time.perf_counter()
    is_run = _is_recording(source)
    if not is_run and (args.mav is not None or args.step is not None):
        raise InputError("--mav and --step narrow a run's page: give a recording")
    view, summary, warning = _run_view(args) if is_run else _study_view(source)
    size = page.write(out, page.render(view["title"], "run.js" if is_run else "study.js", view))
    report = Report(input=str(source), output=str(out), page="run" if is_run else "study", bytes=size,
                    seconds=round(time.perf_counter() - started, 3), plotly=page.library_version(), summary=summary,
                    warning=warning)
    if args.json:
        print(dumps(report))
    else:
        print(f"wrote {out} ({size / 1e6:.1f} MB, {report.seconds:.1f} s)")  # a warning went to stderr
    if args.open and not webbrowser.open(out.resolve().as_uri()):
        print(f"geomav: no browser to open {out} with", file=sys.stderr)
    return 0


def _is_recording(path: Path) -> bool:
    """Whether a file is an MCAP recording (by its magic; a .mcap that is not one is said so)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from None
    if head != MCAP_MAGIC and path.suffix == ".mcap":
        raise InputError(f"{path} is not an MCAP file")
    return head == MCAP_MAGIC


def _run_view(args: argparse.Namespace) -> tuple[dict, dict, str | None]:
    from geomav.present.web import runview

    history = history_of(args.input)
    view = runview.run_view(history, runview.parse_focus(args.mav, args.step, history))
    return view, runview.summary(view), history.warning


def _study_view(source: Path) -> tuple[dict, dict, str | None]:
    from geomav.present.web import studyview

    view = studyview.study_view(source)
    return view, studyview.summary(view), None
