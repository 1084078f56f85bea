"""One MCAP file per episode, written so that a logger that dies loses at most the last second.

Every record is JSON with its JSON Schema (what `schemas.logform.log_records` produces), in
zstd-compressed chunks. A chunk is only on disk once it is finished, so the writer finishes
the chunk in progress at least every `flush_interval_s` (≤ 1 s): on each `write()` and on
`maybe_flush()`, which the logger calls from its idle loop so that a quiet topic is flushed
too. The file is written in place (no temporary name), so whatever was flushed before a
crash stays readable (`read_episode`) and repairable (`recover`).

Not thread-safe: one thread owns a writer.
"""

from __future__ import annotations

import errno as errno_codes
import json
import os
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from mcap.writer import CompressionType, Writer

from hw_core.clock import mono_s
from schemas.logform import LogRecord

METADATA_NAME = "hapticworld"  # the metadata record holding task, config, model id, version
CHUNK_SIZE_BYTES = 1024 * 1024  # a chunk also ends when it grows this big
MAX_FLUSH_INTERVAL_S = 1.0  # DESIGN.md: chunks are flushed at least once a second
WRITER_LIBRARY = "hapticworld episode_writer"
MAX_U64 = 2**64 - 1


class EpisodeWriteError(Exception):
    """An episode file could not be created or written (bad path, full disk, I/O error)."""

    def __init__(self, path: Path | str, reason: str, error: OSError | None = None):
        self.path = Path(path)
        self.reason = reason
        self.errno = error.errno if error is not None else None
        detail = ""
        if error is not None:
            code = errno_codes.errorcode.get(error.errno, "") if error.errno else ""
            detail = f": {error.strerror or error}" + (f" [{code}]" if code else "")
        self.short = f"{reason}{detail} ({self.path.name} in {self.path.parent})"
        super().__init__(f"episode {self.path}: {reason}{detail}")


def open_episode_file(path: Path) -> BinaryIO:
    """Create the file of a new episode. Never overwrite one: an episode is data.
    (Tests replace this function to simulate a full disk.)"""
    return open(path, "xb")


def mcap_topic(topic: str) -> str:
    """The MCAP channel topic of a pipeline topic: the same path with a leading slash."""
    if not topic.strip("/"):
        raise ValueError(f"topic {topic!r} is empty")
    return topic if topic.startswith("/") else "/" + topic


class EpisodeWriter:
    """Writes one episode to `path`; see the module docstring.

    `metadata` (str → str: task, config, model id, software version, …) is stored in a
    metadata record named "hapticworld". `clock` (seconds, monotonic) decides when to flush.
    """

    def __init__(
        self,
        path: Path | str,
        metadata: dict[str, str],
        flush_interval_s: float = 0.5,
        *,
        clock: Callable[[], float] = mono_s,
    ):
        if not 0.0 < flush_interval_s <= MAX_FLUSH_INTERVAL_S:
            raise ValueError(f"flush_interval_s must be in (0, {MAX_FLUSH_INTERVAL_S}] s, got {flush_interval_s}")
        bad = [k for k, v in metadata.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise ValueError(f"metadata keys and values must be strings; not so for {bad}")
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        self.messages_written = 0  # messages handed to write(), flushed or not
        self.bytes_written = 0  # their JSON payload bytes (before compression)
        self._clock = clock
        self._schema_ids: dict[str, int] = {}  # schema name -> MCAP schema id
        self._channels: dict[str, tuple[int, str]] = {}  # MCAP topic -> (channel id, schema name)
        self._unflushed_messages = 0
        self._failure: EpisodeWriteError | None = None
        self._closed = False
        try:
            self._file = open_episode_file(self.path)
        except FileExistsError as exc:
            raise EpisodeWriteError(self.path, "already exists; an episode is never overwritten", exc) from exc
        except OSError as exc:
            raise EpisodeWriteError(self.path, "cannot create the file", exc) from exc
        self._mcap = Writer(self._file, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD)
        try:
            with self._writing("cannot write the file header"):
                self._mcap.start(profile="", library=WRITER_LIBRARY)
                self._mcap.add_metadata(METADATA_NAME, dict(metadata))
                # On disk at once: a bad disk fails here, and a crash keeps the metadata.
                self._mcap.flush()
        except EpisodeWriteError:
            self._close_file_quietly()
            raise
        self._last_flush_s = self._clock()

    # ------------------------------------------------------------------ writing
    def write(self, record: LogRecord, log_time_ns: int, publish_time_ns: int) -> None:
        """Add one record; `log_time_ns` is when the logger received it, `publish_time_ns`
        when its source stamped it. Flushes when the last flush is `flush_interval_s` old."""
        _check_time("log_time_ns", log_time_ns)
        _check_time("publish_time_ns", publish_time_ns)
        self._check_open()
        # Encode before touching the file, so a bad body leaves the writer usable.
        data = json.dumps(record.body, separators=(",", ":"), allow_nan=False).encode()
        channel_id = self._channel_for(record)
        with self._writing("cannot write a message"):
            self._mcap.add_message(channel_id, log_time=log_time_ns, data=data, publish_time=publish_time_ns)
        self.messages_written += 1
        self.bytes_written += len(data)
        self._unflushed_messages += 1
        self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Flush if messages wait and the last flush is `flush_interval_s` old (call this from
        the logger's idle loop). Returns whether it flushed. A closed or failed writer has
        nothing more to flush (a failure was raised by the call that met it)."""
        if self._closed or self._failure is not None:
            return False
        if self._unflushed_messages == 0 or self._clock() - self._last_flush_s < self.flush_interval_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the OS (no fsync)."""
        self._check_open()
        with self._writing("cannot flush"):
            self._mcap.flush()
        self._unflushed_messages = 0
        self._last_flush_s = self._clock()

    def close(self) -> None:
        """Write the summary and footer, fsync and close. After a write error it only
        closes the file (the error was raised already; what was flushed stays readable)."""
        if self._closed:
            return
        if self._failure is not None:
            self._close_file_quietly()
            return
        try:
            with self._writing("cannot finish the file"):
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
        finally:
            self._close_file_quietly()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # ------------------------------------------------------------------ internals
    def _channel_for(self, record: LogRecord) -> int:
        topic = mcap_topic(record.topic)
        known = self._channels.get(topic)
        if known is not None:
            channel_id, schema_name = known
            if schema_name != record.schema_name:
                raise ValueError(f"topic {topic} carries {schema_name}, not {record.schema_name}")
            return channel_id
        with self._writing("cannot register a channel"):
            schema_id = self._schema_ids.get(record.schema_name)
            if schema_id is None:
                schema_data = json.dumps(record.json_schema, separators=(",", ":")).encode()
                schema_id = self._mcap.register_schema(record.schema_name, "jsonschema", schema_data)
                self._schema_ids[record.schema_name] = schema_id
            channel_id = self._mcap.register_channel(topic, "json", schema_id)
        self._channels[topic] = (channel_id, record.schema_name)
        return channel_id

    def _check_open(self) -> None:
        if self._failure is not None:
            raise EpisodeWriteError(self.path, f"writer stopped after an earlier error ({self._failure})")
        if self._closed:
            raise EpisodeWriteError(self.path, "writer is closed")

    @contextmanager
    def _writing(self, what: str):
        """Turn an OSError into EpisodeWriteError and stop the writer: after a failed write
        the file ends in a partial record, and appending after it would bury the data
        behind garbage. Everything flushed before stays readable."""
        try:
            yield
        except OSError as exc:
            self._failure = EpisodeWriteError(self.path, what, exc)
            raise self._failure from exc

    def _close_file_quietly(self) -> None:
        self._closed = True
        try:
            self._file.close()
        except OSError:
            pass  # a full disk fails the final buffer flush again; already reported


def _check_time(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_U64:
        raise ValueError(f"{name} must be an integer in [0, 2^64), got {value!r}")
