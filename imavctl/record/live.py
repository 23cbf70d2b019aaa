"""Live Foxglove: the recorder's channels served over the Foxglove WebSocket protocol.

A :class:`FoxgloveSink` is a :class:`~imavctl.record.recorder.MessageSink`: the recorder hands it
every channel (topic and JSON schema) and message it writes to run.mcap, byte for byte, and the
sink logs them on a foxglove-sdk WebSocket server (loopback by default). Open Foxglove, "Open
connection", ``ws://127.0.0.1:8765``; docs/foxglove-layout.json arranges the useful panels.
"""

from __future__ import annotations

import json
import time
from typing import Any

from imavctl.extras import require

ARENA_TOPIC = "/arena"
ARENA_REPEAT_S = 1.0  # the arena scene is re-sent so a viewer that connects late still gets it


class FoxgloveSink:
    """Serves the recorder's messages live on ``ws://host:port`` (port 0: the OS picks one).

    Parameters
    ----------
    host
        The interface to listen on; the loopback by default (nothing outside this machine).
    port
        The TCP port (0: any free port; :attr:`port` then says which).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        foxglove = require("foxglove", "live", "the live Foxglove view")
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._server = foxglove.start_server(
            name="imavctl", host=host, port=port, context=self._context
        )
        self.host = host
        self.port: int = self._server.port
        self._channels: dict[int, Any] = {}
        self._arena: tuple[int, bytes] | None = None
        self._arena_sent_mono = 0.0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def add_channel(self, channel_id: int, topic: str, schema: dict) -> None:
        fg = self._foxglove
        self._channels[channel_id] = fg.Channel(
            topic,
            schema=fg.Schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            ),
            message_encoding="json",
            context=self._context,
        )
        if topic == ARENA_TOPIC:
            self._arena = (channel_id, b"")

    def add_message(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        self._channels[channel_id].log(payload, log_time=log_time_ns)
        if self._arena is not None and self._arena[0] == channel_id:
            self._arena = (channel_id, payload)
            self._arena_sent_mono = time.monotonic()
        elif self._arena is not None and self._arena[1]:
            now = time.monotonic()
            if now - self._arena_sent_mono >= ARENA_REPEAT_S:
                self._arena_sent_mono = now
                self._channels[self._arena[0]].log(self._arena[1], log_time=log_time_ns)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if self._server is not None:
            self._server.stop()
            self._server = None
