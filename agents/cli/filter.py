"""geomav filter: cut a recording to the steps, MAVs, kinds, fates or time span that matter, as a whole
recording of its own: its metadata, world, schemas and provenance, and a note of the filter (what
passes: geomav.analysis.excerpt). Like `mcap filter` or `ros2 bag filter`, but by what a geomav
record is about."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from pathlib import Path

from geomav.cli.args import add_json, id_ranges, names, seconds, step_range, writable
from geomav.errors import InputError
from geomav.output import Output, dumps


class FilterReport(Output, frozen=True, tag="filter"):
    """What `geomav filter --json` prints: the recording written, the records it kept of the input's
    (by topic), the filter, how fast (records read a second), and what the input could not give
    (warning: a recording cut short, say)."""

    input: str
    output: str
    records: int
    of: int
    by_topic: dict[str, int]
    filter: dict[str, str]
    seconds: float
    records_per_s: float
    warning: str | None = None


def add(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("filter", help="cut a recording to some steps, MAVs, kinds, fates or time",
                       description="Write the records of a recording that pass every filter given as a whole "
                                   "recording of its own, which every verb and mcap's tools read; audit and check "
                                   "on it say what the cut leaves undecidable. A cut by steps or MAVs keeps the "
                                   "messages the kept receptions and decisions name.")
    p.add_argument("recording")
    p.add_argument("-o", "--out", required=True, help="the recording to write (not the input)")
    p.add_argument("--steps", type=step_range, metavar="A:B", help="these steps only (A:B, A:, :B or A)")
    p.add_argument("--mavs", type=id_ranges, metavar="IDS", help="the records of these MAVs only (0-4,7)")
    p.add_argument("--kinds", type=names, metavar="KINDS",
                   help="these kinds of record only (sent, received, decision, lifecycle, pull, round, missed, fix, "
                        "nemesis, exit, router, relay, telemetry, world), or the Sent and Received records of these "
                        "messages (refpoint, abstain, vote, points)")
    p.add_argument("--fates", type=names, metavar="FATES", help="receptions of these fates only (dropped,late,...)")
    p.add_argument("--start", type=seconds, metavar="S", help="from S seconds after the recording's first record")
    p.add_argument("--end", type=seconds, metavar="S", help="to S seconds after the recording's first record")
    add_json(p)
    p.set_defaults(verb=run)


def run(args: argparse.Namespace) -> int:
    from geomav.analysis.excerpt import Filter, kept
    from geomav.bus.io import recording
    from geomav.mission import recorded
    from geomav.worldgen import WorldError
    from geomav.worldgen.model import decode_world

    started = time.perf_counter()
    source, out = Path(args.recording), writable(args.out)
    if out.exists() and source.exists() and os.path.samefile(source, out):
        raise InputError(f"-o {args.out} is the input: filter writes a new recording beside it")
    reader = recording.Reader(source)
    records = list(reader)
    meta = reader.metadata.get(recording.RUN_METADATA)
    world_json = recording.world_of(reader.attachments)
    if meta is None or world_json is None:
        raise InputError(f"{source} is an MCAP file but not a geomav recording (no run metadata or world)")
    recorded(meta, source)
    try:
        world = decode_world(world_json)
    except WorldError as exc:
        raise InputError(f"{source}: bad world: {exc}") from None
    f = Filter(steps=args.steps, mavs=None if args.mavs is None else frozenset(args.mavs),
               kinds=None if args.kinds is None else frozenset(args.kinds),
               fates=None if args.fates is None else frozenset(args.fates), start_s=args.start, end_s=args.end)
    f.check(len(world.steps), world.n)
    keep = kept(records, f)
    chosen = [r for r, k in zip(records, keep, strict=True) if k]
    note = {**f.note(), "source": source.name, "kept": f"{len(chosen)} of {len(records)}"}
    _write(out, chosen, {**reader.metadata, recording.FILTER_METADATA: note}, world_json,
           records[0].log_time if records else 0)
    seconds = time.perf_counter() - started
    if reader.warning:
        print(f"geomav: warning: {reader.warning}; filtered what it holds", file=sys.stderr)
    report = FilterReport(str(source), str(out), len(chosen), len(records), dict(Counter(r.topic for r in chosen)),
                          note, seconds, len(records) / max(seconds, 1e-9), reader.warning)
    print(dumps(report) if args.json else f"kept {len(chosen)} of {len(records)} records in {out} ({seconds:.2f} s)")
    return 0


def _write(out: Path, records: list, metadata: dict[str, dict[str, str]], world: bytes, log_time: int) -> None:
    """The excerpt as one chunked, indexed recording, whole or not at all (a full disk, or Ctrl-C,
    leaves neither a part nor a damaged out)."""
    from geomav.bus.io.recording import WORLD_ATTACHMENT, Recorder
    from geomav.whole import whole

    with whole(out) as part:
        recorder = Recorder(part, chunked=True)
        try:
            for name, data in metadata.items():
                recorder.metadata(name, data)
            recorder.attach(WORLD_ATTACHMENT, world, log_time)
            for r in records:
                recorder.write_raw(recorder.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
        finally:
            recorder.close()
