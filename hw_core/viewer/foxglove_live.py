"""The operator view's channels live to Foxglove (`[viewer] foxglove = true`): a foxglove-sdk
WebSocket server on `[viewer] host:foxglove_port`.

Each message goes out exactly as the logger records it (schemas/logform.py: JSON with its
JSON Schema, frames as foxglove.CompressedImage on `/world/prediction/frame`), so the
recording layout (configs/foxglove/hapticworld_layout.json) works live too.
"""

from __future__ import annotations

import foxglove

from schemas import Message
from schemas.logform import log_records


class FoxgloveLive:
    def __init__(self, host: str, port: int):
        # A context of its own: nothing else in the process logs to these channels.
        self._context = foxglove.Context()
        self.server = foxglove.start_server(name="hapticworld", host=host, port=port,
                                            context=self._context)
        self._channels: dict[str, foxglove.Channel] = {}
        self.url = f"ws://{host}:{self.server.port}"

    def send(self, topic: str, msg: Message) -> None:
        """Log one message of the rig topic `topic` (e.g. "world/prediction")."""
        for record in log_records(f"/{topic}", msg):
            channel = self._channels.get(record.topic)
            if channel is None:
                channel = foxglove.Channel(record.topic, schema=record.json_schema,
                                           context=self._context)
                self._channels[record.topic] = channel
            channel.log(record.body, log_time=msg.header.stamp_ns)

    def close(self) -> None:
        self.server.stop()
