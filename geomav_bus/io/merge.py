"""Parts merged into one recording: the agents' files of a run (and the spawner's), or the parts of a
run flown across hosts, in log-time order, chunked and indexed.
"""

from __future__ import annotations

import zlib
from collections.abc import Iterable
from pathlib import Path

import msgspec
import numpy as np

from geomav.bus.io.recording import WORLD_ATTACHMENT, RawRecord, Reader, Recorder, RecordingError


def merge(parts: Iterable[Path], out: Path, metadata: dict[str, dict[str, str]], world: bytes, log_time: int,
          extra: Iterable[tuple[str, msgspec.Struct]] = (), leave: frozenset[str] = frozenset()) -> list[str]:
    """Merge agent files (or recordings: parts of one run) into one chunked, indexed recording in
    log-time order, with the metadata (by name) and the extra (topic, record) pairs written first at
    log_time, the parts' records on the topics to leave not carried over; returns warnings.

    Two passes over the parts, never all of them in memory: the first reads when each record was
    logged, the second writes them in that order, each part read in its own order as far ahead as
    the order needs (an agent logs nearly in time order: a dropped message at its arrival, a late
    delivery at its delivery). Ties go by content, so the merge is the same whatever the parts' order."""
    parts = list(parts)
    warnings: list[str] = []
    times, crcs, of_part, index = [], [], [], []  # per part: each record's log time, content's crc, place
    readable = []
    for p, part in enumerate(parts):
        try:
            reader = Reader(part, attachments=False)
        except RecordingError as exc:
            warnings.append(str(exc))
            continue
        readable.append(p)
        logged = [(r.log_time, zlib.crc32(r.data, zlib.crc32(r.topic.encode())), r.topic in leave) for r in reader]
        kept = np.array([not left for _, _, left in logged], dtype=bool)
        times.append(np.array([t for t, _, _ in logged], dtype=np.uint64)[kept])
        crcs.append(np.array([c for _, c, _ in logged], dtype=np.uint32)[kept])
        of_part.append(np.full(int(kept.sum()), p, dtype=np.uint32))
        index.append(np.arange(len(logged), dtype=np.uint32)[kept])
        if reader.warning:
            warnings.append(reader.warning)
    columns = [np.concatenate(c) if c else np.zeros(0, np.uint32) for c in (index, of_part, crcs, times)]
    order = np.lexsort(columns)  # by time, then content, then part and place (the same content)
    keys = zip(columns[1][order].tolist(), columns[0][order].tolist(), strict=True)
    streams = {p: iter(Reader(parts[p], attachments=False)) for p in readable}
    ahead: dict[int, dict[int, RawRecord]] = {p: {} for p in readable}  # read, not yet written
    next_index = dict.fromkeys(readable, 0)
    recorder = Recorder(out, chunked=True)
    try:
        for name, data in metadata.items():
            recorder.metadata(name, data)
        recorder.attach(WORLD_ATTACHMENT, world, log_time)
        for topic, record in extra:
            recorder.write(topic, record, log_time)
        for p, i in keys:
            while i not in ahead[p]:
                r = next(streams[p])
                if r.topic not in leave:
                    ahead[p][next_index[p]] = r
                next_index[p] += 1
            r = ahead[p].pop(i)
            recorder.write_raw(recorder.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
    finally:
        recorder.close()
    return warnings
