"""Live Foxglove: the recorder's channels served over the Foxglove WebSocket protocol.

A :class:`FoxgloveSink` is a :class:`~imavctl.record.recorder.MessageSink`: the recorder hands it
every channel (topic and JSON schema) and message it writes to run.mcap, byte for byte, and the
sink logs them on a foxglove-sdk WebSocket server (loopback by default). Open Foxglove, "Open
connection", ``ws://127.0.0.1:8765``; docs/foxglove-layout.json arranges the useful panels.

``sim --live`` gives the sink to its recorder; in ``run --foxglove`` the process that records
run.mcap (the world, or the fleet server) does (:func:`open_live_sink`), so both serve exactly
the channels of run.mcap.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from imavctl.errors import UsageError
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
        try:
            self._server = foxglove.start_server(
                name="imavctl", host=host, port=port, context=self._context
            )
        except RuntimeError as error:  # foxglove-sdk: "Failed to bind port: ..."
            raise UsageError(
                f"cannot serve Foxglove on {host}:{port}: {str(error).removeprefix('FoxgloveError: ')}",
                hint="choose another --live-port (0: any free port) or --live-host",
            ) from None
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


def open_live_sink(at: str | None, ready_file: str | Path | None = None) -> FoxgloveSink | None:
    """The sink of a recording child process (``--foxglove HOST:PORT``), or None without one.

    Parameters
    ----------
    at
        ``HOST:PORT`` to listen on (port 0: the OS picks one).
    ready_file
        Where to write ``{"url": ...}`` once the server listens (written whole, then renamed, so a
        reader never sees half of it): the launcher reads the chosen port from it.
    """
    if at is None:
        return None
    host, _, port = at.rpartition(":")
    sink = FoxgloveSink(host or "127.0.0.1", int(port))
    if ready_file is not None:
        path = Path(ready_file)
        partial = path.with_name(path.name + ".partial")
        partial.write_text(json.dumps({"url": sink.url}), encoding="utf-8")
        os.replace(partial, path)
    return sink


def read_live_url(ready_file: Path) -> str | None:
    """The URL a child's :func:`open_live_sink` wrote to ``ready_file``, None before it has."""
    try:
        return str(json.loads(ready_file.read_text(encoding="utf-8"))["url"])
    except (OSError, ValueError, KeyError):
        return None
