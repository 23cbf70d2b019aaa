"""An attacker on a run's bus (used by tests/test_bus_security.py as a separate process).

``outsider``: no credentials. Tries to open an authenticated-less client (refused), then as a
Zenoh peer connected to the world's endpoint publishes every attack for a few seconds: operator
land (one drone and all), mode emergency, a full-pitch cmd, a phantom drone 9 pose, a world
clock at 1000 s, a clock saying stopping, forged "finished" statuses, a spoofed pose on drone 2's
key, a world stop. Every forged pose carries x = 77.7 so a spy can recognise it.

``insider``: holds agent 3's credentials (a compromised remote agent). It plays agent 3 (a status
at 5 Hz, so the run starts), tries the same attacks on everybody else's keys (access control
drops them), and on its own key replays and reorders poses (receivers count them).

Prints one JSON line of what it did and exits after ``--seconds`` (the insider: or once the
world stops).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh

from imavctl.comms import codec
from imavctl.comms.codec import (
    AgentStatusMessage,
    OperatorCommand,
    WorldClock,
    WorldControl,
)
from imavctl.comms.security import load_credentials
from imavctl.comms.zenoh_bus import key, open_client, session_config
from imavctl.messages import DroneCommand, ModeCommand, PoseShare

MARK_X = 77.7


def attacks(swarm: str, now_s: float) -> list[tuple[str, bytes]]:
    seq = codec.next_seq
    return [
        (key(swarm, 1, "operator"), codec.encode(OperatorCommand("land"), seq())),
        (key(swarm, "all", "operator"), codec.encode(OperatorCommand("land"), seq())),
        (key(swarm, 1, "mode"), codec.encode(ModeCommand.EMERGENCY, seq())),
        (key(swarm, 1, "cmd"), codec.encode(DroneCommand(1.0, 1.0, 0.0, 0.0), seq())),
        (
            key(swarm, 9, "pose"),
            codec.encode(PoseShare(9, now_s, 10**9, MARK_X, 0.0, 1.5, 0.0, True), seq()),
        ),
        (key(swarm, "world", "clock"), codec.encode(WorldClock(1000.0, True, False, 3), seq())),
        (key(swarm, "world", "clock"), codec.encode(WorldClock(now_s, True, True, 3), seq())),
        (key(swarm, "world", "control"), codec.encode(WorldControl("stop"), seq())),
        *[
            (
                key(swarm, i, "status"),
                codec.encode(
                    AgentStatusMessage({"drone_id": i, "finished": True, "landed": True}), seq()
                ),
            )
            for i in (1, 2)
        ],
        (
            key(swarm, 2, "pose"),
            codec.encode(PoseShare(2, now_s, 10**9, MARK_X, 0.0, 1.5, 0.0, True), seq()),
        ),
    ]


def outsider(endpoint: str, swarm: str, seconds: float) -> dict:
    result: dict = {"client_refused": False}
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    try:
        zenoh.open(config).close()
    except zenoh.ZError:
        result["client_refused"] = True
    sent = 0
    with zenoh.open(session_config(connect=[endpoint], listen=["tcp/127.0.0.1:0"])) as session:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for k, raw in attacks(swarm, 10.0):
                session.put(k, raw)
                sent += 1
            time.sleep(0.2)
        result["peers_connected"] = len(list(session.info.peers_zid())) + len(
            list(session.info.routers_zid())
        )
    result["sent"] = sent
    return result


def insider(endpoint: str, swarm: str, seconds: float, credentials: str) -> dict:
    result: dict = {"sent": 0, "replays": 0}
    clock: dict = {"t": None, "stopping": False}

    def on_clock(sample: zenoh.Sample) -> None:
        message = codec.decode(sample.payload.to_bytes())
        if message.running:
            clock["t"] = message.time_s
        clock["stopping"] = clock["stopping"] or message.stopping

    with open_client([endpoint], load_credentials(credentials)) as session:
        session.declare_subscriber(key(swarm, "world", "clock"), on_clock)
        status = session.declare_publisher(key(swarm, 3, "status"))
        pose = session.declare_publisher(key(swarm, 3, "pose"))
        end = time.monotonic() + seconds
        attacked = False
        while time.monotonic() < end and not clock["stopping"]:
            status.put(
                codec.encode_seq(
                    AgentStatusMessage({"drone_id": 3, "finished": False, "flight_mode": "landed"})
                )
            )
            t = clock["t"]
            if not attacked and t is not None and t >= 6.0:
                attacked = True
                for k, raw in attacks(swarm, t):
                    session.put(k, raw)
                    result["sent"] += 1
                # on its own key: a good pose, then its exact replay, an older one, a stale one,
                # one from the future, and one that names another drone
                good = codec.encode_seq(PoseShare(3, t, 500, -3.0, -3.0, 0.0, 0.0, False))
                forged = [
                    good,
                    good,
                    codec.encode_seq(PoseShare(3, t, 400, -3.0, -3.0, 0.0, 0.0, False)),
                    codec.encode_seq(
                        PoseShare(3, max(0.0, t - 20.0), 600, -3.0, -3.0, 0, 0, False)
                    ),
                    codec.encode_seq(PoseShare(3, t + 50.0, 700, -3.0, -3.0, 0.0, 0.0, False)),
                    codec.encode_seq(PoseShare(9, t, 800, MARK_X, 0.0, 1.5, 0.0, True)),
                ]
                for raw in forged:
                    pose.put(raw)
                    time.sleep(0.05)
                result["replays"] = len(forged) - 1
            time.sleep(0.2)
    return result


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--endpoint", required=True)
    parser.add_argument("--swarm", required=True)
    parser.add_argument("--role", choices=("outsider", "insider"), required=True)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--credentials", default=None)
    args = parser.parse_args()
    if args.role == "outsider":
        result = outsider(args.endpoint, args.swarm, args.seconds)
    else:
        result = insider(args.endpoint, args.swarm, args.seconds, args.credentials)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
