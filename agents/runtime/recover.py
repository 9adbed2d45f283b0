"""A run's parts folder, and its recovery after the spawner died before merging it.

As a run flies, its spawner and each agent record to their own file in the parts folder beside the
run's recording (`.RUN.parts/`). Each is a recording from its first bytes (begin_part): the run's
metadata, the world and its place in the mission come before any record, and an agent's reaches the
OS at every step's end and every --flush-s (see process). A spawner killed, by SIGKILL or the OOM
killer, leaves that folder; recover joins it into the run as far as each part goes, and says what
only the spawner would have written and what the cut left unknown, so that audit and check judge
the rest.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import zstandard

from geomav.bus.io.merge import merge
from geomav.bus.io.recording import (
    PART_METADATA,
    PROVENANCE_METADATA,
    RECOVERED_METADATA,
    RUN_METADATA,
    WORLD_ZSTD_ATTACHMENT,
    Recorder,
    RecordingError,
)
from geomav.bus.records import TOPIC_EXIT, TOPIC_WORLD, GeoJSON
from geomav.errors import InputError
from geomav.mission import Mission, RunParams, format_ids, metadata_of
from geomav.runtime.parts import Part, part, same_run
from geomav.worldgen.geojson import world_geojson
from geomav.worldgen.model import decode_world, encode_world

UNMERGED = "unmerged part"  # a part's outcome: how the run ends is for its merge to say
WORLD_FILE = "world.json.zst"  # the world every part carries, compressed once by the spawner
SPAWNER = "spawner"
AGENT = "agent"


def parts_folder(out: Path) -> Path:
    """Where the spawner and the agents of the run recorded to out record their parts."""
    return out.parent / f".{out.stem}.parts"


def _packed(mission: Mission) -> bytes:
    return zstandard.ZstdCompressor().compress(encode_world(mission.world))


def save_world(folder: Path, mission: Mission) -> None:
    """The world, compressed once for every part (at n = 300 a part's copy is 1.4 MB, not 7.4)."""
    (folder / WORLD_FILE).write_bytes(_packed(mission))


def begin_part(recorder: Recorder, mission: Mission, agents: Sequence[int], incarnation: int | None,
               topology: str = "", made: dict[str, str] | None = None) -> None:
    """Make a part a recording before it holds any record: the run's metadata (its agents those it
    holds, so that audit and check ask for the whole run), whose part it is (incarnation None: the
    spawner's), where it was made (the spawner's: an agent's would ask git again) and the world; on
    disk at once."""
    folder = Path(recorder.path).parent
    packed = folder / WORLD_FILE
    world = packed.read_bytes() if packed.exists() else _packed(mission)  # geomav agent by hand: no spawner made it
    recorder.metadata(RUN_METADATA, metadata_of(mission.params, UNMERGED, topology, agents))
    recorder.metadata(PART_METADATA, {"kind": SPAWNER if incarnation is None else AGENT, "agents": format_ids(agents),
                                      "incarnation": str(incarnation or 0), "recording": mission.recording,
                                      "epoch_ns": str(mission.epoch_ns)})
    if made is not None:
        recorder.metadata(PROVENANCE_METADATA, made)
    recorder.attach(WORLD_ZSTD_ATTACHMENT, world, mission.epoch_ns, "application/zstd")
    recorder.flush()


def _parts(folder: Path) -> tuple[list[Part], list[str]]:
    """The folder's parts that read, and a warning for each that does not (one killed before its
    first bytes reached the disk, say)."""
    parts, warnings = [], []
    for path in sorted(folder.glob("*.mcap")):
        try:
            found = part(path)
        except RecordingError as exc:
            warnings.append(f"{exc}: left out")
            continue
        if found.folder.get("kind") not in (SPAWNER, AGENT):
            warnings.append(f"{path} is not a part of this folder's run (no {PART_METADATA} metadata): left out")
            continue
        parts.append(found)
    return parts, warnings


def _unknown(spawner: Part | None, params: RunParams) -> list[str]:
    """What only the spawner would have recorded, and its part does not hold."""
    if spawner is None:
        return ["everything the spawner records (its part did not read)"]
    unknown = [] if TOPIC_EXIT in spawner.topics else ["how each agent process exited"]
    if params.faults.nemesis:
        unknown.append("the nemesis's strikes after the spawner's last record")
    if params.loss_layer == "transport":
        unknown.append("which datagrams the relays dropped")
    return unknown


def recover(out: Path) -> list[str]:
    """Rebuild the run recorded to out from its parts folder; warnings (parts left out or cut
    short, what is unknown). InputError if there is no folder or no agent's part in it."""
    folder = parts_folder(out)
    if not folder.is_dir():
        raise InputError(f"no parts folder {folder} for {out}: nothing to recover (a run that ended merged its "
                         "parts, and removed them unless it failed)")
    parts, warnings = _parts(folder)
    agents = [p for p in parts if p.folder["kind"] == AGENT]
    if not agents:
        raise InputError(f"{folder} holds no agent's part that reads: nothing to recover")
    same_run(parts)
    spawner = next((p for p in parts if p.folder["kind"] == SPAWNER), None)
    world = decode_world(agents[0].world)
    held = sorted(frozenset().union(*(p.agents for p in agents)))
    cut = sorted({u for p in agents if p.warning for u in p.agents})
    unknown = _unknown(spawner, agents[0].run.params)
    recovered = {"spawner_until_ns": str(0 if spawner is None else spawner.end), "cut": format_ids(cut),
                 "unknown": "; ".join(unknown)}
    warnings.append(f"recovered {len(agents)} agent part(s) of {len(held)} agent(s)" +
                    (f", agents {format_ids(cut)} cut short" if cut else "") +
                    (f"; unknown: {recovered['unknown']}" if unknown else ""))
    first = agents[0].run
    outcome = "recovered from its parts: the spawner stopped before it merged them"
    metadata = {RUN_METADATA: metadata_of(first.params, outcome, "" if spawner is None else spawner.run.topology,
                                          None if len(held) == world.n else held, first.records_version),
                PROVENANCE_METADATA: {} if spawner is None else spawner.provenance,
                RECOVERED_METADATA: recovered}
    warnings += merge([p.path for p in parts], out, metadata, agents[0].world, max(p.end for p in parts),
                      [(TOPIC_WORLD, GeoJSON(world_geojson(world)))], leave=frozenset({TOPIC_WORLD}))
    return warnings
