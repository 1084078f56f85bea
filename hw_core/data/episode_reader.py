"""Read an episode back: finished files, and files whose writer died (no footer).

A finished file is read through its summary (indexes, statistics). A file without a footer
is read from the start, up to the end of its last complete record, with mcap's
`NonSeekingReader`; what lies after (a chunk cut short by the crash) is ignored and
reported in `Episode.lost_tail_bytes`. `recover` turns such a file into a finished one.
"""

from __future__ import annotations

import base64
import io
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from hw_core.data.episode_writer import METADATA_NAME

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = struct.Struct("<BQ")  # opcode, length of the record's content
FOOTER_RECORD_SIZE = RECORD_HEADER.size + 20  # summary start, summary offset start, crc
IMAGE_SCHEMA = "foxglove.CompressedImage"
# What decoding damaged bytes raises (bad records, bad CRC, bad compressed data).
CORRUPT_DATA_ERRORS = (McapError, ValueError, struct.error, zstandard.ZstdError)


class EpisodeReadError(Exception):
    """An episode file is missing, unreadable, not MCAP, or corrupt."""


class TopicInfo(NamedTuple):
    schema_name: str
    count: int


# ----------------------------------------------------------------------------- file layout
@dataclass(frozen=True)
class FileLayout:
    """What a walk over the record headers found, before any record is decoded."""

    size: int  # bytes in the file
    complete: bool  # ends with a footer and the closing magic
    readable_end: int  # offset just after the last complete record

    @property
    def lost_tail_bytes(self) -> int:
        return self.size - self.readable_end if not self.complete else 0


def open_episode(path: Path | str) -> BinaryIO:
    """Open for reading, or EpisodeReadError naming the file and the reason."""
    try:
        return open(path, "rb")
    except OSError as exc:
        raise EpisodeReadError(f"cannot read episode {path}: {exc.strerror or exc}") from exc


def scan_layout(f: BinaryIO, path: Path | str) -> FileLayout:
    """Walk record headers (seeking over contents) to find where the complete records end.

    Stops at a record that runs past the end of the file (cut short by a crash) or at
    opcode 0, which MCAP never uses: a file system can leave a zero-filled tail after a
    power loss.
    """
    size = f.seek(0, io.SEEK_END)
    f.seek(0)
    if size == 0:
        raise EpisodeReadError(f"{path}: the file is empty (the writer died before writing anything)")
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise EpisodeReadError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    position = len(MCAP_MAGIC)
    while True:
        f.seek(position)
        header = f.read(RECORD_HEADER.size)
        if len(header) < RECORD_HEADER.size:
            break
        opcode, length = RECORD_HEADER.unpack(header)
        end = position + RECORD_HEADER.size + length
        if opcode == 0 or end > size:
            break
        position = end
        if opcode == Opcode.FOOTER:
            f.seek(position)
            complete = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC and position + len(MCAP_MAGIC) == size
            return FileLayout(size, complete, position)
    return FileLayout(size, False, position)


def has_footer(f: BinaryIO) -> bool:
    """Cheap check that a file ends in a footer and the closing magic."""
    size = f.seek(0, io.SEEK_END)
    if size < 2 * len(MCAP_MAGIC) + FOOTER_RECORD_SIZE:
        return False
    f.seek(size - len(MCAP_MAGIC) - FOOTER_RECORD_SIZE)
    tail = f.read(FOOTER_RECORD_SIZE + len(MCAP_MAGIC))
    opcode, length = RECORD_HEADER.unpack_from(tail)
    return opcode == Opcode.FOOTER and length == 20 and tail.endswith(MCAP_MAGIC)


class PrefixStream(io.RawIOBase):
    """The first `length` bytes of a file, so that a stream reader meets a clean end of
    file after the last complete record instead of a record cut in half."""

    def __init__(self, f: BinaryIO, length: int):
        f.seek(0)
        self._file = f
        self._left = length

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = min(len(buffer), self._left)
        if n <= 0:
            return 0
        data = self._file.read(n)
        buffer[: len(data)] = data
        self._left -= len(data)
        return len(data)


# ----------------------------------------------------------------------------- episode
class Episode:
    """One episode file. Topics are MCAP channel topics (`/leader/state`, …).

    `complete` is False for a file whose writer died (no footer); `lost_tail_bytes` then
    counts the bytes after its last complete record. `metadata` is the "hapticworld"
    metadata record ({} if absent); `start_ns`/`end_ns` the first and last log times.
    """

    def __init__(self, path: Path, *, complete: bool, lost_tail_bytes: int, readable_end: int,
                 metadata: dict[str, str], topics: dict[str, TopicInfo], start_ns: int, end_ns: int):
        self.path = path
        self.complete = complete
        self.lost_tail_bytes = lost_tail_bytes
        self.metadata = metadata
        self.start_ns = start_ns
        self.end_ns = end_ns
        self._topics = topics
        self._readable_end = readable_end

    def __repr__(self) -> str:
        return (f"Episode({str(self.path)!r}, complete={self.complete}, "
                f"messages={self.message_count}, topics={len(self._topics)})")

    def topics(self) -> dict[str, TopicInfo]:
        """topic -> (schema name, message count)."""
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return sum(info.count for info in self._topics.values())

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def messages(self, topic: str) -> Iterator[tuple[int, dict]]:
        """(log_time_ns, JSON body) of every message on `topic`, in log-time order."""
        self._check_topic(topic)
        for log_time_ns, channel, data in self._raw_messages(topic):
            if channel.message_encoding != "json":
                raise EpisodeReadError(f"{self.path}: {topic} is {channel.message_encoding}, not json")
            yield log_time_ns, json.loads(data)

    def images(self, topic: str) -> Iterator[tuple[int, str, bytes]]:
        """(log_time_ns, format, encoded image bytes) of a foxglove.CompressedImage topic."""
        schema_name = self._check_topic(topic).schema_name
        if schema_name != IMAGE_SCHEMA:
            raise ValueError(f"{self.path}: {topic} carries {schema_name}, not {IMAGE_SCHEMA}")
        for log_time_ns, body in self.messages(topic):
            yield log_time_ns, body["format"], base64.b64decode(body["data"])

    def _check_topic(self, topic: str) -> TopicInfo:
        if topic not in self._topics:
            raise KeyError(f"{self.path}: no topic {topic!r}; topics: {sorted(self._topics)}")
        return self._topics[topic]

    def _raw_messages(self, topic: str) -> Iterator[tuple[int, Channel, bytes]]:
        with open_episode(self.path) as f:
            if self.complete:
                try:
                    for _, channel, message in make_reader(f).iter_messages(topics=[topic], log_time_order=True):
                        yield message.log_time, channel, message.data
                except CORRUPT_DATA_ERRORS as exc:
                    raise EpisodeReadError(f"{self.path}: corrupt data: {exc}") from exc
                return
            # No index: read in file order, then sort. sorted() is stable, so messages with
            # equal log times keep their file order.
            found = []
            reader = NonSeekingReader(PrefixStream(f, self._readable_end))
            try:
                for _, channel, message in reader.iter_messages(topics=[topic], log_time_order=False):
                    found.append((message.log_time, channel, message.data))
            except EndOfFile:
                pass  # the end of the last complete record: where the writer died
            except CORRUPT_DATA_ERRORS as exc:
                raise EpisodeReadError(f"{self.path}: corrupt data: {exc}") from exc
        found.sort(key=lambda item: item[0])
        yield from found


def read_episode(path: Path | str) -> Episode:
    """Open an episode file, finished or not; EpisodeReadError if it cannot be read."""
    path = Path(path)
    with open_episode(path) as f:
        if has_footer(f):
            info = _info_from_summary(f, path)
            if info is not None:
                size = f.seek(0, io.SEEK_END)
                return Episode(path, complete=True, lost_tail_bytes=0, readable_end=size, **info)
        layout = scan_layout(f, path)
        info = _info_from_scan(f, path, layout.readable_end)
        return Episode(path, complete=layout.complete, lost_tail_bytes=layout.lost_tail_bytes,
                       readable_end=layout.readable_end, **info)


def _info_from_summary(f: BinaryIO, path: Path):
    """metadata, topics, start and end from a finished file's summary; None if it has none."""
    try:
        f.seek(0)
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return None
        metadata = _hapticworld_metadata(reader.iter_metadata())
    except CORRUPT_DATA_ERRORS as exc:
        raise EpisodeReadError(f"{path}: corrupt summary: {exc}") from exc
    stats = summary.statistics
    topics: dict[str, TopicInfo] = {}
    for channel_id, channel in summary.channels.items():
        schema = summary.schemas.get(channel.schema_id)
        _add_topic(topics, channel.topic, schema.name if schema else "", stats.channel_message_counts.get(channel_id, 0))
    return dict(metadata=metadata, topics=topics, start_ns=stats.message_start_time, end_ns=stats.message_end_time)


def _info_from_scan(f: BinaryIO, path: Path, readable_end: int):
    """The same, by reading every record up to `readable_end` (files without a summary)."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    metadata_records: list[Metadata] = []
    start_ns, end_ns = None, None
    try:
        for record in StreamReader(PrefixStream(f, readable_end)).records:
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
                start_ns = record.log_time if start_ns is None else min(start_ns, record.log_time)
                end_ns = record.log_time if end_ns is None else max(end_ns, record.log_time)
            elif isinstance(record, Channel):
                channels.setdefault(record.id, record)
            elif isinstance(record, Schema):
                schemas.setdefault(record.id, record)
            elif isinstance(record, Metadata):
                metadata_records.append(record)
    except EndOfFile:
        pass  # where the writer died
    except CORRUPT_DATA_ERRORS as exc:
        raise EpisodeReadError(f"{path}: corrupt data: {exc}") from exc
    topics: dict[str, TopicInfo] = {}
    for channel_id, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        _add_topic(topics, channel.topic, schema.name if schema else "", counts.get(channel_id, 0))
    return dict(metadata=_hapticworld_metadata(metadata_records), topics=topics, start_ns=start_ns or 0, end_ns=end_ns or 0)


def _add_topic(topics: dict[str, TopicInfo], topic: str, schema_name: str, count: int) -> None:
    # Two channels on one topic (not written by EpisodeWriter, but legal MCAP) add up.
    previous = topics.get(topic)
    if previous is not None:
        topics[topic] = TopicInfo(previous.schema_name, previous.count + count)
    else:
        topics[topic] = TopicInfo(schema_name, count)


def _hapticworld_metadata(records) -> dict[str, str]:
    for record in records:
        if record.name == METADATA_NAME:
            return dict(record.metadata)
    return {}
