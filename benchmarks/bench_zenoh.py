"""Zenoh benchmark: pose-sharing latency between two agent processes on this machine.

Two fresh processes, each a Zenoh peer with a ``ZenohBus`` (imavctl.comms.zenoh_bus: loopback
TCP, multicast scouting off): the publisher (drone 1) publishes PoseShare messages at
``RATE_HZ`` stamped with ``time.monotonic_ns()`` (CLOCK_MONOTONIC is system-wide on Linux, so
both processes read the same clock); the echo (drone 2) records the one-way latency in the
subscriber callback (decode included) and publishes the pose back with the same stamp, so the
publisher also records the round trip. ``zenoh_pose_latency_ms_p50/_p99`` are the one-way
latencies; ``zenoh_pose_rtt_ms_*`` the round trips. Messages before the first echo (route
discovery) are not counted.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from benchmarks import percentile
from imavctl.comms.zenoh_bus import free_port

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
SWARM = "bench"
COUNTED_SEQ = 1_000_000  # warm-up messages have seq below this and are not counted


def _pose(drone_id: int, stamp_ns: int, seq: int):
    from imavctl.messages import PoseShare

    return PoseShare(
        drone_id=drone_id,
        stamp_s=stamp_ns / 1e9,
        seq=seq,
        x=1.0,
        y=2.0,
        z=1.5,
        yaw_rad=0.5,
        in_system=True,
    )


def echo_main(listen: int, connect: int, count: int, timeout_s: float) -> dict:
    from imavctl.comms.zenoh_bus import ZenohBus, open_session

    latencies_ms: list[float] = []
    done = threading.Event()

    class EchoBus(ZenohBus):
        def _on_pose(self, key_expr, message):
            now_ns = time.monotonic_ns()
            super()._on_pose(key_expr, message)
            if message.drone_id == self.drone_id:
                return
            if message.seq >= COUNTED_SEQ:
                latencies_ms.append((now_ns - message.stamp_s * 1e9) / 1e6)
            self.publish(_pose(self.drone_id, round(message.stamp_s * 1e9), message.seq))
            if len(latencies_ms) >= count:
                done.set()

    with open_session(
        connect=[f"tcp/127.0.0.1:{connect}"], listen=[f"tcp/127.0.0.1:{listen}"]
    ) as session:
        bus = EchoBus(session, SWARM, 2)
        print("ready", flush=True)
        done.wait(timeout_s)
        time.sleep(0.2)  # let the last echoes out
        bus.close()
    return {
        "one_way_ms": latencies_ms,
        "rejected": bus.rejected,
        "last_rejection": bus.last_rejection,
        "received": bus.received,
    }


def pub_main(listen: int, connect: int, count: int, timeout_s: float) -> dict:
    from imavctl.comms.zenoh_bus import ZenohBus, open_session

    rtt_ms: list[float] = []
    echoed = threading.Event()

    class PubBus(ZenohBus):
        def _on_pose(self, key_expr, message):
            now_ns = time.monotonic_ns()
            super()._on_pose(key_expr, message)
            if message.drone_id == self.drone_id:
                return
            echoed.set()
            if message.seq >= COUNTED_SEQ:
                rtt_ms.append((now_ns - message.stamp_s * 1e9) / 1e6)

    t_end = time.monotonic() + timeout_s
    with open_session(
        connect=[f"tcp/127.0.0.1:{connect}"], listen=[f"tcp/127.0.0.1:{listen}"]
    ) as session:
        bus = PubBus(session, SWARM, 1)
        # warm-up (seq < COUNTED_SEQ, not counted) until the route both ways works
        warm = 0
        while not echoed.is_set() and time.monotonic() < t_end:
            bus.publish(_pose(1, time.monotonic_ns(), warm))
            warm += 1
            echoed.wait(0.05)
        period = 1.0 / RATE_HZ
        next_t = time.monotonic()
        for seq in range(count):
            bus.publish(_pose(1, time.monotonic_ns(), COUNTED_SEQ + seq))
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.3)
        bus.close()
    return {
        "rtt_ms": rtt_ms,
        "warmed_up": echoed.is_set(),
        "warm_up_messages": warm,
        "rejected": bus.rejected,
        "last_rejection": bus.last_rejection,
    }


def _stats(prefix: str, values: list[float], sent: int) -> dict:
    return {
        f"{prefix}_p50": round(percentile(values, 50), 3) if values else None,
        f"{prefix}_p99": round(percentile(values, 99), 3) if values else None,
        f"{prefix}_max": round(max(values), 3) if values else None,
        f"{prefix}_received": len(values),
    }


def run(quick: bool = False, count: int | None = None) -> dict:
    count = count if count is not None else (200 if quick else 1000)
    timeout_s = 15.0 + count / RATE_HZ
    p_pub, p_echo = free_port(), free_port()
    cmd = [sys.executable, "-m", "benchmarks.bench_zenoh"]
    echo = subprocess.Popen(
        [*cmd, "--echo", str(p_echo), str(p_pub), str(count), str(timeout_s)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert echo.stdout is not None and echo.stderr is not None  # both are PIPEs
    try:
        first = echo.stdout.readline()
        if first.strip() != "ready":
            return {
                "zenoh_error": f"echo process did not start: {first} {echo.stderr.read()[-1000:]}"
            }
        pub = subprocess.run(
            [*cmd, "--pub", str(p_pub), str(p_echo), str(count), str(timeout_s)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout_s + 30,
        )
        echo_out, echo_err = echo.communicate(timeout=timeout_s + 30)
    finally:
        if echo.poll() is None:
            echo.kill()
            echo.wait()
    if pub.returncode != 0 or echo.returncode != 0:
        return {
            "zenoh_error": f"pub exit {pub.returncode}: {pub.stderr[-800:]} / echo exit {echo.returncode}: {echo_err[-800:]}"
        }
    one_way = json.loads(echo_out.strip().splitlines()[-1])["one_way_ms"]
    rtt = json.loads(pub.stdout.strip().splitlines()[-1])["rtt_ms"]
    out = {"zenoh_messages_sent": count, "zenoh_rate_hz": RATE_HZ}
    out.update(_stats("zenoh_pose_latency_ms", one_way, count))
    out.update(_stats("zenoh_pose_rtt_ms", rtt, count))
    return out


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] in ("--echo", "--pub"):
        fn = echo_main if sys.argv[1] == "--echo" else pub_main
        result = fn(int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]))
        print(json.dumps(result), flush=True)
        os._exit(0)  # no lingering Zenoh threads
    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
