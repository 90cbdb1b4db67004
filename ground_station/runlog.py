"""The run's record: ``log.mcap`` (JSON messages, Foxglove schemas where they fit) and ``events.jsonl``.

Crash safety: the MCAP writer uses small chunks (:data:`DEFAULT_CHUNK_SIZE`) and hands every completed
chunk to the operating system at once, so a killed process leaves every completed chunk readable by a
streaming reader; every event is also appended and flushed to ``events.jsonl`` as it happens.

Cost: a message costs a few µs (JSON text plus ≈ 1 µs of framing) instead of ≈ 20 µs with
``json.dumps`` and ``mcap.writer.Writer``: :class:`McapWriter` frames message records with one
``struct`` call into a ``bytearray`` and writes the other records with the ``mcap`` package's own
record classes; the payloads are written by orjson (:func:`json_bytes`: the same JSON as ``json.dumps``,
compact, NaN and infinities through the standard library's encoder). ``python -m tools.bench``
measures both side by side.

Topics (schema in brackets):

* ``/mocap`` [gs.MocapFrame] — every mocap frame the loop consumed (all bodies);
* ``/pose/<vehicle>`` [foxglove.PoseInFrame] — estimated pose at the control rate;
* ``/estimate`` [gs.Estimates] — every vehicle's estimate (position, velocity, Euler, age);
* ``/reference/<vehicle>`` [gs.Reference] — reference position/velocity (leader: trajectory; follower: slot);
* ``/command/<vehicle>`` [gs.MotorPwm (the leader) | gs.WheelSpeed (a follower)] — every setpoint sent;
* ``/stop/<vehicle>`` [gs.Stop] — every stop sent (repeats included: ``safety.stop_repeat_s``);
* ``/formation/<follower>`` [gs.Formation] — distance/angle to the leader and slot error;
* ``/events`` [foxglove.Log] and ``/events/structured`` [gs.Event] — decisions, faults, warnings.
"""

from __future__ import annotations

import json
import logging
import math
import re
import struct
import sys
import zlib
from array import array
from collections import defaultdict
from collections.abc import Callable, Iterable, Iterator
from functools import partial
from json.encoder import c_make_encoder, encode_basestring_ascii  # type: ignore[attr-defined]
from pathlib import Path
from typing import IO, Any

import orjson
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics, SummaryOffset
from mcap.writer import MCAP0_MAGIC

from drivers.background_io import BackgroundWriter, DirectWriter, open_writer

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}

SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        },
    },
    "foxglove.Log": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer"},
        },
    },
    "gs.MocapFrame": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "frame_number": {"type": "integer"},
            "latency_s": {"type": "number"},
            "bodies": {"type": "array", "items": {"type": "object"}},
        },
    },
    "gs.Estimates": {"type": "object", "properties": {"t_s": {"type": "number"}, "vehicles": {"type": "object"}}},
    "gs.Reference": {
        "type": "object",
        "properties": {"t_s": {"type": "number"}, "pos_m": {"type": "array"}, "vel_mps": {"type": "array"}},
    },
    "gs.MotorPwm": {"type": "object", "properties": {"t_s": {"type": "number"}, "pwm": {"type": "array"}}},
    "gs.WheelSpeed": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "right_radps": {"type": "number"},
            "left_radps": {"type": "number"},
        },
    },
    "gs.Stop": {
        "type": "object",
        "properties": {"t_s": {"type": "number"}, "reason": {"type": "string"}, "repeat": {"type": "integer"}},
    },
    "gs.Formation": {
        "type": "object",
        "properties": {
            "t_s": {"type": "number"},
            "distance_m": {"type": "number"},
            "angle_deg": {"type": "number"},
            "slot_error_m": {"type": "number"},
        },
    },
    "gs.Event": {
        "type": "object",
        "description": "an event of events.jsonl; each type adds its own fields",
        "properties": {
            "t_s": {"type": "number"},
            "type": {"type": "string"},
            "vehicle": {"type": "string"},
            "level": {"type": "integer", "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        },
        "additionalProperties": True,
    },
    "gs.Tick": {"type": "object", "properties": {"k": {"type": "integer"}, "t_s": {"type": "number"}}},
    "gs.Report": {
        "type": "object",
        "properties": {
            "type": {"type": "string", "description": "fault, heartbeat, telemetry, stop_ack or arm_ack"},
            "t_s": {"type": "number"},
            "seq": {"type": "integer"},
            "gamma": {"type": "array", "description": "fault: loss of effectiveness per actuator"},
            "values": {"type": "array", "description": "telemetry: [name, value] pairs"},
            "reason": {"type": "string", "description": "stop_ack: the reason of the stop confirmed"},
            "armed": {"type": "boolean", "description": "arm_ack: the vehicle's arm state now"},
            "accepted": {"type": "boolean", "description": "arm_ack: whether it did what was asked"},
        },
    },
}


DEFAULT_CHUNK_SIZE = 16 * 1024
"""Bytes of messages per MCAP chunk: a crash loses at most the chunk in progress (≈ 80 ms of the paper
experiment's log). Measured per-message cost at 4 / 16 / 64 KiB: see ``docs/benchmarks.md``."""

SPILL_ENTRIES = 32 * 1024
"""Chunk-index integers (8 bytes each) a :class:`McapWriter` with ``index_spill`` keeps before handing
them to its spill file: 256 KiB, ≈ 470 chunks of a 1 + 6 real-time run (≈ 10 s of its log)."""
INDEX_SPILL_NAME = "log.mcap.chunk-index"
"""The run's spill file of chunk indexes, beside ``log.mcap``; removed when the summary is written."""

LIBRARY = "ftcc-ground-station"

# Message record: opcode (1), record length (8), channel id (2), sequence (4), log time (8), publish time (8).
_pack_message_header = struct.Struct("<BQHIQQ").pack
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
# Chunk record up to its records: opcode, length, start, end, uncompressed size, crc, compression "" (u32 0), size.
_CHUNK_HEADER = struct.Struct("<BQQQQIIQ")
_CHUNK_FIELDS = 8 + 8 + 8 + 4 + 4 + 8
# Message index record up to its entries: opcode, length, channel id, entries length.
_INDEX_HEADER = struct.Struct("<BQHI")
# A message index's entries are little-endian u64: array("Q") holds native ones, swapped on a big-endian machine.
_BIG_ENDIAN = sys.byteorder == "big"
_index_entries = partial(array, "Q")


class McapWriter:
    """A small MCAP writer for this log: chunked, uncompressed, message- and chunk-indexed, with a summary.

    It writes what ``mcap.writer.Writer(stream, chunk_size, CompressionType.NONE)`` writes (schemas and
    channels inside the chunks, a message index after each chunk, a summary with schemas, channels,
    statistics and chunk indexes, CRCs of chunks and summary), at ≈ 1 µs per message instead of ≈ 10 µs:
    message records are framed with one ``struct`` call into a ``bytearray``, and the records written
    once per chunk or per file use the ``mcap`` package's own record classes.

    Every completed chunk is written and flushed to the operating system at once (crash safety).

    :param stream: a binary file opened for writing, positioned at its start.
    :param chunk_size: a chunk is completed as soon as its records reach this many bytes.
    :param index_spill: the file the chunk indexes are spilled to (None: kept in memory).
    :param background: the spill file written by a thread (real time) or directly (lockstep).
    """

    def __init__(
        self,
        stream: IO[bytes] | BackgroundWriter | DirectWriter,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        index_spill: Path | None = None,
        spill_entries: int = SPILL_ENTRIES,
        background: bool = True,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError("chunk_size must be > 0")
        if spill_entries <= 0:
            raise ValueError("spill_entries must be > 0")
        # The summary's chunk indexes grow with the run (a 1 + 6 real-time run: 44 chunks a second with
        # 32 channels each, 561 bytes of index a chunk, 1.4 MiB a minute; found with memray). With
        # ``index_spill`` they are handed to that file whenever ``spill_entries`` integers have
        # gathered, and read back, a batch at a time, when the summary is written: memory stays flat.
        # Its background writer starts here, before any loop (a thread started inside a real-time tick
        # stalls it: docs/benchmarks-history.md, session 3).
        self._spill_path = index_spill
        self._spill = open_writer(index_spill, "wb", background=background) if index_spill is not None else None
        self._spill_entries = spill_entries
        self._stream = stream
        self._chunk_size = chunk_size
        self._offset = 0  # bytes written to the stream so far
        self._buf = bytearray()  # records of the chunk in progress
        # The chunk in progress's messages: per channel (in the order of its first message in the chunk)
        # its message index's entries [log time [ns], offset in the chunk, ...] (u64, written as they
        # are), and every message's log time [ns]. The chunk's start, end and message counts are taken
        # from them when it is completed, not kept up per message.
        self._index: defaultdict[int, array[int]] = defaultdict(_index_entries)
        self._times: list[int] = []
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # chunk indexes for the summary, packed (a long run writes thousands of chunks): per chunk
        # start, end, chunk offset, chunk length, index length, data size, n, then n × (channel, offset)
        self._chunk_index = array("Q")
        self._chunk_count = 0
        self._counts: dict[int, int] = {}
        self.message_count = 0
        self._start_ns = 0
        self._end_ns = 0
        self._finished = False

    # ------------------------------------------------------------------ file structure
    def _write(self, data: bytes | bytearray) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def start(self, profile: str = "", library: str = LIBRARY) -> None:
        """Write the magic and the header record."""
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._write(MCAP0_MAGIC + rb.end())

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Add a schema (recorded in the current chunk and in the summary); returns its id (1, 2, …)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        rb = RecordBuilder()
        schema.write(rb)
        self._buf += rb.end()
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        """Add a channel (recorded in the current chunk and in the summary); returns its id (1, 2, …)."""
        channel = Channel(
            id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding, schema_id=schema_id, metadata={}
        )
        self._channels.append(channel)
        self._counts[channel.id] = 0
        rb = RecordBuilder()
        channel.write(rb)
        self._buf += rb.end()
        return channel.id

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int) -> None:
        """Append one message record to the chunk in progress (times in ns); complete the chunk when full."""
        buf = self._buf
        idx = self._index[channel_id]
        idx.append(log_time_ns)
        idx.append(len(buf))
        self._times.append(log_time_ns)
        buf += _pack_message_header(0x05, _MESSAGE_FIELDS + len(data), channel_id, 0, log_time_ns, publish_time_ns)
        buf += data
        if len(buf) >= self._chunk_size:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Complete the chunk in progress (if it holds a message): chunk, message indexes, flushed to the OS."""
        index = self._index
        if not index:
            return
        data = self._buf
        chunk_offset = self._offset
        chunk_length = _CHUNK_HEADER.size + len(data)
        pos = chunk_offset + chunk_length  # where the next message index record starts
        parts: list[bytes | bytearray | array[int]] = [b"", data]  # the chunk's header, once its times are known
        # its chunk index: start, end, chunk offset, chunk length, index length, data size, n, n × (channel, offset)
        entry = [0, 0, chunk_offset, chunk_length, 0, len(data), len(index)]
        times = self._times
        counts = self._counts
        pack_index = _INDEX_HEADER.pack
        for channel_id, entries in index.items():  # a message index record per channel: header, entries
            counts[channel_id] += len(entries) >> 1
            size = 8 * len(entries)
            if _BIG_ENDIAN:  # swapped in a copy: a flush that failed and is tried again swaps the same entries
                entries = array("Q", entries)
                entries.byteswap()
            parts.append(pack_index(0x07, 2 + 4 + size, channel_id, size))
            parts.append(entries)
            entry += (channel_id, pos)
            pos += _INDEX_HEADER.size + size
        start = entry[0] = min(times)
        end = entry[1] = max(times)
        entry[4] = pos - chunk_offset - chunk_length
        parts[0] = _CHUNK_HEADER.pack(
            0x06, _CHUNK_FIELDS + len(data), start, end, len(data), zlib.crc32(data), 0, len(data)
        )
        self._write(b"".join(parts))
        self._stream.flush()
        packed = self._chunk_index
        packed.extend(entry)  # one call: the packed index never holds half an entry
        if self._spill is not None and len(packed) >= self._spill_entries:
            self._spill_index()
        self._chunk_count += 1
        if self.message_count == 0:
            self._start_ns, self._end_ns = start, end
        else:
            self._start_ns, self._end_ns = min(self._start_ns, start), max(self._end_ns, end)
        self.message_count += len(times)
        self._buf = bytearray()
        self._index = defaultdict(_index_entries)
        self._times = []

    def _spill_index(self) -> None:
        """Hand the gathered chunk indexes to the spill file: a batch is its length (u64), then its integers."""
        assert self._spill is not None
        packed = self._chunk_index
        self._spill.write(struct.pack("<Q", len(packed)) + packed.tobytes())
        self._chunk_index = array("Q")

    def _index_batches(self) -> Iterator[array[int]]:
        """The chunk indexes in order, a batch at a time: the spilled ones (read back), then the rest."""
        if self._spill is not None:
            self._spill.close()  # everything written
            assert self._spill_path is not None
            with open(self._spill_path, "rb") as f:
                while head := f.read(8):
                    (n,) = struct.unpack("<Q", head)
                    batch = array("Q")
                    batch.frombytes(f.read(8 * n))
                    yield batch
        yield self._chunk_index

    def _chunk_index_records(self, packed: array[int]) -> Iterator[ChunkIndex]:
        i = 0
        while i < len(packed):
            start, end, offset, length, index_length, size, n = packed[i : i + 7]
            pairs = packed[i + 7 : i + 7 + 2 * n]
            yield ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=offset,
                chunk_length=length,
                message_index_offsets=dict(zip(pairs[0::2], pairs[1::2], strict=True)),
                message_index_length=index_length,
                compression="",
                compressed_size=size,
                uncompressed_size=size,
            )
            i += 7 + 2 * n

    def finish(self) -> None:
        """Complete the last chunk, then write the data end, the summary, the footer and the closing magic."""
        if self._finished:
            return
        self._finished = True
        self.flush_chunk()
        if self._buf:  # schemas or channels registered after the last message: keep them in the data section
            self._write(self._buf)
            self._buf = bytearray()
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._write(rb.end())
        summary_start = self._offset
        # The summary is written as it is built (its chunk indexes a batch at a time), its CRC on the way.
        written, crc = 0, 0
        groups: list[SummaryOffset] = []

        def emit(records: Iterable[Any]) -> None:
            nonlocal written, crc
            rb = RecordBuilder()
            for r in records:
                r.write(rb)
            data = rb.end()
            crc = zlib.crc32(data, crc)
            written += len(data)
            self._write(data)

        def group(opcode: int, batches: Iterable[Iterable[Any]]) -> None:
            begin = written
            for records in batches:
                emit(records)
            start, length = summary_start + begin, written - begin
            groups.append(SummaryOffset(group_opcode=opcode, group_start=start, group_length=length))

        group(Opcode.SCHEMA, [self._schemas])
        group(Opcode.CHANNEL, [self._channels])
        stats = Statistics(
            attachment_count=0,
            channel_count=len(self._channels),
            channel_message_counts={k: v for k, v in self._counts.items() if v},
            chunk_count=self._chunk_count,
            message_count=self.message_count,
            metadata_count=0,
            message_start_time=self._start_ns,
            message_end_time=self._end_ns,
            schema_count=len(self._schemas),
        )
        group(Opcode.STATISTICS, [[stats]])
        group(Opcode.CHUNK_INDEX, (self._chunk_index_records(b) for b in self._index_batches()))
        group(Opcode.ATTACHMENT_INDEX, [])
        group(Opcode.METADATA_INDEX, [])
        summary_offset_start = summary_start + written
        emit(groups)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        if self._spill_path is not None:
            self._spill_path.unlink(missing_ok=True)
        rb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(rb)
        self._write(rb.end() + MCAP0_MAGIC)
        self._stream.flush()


def _not_serialisable(obj: Any) -> Any:
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


# The standard library's C JSON encoder, made once (``json.dumps`` makes one per call and checks cycles):
# the fallback of :func:`json_bytes`, for the payloads orjson does not write as ``json.dumps`` would.
_encode_c = (
    c_make_encoder(None, _not_serialisable, encode_basestring_ascii, None, ": ", ", ", False, False, True)
    if c_make_encoder is not None
    else None
)
_ORJSON_OPTIONS = orjson.OPT_PASSTHROUGH_DATACLASS
# Whether orjson's text holds ``null``: ``b"null" in data`` first tries ``b"null"`` as an integer (a
# TypeError raised and cleared, ≈ 0.1 µs); re's literal search does not, and it is faster on long texts
# (a 51-body mocap frame: 2.6 µs against 4.4 µs).
_find_null = re.compile(b"null").search


def _json_stdlib(payload: Any) -> bytes:
    if _encode_c is None:
        return json.dumps(payload).encode()
    return "".join(_encode_c(payload, 0)).encode()


def json_bytes(payload: Any) -> bytes:
    """``payload`` as JSON (UTF-8): what ``json.dumps(payload)`` means, written by orjson (compact; a float
    as its shortest round-trip digits, like ``repr``, e.g. ``1e-7`` for ``1e-07``): a 51-body mocap
    frame's record 52 µs against 518 µs with ``json.dumps`` (``python -m tools.bench``, hot parts).

    orjson writes NaN and the infinities as ``null``; such payloads (any ``null`` in the text, also a
    genuine ``None``) are written by the standard library's encoder instead, which spells them ``NaN``,
    ``Infinity``, so that a replay reads back the same numbers. Anything orjson does not take (numpy
    scalars, non-string keys) also goes there; what neither takes raises ``TypeError``.
    """
    try:
        data = orjson.dumps(payload, option=_ORJSON_OPTIONS)
    except TypeError:
        return _json_stdlib(payload)
    if _find_null(data) is not None:
        return _json_stdlib(payload)
    return data


def _stamp(t_s: float) -> dict[str, int]:
    sec = math.floor(t_s)
    return {"sec": int(sec), "nsec": round((t_s - sec) * 1e9)}


class RunLog:
    """Writes the run's MCAP log and event journal. ``mcap=False`` keeps events only (journal and memory).

    :param run_dir: the run directory (``log.mcap`` and ``events.jsonl`` are created in it).
    :param mcap: write ``log.mcap``.
    :param chunk_size: MCAP chunk size [bytes] (small for crash safety).
    :param background: the files are written by background threads, so that a disk stall never blocks
        a real-time tick; False (lockstep runs, which have no deadline): written directly, each chunk
        and event handed to the operating system as it is written.
    """

    def __init__(
        self,
        run_dir: Path,
        mcap: bool = True,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        sink: Callable[[dict[str, Any]], None] | None = None,
        background: bool = True,
    ) -> None:
        self.run_dir = run_dir
        self.events: list[dict[str, Any]] = []
        self.sink = sink  # e.g. the live view: every event, as it happens
        self._events_file = open_writer(run_dir / "events.jsonl", "wb", text=True, flush_s=0.05, background=background)
        self._file: BackgroundWriter | DirectWriter | None = None
        self._writer: McapWriter | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._pose_topics: dict[str, str] = {}
        self.messages = 0
        if mcap:
            self._file = open_writer(run_dir / "log.mcap", "wb", background=background)
            self._writer = McapWriter(
                self._file, chunk_size=chunk_size, index_spill=run_dir / INDEX_SPILL_NAME, background=background
            )
            self._writer.start(profile="", library=LIBRARY)

    def channel(self, topic: str, schema: str) -> int:
        """The id of ``topic``'s channel, registered (with ``schema``, a key of :data:`SCHEMAS`) the first
        time: what :meth:`write` takes, for a caller that logs a topic often to look it up once. Without
        ``log.mcap``, the id it would have had there."""
        ch = self._channels.get(topic)
        if ch is not None:
            return ch
        if self._writer is None:
            ch = len(self._channels) + 1
        else:
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._writer.register_schema(
                    name=schema, encoding="jsonschema", data=json.dumps(SCHEMAS[schema]).encode()
                )
                self._schemas[schema] = sid
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        self._channels[topic] = ch
        return ch

    def declare(self, channels: Iterable[tuple[str, str]]) -> None:
        """Register (topic, schema) channels now, before the loop: a channel's first message otherwise
        registers it (and its schema) inside a tick, ≈ 1 ms each on this machine."""
        for topic, schema in channels:
            self.channel(topic, schema)

    def log(self, topic: str, schema: str, t_s: float, payload: dict[str, Any]) -> None:
        """Log ``payload`` (JSON-able) on ``topic`` with schema ``schema`` (a key of :data:`SCHEMAS`) at ``t_s`` [s]."""
        self.write(self.channel(topic, schema), t_s, payload)

    def log_bytes(self, topic: str, schema: str, t_s: float, data: bytes) -> None:
        """Log an already encoded JSON message ``data`` on ``topic`` at ``t_s`` [s]."""
        self.write_bytes(self.channel(topic, schema), t_s, data)

    def write(self, channel: int, t_s: float, payload: dict[str, Any]) -> None:
        """Log ``payload`` (JSON-able) on ``channel`` (:meth:`channel`) at ``t_s`` [s]."""
        self.write_many(((channel, t_s, payload),))

    def write_bytes(self, channel: int, t_s: float, data: bytes) -> None:
        """Log an already encoded JSON message ``data`` on ``channel`` (:meth:`channel`) at ``t_s`` [s]."""
        self.write_many(((channel, t_s, data),))

    def write_many(self, records: Iterable[tuple[int, float, Any]]) -> None:
        """Log several records, in order: per record its channel (:meth:`channel`), time [s] and payload
        (JSON-able, or its JSON already encoded: ``bytes``). What :meth:`write` and :meth:`write_bytes`
        do per record, in one call (a tick's records: ≈ 0.5 µs less each); a time equal to the previous
        record's is converted to ns once. Each record is written as it comes: if ``records`` (e.g. a
        generator) raises half-way, the records before it are logged."""
        writer = self._writer
        add = None if writer is None else writer.add_message
        t_last, ns = math.nan, 0  # the last record's time [s] and log time [ns]
        n = 0
        try:
            for channel, t_s, payload in records:
                data = payload if type(payload) is bytes else json_bytes(payload)
                if add is None:
                    continue
                if t_s != t_last:
                    t_last = t_s
                    ns = round(t_s * 1e9) if t_s > 0.0 else 0  # log time [ns], never negative
                add(channel, ns, data, ns)
                n += 1
        finally:
            self.messages += n

    def pose(self, vehicle: str, t_s: float, pos: tuple[float, ...], quat_xyzw: tuple[float, ...]) -> None:
        """Log a ``foxglove.PoseInFrame`` of ``vehicle`` in frame ``world`` at ``t_s`` [s] (on ``/pose/<vehicle>``).

        :param pos: position (x, y, z) [m].
        :param quat_xyzw: orientation, unit quaternion body → world, scalar last.
        """
        topic = self._pose_topics.get(vehicle)
        if topic is None:
            topic = self._pose_topics[vehicle] = f"/pose/{vehicle}"
        self.write_poses(t_s, [(self.channel(topic, "foxglove.PoseInFrame"), pos, quat_xyzw)])

    def write_poses(self, t_s: float, poses: Iterable[tuple[int, tuple[float, ...], tuple[float, ...]]]) -> None:
        """:meth:`pose` of several vehicles at ``t_s`` [s]: per pose its channel (:meth:`channel` of
        ``/pose/<vehicle>``), position and orientation."""
        if self._writer is None:
            return
        stamp = _stamp(t_s)
        self.write_many(
            (
                channel,
                t_s,
                {
                    "timestamp": stamp,
                    "frame_id": "world",
                    "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                },
            )
            for channel, (x, y, z), (qx, qy, qz, qw) in poses
        )

    def event(self, t_s: float, type_: str, vehicle: str = "", level: int = 2, **fields: Any) -> dict[str, Any]:
        """Record an event (decision, fault, warning): journal, MCAP and the in-memory list."""
        ev: dict[str, Any] = {"t_s": round(t_s, 6), "type": type_, "vehicle": vehicle, "level": level, **fields}
        self.events.append(ev)
        if self.sink is not None:
            self.sink(ev)
        self._events_file.write(json.dumps(ev) + "\n")
        text = f"{type_} {vehicle} " + " ".join(f"{k}={v}" for k, v in fields.items())
        self.log(
            "/events",
            "foxglove.Log",
            t_s,
            {
                "timestamp": _stamp(t_s),
                "level": level,
                "message": text.strip(),
                "name": "ground_station",
                "file": "",
                "line": 0,
            },
        )
        self.log("/events/structured", "gs.Event", t_s, ev)
        return ev

    def close(self) -> None:
        """Finish the MCAP file (summary and indexes) and close both files; safe to call twice. If the
        summary cannot be written (the disk, or a writer cut by an error), the file is closed without
        it — every chunk written so far stays readable (``ground-station recover``) — and the error is
        logged, not raised: it must not hide what ended the run."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            try:
                writer.finish()
            except Exception as exc:
                logging.getLogger(__name__).error(
                    "log.mcap: summary not written (%s: %s); its chunks stay readable: ground-station recover %s",
                    type(exc).__name__, exc, self.run_dir,
                )  # fmt: skip
        if self._file is not None:
            self._file.close()
            self._file = None
        if not self._events_file.closed:
            self._events_file.close()
