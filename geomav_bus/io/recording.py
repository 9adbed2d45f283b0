"""MCAP recordings: the writer and the reader of geomav's files (merge joins them, see geomav.bus.io.merge).

Agent files are unchunked and flushed at every step's end and every --flush-s, so an agent killed
mid-run leaves a file that is valid up to its last complete record; the reader reads such a file up
to there and says what was lost.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO

import msgspec
import zstandard
from mcap.writer import CompressionType, Writer

from geomav.bus.records import SCHEMA_NAMES, TYPES_BY_SCHEMA, schema_of
from geomav.errors import GeomavError, InputError, WriteError

PROFILE = "geomav"
CHUNK_BYTES = 64 * 1024  # small chunks: a merged file cut short (a full disk) loses little
RUN_METADATA = "geomav.run"
PROVENANCE_METADATA = "geomav.provenance"  # software and machine (version 2 on)
PART_METADATA = "geomav.part"  # an unmerged part of a run in its parts folder: whose (version 11 on)
RECOVERED_METADATA = "geomav.recovered"  # a run recovered from its parts: what the cut left unknown (11 on)
FILTER_METADATA = "geomav.filter"  # an excerpt of a recording (geomav filter): the filter, what it kept
WORLD_ATTACHMENT = "world.json"
WORLD_ZSTD_ATTACHMENT = "world.json.zst"  # an agent's part: the world, compressed (it is in every part)

_encoder = msgspec.json.Encoder()

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")  # a record's opcode and length
_MESSAGE = struct.Struct("<HIQQ")  # channel, sequence, log time, publish time
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_CHANNEL = struct.Struct("<HH")  # a channel's id and its schema's
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # a message record's opcode, length and fields
_CHUNK = struct.Struct("<QQQI")  # start and end time, uncompressed size, crc
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x09, 0x0C, 0x0F


class RecordingError(InputError):
    """A file that is not a readable geomav recording; its message is one line for the user."""


def _str(value: str) -> bytes:
    data = value.encode()
    return _U32.pack(len(data)) + data


def _map(entries: dict[str, str]) -> bytes:
    data = b"".join(_str(k) + _str(v) for k, v in entries.items())
    return _U32.pack(len(data)) + data


class _Plain:
    """The part of mcap's Writer a recorder uses, for an unchunked file without a summary: an
    agent's, read back and merged, never indexed. Its records go straight to the file as they come
    (a message in 0.7 us, against the mcap writer's 4.5), so a killed agent's file holds every
    record it flushed."""

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self._ids = {OP_SCHEMA: 0, OP_CHANNEL: 0}

    def _record(self, op: int, body: bytes) -> None:
        self._stream.write(_HEAD.pack(op, len(body)) + body)

    def _next(self, op: int) -> int:
        self._ids[op] += 1
        return self._ids[op]

    def start(self, profile: str, library: str) -> None:
        self._stream.write(MAGIC)
        self._record(OP_HEADER, _str(profile) + _str(library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        ident = self._next(OP_SCHEMA)
        self._record(OP_SCHEMA, _U16.pack(ident) + _str(name) + _str(encoding) + _U32.pack(len(data)) + data)
        return ident

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        ident = self._next(OP_CHANNEL)
        self._record(OP_CHANNEL, _CHANNEL.pack(ident, schema_id) + _str(topic) + _str(message_encoding) + _map({}))
        return ident

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        self._stream.write(_MESSAGE_HEAD.pack(OP_MESSAGE, _MESSAGE.size + len(data), channel_id, sequence & 0xFFFFFFFF,
                                              log_time, publish_time))
        self._stream.write(data)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._record(OP_METADATA, _str(name) + _map(data))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self._record(OP_ATTACHMENT, struct.pack("<QQ", log_time, create_time) + _str(name) + _str(media_type)
                     + _U64.pack(len(data)) + data + _U32.pack(0))  # crc 0: not computed

    def finish(self) -> None:
        self._record(OP_DATA_END, _U32.pack(0))
        self._record(OP_FOOTER, struct.pack("<QQI", 0, 0, 0))  # no summary
        self._stream.write(MAGIC)


class Recorder:
    """Writes records to one MCAP file, registering each schema and topic once: chunked, compressed
    and indexed by mcap's writer (a merged recording), or plain (an agent's, see _Plain).

    A write that fails (a full disk, a read-only remount) is a WriteError naming the path, raised by
    that write and every later one (an agent stops: what it records is the run); lenient, it is kept
    in `error` and later writes are dropped (the spawner's: it must still stop, reap and report).
    Either way the file is closed at once, valid up to its last whole record."""

    def __init__(self, path: str | Path, chunked: bool = False, lenient: bool = False) -> None:
        self.path, self.lenient = Path(path), lenient
        self.error: WriteError | None = None
        self.closed = False
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        try:
            self._file: IO[bytes] = open(path, "wb")
            self._writer: Writer | _Plain = Writer(self._file, chunk_size=CHUNK_BYTES,
                                                   compression=CompressionType.ZSTD) if chunked else _Plain(self._file)
            self._writer.start(profile=PROFILE, library="geomav")
        except OSError as exc:
            self._failed(exc)

    def _failed(self, exc: OSError | None = None) -> None:
        """Keep the first failure (exc), close the file (what reached it stays); raise it unless lenient."""
        if self.error is None:
            assert exc is not None  # a first failure has its cause
            self.error = WriteError(f"cannot write {self.path}: {exc.strerror or exc}")
            self.closed = True
            file = getattr(self, "_file", None)
            if file is not None:
                try:
                    file.close()  # its buffer cannot be written either; the descriptor is closed all the same
                except OSError:
                    pass
        if not self.lenient:
            raise self.error from None

    def channel(self, topic: str, schema_name: str, schema: bytes) -> int:
        if topic not in self._channels:
            self._guarded(self._register, topic, schema_name, schema)
        return self._channels.get(topic, 0)  # 0: none, once failed (lenient), and nothing is written

    def _register(self, topic: str, schema_name: str, schema: bytes) -> None:
        if schema_name not in self._schemas:
            self._schemas[schema_name] = self._writer.register_schema(schema_name, "jsonschema", schema)
        self._channels[topic] = self._writer.register_channel(topic, "json", self._schemas[schema_name])

    def write(self, topic: str, record: msgspec.Struct, log_time: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self.channel(topic, SCHEMA_NAMES[type(record)], schema_of(type(record)))
        self.write_raw(channel, _encoder.encode(record), log_time)

    def write_raw(self, channel: int, data: bytes, log_time: int) -> None:
        if self.error is not None:
            return self._failed()
        self._sequence += 1
        try:
            self._writer.add_message(channel, log_time, data, log_time, self._sequence)
        except OSError as exc:
            self._failed(exc)
        return None

    def metadata(self, name: str, data: dict[str, str]) -> None:
        self._guarded(self._writer.add_metadata, name, data)

    def attach(self, name: str, data: bytes, log_time: int, media_type: str = "application/json") -> None:
        self._guarded(self._writer.add_attachment, log_time, log_time, name, media_type, data)

    def flush(self) -> None:
        """Hand what is written so far to the OS (it then outlives this process); nothing once failed
        (the write that failed said so)."""
        if self.error is None:
            self._guarded(self._file.flush)

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            try:
                self._writer.finish()
                self._file.close()
            except OSError as exc:
                self._failed(exc)

    def _guarded(self, action: Callable[..., object], *args: object) -> None:
        if self.error is not None:
            return self._failed()
        try:
            action(*args)
        except OSError as exc:
            self._failed(exc)
        return None


class RawRecord(msgspec.Struct, frozen=True, gc=False):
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


class _Damaged(GeomavError):
    """Where a file stops being valid MCAP."""


def _string(buf: bytes | mmap.mmap, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _walk(buf: bytes | mmap.mmap, pos: int, end: int) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of each record in buf[pos:end]."""
    while pos < end:
        if end - pos < _HEAD.size:
            raise _Damaged("a record cut short")
        op, length = _HEAD.unpack_from(buf, pos)
        pos += _HEAD.size
        if pos + length > end:
            raise _Damaged("a record cut short")
        yield op, pos, pos + length
        pos += length


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression:
        raise _Damaged(f"unknown chunk compression {compression!r}")
    return data


class Reader:
    """The records of one MCAP file in file order, read as they are iterated (the file is mapped,
    not loaded); metadata and attachments as they come, and a warning if the file ends early.

    A reader of its own rather than mcap's: a geomav recording is read whole by audit, info and
    merge, and mcap's stream reader spent 18 us a record in Python (this one, 2 to 3)."""

    def __init__(self, path: str | Path, attachments: bool = True) -> None:
        self.path, self._attached = path, attachments  # attachments: kept (a merge writes its own: not)
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.warning: str | None = None
        self.count = 0
        try:
            with open(path, "rb") as f:
                head = f.read(len(MAGIC))
                self._buf: bytes | mmap.mmap = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if head else b""
        except OSError as exc:
            raise RecordingError(f"cannot read {path}: {exc.strerror}") from None
        if head != MAGIC:
            raise RecordingError(f"{path} is not an MCAP file")

    def __iter__(self) -> Iterator[RawRecord]:
        schemas: dict[int, tuple[str, bytes]] = {}
        channels: dict[int, tuple[str, str, bytes]] = {}
        buf, ended = self._buf, False
        try:
            for op, pos, end in _walk(buf, len(MAGIC), len(buf)):
                if op == OP_CHUNK:
                    _, _, size, _ = _CHUNK.unpack_from(buf, pos)
                    compression, at = _string(buf, pos + _CHUNK.size)
                    (n,) = _U64.unpack_from(buf, at)
                    if at + 8 + n > end:
                        raise _Damaged("a chunk longer than its record")
                    inner = _decompress(compression, bytes(buf[at + 8:at + 8 + n]), size)
                    for iop, ipos, iend in _walk(inner, 0, len(inner)):
                        yield from self._record(inner, iop, ipos, iend, schemas, channels)
                elif op == OP_FOOTER:
                    if bytes(buf[end:end + len(MAGIC)]) != MAGIC:
                        raise _Damaged("no magic after the footer")
                    return
                elif not ended:
                    yield from self._record(buf, op, pos, end, schemas, channels)
                ended = ended or op == OP_DATA_END  # the summary repeats what came before
            raise _Damaged("no footer")
        except (_Damaged, struct.error, KeyError, UnicodeDecodeError, zstandard.ZstdError, ValueError) as exc:
            detail = str(exc) or type(exc).__name__
            self.warning = (f"{self.path} is truncated or damaged ({detail}); read {self.count} messages up to there,"
                            " anything after is lost")
        finally:
            if isinstance(buf, mmap.mmap):
                buf.close()

    def _record(self, buf: bytes | mmap.mmap, op: int, pos: int, end: int, schemas: dict[int, tuple[str, bytes]],
                channels: dict[int, tuple[str, str, bytes]]) -> Iterator[RawRecord]:
        if op == OP_MESSAGE:
            channel, _, log_time, _ = _MESSAGE.unpack_from(buf, pos)
            topic, name, data = channels[channel]
            self.count += 1
            yield RawRecord(topic, name, data, log_time, bytes(buf[pos + _MESSAGE.size:end]))
        elif op == OP_SCHEMA:
            (ident,) = _U16.unpack_from(buf, pos)
            name, at = _string(buf, pos + 2)
            _, at = _string(buf, at)  # encoding
            (n,) = _U32.unpack_from(buf, at)
            schemas[ident] = (name, bytes(buf[at + 4:at + 4 + n]))
        elif op == OP_CHANNEL:
            ident, schema = _CHANNEL.unpack_from(buf, pos)
            topic, _ = _string(buf, pos + 4)
            channels[ident] = (topic, *schemas[schema])
        elif op == OP_METADATA:
            name, at = _string(buf, pos)
            (n,) = _U32.unpack_from(buf, at)
            at, stop, entries = at + 4, at + 4 + n, {}
            while at < stop:
                key, at = _string(buf, at)
                entries[key], at = _string(buf, at)
            self.metadata[name] = entries
        elif op == OP_ATTACHMENT and self._attached:
            name, at = _string(buf, pos + 16)
            _, at = _string(buf, at)  # media type
            (n,) = _U64.unpack_from(buf, at)
            self.attachments[name] = bytes(buf[at + 8:at + 8 + n])


def read(path: str | Path) -> Contents:
    """Read an MCAP file record by record, up to where it stops being valid."""
    reader = Reader(path)
    records = list(reader)
    return Contents(records, reader.metadata, reader.attachments, reader.warning)


def world_of(attachments: dict[str, bytes]) -> bytes | None:
    """The world a recording holds, as JSON (an agent's part holds it compressed); None: none."""
    if WORLD_ATTACHMENT in attachments:
        return attachments[WORLD_ATTACHMENT]
    packed = attachments.get(WORLD_ZSTD_ATTACHMENT)
    try:
        return None if packed is None else zstandard.ZstdDecompressor().decompress(packed)
    except zstandard.ZstdError:
        return None


_decoders = {name: msgspec.json.Decoder(record_type) for name, record_type in TYPES_BY_SCHEMA.items()}


def decode(record: RawRecord) -> msgspec.Struct | None:
    """The typed record, or None for a schema this build does not know."""
    decoder = _decoders.get(record.schema)
    return None if decoder is None else decoder.decode(record.data)


def run_metadata(contents: Contents, path: str | Path) -> dict[str, str]:
    """The run parameters; RecordingError if this MCAP is not a geomav recording."""
    meta = contents.metadata.get(RUN_METADATA)
    if meta is None:
        raise RecordingError(f"{path} is an MCAP file but not a geomav recording (no {RUN_METADATA} metadata)")
    return meta
