"""The Ryze/DJI Tello (EDU) as a platform: its vehicle model, driver limits, camera and failsafe.

The same pydantic types as the AR Drone's (``imavctl.platform.ardrone``), so the simulator and
the Tello emulator fly this model (``SimConfig(vehicle=TELLO_VEHICLE, limits=TELLO_LIMITS)``)
and the odometry EKF predicts with it: ``OdometryConfig(vehicle=TELLO_VEHICLE,
limits=TELLO_LIMITS)`` makes the EKF's prediction step use the Tello's tilt, yaw-rate and climb
gains and poles and its drag (the model's ``*_per_cmd`` gains turn the normalized command the
agent sent into the references the model follows; the limits clamp those references, as the
driver's ``rc`` range clamps the command).

No identified Tello model is published. Each figure says where it comes from: "published" is the
maker's specification page (Ryze Tech, Tello and Tello EDU specs: 80 g / 87 g, 98 x 92.5 x 41 mm,
max speed 8 m/s, max flight time 13 min, 1.1 Ah 3.8 V battery, camera 5 MP with an 82.6 deg
field of view, 720p 30 fps video; [ref §6.6]) or the Tello SDK 2.0/3.0 user guides [ref §6.1];
"estimate" is our own figure, scaled from the AR Drone's identified model [ref §5.1] for a
smaller, lighter frame, to be replaced by an identification flight (docs/real-flight.md).
[ref §N.M] is a section of docs/reference.md.
"""

from __future__ import annotations

import math

from imavctl.platform.ardrone import DriverLimits, LinkLossFailsafe, VehicleModel
from imavctl.platform.camera import CameraModel

TELLO_VEHICLE = VehicleModel(
    # what is not set here is the AR Drone's (the model's defaults): its 10 deg and 100 deg/s
    # per unit input gains, the second-order shapes of yaw rate and climb, and its drag law
    # estimate: a 80 g frame responds faster than the 420 g AR Drone (tau 0.05 s both axes)
    pitch_pole_per_s=20.0,
    roll_pole_per_s=20.0,
    # estimate: rc +-100 tilts ~20 deg (10 deg x 2.0)
    pitch_gain=2.0,
    roll_gain=2.0,
    # estimate: rc yaw +-100 turns ~100 deg/s, with the AR Drone's second-order shape
    yaw_rate_gain=1.0,
    # estimate: rc +-100 climbs ~1 m/s, with the AR Drone's second-order shape
    climb_gain_mps=1.0,
    # estimate: the AR Drone's drag law with ki 0.1; at 20 deg it settles near 4.1 m/s, below
    # the published 8 m/s top speed (the app's fast mode; SDK flights are slower)
    ki=0.1,
)
"""Default Tello vehicle model (estimates; see the module docstring)."""

TELLO_LIMITS = DriverLimits(
    euler_angle_max_rad=math.radians(20.0),  # estimate: the tilt of rc +-100
    control_vz_max_mps=1.0,  # estimate: the climb of rc +-100
    control_yaw_radps=math.radians(100.0),  # estimate: the yaw rate of rc +-100
    altitude_max_m=10.0,  # published: the app's default height limit is 10 m
)
"""What rc +-100 means (estimates), and the height limit."""

TELLO_CAMERA = CameraModel(
    # published: 720p video (960 x 720 in SDK mode) and an 82.6 deg field of view, which we take
    # as the diagonal one (estimate): f = 600 px / tan(41.3 deg) = 683 px
    width_px=960,
    height_px=720,
    fx=683.0,
    fy=683.0,
    cx=480.0,
    cy=360.0,
    distortion=(0.0, 0.0, 0.0, 0.0, 0.0),  # estimate: use a calibration file on a real drone
    mount_xyz_m=(0.04, 0.0, 0.0),  # estimate: at the nose, 4 cm ahead of the centre
    tilt_up_deg=0.0,
)
"""Front camera of the Tello (uncalibrated defaults)."""

TELLO_LINK_LOSS = LinkLossFailsafe(
    hover_after_s=0.5,  # estimate: the emulator holds the last rc this long, then hovers
    land_after_s=14.5,  # published: no command for 15 s lands the drone (SDK 2.0/3.0)
    descent_mps=0.5,  # estimate
)
"""The firmware's own reaction to a silent ground station."""

TELLO_VIDEO_LAG_S = 0.25
"""How much older a video frame is than the state datagram arriving with it (s). An
assumption: no measurement is published; users report anything from under 50 ms to seconds,
depending on the reader's buffering [ref §8.2]. The simulator's Tello delays say the same
(video 0.30 s, state 0.05 s)."""

SDK_COMMAND_PORT = 8889
"""Where the firmware listens for SDK commands (and answers from)."""
SDK_STATE_PORT = 8890
"""Where the firmware sends its state by default (SDK 2.0)."""
SDK_VIDEO_PORT = 11111
"""Where the firmware sends its H.264 stream by default (SDK 2.0)."""
VIDEO_DATAGRAM_BYTES = 1460
"""The stream comes in datagrams of this size; a shorter one ends a frame."""

TELLO_STATE_HZ = 10.0
"""State datagram rate (estimate: ~10 Hz is what djitellopy's users observe; not in the SDK)."""

TELLO_LINK_TIMEOUT_S = 1.0
"""No state datagram for this long (s): the driver declares the link lost (the agent then
hovers the drone). Ten state periods: a healthy WiFi link has gaps of several hundred ms (a
loaded host, 0.45 s here; power-save buffering, background scans), and each false loss costs a
hover and a re-acquisition, while the firmware's own limit is 15 s [ref §6.6]."""

TELLO_TAKEOFF_HEIGHT_M = 0.8
"""Height after ``takeoff`` (estimate: the Tello climbs to ~0.8 m)."""

TELLO_FLIGHT_TIME_MIN = 13.0
"""Published maximum flight time (the battery drain the emulator uses)."""

TELLO_LOW_BATTERY_PCT = 10.0
"""Below this the firmware lands and refuses take-off (estimate: the exact level is unverified)."""
