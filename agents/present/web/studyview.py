"""A study as its page shows it (`geomav report STUDY.csv` or `.json`): a Monte Carlo study's points
(`geomav montecarlo`), a sweep's flown runs (`geomav sweep`) or the authors' Figure 7 (`geomav
montecarlo --figure 7 --p-draw authors`), as the series the page's script (study.js) draws, each
read back from the file alone.

A Monte Carlo study's series are its points split by algorithm and by every setting the file varies;
they are laid out against each numeric setting it varies (n first), so that a study of one n is
drawn against its loss or its liars rather than as a column of dots, and the page can switch.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import msgspec

from geomav.analysis.stats import wilson
from geomav.core.algorithms import NAMES
from geomav.errors import InputError, read_file

Row = dict[str, Any]

MONTECARLO = ("algorithm", "n", "success", "low", "high")  # the columns a Monte Carlo study cannot lack
SWEEP = ("algorithm", "seed", "success", "agreement")  # ... and a sweep
AUTHORS = ("algorithm", "n", "model_rates", "emulation_rates")  # ... and a point of the authors' Figure 7
MONTECARLO_BY = ("loss", "recovery", "liars", "defence", "send")  # the settings a Monte Carlo series is split by
SWEEP_BY = ("loss", "vote", "transport", "recovery", "liars", "defence")  # ... and a sweep's cell
AXES = ("n", "loss", "liars")  # the settings a Monte Carlo series can be drawn against
TEXT = frozenset({"recovery", "defence", "send", "vote", "transport", "run", "failed", "fidelity", "worker",
                  "layout"})  # columns read as text even where they look like numbers (a send of "10")
# numeric columns that are no measure to draw: the settings, the counts and bounds behind success, the models
NOT_MEASURES = frozenset({"algorithm", "n", "loss", "liars", "seed", "missions", "successes", "low", "high",
                          "steps", "step_errors", "exact_success", "paper_success", "channel_exact", "m", "mean_p",
                          "dilation"})
MODELS = (("exact_success", "exact model"), ("paper_success", "paper's model"),
          ("channel_exact", "exact model at the channel's delivery"))


def study_view(path: str | Path) -> dict:
    """Everything the study page draws, from the study's CSV or JSON alone (InputError, one line,
    for any other file)."""
    path = Path(path)
    rows, setup, kind = _read(path)
    if kind == "authors":
        return _authors(path, rows, setup)
    if kind == "sweep":
        return _sweep(path, rows)
    return _montecarlo(path, rows, setup)


def summary(view: dict) -> dict:
    """What `geomav report --json` says of a study page: what it shows, as the page counts it."""
    series = {"montecarlo": lambda: view["plots"][view["x"]]["series"], "authors": lambda: view["panels"],
              "sweep": lambda: view["cells"]}[view["kind"]]()
    return {"kind": view["kind"], "rows": view["rows"], "algorithms": view["algorithms"], "ns": view["ns"],
            "series": len(series), "metrics": view.get("metrics", [])}


def _read(path: Path) -> tuple[list[Row], dict, str]:
    """The file's rows, its setup ({} where it has none) and its kind: montecarlo, sweep or authors."""
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".json"):
        raise InputError(f"{path}: not a study's CSV or JSON (geomav report reads those of montecarlo, sweep, authors)")
    data = read_file(path, "study file")
    if not data.strip():
        raise InputError(f"{path}: the file is empty")
    try:
        text = data.decode("utf-8-sig")  # a spreadsheet's CSV may begin with a byte-order mark
    except UnicodeDecodeError:
        raise InputError(f"{path}: not text, so no study's {suffix[1:].upper()}") from None
    rows, setup = _csv(path, text) if suffix == ".csv" else _json(path, text)
    if not rows:
        raise InputError(f"{path}: the study holds no rows")
    kind = "authors" if "model_rates" in rows[0] else "sweep" if "seed" in rows[0] else "montecarlo"
    needed = {"authors": AUTHORS, "sweep": SWEEP, "montecarlo": MONTECARLO}[kind]
    for i, row in enumerate(rows):
        missing = [c for c in needed if c not in row]
        if missing:
            where = "its columns" if suffix == ".csv" else f"its row {i + 1}"
            raise InputError(f"{path}: not a study's output: {', '.join(missing)} missing from {where}")
    return rows, setup, kind


def _csv(path: Path, text: str) -> tuple[list[Row], dict]:
    try:
        table = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:
        raise InputError(f"{path}: not CSV: {exc}") from None
    head, body = table[0], [r for r in table[1:] if r]
    if any(len(r) != len(head) for r in body):
        raise InputError(f"{path}: not a study's CSV: its rows do not have its header's {len(head)} columns")
    return [{c: _value(c, v) for c, v in zip(head, r, strict=True)} for r in body], {}


def _value(column: str, text: str) -> Any:
    """A CSV cell as the study wrote it: text, a number, a bool, or None for an empty cell."""
    if column in TEXT:
        return text
    if text in ("", "True", "False"):
        return None if text == "" else text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _json(path: Path, text: str) -> tuple[list[Row], dict]:
    try:
        doc = msgspec.json.decode(text)
    except msgspec.DecodeError as exc:
        raise InputError(f"{path}: not JSON: {exc}") from None
    rows = doc.get("runs", doc.get("points")) if isinstance(doc, dict) else None
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        what = doc.get("kind", "no study") if isinstance(doc, dict) else "no study"
        raise InputError(f"{path}: {what}'s JSON, with no points or runs to draw (geomav report reads those of "
                         "montecarlo, sweep, authors)")
    setup = doc.get("setup")
    return rows, setup if isinstance(setup, dict) else {}


def _numbers(path: Path, rows: list[Row], columns: Iterable[str], empty: bool = True) -> None:
    """InputError unless every row's columns hold numbers (or are empty, where empty is allowed)."""
    for column in columns:
        for i, row in enumerate(rows):
            v = row.get(column)
            if not _is_number(v) and (v is not None or not empty):
                raise InputError(f"{path}: row {i + 1}'s {column} is {'empty' if v is None else repr(v)}, "
                                 "not a number")


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _name(algorithm: Any) -> str:
    return f"{algorithm}: {NAMES[algorithm]}" if algorithm in NAMES else str(algorithm)


def _label(group: dict) -> str:
    """A group's settings as a legend says them: 'loss 0.2 · recovery pull'."""
    return " · ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in group.items())


def _varying(rows: list[Row], columns: Sequence[str]) -> list[str]:
    return [c for c in columns if len({repr(r.get(c)) for r in rows}) > 1]


def _distinct(rows: list[Row], column: str) -> list:
    return sorted({r[column] for r in rows if r.get(column) is not None}, key=lambda v: (str(type(v)), v))


def _measures(rows: list[Row], first: str) -> list[str]:
    """The numeric columns worth a plot, first the given one: no setting, count or model, not all 0."""
    numeric = [c for c in rows[0] if c not in NOT_MEASURES and c not in TEXT and
               all(v is None or _is_number(v) for v in (r.get(c) for r in rows)) and any(r.get(c) for r in rows)]
    return [first, *(c for c in numeric if c != first)]


def _groups(rows: list[Row], columns: Sequence[str]) -> list[tuple[dict, list[Row]]]:
    """The rows split by algorithm and the columns, in the file's order."""
    out: dict[str, tuple[dict, list[Row]]] = {}
    for r in rows:
        group = {c: r.get(c) for c in columns}
        out.setdefault(repr((r["algorithm"], group)), ({"algorithm": r["algorithm"], **group}, []))[1].append(r)
    return list(out.values())


def _montecarlo(path: Path, rows: list[Row], setup: dict) -> dict:
    _numbers(path, rows, ("n", "success", "low", "high"), empty=False)
    _numbers(path, rows, ("exact_success", "paper_success"))
    by = _varying(rows, MONTECARLO_BY)
    numeric = [c for c in AXES if c in rows[0] and (c == "n" or c in by)]
    _numbers(path, rows, numeric)
    axes = [c for c in numeric if len(_distinct(rows, c)) > 1 and all(r.get(c) is not None for r in rows)] or ["n"]
    x = max(axes, key=lambda c: len(_distinct(rows, c)))  # the first of the most values: n on a tie
    metrics = _measures(rows, "success")
    varying = _varying(rows, ("n", *by))
    return {"kind": "montecarlo", "title": f"geomav study {path.stem}: mission success, emulation and models",
            "path": str(path), "setup": setup, "rows": len(rows), "algorithms": _distinct(rows, "algorithm"),
            "ns": _distinct(rows, "n"), "by": by, "metrics": metrics, "x": x,
            "plots": {a: _plot(rows, a, [c for c in varying if c != a], metrics) for a in axes}}


def _plot(rows: list[Row], x: str, by: list[str], metrics: list[str]) -> dict:
    """The series against x, one per algorithm and value of the by columns, and the models' curves
    (a curve several series share drawn once)."""
    series: list[dict] = []
    curves: dict[str, dict] = {}
    for group, members in _groups(rows, by):
        members = sorted(members, key=lambda r: r[x])
        settings = {k: v for k, v in group.items() if k != "algorithm"}
        name = " · ".join(filter(None, (_name(group["algorithm"]), _label(settings))))
        xs = [r[x] for r in members]
        series.append({"name": name, "algorithm": group["algorithm"], "group": settings, "x": xs,
                       "low": [r["low"] for r in members], "high": [r["high"] for r in members],
                       "y": {m: [r.get(m) for r in members] for m in metrics}})
        for column, model in MODELS:
            ys = [r.get(column) for r in members]
            if any(v is not None for v in ys):
                key = repr((group["algorithm"], model, xs, ys))
                curves.setdefault(key, {"model": model, "algorithm": group["algorithm"], "x": xs, "y": ys,
                                        "groups": []})["groups"].append(settings)
    models = []
    for c in curves.values():  # named by the settings its series share
        shared = _shared(c.pop("groups"))
        models.append({**c, "name": " · ".join(filter(None, (_name(c["algorithm"]), _label(shared), c["model"])))})
    return {"x": x, "series": series, "models": models}


def _shared(groups: list[dict]) -> dict:
    """The settings every one of the groups has alike."""
    return {k: v for k, v in groups[0].items() if all(g[k] == v for g in groups)}


def _authors(path: Path, rows: list[Row], setup: dict) -> dict:
    _numbers(path, rows, ("n",), empty=False)
    _numbers(path, rows, ("success", "low", "high", "exact"))
    panels = []
    for group, members in _groups(rows, ()):
        members = sorted(members, key=lambda r: r["n"])
        first = members[0]
        for r in members:
            rates = (r["model_rates"], r["emulation_rates"])
            if not all(isinstance(x, list) and all(_is_number(v) for v in x) for x in rates):
                raise InputError(f"{path}: algorithm {group['algorithm']}, n {r['n']}: rates that are no numbers")
        panels.append({"algorithm": group["algorithm"], "name": _name(group["algorithm"]), "m": first.get("m"),
                       "q": first.get("q"), "t": first.get("t"), "n": [r["n"] for r in members],
                       "model_rates": [r["model_rates"] for r in members],
                       "emulation_rates": [r["emulation_rates"] for r in members],
                       "flown": [bool(r.get("steps")) for r in members],
                       "success": [r.get("success") for r in members], "low": [r.get("low") for r in members],
                       "high": [r.get("high") for r in members], "exact": [r.get("exact") for r in members]})
    return {"kind": "authors", "title": f"geomav study {path.stem}: Figure 7 as the authors simulated it",
            "path": str(path), "setup": setup, "rows": len(rows), "algorithms": _distinct(rows, "algorithm"),
            "ns": _distinct(rows, "n"), "panels": panels}


def _sweep(path: Path, rows: list[Row]) -> dict:
    """Per cell (algorithm and the settings the sweep varies): each flown run's measures, and the
    share of them that succeeded (a run that failed to fly counted apart, as the sweep counts it)."""
    flown = [r for r in rows if not r.get("failed")]
    if not flown:
        raise InputError(f"{path}: every run of this sweep failed to fly: nothing to draw")
    metrics = _measures(flown, "agreement")
    _numbers(path, rows, metrics)
    by = _varying(rows, SWEEP_BY)
    cells = []
    for group, members in _groups(rows, by):
        ok = [r for r in members if not r.get("failed")]
        wins = sum(bool(r["success"]) for r in ok)
        low, high = wilson(wins, len(ok))
        settings = {k: v for k, v in group.items() if k != "algorithm"}
        cells.append({"name": " · ".join(filter(None, (_name(group["algorithm"]), _label(settings)))),
                      "algorithm": group["algorithm"], "group": settings, "label": _label(settings) or "every run",
                      "runs": len(ok), "failed": len(members) - len(ok), "successes": wins,
                      "success": wins / len(ok) if ok else None, "low": low, "high": high,
                      "seeds": [r["seed"] for r in ok], "values": {m: [r.get(m) for r in ok] for m in metrics}})
    return {"kind": "sweep", "title": f"geomav study {path.stem}: flown runs, per cell", "path": str(path),
            "setup": {}, "rows": len(rows), "failed": len(rows) - len(flown),
            "algorithms": _distinct(rows, "algorithm"), "ns": [], "by": by, "metrics": metrics, "cells": cells}
