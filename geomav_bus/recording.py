"""MCAP recordings: per-agent files written as the run goes, merged into one file at the end.

Agent files are unchunked and flushed every step, so an agent killed mid-run leaves a file that is
valid up to its last complete record; the reader reads such a file up to there and says what was lost.
"""

from __future__ import annotations

import heapq
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

import msgspec
from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from geomav.bus.records import SCHEMA_NAMES, TYPES_BY_SCHEMA, schema_of
from geomav.errors import InputError

PROFILE = "geomav"
CHUNK_BYTES = 64 * 1024  # small chunks: a merged file cut short (a full disk) loses little
RUN_METADATA = "geomav.run"
PROVENANCE_METADATA = "geomav.provenance"  # software and machine (version 2 on)
WORLD_ATTACHMENT = "world.json"

_encoder = msgspec.json.Encoder()


class RecordingError(InputError):
    """A file that is not a readable geomav recording; its message is one line for the user."""


class Recorder:
    """Writes records to one MCAP file, registering each schema and topic once."""

    def __init__(self, path: str | Path, chunked: bool = False) -> None:
        self._file: IO[bytes] = open(path, "wb")
        self._writer = Writer(
            self._file,
            chunk_size=CHUNK_BYTES,
            use_chunking=chunked,
            compression=CompressionType.ZSTD if chunked else CompressionType.NONE,
        )
        self._writer.start(profile=PROFILE, library="geomav")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.closed = False

    def channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        if topic not in self._channels:
            if schema_name not in self._schemas:
                self._schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema", schema)
            self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema_name])
        return self._channels[topic]

    def write(self, topic: str, record: msgspec.Struct, log_time: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self.channel(topic, SCHEMA_NAMES[type(record)], schema_of(type(record)))
        self.write_raw(channel, _encoder.encode(record), log_time)

    def write_raw(self, channel: int, data: bytes, log_time: int) -> None:
        self._sequence += 1
        self._writer.add_message(channel, log_time, data, log_time, self._sequence)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._writer.add_metadata(name, data)

    def attach(self, name: str, data: bytes, log_time: int, media_type: str = "application/json") -> None:
        self._writer.add_attachment(log_time, log_time, name, media_type, data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self._writer.finish()
            self._file.close()


class RawRecord(msgspec.Struct, frozen=True):
    topic: str
    schema: str
    schema_data: bytes
    log_time: int
    data: bytes


class Contents(msgspec.Struct):
    """Everything read from one MCAP file, and a warning if it ended early."""

    records: list[RawRecord]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    warning: str | None = None


def read(path: str | Path) -> Contents:
    """Read an MCAP file record by record, up to where it stops being valid."""
    contents = Contents([], {}, {})
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    try:
        stream = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror}") from None
    with stream:
        head = stream.read(8)
        if head != b"\x89MCAP0\r\n":
            raise RecordingError(f"{path} is not an MCAP file")
        stream.seek(0)
        complete = False
        try:
            for record in StreamReader(stream, record_size_limit=1 << 30).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    schema = schemas[channel.schema_id]
                    contents.records.append(RawRecord(channel.topic, schema.name, schema.data, record.log_time, record.data))
                elif isinstance(record, Metadata):
                    contents.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    contents.attachments[record.name] = bytes(record.data)
            complete = True
        except (McapError, struct.error, EOFError, KeyError, ValueError, OSError) as exc:
            detail = str(exc) or type(exc).__name__
            contents.warning = (
                f"{path} is truncated or damaged ({detail}); read {len(contents.records)} messages up to there,"
                " anything after is lost"
            )
        if complete and not contents.records and not contents.metadata:
            contents.warning = None
    return contents


def decode(record: RawRecord) -> msgspec.Struct | None:
    """The typed record, or None for a schema this build does not know."""
    record_type = TYPES_BY_SCHEMA.get(record.schema)
    if record_type is None:
        return None
    return msgspec.json.decode(record.data, type=record_type)


def merge(parts: Iterable[Path], out: Path, metadata: dict[str, dict[str, str]], world: bytes, log_time: int,
          extra: Iterable[tuple[str, msgspec.Struct]] = ()) -> list[str]:
    """Merge agent files into one chunked, indexed recording in log-time order, with the metadata
    (by name) and the extra (topic, record) pairs written first at log_time; returns warnings."""
    contents = []
    warnings = []
    for part in parts:
        try:
            c = read(part)
        except RecordingError as exc:
            warnings.append(str(exc))
            continue
        if c.warning:
            warnings.append(c.warning)
        contents.append(sorted(c.records, key=lambda r: r.log_time))
    recorder = Recorder(out, chunked=True)
    try:
        for name, data in metadata.items():
            recorder.metadata(name, data)
        recorder.attach(WORLD_ATTACHMENT, world, log_time)
        for topic, record in extra:
            recorder.write(topic, record, log_time)
        ordered: Iterator[RawRecord] = heapq.merge(*contents, key=lambda r: r.log_time)
        for r in ordered:
            recorder.write_raw(recorder.channel(r.topic, r.schema, r.schema_data), r.data, r.log_time)
    finally:
        recorder.close()
    return warnings


def run_metadata(contents: Contents, path: str | Path) -> dict[str, str]:
    """The run parameters; RecordingError if this MCAP is not a geomav recording."""
    meta = contents.metadata.get(RUN_METADATA)
    if meta is None:
        raise RecordingError(f"{path} is an MCAP file but not a geomav recording (no {RUN_METADATA} metadata)")
    return meta
