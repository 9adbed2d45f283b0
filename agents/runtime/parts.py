"""A run flown across hosts: each host's spawner flies some of the MAVs (`swarm --ids`) and records
its part; the parts joined give the whole run, which audits and checks as one host's would.

The parts must be of one run (the same parameters, world and records version) and hold disjoint
agents. The join does not depend on the parts' order, nor on when it is made.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import msgspec

from geomav.bus.io.merge import merge
from geomav.bus.io.recording import PART_METADATA, PROVENANCE_METADATA, RUN_METADATA, Reader, RecordingError, world_of
from geomav.bus.records import TOPIC_WORLD, GeoJSON
from geomav.errors import InputError
from geomav.mission import Recorded, format_ids, metadata_of, recorded
from geomav.worldgen.geojson import world_geojson
from geomav.worldgen.model import decode_world


class Part(msgspec.Struct, frozen=True):
    """What a part says of itself: its run, its agents, its world (as recorded), where it was made,
    when its world was written (the joined run's world is written then), whose part of its parts
    folder it is (an unmerged spawner's or agent's, see runtime.recover), when its last record was
    logged, and whether it was cut short."""

    path: Path
    run: Recorded
    agents: frozenset[int]
    world: bytes
    provenance: dict[str, str]
    world_time: int
    folder: dict[str, str] = {}
    end: int = 0
    warning: str | None = None
    topics: frozenset[str] = frozenset()


def part(path: Path) -> Part:
    """A recording read as a part of a run (a damaged one as far as it goes: the join says so);
    RecordingError (an InputError) if it is none."""
    reader = Reader(path)
    world_time = end = 0
    topics = set()
    for r in reader:
        end = max(end, r.log_time)
        topics.add(r.topic)
        if r.topic == TOPIC_WORLD:
            world_time = max(world_time, r.log_time)
    world = world_of(reader.attachments)
    if RUN_METADATA not in reader.metadata or world is None:
        raise RecordingError(f"{path} is not a geomav recording (no run metadata or world)")
    run = recorded(reader.metadata[RUN_METADATA], path)
    n = decode_world(world).n
    agents = frozenset(range(n) if run.agents is None else run.agents)
    return Part(path, run, agents, world, reader.metadata.get(PROVENANCE_METADATA, {}), world_time,
                reader.metadata.get(PART_METADATA, {}), end, reader.warning, frozenset(topics))


def same_run(parts: list[Part]) -> None:
    """Whether the parts are of one run; InputError naming the first that is not."""
    first = parts[0]
    for other in parts[1:]:
        for what, ours, theirs in (("parameters", first.run.params, other.run.params),
                                   ("world", first.world, other.world),
                                   ("records version", first.run.records_version, other.run.records_version)):
            if ours != theirs:
                raise InputError(f"{other.path} is not a part of the run of {first.path}: their {what} differ")


def _check(parts: list[Part]) -> None:
    """Whether the parts are of one run, each agent in one of them; InputError naming what is not."""
    same_run(parts)
    for i, a in enumerate(parts):
        for b in parts[i + 1:]:
            if a.agents & b.agents:
                raise InputError(f"{a.path} and {b.path} both hold agents {format_ids(sorted(a.agents & b.agents))}")


def join(paths: Sequence[str | Path], out: Path) -> list[str]:
    """Join the parts of a run into out; warnings (agents no part holds, parts cut short)."""
    if len(paths) < 2:
        raise InputError("give two parts of a run or more")
    if any(Path(p).resolve() == out.resolve() for p in paths):
        raise InputError(f"the joined run {out} would overwrite one of its parts")
    parts = sorted((part(Path(p)) for p in paths), key=lambda x: min(x.agents))
    unmerged = next((p for p in parts if p.folder), None)
    if unmerged is not None:
        raise InputError(f"{unmerged.path} is one file of a run's parts folder, not a host's part: geomav recover "
                         f"{unmerged.folder.get('recording') or 'RUN.mcap'} rebuilds the run from the whole folder")
    _check(parts)
    first = parts[0]
    world = decode_world(first.world)
    n = world.n
    held = frozenset().union(*(p.agents for p in parts))
    warnings = [] if len(held) == n else [f"agents {format_ids(sorted(set(range(n)) - held))} are in no part"]
    outcomes = {p.run.outcome for p in parts}
    outcome = outcomes.pop() if len(outcomes) == 1 else "; ".join(f"{p.path.name}: {p.run.outcome}" for p in parts)
    topology = "; ".join(f"{p.path.name}: {p.run.topology}" for p in parts)
    provenance = {key: " | ".join(dict.fromkeys(p.provenance.get(key, "") for p in parts))
                  for key in dict.fromkeys(k for p in parts for k in p.provenance)}
    metadata = {RUN_METADATA: metadata_of(first.run.params, outcome, topology, None if len(held) == n else sorted(held),
                                          first.run.records_version),
                PROVENANCE_METADATA: provenance}
    out.parent.mkdir(parents=True, exist_ok=True)
    warnings += merge([p.path for p in parts], out, metadata, first.world, max(p.world_time for p in parts),
                      [(TOPIC_WORLD, GeoJSON(world_geojson(world)))], leave=frozenset({TOPIC_WORLD}))
    return warnings

