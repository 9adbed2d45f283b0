"""geomav report on a study: the page's data read back from every kind of study output in
recordings/figures (Monte Carlo CSV and JSON, the authors' Figure 7, sweeps), checked against the
files read here directly, its summary, bad input, and the page that carries it."""

from __future__ import annotations

import base64
import csv
import gzip
import json
import re
from collections import defaultdict
from pathlib import Path

import msgspec
import pytest

from geomav.analysis.stats import wilson
from geomav.errors import InputError
from geomav.present.web import page
from geomav.present.web.studyview import study_view, summary

pytestmark = pytest.mark.fast
FIGURES = Path(__file__).parent.parent / "recordings" / "figures"
MONTECARLO = ["fig7", "fig7_loss", "fig7_p04", "recovery", "liars", "channel-study"]
SWEEPS = ["sweep", "transport", "recovery_swarm", "liars_swarm"]
TEXT = {"recovery", "defence", "send", "vote", "transport"}


def rows_of(name: str) -> list[dict]:
    with open(FIGURES / f"{name}.csv", newline="") as f:
        return list(csv.DictReader(f))


def num(text: str) -> float | None:
    return None if text == "" else float(text)


def key(row: dict, columns: list[str]) -> tuple:
    """A CSV row's group as the page names it: its algorithm and the columns' values."""
    return (int(row["algorithm"]), *(row[c] if c in TEXT else num(row[c]) for c in columns))


def series_key(s: dict, columns: list[str]) -> tuple:
    return (s["algorithm"], *(s["group"][c] for c in columns))


@pytest.mark.parametrize("name", MONTECARLO)
def test_a_montecarlo_csv_gives_one_series_per_algorithm_and_varied_setting_holding_every_point(name):
    rows, view = rows_of(name), study_view(FIGURES / f"{name}.csv")
    varied = [c for c in ("n", "loss", "recovery", "liars", "defence", "send") if c in rows[0]
              and len({r[c] for r in rows}) > 1]
    assert view["kind"] == "montecarlo" and view["rows"] == len(rows)
    assert view["by"] == [c for c in varied if c != "n"]
    for x, plot in view["plots"].items():
        by = [c for c in varied if c != x]
        expected = defaultdict(list)
        for r in rows:
            expected[key(r, by)].append((num(r[x]), num(r["success"]), num(r["low"]), num(r["high"])))
        got = {series_key(s, by): list(zip(s["x"], s["y"]["success"], s["low"], s["high"], strict=True))
               for s in plot["series"]}
        assert got == {k: sorted(v) for k, v in expected.items()}
        assert all(s["x"] == sorted(s["x"]) for s in plot["series"])


def test_fig7_is_drawn_against_n_with_each_algorithms_exact_and_paper_model():
    rows, view = rows_of("fig7"), study_view(FIGURES / "fig7.csv")
    assert view["x"] == "n" and list(view["plots"]) == ["n"] and view["by"] == []
    assert view["algorithms"] == [1, 2, 3, 4] and view["ns"] == list(range(10, 100, 10))
    plot = view["plots"]["n"]
    assert [s["name"] for s in plot["series"]] == ["1: single indicator", "2: hierarchical", "3: flat", "4: threshold"]
    models = {(m["algorithm"], m["model"]): dict(zip(m["x"], m["y"], strict=True)) for m in plot["models"]}
    assert len(models) == len(plot["models"]) == 8
    for r in rows:
        assert models[(int(r["algorithm"]), "exact model")][int(r["n"])] == float(r["exact_success"])
        assert models[(int(r["algorithm"]), "paper's model")][int(r["n"])] == float(r["paper_success"])


def test_the_measures_are_the_numeric_per_step_columns_that_are_not_all_zero_success_first():
    fig7, channel = study_view(FIGURES / "fig7.csv"), study_view(FIGURES / "channel-study.csv")
    assert fig7["metrics"] == ["success", "sent_per_step", "bytes_per_step"]  # requests, replies, rounds: all 0
    assert {"airtime_s_per_step", "share_delivery", "collided_per_step"} <= set(channel["metrics"])
    assert not {"n", "loss", "low", "high", "missions", "exact_success", "channel_exact", "mean_p"} & set(
        channel["metrics"])  # a model, drawn beside the emulation, not a measure of it
    rows = rows_of("channel-study")
    by = ["recovery", "send"]
    for s in channel["plots"]["n"]["series"]:
        mine = sorted((r for r in rows if key(r, by) == series_key(s, by)), key=lambda r: int(r["n"]))
        assert s["y"]["airtime_s_per_step"] == [float(r["airtime_s_per_step"]) for r in mine]
        assert s["y"]["share_delivery"] == [float(r["share_delivery"]) for r in mine]
    assert {s["group"]["send"] for s in channel["plots"]["n"]["series"]} == {"0", "10", "tdma:1"}  # text, as in JSON


def test_on_the_channel_the_exact_model_at_the_measured_delivery_is_drawn_beside_the_emulation():
    channel = study_view(FIGURES / "channel-study.csv")
    models = [m for m in channel["plots"]["n"]["models"] if m["model"] == "exact model at the channel's delivery"]
    rows = rows_of("channel-study")
    drawn = {(m["algorithm"], x, y) for m in models for x, y in zip(m["x"], m["y"], strict=True)}
    assert {(int(r["algorithm"]), int(r["n"]), float(r["channel_exact"])) for r in rows} == drawn
    assert len(models) < len(channel["plots"]["n"]["series"])  # a curve several series share is drawn once


def test_a_study_of_one_n_is_drawn_against_what_it_varies():
    recovery, liars = study_view(FIGURES / "recovery.csv"), study_view(FIGURES / "liars.csv")
    assert recovery["x"] == "loss" and list(recovery["plots"]) == ["loss"] and recovery["ns"] == [9]
    assert len(recovery["plots"]["loss"]["series"]) == 4 * 4  # algorithms x recoveries
    assert liars["x"] == "liars" and list(liars["plots"]) == ["n", "liars"]
    assert {tuple(s["group"]) for s in liars["plots"]["liars"]["series"]} == {("n", "defence")}


def test_a_model_is_drawn_only_where_the_study_has_it_and_once_for_the_series_that_share_it():
    plot = study_view(FIGURES / "fig7_loss.csv")["plots"]["n"]
    assert len(plot["series"]) == 12 and len(plot["models"]) == 8  # the models are for no loss alone
    assert all(m["name"].endswith(m["model"]) and "loss 0" in m["name"] for m in plot["models"])
    liars = study_view(FIGURES / "liars.csv")["plots"]["liars"]
    assert len(liars["models"]) == 4 * 2 * 2  # per algorithm and n, both defences sharing one
    assert all("defence" not in m["name"] for m in liars["models"])


@pytest.mark.parametrize("name", ["fig7", "fig7_loss", "recovery", "liars", "channel-study"])
def test_a_montecarlo_json_gives_the_same_page_as_its_csv_and_its_setup(name):
    from_csv, from_json = study_view(FIGURES / f"{name}.csv"), study_view(FIGURES / f"{name}.json")
    setup = json.loads((FIGURES / f"{name}.json").read_text())["setup"]
    assert from_csv["setup"] == {} and from_json["setup"] == setup
    for k in ("kind", "rows", "algorithms", "ns", "by", "metrics", "x", "plots"):
        assert from_json[k] == from_csv[k], k


def test_the_authors_figure7_gives_a_panel_per_algorithm_of_the_model_and_emulation_rates():
    doc = json.loads((FIGURES / "fig7_authors.json").read_text())
    view = study_view(FIGURES / "fig7_authors.json")
    assert view["kind"] == "authors" and view["rows"] == len(doc["points"]) == 36
    assert [p["algorithm"] for p in view["panels"]] == [1, 2, 3, 4] and view["setup"] == doc["setup"]
    for p in view["panels"]:
        mine = sorted((pt for pt in doc["points"] if pt["algorithm"] == p["algorithm"]), key=lambda pt: pt["n"])
        assert p["n"] == [pt["n"] for pt in mine] == doc["setup"]["ns"]
        assert p["model_rates"] == [pt["model_rates"] for pt in mine]
        assert p["emulation_rates"] == [pt["emulation_rates"] for pt in mine]
        assert p["exact"] == [pt["exact"] for pt in mine] and p["m"] == mine[0]["m"]
        assert p["success"] == [pt["success"] for pt in mine] and all(p["flown"])
    assert summary(view) == {"kind": "authors", "rows": 36, "algorithms": [1, 2, 3, 4],
                             "ns": doc["setup"]["ns"], "series": 4, "metrics": []}


@pytest.mark.parametrize("name", SWEEPS)
def test_a_sweep_gives_each_cells_flown_runs_and_its_success_rate(name):
    rows, view = rows_of(name), study_view(FIGURES / f"{name}.csv")
    by = [c for c in ("loss", "vote", "transport", "recovery", "liars", "defence") if c in rows[0]
          and len({r[c] for r in rows}) > 1]
    assert view["kind"] == "sweep" and view["by"] == by and view["rows"] == len(rows) and view["failed"] == 0
    assert view["metrics"][0] == "agreement"
    assert {"reached", "correct_steps", "delivered_per_step"} <= set(view["metrics"])
    cells = defaultdict(list)
    for r in rows:
        cells[key(r, by)].append(r)
    assert {series_key(c, by) for c in view["cells"]} == set(cells)
    for c in view["cells"]:
        mine = cells[series_key(c, by)]
        wins = sum(r["success"] == "True" for r in mine)
        assert c["values"]["agreement"] == [float(r["agreement"]) for r in mine]
        assert c["values"]["reached"] == [int(r["reached"]) for r in mine]
        assert c["seeds"] == [int(r["seed"]) for r in mine] and c["runs"] == len(mine)
        assert (c["successes"], c["success"]) == (wins, wins / len(mine))
        assert (c["low"], c["high"]) == wilson(wins, len(mine))
    algorithms = sorted({int(r["algorithm"]) for r in rows})
    assert summary(view) == {"kind": "sweep", "rows": len(rows), "algorithms": algorithms, "ns": [],
                             "series": len(cells), "metrics": view["metrics"]}


def test_a_sweep_json_gives_the_same_cells_as_its_csv():
    from_csv, from_json = study_view(FIGURES / "transport.csv"), study_view(FIGURES / "transport.json")
    assert from_json["cells"] == from_csv["cells"] and from_json["metrics"] == from_csv["metrics"]


def test_a_sweep_leaves_out_the_runs_that_failed_to_fly(tmp_path):
    lines = (FIGURES / "sweep.csv").read_text().splitlines()
    head = lines[0].split(",")
    broken = lines[1].split(",")
    broken[head.index("failed")] = "the agents did not start"
    path = tmp_path / "sweep.csv"
    path.write_text("\n".join([lines[0], ",".join(broken), *lines[2:]]) + "\n")
    view = study_view(path)
    assert view["failed"] == 1 and view["rows"] == 288
    first = view["cells"][0]
    assert (first["runs"], first["failed"]) == (7, 1) and len(first["values"]["agreement"]) == 7


def test_the_summary_counts_what_the_page_shows():
    assert summary(study_view(FIGURES / "fig7.csv")) == {
        "kind": "montecarlo", "rows": 36, "algorithms": [1, 2, 3, 4], "ns": list(range(10, 100, 10)), "series": 4,
        "metrics": ["success", "sent_per_step", "bytes_per_step"]}
    liars = summary(study_view(FIGURES / "liars.json"))
    assert (liars["rows"], liars["ns"], liars["series"]) == (152, [10, 30], 16)


def bad(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("name, data, says", [
    ("points.csv", b"algorithm,n,loss\n1,10,0.0\n", "low, high missing from its columns"),  # no success either
    ("points.csv", b"", "empty"),
    ("points.csv", b"\n  \n", "empty"),
    ("points.csv", b"algorithm,n,success,low,high\n", "no rows"),
    ("points.csv", b"algorithm,n,success,low,high\n1,10,most,0.1,0.9\n", "success is 'most', not a number"),
    ("points.csv", b"algorithm,n,success,low,high\n1,10,0.5\n", "header's 5 columns"),
    ("points.csv", b"algorithm,n,success,low,high\n1,,0.5,0.1,0.9\n", "row 1's n is empty, not a number"),
    ("points.json", b"{\"points\": [{\"algorithm\": 1, \"n\": 10, \"model_rates\": 0.9, \"emulation_rates\": []}]}",
     "rates that are no numbers"),
    ("points.csv", (FIGURES / "fig7.png").read_bytes(), "not text"),
    ("points.json", b"{\"kind\": \"montecarlo\", ", "not JSON"),
    ("points.json", b"[1, 2]", "no points or runs"),
    ("points.json", b"{\"kind\": \"sweep\", \"cells\": []}", "sweep's JSON, with no points or runs"),
    ("points.json", b"{\"kind\": \"montecarlo\", \"points\": [{\"algorithm\": 1}]}", "missing from its row 1"),
])
def test_a_file_that_is_no_study_is_an_input_error_of_one_line(tmp_path, name, data, says):
    path = bad(tmp_path, name, data)
    with pytest.raises(InputError) as caught:
        study_view(path)
    assert says in str(caught.value) and "\n" not in str(caught.value) and str(path) in str(caught.value)


def test_a_png_a_missing_file_and_a_folder_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="not a study's CSV or JSON"):
        study_view(FIGURES / "fig7.png")
    with pytest.raises(InputError, match="cannot read study file"):
        study_view(tmp_path / "gone.csv")
    (tmp_path / "folder.csv").mkdir()
    with pytest.raises(InputError, match="cannot read study file"):
        study_view(tmp_path / "folder.csv")


def embedded(html: str) -> dict:
    """The data a page carries, unpacked as its script unpacks it."""
    packed = re.search(r'<script type="application/gzip" id="geomav-data">([^<]*)</script>', html)
    assert packed is not None
    return msgspec.json.decode(gzip.decompress(base64.b64decode(packed.group(1))))


@pytest.mark.parametrize("name", ["fig7.csv", "fig7_authors.json", "sweep.csv"])
def test_the_page_carries_the_study_script_and_its_data(tmp_path, name):
    view = study_view(FIGURES / name)
    html = page.render(view["title"], "study.js", view)
    script = (Path(page.__file__).parent / "study.js").read_text(encoding="utf-8")
    assert script in html and "function draw(data)" in script
    assert f"<title>{view['title']}</title>" in html
    assert embedded(html) == msgspec.json.decode(msgspec.json.encode(view))
    assert page.write(tmp_path / "study.html", html) == len(html.encode())
