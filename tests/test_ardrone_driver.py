"""The AR.Drone 2.0 driver against the protocol emulator, on real loopback sockets.

Every socket binds port 0 (the OS chooses) and the bound ports are passed on; the deadlines of
``wait_until`` only catch hangs (a slow machine waits longer, it does not fail).
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from imavctl.agent.agent import Agent
from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.marker_detector import MarkerDetector
from imavctl.arena import load_arena
from imavctl.arena.model import Arena
from imavctl.dsl.compiler import compile_mission
from imavctl.emulate.ardrone import ArdroneEmulator
from imavctl.errors import ConfigError
from imavctl.jit import warm_up
from imavctl.messages import DroneCommand, FlightMode, ModeCommand, PoseShare
from imavctl.platform import ardrone_protocol as proto
from imavctl.platform.ardrone_driver import ArdroneDriver
from imavctl.platform.ardrone_protocol import State
from imavctl.platform.driver import Driver

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 120.0


@pytest.fixture(scope="module")
def arena() -> Arena:
    return load_arena(ROOT / "arenas" / "imav2013.toml")


def wait_until(predicate: Callable[[], bool], what: str, timeout_s: float = HANG_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"hang: {what} not within {timeout_s} s")
        time.sleep(0.02)


def pair(
    arena: Arena, *, video: bool = False, failsafe_land_after_s: float = 20.0
) -> tuple[ArdroneEmulator, ArdroneDriver]:
    emu = ArdroneEmulator(
        arena,
        0,
        host="127.0.0.1",
        at_port=0,
        navdata_port=0,
        video_port=0,
        seed=3,
        video_fps=10.0 if video else 0.0,
        failsafe_land_after_s=failsafe_land_after_s,
    )
    driver = ArdroneDriver(
        "127.0.0.1",
        at_port=emu.at_port,
        navdata_port=emu.navdata_port,
        video_port=emu.video_port,
        video=video,
    )
    return emu, driver


@pytest.fixture
def flying(arena: Arena) -> Iterator[tuple[ArdroneEmulator, ArdroneDriver]]:
    """An emulator and its driver, taken off and hovering."""
    emu, driver = pair(arena, failsafe_land_after_s=1.0)
    try:
        wait_until(driver.demo_mode, "demo navdata")
        driver.send_mode(ModeCommand.TAKE_OFF)
        wait_until(lambda: emu.flight_mode is FlightMode.HOVERING, "take-off to hover")
        yield emu, driver
    finally:
        driver.close()
        emu.close()


# ---------------------------------------------------------------- codec (no sockets)


@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_pcmd_round_trip(pitch: float, roll: float, yaw: float, climb: float) -> None:
    command = DroneCommand(pitch, roll, yaw, climb)
    line = proto.AtEncoder().pcmd(command)
    (parsed,) = proto.parse_at_datagram(line.encode()).commands
    back = proto.command_from_pcmd(parsed.args)
    assert back is not None
    for a, b in zip(
        (back.pitch_cmd, back.roll_cmd, back.yaw_rate_cmd, back.climb_rate_cmd),
        (pitch, roll, yaw, climb),
    ):
        assert a == pytest.approx(b, abs=1e-6)  # float32 on the wire


def test_pcmd_hover_flag_and_bad_arguments() -> None:
    (hover,) = proto.parse_at_datagram(proto.AtEncoder().pcmd(None).encode()).commands
    assert proto.command_from_pcmd(hover.args) is None
    with pytest.raises(proto.ProtocolError):
        proto.command_from_pcmd((1, 0, 0))
    with pytest.raises(proto.ProtocolError):
        proto.command_from_pcmd((1, 2**40, 0, 0, 0))
    nan = proto.float_arg(math.nan)
    with pytest.raises(proto.ProtocolError):
        proto.command_from_pcmd((1, nan, 0, 0, 0))


# ---------------------------------------------------------------- driver + emulator


@pytest.mark.process
def test_bootstrap_takeoff_commands_move_the_right_way_and_land(
    flying: tuple[ArdroneEmulator, ArdroneDriver],
) -> None:
    emu, driver = flying
    assert driver.state & State.NAVDATA_DEMO and not driver.state & State.NAVDATA_BOOTSTRAP
    wait_until(lambda: not driver.state & State.COMMAND_ACK, "CTRL 5 clears the ack bit")
    wait_until(
        lambda: (n := driver.latest_navdata()) is not None and n.mode is FlightMode.HOVERING,
        "navdata says hovering",
    )
    nav = driver.latest_navdata()
    assert nav is not None and nav.altitude_m == pytest.approx(0.7, abs=0.1)

    def body_displacement(command: DroneCommand, hold_s: float = 1.0) -> tuple[float, ...]:
        wait_until(lambda: math.hypot(*emu.truth_velocity()) < 0.05, "hover settles")
        x0, y0, z0, yaw0, _, _ = emu.truth_pose()
        driver.send_command(command)
        driver.send_mode(ModeCommand.MOVE)
        wait_until(lambda: emu.flight_mode is FlightMode.FLYING, "MOVE flies")
        time.sleep(hold_s)
        x1, y1, z1, yaw1, _, _ = emu.truth_pose()
        driver.send_mode(ModeCommand.HOVER)
        wait_until(lambda: emu.flight_mode is FlightMode.HOVERING, "HOVER hovers")
        dx, dy = x1 - x0, y1 - y0
        c, s = math.cos(yaw0), math.sin(yaw0)
        return (c * dx + s * dy, -s * dx + c * dy, z1 - z0, yaw1 - yaw0)

    forward, left, _, _ = body_displacement(DroneCommand(pitch_cmd=0.3))
    assert forward > 0.1 and abs(left) < forward
    forward, left, _, _ = body_displacement(DroneCommand(roll_cmd=0.3))
    assert left < -0.1 and abs(forward) < -left  # roll > 0: to the right
    _, _, up, _ = body_displacement(DroneCommand(climb_rate_cmd=0.5))
    assert up > 0.1
    _, _, _, turned = body_displacement(DroneCommand(yaw_rate_cmd=0.3))
    assert turned > 0.1  # yaw rate > 0: counter-clockwise

    driver.send_mode(ModeCommand.LAND)
    wait_until(lambda: emu.flight_mode is FlightMode.LANDED, "landing")
    wait_until(
        lambda: (n := driver.latest_navdata()) is not None and n.mode is FlightMode.LANDED,
        "navdata says landed",
    )
    assert emu.counters.at_stale == 0 and emu.counters.at_rejected == 0
    assert driver.counters.navdata_malformed == 0


@pytest.mark.process
def test_forged_navdata_is_counted_and_dropped(arena: Arena) -> None:
    emu, driver = pair(arena)
    try:
        wait_until(driver.demo_mode, "demo navdata")
        good = driver.counters.navdata_packets
        demo = proto.NavdataDemo(0, 1, 0.0, 0.0, 0.0, 9999, 0.0, 0.0, 0.0)
        forged = bytearray(proto.encode_navdata(proto.NavdataPacket(0, 2**31, 0, demo)))
        forged[-1] ^= 0xFF  # bad checksum
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            attacker.bind(("127.0.0.1", 0))
            for _ in range(3):
                attacker.sendto(bytes(forged), driver.navdata_local_address)
                attacker.sendto(b"\x88\x77\x66\x55garbage", driver.navdata_local_address)
        wait_until(lambda: driver.counters.navdata_malformed >= 6, "malformed packets counted")
        # the stream goes on (the forged sequence number was not taken) and nothing forged arrived
        wait_until(lambda: driver.counters.navdata_packets > good + 5, "navdata continues")
        nav = driver.latest_navdata()
        assert nav is not None and nav.altitude_m < 1.0 and nav.battery_pct > 50.0
        assert driver.link_ok()
    finally:
        driver.close()
        emu.close()


@pytest.mark.process
def test_emulator_ignores_old_sequence_numbers_and_seq_1_resets(arena: Arena) -> None:
    emu = ArdroneEmulator(arena, 0, at_port=0, navdata_port=0, video_fps=0.0)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:

            def send(line: str) -> None:
                before = emu.counters.at_datagrams
                sock.sendto(line.encode(), ("127.0.0.1", emu.at_port))
                wait_until(lambda: emu.counters.at_datagrams > before, "datagram received")

            land, takeoff = proto.ref_argument(takeoff=False), proto.ref_argument(takeoff=True)
            send(f"AT*REF=10,{land}\r")
            send(f"AT*REF=11,{takeoff}\r")
            wait_until(lambda: emu.flight_mode is FlightMode.TAKING_OFF, "take-off")
            send(f"AT*REF=5,{land}\rAT*BAD\r")  # old: ignored; bad line: rejected
            assert emu.counters.at_stale == 1 and emu.counters.at_rejected == 1
            assert emu.flight_mode is FlightMode.TAKING_OFF
            send(f"AT*REF=1,{land}\r")  # seq 1 resets the counter: obeyed
            wait_until(
                lambda: emu.flight_mode in (FlightMode.LANDING, FlightMode.LANDED), "landing"
            )
    finally:
        emu.close()


@pytest.mark.process
def test_pulling_the_link_hovers_then_lands_and_the_driver_sees_it(
    flying: tuple[ArdroneEmulator, ArdroneDriver],
) -> None:
    emu, driver = flying
    driver.send_command(DroneCommand(pitch_cmd=0.2))
    driver.send_mode(ModeCommand.MOVE)
    wait_until(lambda: emu.flight_mode is FlightMode.FLYING, "flying")
    driver.set_sending(False)
    wait_until(lambda: bool(emu.state_bits() & State.COM_WATCHDOG), "watchdog bit")
    wait_until(lambda: emu.flight_mode is FlightMode.HOVERING, "the firmware's hover")
    wait_until(lambda: not driver.link_ok(), "driver link_ok False")
    assert emu.state_bits() & State.COM_LOST
    wait_until(lambda: emu.flight_mode is FlightMode.LANDED, "failsafe landing")
    driver.set_sending(True)
    wait_until(driver.link_ok, "link back after the wake-up datagram")
    wait_until(lambda: not emu.state_bits() & (State.COM_LOST | State.COM_WATCHDOG), "bits clear")
    time.sleep(0.5)
    assert emu.flight_mode is FlightMode.LANDED  # the held take-off bit does not take off again


@pytest.mark.process
def test_emulated_wifi_loss_both_ways_ends_in_the_failsafe_landing(
    flying: tuple[ArdroneEmulator, ArdroneDriver],
) -> None:
    emu, driver = flying
    driver.send_command(DroneCommand(roll_cmd=-0.2))
    driver.send_mode(ModeCommand.MOVE)
    wait_until(lambda: emu.flight_mode is FlightMode.FLYING, "flying")
    emu.set_link(False)
    wait_until(lambda: not driver.link_ok(), "driver link_ok False")
    wait_until(lambda: emu.flight_mode is FlightMode.HOVERING, "the firmware's hover")
    wait_until(lambda: bool(emu.state_bits() & State.COM_LOST), "com-lost bit")
    wait_until(lambda: emu.flight_mode is FlightMode.LANDED, "failsafe landing")
    assert driver.counters.commands_sent > emu.counters.at_commands  # sent into the void
    emu.set_link(True)
    wait_until(driver.link_ok, "link back")
    wait_until(lambda: not emu.state_bits() & State.COM_LOST, "com-lost bit clears")


@pytest.mark.process
def test_low_battery_lands_and_emergency_cuts(
    flying: tuple[ArdroneEmulator, ArdroneDriver],
) -> None:
    emu, driver = flying
    emu.set_battery_pct(15.0)
    wait_until(lambda: bool(driver.state & State.VBAT_LOW), "VBAT_LOW in navdata")
    wait_until(lambda: emu.flight_mode is FlightMode.LANDING, "low-battery landing")
    driver.send_mode(ModeCommand.EMERGENCY)
    wait_until(lambda: emu.flight_mode is FlightMode.EMERGENCY, "motors cut")
    wait_until(
        lambda: (n := driver.latest_navdata()) is not None and n.mode is FlightMode.EMERGENCY,
        "navdata says emergency",
    )
    wait_until(lambda: emu.truth_pose()[2] <= 0.0, "on the floor")
    driver.send_mode(ModeCommand.RESET)
    wait_until(lambda: emu.flight_mode is FlightMode.LANDED, "reset")


@pytest.mark.process
@pytest.mark.slow
def test_video_frames_decode_and_show_the_arena_markers(arena: Arena) -> None:
    emu, driver = pair(arena, video=True)
    try:
        wait_until(driver.demo_mode, "demo navdata")
        driver.send_mode(ModeCommand.TAKE_OFF)
        wait_until(lambda: emu.flight_mode is FlightMode.HOVERING, "hover above the pad")
        detector = MarkerDetector.for_arena(arena)
        seen: set[int] = set()

        def markers_seen() -> bool:
            frame = driver.frame()
            if frame is not None:
                assert frame.image.shape == (360, 640)
                seen.update(o.marker_id for o in detector.detect(frame.image, 0.0).observations)
            return len(seen) >= 2

        wait_until(markers_seen, "markers detected in decoded frames")
        assert seen <= {m.id for m in arena.markers}
        assert driver.counters.frames_decoded > 0 and driver.counters.decode_errors == 0
    finally:
        driver.close()
        emu.close()


@pytest.mark.process
def test_close_does_not_hang_without_a_drone() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as nobody:
        nobody.bind(("127.0.0.1", 0))
        port = nobody.getsockname()[1]
        driver = ArdroneDriver("127.0.0.1", at_port=port, navdata_port=port, video_port=port)
        wait_until(lambda: driver.counters.wake_ups_sent > 0, "wake-up sent")
        assert not driver.link_ok() and driver.navdata() is None and driver.frame() is None
        as_driver: Driver = driver  # mypy checks the class against the Driver protocol
        assert as_driver.platform == "ardrone2"
        driver.close()
        assert not any(t.is_alive() for t in driver._threads)


@pytest.fixture(scope="module")
def idle_driver() -> Iterator[ArdroneDriver]:
    """A driver talking to nobody (a bound, silent socket), for feeding it packets by hand."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as nobody:
        nobody.bind(("127.0.0.1", 0))
        port = nobody.getsockname()[1]
        driver = ArdroneDriver(
            "127.0.0.1", at_port=port, navdata_port=port, video_port=port, video=False
        )
        try:
            yield driver
        finally:
            driver.close()


_VALID = proto.encode_navdata(
    proto.NavdataPacket(
        int(State.NAVDATA_DEMO), 7, 0, proto.NavdataDemo(2 << 16, 80, 0, 0, 0, 0, 0, 0, 0)
    )
)


@pytest.mark.process
@given(
    st.one_of(
        st.binary(max_size=600),
        st.tuples(st.integers(0, len(_VALID) - 1), st.integers(1, 255)).map(
            lambda flip: (
                _VALID[: flip[0]] + bytes([_VALID[flip[0]] ^ flip[1]]) + _VALID[flip[0] + 1 :]
            )
        ),
        st.integers(0, len(_VALID) - 1).map(lambda n: _VALID[:n]),
    )
)
def test_any_bad_navdata_is_counted_never_raised(idle_driver: ArdroneDriver, data: bytes) -> None:
    before = idle_driver.counters.navdata_malformed
    good_before = idle_driver.counters.navdata_packets + idle_driver.counters.navdata_stale
    idle_driver._accept_navdata(data)  # what the navdata thread does with each datagram
    accepted = idle_driver.counters.navdata_packets + idle_driver.counters.navdata_stale
    assert (idle_driver.counters.navdata_malformed == before + 1) != (accepted == good_before + 1)


def test_emulator_pad_by_name(arena: Arena) -> None:
    pad = arena.pads[1]
    emu = ArdroneEmulator(arena, pad.name, at_port=0, navdata_port=0, video_fps=0.0)
    try:
        x, y, *_ = emu.truth_pose()
        assert (x, y) == pytest.approx((pad.x, pad.y))
    finally:
        emu.close()
    with pytest.raises(ConfigError, match="nowhere"):
        ArdroneEmulator(arena, "nowhere", at_port=0, navdata_port=0, video_fps=0.0)


E2E_MISSION = """
mission "ardrone-e2e" in arena "imav2013"
altitude 1.5 m

take-off
climb to 1.5 m facing 90 deg
goto (4.5, -3.2) facing 90 deg
land
"""


class _Alone:
    """The agent's bus for a drone flying alone."""

    def publish(self, message: PoseShare) -> None:
        pass

    def receive(self, now_s: float) -> list[PoseShare]:
        return []


@pytest.mark.process
@pytest.mark.slow
def test_the_agent_flies_a_mission_through_the_driver(arena: Arena) -> None:
    """The real Agent, its ArUco detector on the decoded video, the driver and the emulator."""
    warm_up()  # a kernel compiling inside the agent's step would stall it for minutes
    graph = compile_mission(E2E_MISSION, arena=arena, file_name="e2e.imav").graph
    assert graph is not None
    emu = ArdroneEmulator(arena, 0, at_port=0, navdata_port=0, video_port=0, seed=1)
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    driver = ArdroneDriver(
        "127.0.0.1",
        at_port=emu.at_port,
        navdata_port=emu.navdata_port,
        video_port=emu.video_port,
        clock=clock,
    )
    try:
        wait_until(driver.demo_mode, "demo navdata")
        agent = Agent(1, arena, graph, driver, _Alone(), AgentConfig())
        deadline = clock() + 600.0
        while not agent.finished:
            assert clock() < deadline, "hang: the mission did not end"
            now = clock()
            if now >= agent.next_due_s:
                agent.step(now)
            time.sleep(0.002)
        assert agent.mission_completed
        assert agent.estimate is not None and agent.estimate.markers_used > 0
        wait_until(lambda: emu.flight_mode is FlightMode.LANDED, "on the floor")
        x, y, *_ = emu.truth_pose()
        assert math.hypot(x - 4.5, y + 3.2) < 0.5
        assert driver.counters.frames_decoded > 0 and driver.counters.navdata_malformed == 0
    finally:
        driver.close()
        emu.close()
