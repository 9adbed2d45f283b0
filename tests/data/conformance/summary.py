"""The summary a reader of a geomav recording must derive from it (docs/recordings.md, "The
conformance kit"): computed here from the MCAP records and their JSON alone, as read.mjs computes it
with mcap's TypeScript reader. `python tests/data/conformance/summary.py` writes each golden's."""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

from geomav.bus.io.recording import Reader

KIT = Path(__file__).parent
GOLDENS = KIT.parents[2] / "recordings"


def summary(path: Path) -> dict:
    """What any reader finds in the recording: its channels (schema, encodings, records, first and
    last log time, as strings of nanoseconds), metadata and attachments by name, the run, and three
    counts read from the records' JSON."""
    reader = Reader(path)
    channels: dict[str, dict] = {}
    decisions, fates, kinds = Counter(), Counter(), Counter()
    for r in reader:
        c = channels.setdefault(r.topic, {"schema": r.schema, "records": 0, "first_ns": r.log_time,
                                          "last_ns": r.log_time})
        c["records"] += 1
        c["first_ns"], c["last_ns"] = min(c["first_ns"], r.log_time), max(c["last_ns"], r.log_time)
        if r.topic in ("/geomav/decision", "/geomav/received", "/geomav/sent"):
            record = json.loads(r.data)
            if r.topic == "/geomav/decision":
                decisions[str(record["step"])] += 1
            elif r.topic == "/geomav/received":
                fates[record["fate"]] += 1
            else:
                kinds[record["message"]["kind"]] += 1
    run = {name: json.loads(value) for name, value in reader.metadata["geomav.run"].items()}
    return {
        "records": sum(c["records"] for c in channels.values()),
        "run": run["run"], "records_version": run.get("records_version", 1),
        "metadata": sorted(reader.metadata), "attachments": sorted(reader.attachments),
        "channels": {topic: {**c, "first_ns": str(c["first_ns"]), "last_ns": str(c["last_ns"])}
                     for topic, c in sorted(channels.items())},
        "decisions_by_step": dict(sorted(decisions.items(), key=lambda kv: int(kv[0]))),
        "fates": dict(sorted(fates.items())), "sent_by_kind": dict(sorted(kinds.items())),
    }


def goldens() -> list[Path]:
    return sorted(GOLDENS.glob("golden-v*.mcap"), key=lambda p: int(p.stem.removeprefix("golden-v")))


def schemas() -> dict[str, dict]:
    """Every record's JSON Schema, by schema name, as this records version writes it (each channel
    of a recording carries its own)."""
    from geomav.bus.records import SCHEMA_NAMES, schema_of

    return {name: json.loads(schema_of(t)) for t, name in sorted(SCHEMA_NAMES.items(), key=lambda kv: kv[1])}


if __name__ == "__main__":
    for name, schema in schemas().items():
        (KIT / "schemas").mkdir(exist_ok=True)
        (KIT / "schemas" / f"{name}.json").write_text(json.dumps(schema, indent=1) + "\n")
    for golden in goldens():
        out = KIT / "summaries" / f"{golden.stem}.json"
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(summary(golden), indent=1) + "\n")
        print(f"wrote {out}", file=sys.stderr)
