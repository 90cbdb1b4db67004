"""Reading a run's ``log.mcap`` as written, also when the run never finished (a crash, a kill, a power cut).

:class:`~ground_station.runlog.McapWriter` hands every completed chunk to the operating system as it
is written, so a run that dies keeps every chunk but the one in progress; what it lacks is the end:
the summary (schemas, channels, chunk indexes, statistics) and the footer. Readers that start from
the footer (``mcap.reader.make_reader`` on a file: the seeking reader) refuse such a file. A
:class:`LogScan` reads the records from the start instead, in the order they were written, and stops
cleanly where the file was cut (or at the first record that fails its CRC), saying where and why.
:func:`recover` writes what was read to a complete, indexed MCAP file.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader


class LogReadError(ValueError):
    """The file is not an MCAP log at all (its start is not MCAP's magic and header)."""


@dataclass(frozen=True)
class LogEnd:
    """How a scanned log ended.

    :param complete: the file ends with its footer (the run closed its log).
    :param messages: messages read.
    :param read_bytes: bytes of whole, valid records from the start of the file.
    :param file_bytes: the file's size.
    :param reason: why reading stopped before a footer ("" if complete).
    :param last_log_time_ns: log time of the last message read (0 if none).
    """

    complete: bool
    messages: int
    read_bytes: int
    file_bytes: int
    reason: str
    last_log_time_ns: int

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last whole record (the chunk in progress when the run died, cut short)."""
        return self.file_bytes - self.read_bytes

    def describe(self) -> str:
        if self.complete:
            return f"complete: {self.messages} messages"
        return (
            f"the log ends without its summary ({self.reason}): the run did not close it (a crash or a kill); "
            f"{self.messages} messages up to t = {self.last_log_time_ns / 1e9:.3f} s read, "
            f"{self.lost_bytes} bytes after the last whole record dropped"
        )


class LogScan:
    """The messages of one ``log.mcap`` in file order; after iterating, :attr:`end` says how it ended.

    ::

        scan = LogScan(run_dir / "log.mcap")
        for schema, channel, message in scan:
            ...
        if not scan.end.complete:
            print(scan.end.describe())
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.end: LogEnd | None = None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def __iter__(self) -> Iterator[tuple[Schema | None, Channel, Message]]:
        size = self.path.stat().st_size
        n, last_ns, read_bytes, reason, complete = 0, 0, 0, "", False
        with open(self.path, "rb") as fh:
            reader = StreamReader(fh, skip_magic=False, emit_chunks=False, validate_crcs=True)
            records = reader.records
            while True:
                try:
                    record = next(records)
                except StopIteration:  # after the footer and the closing magic
                    complete = True
                    break
                except Exception as exc:  # a record cut short fails in many ways (struct, CRC, end of file)
                    if read_bytes == 0:
                        raise LogReadError(f"{self.path}: not an MCAP log ({_reason(exc, False)})") from exc
                    reason = _reason(exc, read_bytes == size)
                    break
                read_bytes = _consumed(reader)
                if isinstance(record, Schema):
                    self.schemas[record.id] = record
                elif isinstance(record, Channel):
                    self.channels[record.id] = record
                elif isinstance(record, Message):
                    channel = self.channels.get(record.channel_id)
                    if channel is None:
                        reason = f"a message on channel {record.channel_id}, which was never declared"
                        break
                    n += 1
                    last_ns = record.log_time
                    yield self.schemas.get(channel.schema_id), channel, record
        self.end = LogEnd(complete, n, size if complete else read_bytes, size, reason, last_ns)


def _consumed(reader: StreamReader) -> int:
    """Bytes the reader has taken from the file so far (whole records only: it reads one at a time)."""
    return int(reader._stream.count)


def _reason(exc: Exception, at_end: bool) -> str:
    if isinstance(exc, (EndOfFile, struct.error)):
        return "it ends after its last whole record" if at_end else "cut off inside a record"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def recover(src: Path, dest: Path) -> LogEnd:
    """Write every message :class:`LogScan` reads from ``src`` to ``dest``: a complete MCAP file (chunks,
    message indexes, summary, footer) with the same schemas, channels and messages in the same order,
    in one pass over ``src``. Returns how ``src`` ended; a complete ``src`` needs no recovery and
    leaves ``dest`` as it was. ``dest`` must differ from ``src``."""
    from .runlog import LIBRARY, McapWriter

    if dest.resolve() == src.resolve():
        raise ValueError(f"{dest}: the recovered log must not overwrite the one it is read from")
    scan = LogScan(src)
    partial = dest.with_name(dest.name + ".partial")
    try:
        with open(partial, "wb") as f:
            writer = McapWriter(f, background=False)
            writer.start(profile="", library=LIBRARY)
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}

            def declare() -> None:  # every channel the scan has met so far (also those without messages), in order
                for channel in scan.channels.values():
                    if channel.id in channel_ids:
                        continue
                    schema = scan.schemas.get(channel.schema_id)
                    sid = 0
                    if schema is not None:
                        if schema.id not in schema_ids:
                            schema_ids[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                        sid = schema_ids[schema.id]
                    channel_ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, sid)

            for _, channel, message in scan:
                if channel.id not in channel_ids:
                    declare()
                writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
            declare()
            writer.finish()
        assert scan.end is not None
        if scan.end.complete:
            partial.unlink()
        else:
            partial.replace(dest)
    except BaseException:
        partial.unlink(missing_ok=True)  # nothing half-written is left behind
        raise
    return scan.end
