"""ZenohDriver against an in-process WorldServer over two real Zenoh sessions on 127.0.0.1."""

from __future__ import annotations

import time

from imavctl.comms import codec
from imavctl.comms.codec import WorldClock, WorldControl
from imavctl.comms.zenoh_bus import key, open_listening_session, open_session
from imavctl.messages import DroneCommand, FlightMode, MarkerObservations, ModeCommand, Navdata
from imavctl.runtime.world_clock import WorldClockFollower
from imavctl.runtime.world_server import CLOCK_HZ, MAX_CATCH_UP_S, NAVDATA_HZ, WorldServer
from imavctl.runtime.zenoh_driver import ZenohDriver


def test_driver_flies_a_drone_in_the_world_process(imav_arena):
    from imavctl.jit import warm_up

    warm_up()  # as the world process does before its first clock: no compile inside a step
    world_session, endpoint = open_listening_session()
    with (
        world_session,
        open_session(connect=[endpoint], listen=["tcp/127.0.0.1:0"]) as agent_session,
    ):
        server = WorldServer(world_session, "t", imav_arena, 2, seed=3)
        driver = ZenohDriver(agent_session, "t", 1)
        clock = WorldClockFollower()
        agent_session.declare_subscriber(
            key("t", "world", "clock"),
            lambda s: clock.on_clock("", codec.decode(s.payload.to_bytes())),
        )
        control = agent_session.declare_publisher(key("t", "world", "control"))
        bad = world_session.declare_publisher(key("t", 1, "navdata"))

        def pump(seconds: float, until=None) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                time.sleep(min(server.poll(time.monotonic()), 0.005))
                if until is not None and until():
                    return

        # before the start: a clock that does not run, no navdata, link down
        pump(60.0, lambda: clock.last_heard_mono is not None)  # deadlines here only catch hangs
        assert clock.last_heard_mono is not None and not clock.running and clock.n_drones == 2
        assert driver.navdata() is None and not driver.link_ok()

        pump(60.0, lambda: (control.put(codec.encode(WorldControl("start"))), server.running)[1])
        assert server.running
        driver.send_mode(ModeCommand.TAKE_OFF)
        world_start_s = server.world.time_s
        # navdata flows (the deadline only catches a hang), at most 30 Hz of world time
        pump(60.0, lambda: driver.navdata_received >= 45)
        assert driver.navdata_received >= 45
        world_elapsed_s = server.world.time_s - world_start_s
        assert driver.navdata_received <= NAVDATA_HZ * world_elapsed_s + 2, (
            driver.navdata_received,
            world_elapsed_s,
        )
        navdata = driver.navdata()
        assert isinstance(navdata, Navdata)
        assert navdata.mode in (FlightMode.TAKING_OFF, FlightMode.HOVERING)
        assert driver.navdata() is None  # nothing new since the last call
        assert driver.link_ok()
        assert server.world.flight_mode(1) == FlightMode.LANDED  # drone 2 untouched
        # the world clock is mission time: the follower's estimate runs with it (bounded by the
        # clock's period and the world's largest catch-up step, whatever the machine's load)
        pump(60.0, lambda: clock.running)
        assert clock.running
        mono = time.monotonic()
        server.poll(mono)  # the world's time brought up to mono, as the follower's estimate is
        assert abs(clock.now(mono) - server.world.time_s) < (1.0 / CLOCK_HZ + MAX_CATCH_UP_S + 2.0)
        # the airborne drone's camera sends marker observations (geometric camera)
        cams: list = []
        pump(60.0, lambda: (cams.append(driver.detections.observe(0.0)), cams[-1] is not None)[1])
        assert isinstance(cams[-1], MarkerObservations)

        # malformed navdata is counted and dropped; good navdata keeps flowing
        received = driver.navdata_received
        bad.put(b'{"t":"navdata","v":1,"d":{"time_s":-1}}')
        bad.put(codec.encode(WorldClock(1.0, True)))  # a valid message of the wrong type
        # counted, not timed: the deadline only catches a hang (5 navdata are 1/6 s of world time)
        pump(60.0, lambda: driver.rejects.count >= 2 and driver.navdata_received > received + 5)
        assert driver.rejects.count == 2
        assert driver.navdata_received > received + 5

        # commands are clamped to [-1, 1]; a NaN component goes out as 0 (counted)
        driver.send_command(DroneCommand(1.5, float("nan"), -0.25, -3.0))
        pump(60.0, lambda: server.commands_heard[0] >= 2)
        assert driver.invalid_commands == 1
        assert server.drivers[0].last_command == DroneCommand(1.0, 0.0, -0.25, -1.0)

        report = server.report()
        assert report["per_drone"][0]["commands_heard_by_world"] == 2
        assert report["per_drone"][0]["final_flight_mode"] in ("taking_off", "hovering")
        driver.close()
        server.close()
