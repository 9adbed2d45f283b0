"""A recording read back as history: the run's parameters, its world and every typed record."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import msgspec

from geomav.bus import recording
from geomav.bus.messages import SCHEMA_VERSION
from geomav.bus.records import RECORDS_VERSION, Decision, Lifecycle, LocationFix, Received, Sent
from geomav.worldgen import World, WorldError
from geomav.worldgen.model import decode_world


class History(msgspec.Struct):
    path: str
    params: dict[str, object]
    world: World
    sent: list[tuple[int, Sent]]
    received: list[tuple[int, Received]]
    decisions: list[tuple[int, Decision]]
    lifecycle: list[tuple[int, Lifecycle]]
    fixes: dict[int, list[tuple[int, LocationFix]]]
    topics: dict[str, int]
    provenance: dict[str, str]
    warning: str | None = None


def load(path: str | Path) -> History:
    """Read a geomav recording; RecordingError (one line) if it is not one."""
    contents = recording.read(path)
    meta = recording.run_metadata(contents, path)
    world_json = contents.attachments.get(recording.WORLD_ATTACHMENT)
    if world_json is None:
        raise recording.RecordingError(f"{path} holds no {recording.WORLD_ATTACHMENT} attachment")
    try:
        world = decode_world(world_json)
        params = {k: json.loads(v) for k, v in meta.items()}
    except (WorldError, ValueError) as exc:
        raise recording.RecordingError(f"{path}: bad run description: {exc}") from None
    records_version = params.get("records_version", 1)  # version 1 did not write it
    if records_version not in range(1, RECORDS_VERSION + 1):
        raise recording.RecordingError(
            f"{path} holds records of version {records_version!r}; this geomav reads versions 1 to {RECORDS_VERSION}")
    out = History(str(path), params, world, [], [], [], [], defaultdict(list), defaultdict(int),
                  contents.metadata.get(recording.PROVENANCE_METADATA, {}), contents.warning)
    lists: dict[type, list] = {Sent: out.sent, Received: out.received, Decision: out.decisions, Lifecycle: out.lifecycle}
    for raw in contents.records:
        out.topics[raw.topic] += 1
        try:
            record = recording.decode(raw)
        except msgspec.DecodeError as exc:
            raise recording.RecordingError(f"{path}: undecodable {raw.schema} record on {raw.topic}: {exc}") from None
        if isinstance(record, LocationFix):
            out.fixes[int(raw.topic.split("/")[2])].append((raw.log_time, record))
        elif type(record) in lists:  # the world's GeoJSON is for Foxglove; the world itself is attached
            lists[type(record)].append((raw.log_time, record))
    out.fixes, out.topics = dict(out.fixes), dict(out.topics)
    versions = {m.version for m in [s.message for _, s in out.sent] + [r.message for _, r in out.received if r.message]}
    if versions - {SCHEMA_VERSION}:
        raise recording.RecordingError(
            f"{path} holds messages of schema version(s) {sorted(versions - {SCHEMA_VERSION})}; "
            f"this geomav reads version {SCHEMA_VERSION}")
    return out
