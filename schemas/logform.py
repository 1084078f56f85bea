"""How messages are logged to MCAP so that Foxglove reads them.

Every message becomes JSON with a JSON Schema (bytes as base64). Images, and the frame inside
a Prediction, are also written as `foxglove.CompressedImage` so Foxglove's Image panel shows
them; joint arrays stay flat lists, which the Plot panel draws per joint (`.tau[0]` …).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass

from schemas.base import Message
from schemas.messages import CompressedImage, Prediction

FOXGLOVE_COMPRESSED_IMAGE_SCHEMA = {
    "title": "foxglove.CompressedImage",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


@dataclass(frozen=True)
class LogRecord:
    topic: str
    schema_name: str
    json_schema: dict
    body: dict


def _foxglove_image(stamp_ns: int, frame_id: str, data: bytes, fmt: str) -> dict:
    return {
        "timestamp": {"sec": stamp_ns // 10**9, "nsec": stamp_ns % 10**9},
        "frame_id": frame_id,
        "data": base64.b64encode(data).decode("ascii"),
        "format": fmt,
    }


def log_records(topic: str, msg: Message) -> list[LogRecord]:
    """The MCAP records one message on `topic` becomes."""
    if isinstance(msg, CompressedImage):
        body = _foxglove_image(msg.header.stamp_ns, msg.camera, msg.data, msg.format)
        return [LogRecord(topic, "foxglove.CompressedImage", FOXGLOVE_COMPRESSED_IMAGE_SCHEMA, body)]
    records = [LogRecord(topic, msg.SCHEMA, msg.json_schema(), msg.to_json())]
    if isinstance(msg, Prediction):
        # The JSON record keeps everything but the frame bytes, which go to an image channel.
        records[0].body["frame"] = ""
        frame = _foxglove_image(msg.header.stamp_ns, "prediction", msg.frame, msg.frame_format)
        records.append(LogRecord(f"{topic}/frame", "foxglove.CompressedImage",
                                 FOXGLOVE_COMPRESSED_IMAGE_SCHEMA, frame))
    return records
