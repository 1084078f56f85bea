"""Repair an episode whose writer died: copy every complete chunk into a finished MCAP file.

The copy keeps schemas, channels, metadata, attachments and every message (log time,
publish time, sequence, bytes) of the records that are whole; the tail cut short by the
crash is dropped and counted. A chunk that is whole but fails its CRC or decompression is
skipped and counted too. It works on finished files as well (then nothing is lost).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from hw_core.data.episode_reader import (
    CORRUPT_DATA_ERRORS, EpisodeReadError, PrefixStream, open_episode, scan_layout,
)
from hw_core.data.episode_writer import CHUNK_SIZE_BYTES, EpisodeWriteError

RECOVER_LIBRARY = "hapticworld recover"


@dataclass(frozen=True)
class RecoverReport:
    messages: int  # messages copied
    channels: int  # channels copied
    complete_chunks: int  # chunks read whole from the source
    lost_tail_bytes: int  # bytes after the last complete record (the crash's cut)
    corrupt_chunks: int = 0  # whole chunks whose data did not check out, skipped


class _Copier:
    """Re-registers schemas and channels in the new file as they appear (ids may change)."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.schema_ids: dict[int, int] = {}  # source schema id -> new id
        self.channel_ids: dict[int, int] = {}  # source channel id -> new id
        self.messages = 0

    def copy(self, record) -> None:
        if isinstance(record, Message):
            channel_id = self.channel_ids.get(record.channel_id)
            if channel_id is None:
                return  # its channel was in a corrupt chunk: nothing to attach it to
            self.writer.add_message(channel_id, log_time=record.log_time, data=record.data,
                                    publish_time=record.publish_time, sequence=record.sequence)
            self.messages += 1
        elif isinstance(record, Channel):
            # The summary of a finished file repeats channels and schemas: copy each once.
            if record.id not in self.channel_ids:
                self.channel_ids[record.id] = self.writer.register_channel(
                    record.topic, record.message_encoding, self.schema_ids.get(record.schema_id, 0),
                    dict(record.metadata))
        elif isinstance(record, Schema):
            if record.id not in self.schema_ids:
                self.schema_ids[record.id] = self.writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name,
                                       record.media_type, record.data)
        # Indexes, statistics, data end and footer are rebuilt by the writer.


def recover(src: Path | str, dst: Path | str, *, overwrite: bool = False) -> RecoverReport:
    """Write a finished copy of `src` to `dst` (via a temporary file, so a failed recovery
    leaves no half-written dst). EpisodeReadError for src, EpisodeWriteError for dst."""
    src, dst = Path(src), Path(dst)
    if dst.exists() and src.exists() and os.path.samefile(src, dst):
        raise EpisodeWriteError(dst, "is the file being recovered; choose another output")
    if dst.exists() and not overwrite:
        raise EpisodeWriteError(dst, "already exists; not overwritten unless overwrite=True")
    partial = dst.with_name(dst.name + ".partial")
    with open_episode(src) as source:
        layout = scan_layout(source, src)
        try:
            out = open(partial, "wb")
        except OSError as exc:
            raise EpisodeWriteError(partial, "cannot create the recovered file", exc) from exc
        try:
            with out:
                writer = Writer(out, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
                copier = _Copier(writer)
                complete_chunks, corrupt_chunks = _copy_records(source, src, layout.readable_end, writer, copier)
                writer.finish()
                out.flush()
                os.fsync(out.fileno())
            os.replace(partial, dst)
        except OSError as exc:
            partial.unlink(missing_ok=True)
            raise EpisodeWriteError(dst, "cannot write the recovered file", exc) from exc
        except BaseException:
            partial.unlink(missing_ok=True)
            raise
    return RecoverReport(messages=copier.messages, channels=len(copier.channel_ids),
                         complete_chunks=complete_chunks, lost_tail_bytes=layout.lost_tail_bytes,
                         corrupt_chunks=corrupt_chunks)


def _copy_records(source, src: Path, readable_end: int, writer: Writer, copier: _Copier) -> tuple[int, int]:
    """Copy every record up to `readable_end`; returns (complete chunks, corrupt chunks)."""
    complete_chunks = corrupt_chunks = 0
    started = False
    records = StreamReader(PrefixStream(source, readable_end), emit_chunks=True).records
    try:
        for record in records:
            if isinstance(record, Header):
                writer.start(profile=record.profile, library=RECOVER_LIBRARY)
                started = True
                continue
            if not started:
                raise EpisodeReadError(f"{src}: the first record is not an MCAP header")
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except CORRUPT_DATA_ERRORS:
                    corrupt_chunks += 1
                    continue
                complete_chunks += 1
                for chunk_record in inner:
                    copier.copy(chunk_record)
            else:
                copier.copy(record)
    except EndOfFile:
        pass  # the end of the last complete record
    except CORRUPT_DATA_ERRORS as exc:
        raise EpisodeReadError(f"{src}: corrupt record outside any chunk: {exc}") from exc
    if not started:
        raise EpisodeReadError(f"{src}: no MCAP header record")
    return complete_chunks, corrupt_chunks
