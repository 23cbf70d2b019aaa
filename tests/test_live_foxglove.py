"""`imavctl sim --live` and `imavctl run --foxglove`: a Foxglove WebSocket client receives the
arena scene and drone poses, each message valid against the JSON schema its channel advertises
(the run.mcap schemas)."""

from __future__ import annotations

import asyncio
import json
import os
import re
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest

websockets = pytest.importorskip("websockets")
pytest.importorskip("foxglove")

pytestmark = [pytest.mark.slow, pytest.mark.process]

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 900  # hang catchers only: the child compiles the mission and kernels first
SUBPROTOCOL = "foxglove.sdk.v1"
_TYPES = {
    "object": dict,
    "array": list,
    "string": str,
    "boolean": bool,
    "integer": int,
    "number": (int, float),
}


def check_schema(value, schema: dict, path: str = "$") -> None:
    """The subset of JSON Schema the recorder's schemas use: type, properties, required, items,
    enum (a small checker: jsonschema is not a dependency)."""
    kind = schema.get("type")
    if kind is not None:
        kinds = kind if isinstance(kind, list) else [kind]
        ok = any(
            isinstance(value, _TYPES[k])
            and not (k in {"number", "integer"} and isinstance(value, bool))
            for k in kinds
            if k in _TYPES
        ) or ("null" in kinds and value is None)
        assert ok, f"{path}: {value!r} is not {kind}"
    if "enum" in schema:
        assert value in schema["enum"], f"{path}: {value!r} not in {schema['enum']}"
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{path}: missing {key!r}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                check_schema(value[key], sub, f"{path}.{key}")
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i, item in enumerate(value):
            check_schema(item, schema["items"], f"{path}[{i}]")


async def _advertised(url: str, want: set[str]) -> None:
    """Wait until every topic in ``want`` has been advertised."""
    async with websockets.connect(
        url, subprotocols=[SUBPROTOCOL], max_size=None, ping_interval=None
    ) as ws:
        seen: set[str] = set()
        while not want <= seen:
            frame = await asyncio.wait_for(ws.recv(), HANG_S)
            if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
                seen |= {c["topic"] for c in json.loads(frame)["channels"]}


async def _watch(url: str, want: set[str]) -> dict[str, dict]:
    """Connect (the channels exist), subscribe to ``want``; the first decoded message of each.

    A subscription sent while foxglove-sdk is still adding a new channel can be refused with
    "Unknown channel ID" (seen under load), so the test subscribes to channels that existed
    when it connected, as a viewer opened during a run does."""
    got: dict[str, dict] = {}
    async with websockets.connect(
        url, subprotocols=[SUBPROTOCOL], max_size=None, ping_interval=None
    ) as ws:
        subscribed: dict[int, dict] = {}
        while not want <= set(got):
            frame = await asyncio.wait_for(ws.recv(), HANG_S)
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    new = [c for c in msg["channels"] if c["topic"] in want]
                    subs = []
                    for channel in new:
                        subscribed[len(subscribed)] = channel
                        subs.append({"id": len(subscribed) - 1, "channelId": channel["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    assert msg["op"] != "status" or msg["level"] < 2, msg
                continue
            assert frame[0] == 1, f"opcode {frame[0]}"  # MessageData
            sub_id, _log_time_ns = struct.unpack_from("<IQ", frame, 1)
            channel = subscribed[sub_id]
            assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
            payload = json.loads(frame[13:])
            check_schema(payload, json.loads(channel["schema"]), channel["topic"])
            got.setdefault(channel["topic"], payload)
    return got


def _serve_and_watch(args: list[str], want: set[str], stops: int = 1) -> dict[str, dict]:
    """Start ``imavctl ARGS``, read the URL it prints on stderr, and return the first decoded
    message of each topic in ``want``; then stop the child with ``stops`` SIGTERMs (sim: one, an
    orderly end; run: two, as Ctrl-C twice: at once, without flying the landings first)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_COLOR": "1"}
    child = subprocess.Popen(
        [sys.executable, "-m", "imavctl.cli.main", *args],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        env=env,
    )  # fmt: skip
    lines: list[str] = []
    found = threading.Event()

    def read_stderr() -> None:
        assert child.stderr is not None
        for line in child.stderr:
            lines.append(line)
            if line.startswith("foxglove: ws://"):
                found.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        assert found.wait(HANG_S), "".join(lines)
        url = re.search(r"ws://[0-9.]+:\d+", next(x for x in lines if x.startswith("foxglove:")))
        assert url is not None and url.group(0).startswith("ws://127.0.0.1:")
        try:
            asyncio.run(_advertised(url.group(0), want))
            return asyncio.run(_watch(url.group(0), want))
        except websockets.exceptions.ConnectionClosed as closed:
            raise AssertionError(f"server closed: {closed}; child: {''.join(lines)}") from None
    finally:
        for _ in range(stops):
            child.terminate()
            try:
                child.wait(1.0)
            except subprocess.TimeoutExpired:
                continue
        child.wait(HANG_S)


def _check_drone1(got: dict[str, dict]) -> None:
    arena = got["/arena"]
    assert arena["entities"] and {e["frame_id"] for e in arena["entities"]} == {"world"}
    assert got["/drone1/truth"]["frame_id"] == "world"
    position = got["/drone1/truth"]["pose"]["position"]
    assert abs(position["x"] - 6.8) < 1.0 and abs(position["y"] + 3.5) < 1.0  # drone 1's pad


def test_a_client_receives_the_scene_and_the_poses(tmp_path):
    got = _serve_and_watch(
        ["sim", str(ROOT / "examples" / "short.imav"), "--live", "--live-port", "0",
         "--speed", "1", "--duration", "120", "--out", str(tmp_path / "run")],
        {"/arena", "/drone1/truth", "/drone1/localization"},
    )  # fmt: skip
    _check_drone1(got)


def test_run_foxglove_serves_the_channels_of_its_run_log(tmp_path):
    """`imavctl run --foxglove`: the world process, which records run.mcap, serves the same
    channels (the drone's pose from the world; its estimate and map from the agent over the bus)."""
    got = _serve_and_watch(
        ["run", str(ROOT / "examples" / "short.imav"), "--drones", "1", "--foxglove",
         "--live-port", "0", "--no-tui", "--duration", "90", "--out", str(tmp_path / "run")],
        {"/arena", "/drone1/truth", "/drone1/localization", "/drone1/obstacles"},
        stops=2,
    )  # fmt: skip
    _check_drone1(got)
    poles = {e["id"] for e in got["/drone1/obstacles"]["entities"]}  # the agent's map, via the bus
    assert {"drone1/pole/P1", "drone1/pole/P2"} <= poles, poles
    assert (tmp_path / "run" / "run.mcap").exists()  # served and recorded alike
