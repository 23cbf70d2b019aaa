"""The AR.Drone 2.0 wire protocol: AT commands and navdata (no I/O here; video: ``ardrone_pave``).

Written from the AR.Drone SDK 2.0 (its developer guide and the ARDroneLib sources); the facts and
their sources are in docs/reference.md (the AR.Drone 2.0 section). The driver
(``imavctl.platform.ardrone_driver``) and the protocol emulator used by the tests both speak the
protocol through this module, so an encoder and its decoder are always tested against each other
and against byte layouts written out by hand in the tests.

- **AT commands** (UDP 5556): ASCII ``AT*NAME=seq,arg,...`` ended by CR; floats travel as the
  int32 with the same bits; sequence numbers strictly increase (the drone ignores older ones,
  and seq 1 resets its counter); at most 1024 characters a datagram.
- **Navdata** (UDP 5554): a 16-byte header (magic 0x55667788, state bits, sequence, vision
  flag), then options ``(u16 tag, u16 size including the 4-byte head, data)``, the last one the
  checksum option (tag 0xFFFF, size 8, u32 byte sum of everything before it).
- **Video** (TCP 5555): each H.264 frame behind a PaVE header (``imavctl.platform.ardrone_pave``).

Navdata is in the drone's own frame: x forward, y right, z down, pitch (theta) > 0 nose up, yaw
(psi) > 0 clockwise, angles in millidegrees, altitude in mm, velocities in mm/s. Conversion to
imavctl's frames (docs/frames.md) happens in :func:`to_navdata` and :func:`pcmd_arguments`, and
nowhere else.
"""

from __future__ import annotations

import enum
import math
import re
import struct
from dataclasses import astuple, dataclass, field

from imavctl.messages import DroneCommand, FlightMode, Navdata

AT_PORT = 5556
NAVDATA_PORT = 5554
VIDEO_PORT = 5555

NAVDATA_MAGIC = 0x55667788
NAVDATA_HEADER = struct.Struct("<IIIi")
OPTION_HEAD = struct.Struct("<HH")
CHECKSUM_TAG = 0xFFFF
DEMO_TAG = 0
DEMO_SIZE = 148  # bytes, including the 4-byte option head
DEMO_FIELDS = struct.Struct("<IIfffifffI")  # the demo option's first 40 bytes after its head
AT_MAX_DATAGRAM = 1024
WAKE_UP = b"\x01\x00\x00\x00"  # to the navdata port: starts (or resumes) the stream
WATCHDOG_S = 0.05  # the communication watchdog: no AT command this long, the drone hovers
COM_LOST_S = 2.0  # no AT command this long: the link is lost

# REF: bits 18, 20, 22, 24 and 28 are always set; bit 9 take-off (1) / land (0); bit 8 toggles
# the emergency state.
REF_BASE = (1 << 18) | (1 << 20) | (1 << 22) | (1 << 24) | (1 << 28)
REF_TAKEOFF_BIT = 1 << 9
REF_EMERGENCY_BIT = 1 << 8

PCMD_PROGRESSIVE = 1  # flag bit 0: use the arguments (0 = the drone's own hover)


class ProtocolError(ValueError):
    """A packet that does not follow the protocol (the message says what and where)."""


class State(enum.IntFlag):
    """Bits of the navdata header's state word (those imavctl reads or the emulator sets)."""

    FLYING = 1 << 0
    VIDEO_ENABLED = 1 << 1
    COMMAND_ACK = 1 << 6
    NAVDATA_DEMO = 1 << 10
    NAVDATA_BOOTSTRAP = 1 << 11
    MOTORS_DOWN = 1 << 12
    COM_LOST = 1 << 13
    VBAT_LOW = 1 << 15
    CUTOUT = 1 << 22
    COM_WATCHDOG = 1 << 30
    EMERGENCY = 1 << 31


class ControlState(enum.IntEnum):
    """The major control state (high 16 bits of the demo option's ``ctrl_state``)."""

    DEFAULT = 0
    INIT = 1
    LANDED = 2
    FLYING = 3
    HOVERING = 4
    TEST = 5
    TAKING_OFF = 6
    GOTO_FIX = 7
    LANDING = 8
    LOOPING = 9


_FLIGHT_MODE = {
    ControlState.DEFAULT: FlightMode.LANDED,
    ControlState.INIT: FlightMode.LANDED,
    ControlState.LANDED: FlightMode.LANDED,
    ControlState.FLYING: FlightMode.FLYING,
    ControlState.HOVERING: FlightMode.HOVERING,
    ControlState.TEST: FlightMode.LANDED,
    ControlState.TAKING_OFF: FlightMode.TAKING_OFF,
    ControlState.GOTO_FIX: FlightMode.FLYING,
    ControlState.LANDING: FlightMode.LANDING,
    ControlState.LOOPING: FlightMode.FLYING,
}


# ---- AT commands ---------------------------------------------------------------------------


def float_arg(value: float) -> int:
    """A float argument as the protocol sends it: the int32 with the same IEEE-754 bits."""
    return int(struct.unpack("<i", struct.pack("<f", float(value)))[0])


def float_from_arg(value: int) -> float:
    """Inverse of :func:`float_arg`."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def _quote(text: str) -> str:
    if '"' in text or "\r" in text or "\n" in text:
        raise ProtocolError(f"AT string argument {text!r} may not contain quotes or line ends")
    return f'"{text}"'


def _clip1(v: float) -> float:
    """``v`` clipped to [-1, 1]; 0 when it is not finite."""
    return max(-1.0, min(1.0, float(v))) if math.isfinite(v) else 0.0


def ref_argument(*, takeoff: bool, emergency: bool = False) -> int:
    """The REF argument: take-off (True) or land (False), optionally toggling emergency."""
    return REF_BASE | (REF_TAKEOFF_BIT if takeoff else 0) | (REF_EMERGENCY_BIT if emergency else 0)


def pcmd_arguments(command: DroneCommand | None) -> tuple[int, float, float, float, float]:
    """PCMD's ``(flag, roll, pitch, gaz, yaw)`` for a DroneCommand; None hovers (flag 0).

    imavctl: pitch_cmd > 0 nose down, roll_cmd > 0 right side down, yaw_rate_cmd > 0
    counter-clockwise, climb_rate_cmd > 0 up. PCMD: pitch < 0 nose down, roll > 0 right,
    yaw > 0 clockwise, gaz > 0 up. All clipped to [-1, 1].
    """
    if command is None:
        return 0, 0.0, 0.0, 0.0, 0.0
    return (
        PCMD_PROGRESSIVE,
        _clip1(command.roll_cmd),
        0.0 - _clip1(command.pitch_cmd),  # 0.0 - x: no negative zero on the wire
        _clip1(command.climb_rate_cmd),
        0.0 - _clip1(command.yaw_rate_cmd),
    )


def command_from_pcmd(args: tuple[int | str, ...]) -> DroneCommand | None:
    """The inverse of :func:`pcmd_arguments` (the emulator's side): PCMD's raw arguments
    ``(flag, roll, pitch, gaz, yaw)`` to a DroneCommand, None for a hover (flag bit 0 clear).

    Raises :class:`ProtocolError` for the wrong number or type of arguments or a non-finite value.
    """
    if len(args) < 5 or not all(isinstance(a, int) for a in args[:5]):
        raise ProtocolError(f"PCMD takes 5 integer arguments, got {len(args)}")
    flag = int(args[0])
    try:
        roll, pitch, gaz, yaw = (float_from_arg(int(a)) for a in args[1:5])
    except struct.error as error:
        raise ProtocolError(f"PCMD argument is not an int32: {error}") from None
    if not all(math.isfinite(v) for v in (roll, pitch, gaz, yaw)):
        raise ProtocolError("PCMD argument is not a finite float")
    if not flag & PCMD_PROGRESSIVE:
        return None
    return DroneCommand(
        pitch_cmd=0.0 - _clip1(pitch),
        roll_cmd=_clip1(roll),
        yaw_rate_cmd=0.0 - _clip1(yaw),
        climb_rate_cmd=_clip1(gaz),
    )


@dataclass
class AtEncoder:
    """Builds AT command lines with strictly increasing sequence numbers (the first is 1)."""

    seq: int = 0

    def line(self, name: str, *args: int | str) -> str:
        """``AT*NAME=seq,args`` (FTRIM, COMWDG, CONFIG key value, CTRL mode 0, ...): integers
        as they are, strings quoted."""
        self.seq += 1
        rendered = "".join("," + (_quote(a) if isinstance(a, str) else str(int(a))) for a in args)
        return f"AT*{name}={self.seq}{rendered}\r"

    def ref(self, *, takeoff: bool, emergency: bool = False) -> str:
        return self.line("REF", ref_argument(takeoff=takeoff, emergency=emergency))

    def pcmd(self, command: DroneCommand | None) -> str:
        flag, roll, pitch, gaz, yaw = pcmd_arguments(command)
        return self.line("PCMD", flag, *(float_arg(v) for v in (roll, pitch, gaz, yaw)))


@dataclass(frozen=True)
class AtCommand:
    """One parsed AT command: its name, sequence number and raw arguments (ints or strings)."""

    name: str
    seq: int
    args: tuple[int | str, ...]


@dataclass
class AtParseResult:
    commands: list[AtCommand] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)  # why each bad line was dropped


_ARG = r'"[^"]*"|-?[0-9]+'  # a quoted string (no quote inside) or a decimal integer
_ARGS = re.compile(rf"(?:(?:{_ARG})(?:,(?:{_ARG}))*)?")


def _split_args(text: str) -> list[int | str]:
    if not _ARGS.fullmatch(text):
        raise ProtocolError(
            f"arguments {text[:20]!r} are not integers and quoted strings separated by commas"
        )
    return [a[1:-1] if a.startswith('"') else int(a) for a in re.findall(_ARG, text)]


def parse_at_datagram(data: bytes) -> AtParseResult:
    """Parse one AT datagram: commands ended by CR or LF; a datagram over 1024 bytes is dropped.

    Bad lines are dropped and reported in ``rejected``; the others are returned in order.
    """
    result = AtParseResult()
    if len(data) > AT_MAX_DATAGRAM:
        result.rejected.append(f"datagram of {len(data)} bytes (limit {AT_MAX_DATAGRAM})")
        return result
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        result.rejected.append("datagram is not ASCII")
        return result
    for line in text.replace("\n", "\r").split("\r"):
        if not line:
            continue
        try:
            if not line.startswith("AT*") or "=" not in line:
                raise ProtocolError("not of the form AT*NAME=seq,...")
            name, _, rest = line[3:].partition("=")
            if not name.replace("_", "").isalnum() or not name.isascii():
                raise ProtocolError(f"bad command name {name[:20]!r}")
            args = _split_args(rest)
            if not args or not isinstance(args[0], int) or args[0] < 0:
                raise ProtocolError("missing sequence number")
            result.commands.append(AtCommand(name, int(args[0]), tuple(args[1:])))
        except ProtocolError as error:
            result.rejected.append(f"{line[:40]!r}: {error}")
    return result


# ---- navdata -------------------------------------------------------------------------------


@dataclass(frozen=True)
class NavdataDemo:
    """The demo option, in the drone's native units and frame (see the module docstring)."""

    ctrl_state: int
    battery_pct: int
    theta_mdeg: float
    phi_mdeg: float
    psi_mdeg: float
    altitude_mm: int
    vx_mmps: float
    vy_mmps: float
    vz_mmps: float
    num_frames: int = 0

    @property
    def control_state(self) -> ControlState | None:
        major = self.ctrl_state >> 16
        return ControlState(major) if major in ControlState._value2member_map_ else None


@dataclass(frozen=True)
class NavdataPacket:
    """One navdata datagram: header fields, the demo option if present, and the other options
    as raw bytes by tag (unknown tags are kept, not interpreted)."""

    state: int
    seq: int
    vision: int = 0
    demo: NavdataDemo | None = None
    other_options: tuple[tuple[int, bytes], ...] = ()

    def has(self, bit: State) -> bool:
        return bool(self.state & bit)


def checksum(data: bytes) -> int:
    """The navdata checksum: the byte sum of everything before the checksum option, mod 2^32."""
    return sum(data) & 0xFFFFFFFF


def encode_navdata(packet: NavdataPacket) -> bytes:
    """Serialize a packet, the checksum option last."""
    parts = [
        NAVDATA_HEADER.pack(NAVDATA_MAGIC, packet.state & 0xFFFFFFFF, packet.seq, packet.vision)
    ]
    if packet.demo is not None:
        body = DEMO_FIELDS.pack(*astuple(packet.demo))  # the fields in the option's order
        body += bytes(DEMO_SIZE - OPTION_HEAD.size - len(body))  # deprecated fields, zero
        parts.append(OPTION_HEAD.pack(DEMO_TAG, DEMO_SIZE) + body)
    for tag, data in packet.other_options:
        parts.append(OPTION_HEAD.pack(tag, OPTION_HEAD.size + len(data)) + data)
    payload = b"".join(parts)
    return payload + OPTION_HEAD.pack(CHECKSUM_TAG, 8) + struct.pack("<I", checksum(payload))


def decode_navdata(data: bytes) -> NavdataPacket:
    """Parse one navdata datagram; :class:`ProtocolError` says what is wrong and at which byte.

    A packet without a checksum option (the bootstrap packets some firmwares send are header +
    checksum only, but a truncated one may have none) is refused: only checked data is used.
    """
    if len(data) < NAVDATA_HEADER.size:
        raise ProtocolError(f"navdata of {len(data)} bytes is shorter than its 16-byte header")
    magic, state, seq, vision = NAVDATA_HEADER.unpack_from(data, 0)
    if magic not in (NAVDATA_MAGIC, NAVDATA_MAGIC + 1):
        raise ProtocolError(
            f"navdata magic 0x{magic:08x} at byte 0 (expected 0x{NAVDATA_MAGIC:08x})"
        )
    offset = NAVDATA_HEADER.size
    demo: NavdataDemo | None = None
    others: list[tuple[int, bytes]] = []
    while True:
        if offset + OPTION_HEAD.size > len(data):
            raise ProtocolError(f"navdata ends at byte {len(data)} without a checksum option")
        tag, size = OPTION_HEAD.unpack_from(data, offset)
        if size < OPTION_HEAD.size or offset + size > len(data):
            raise ProtocolError(f"option tag {tag} at byte {offset} has a bad size {size}")
        if tag == CHECKSUM_TAG:
            if size != 8:
                raise ProtocolError(f"checksum option at byte {offset} has size {size}, not 8")
            (expected,) = struct.unpack_from("<I", data, offset + OPTION_HEAD.size)
            actual = checksum(data[:offset])
            if expected != actual:
                raise ProtocolError(
                    f"navdata checksum 0x{expected:08x} at byte {offset + 4} does not match the "
                    f"data (0x{actual:08x})"
                )
            break
        body = data[offset + OPTION_HEAD.size : offset + size]
        if tag == DEMO_TAG:
            if len(body) < DEMO_FIELDS.size:
                raise ProtocolError(f"demo option at byte {offset} is {size} bytes, too short")
            demo = NavdataDemo(*DEMO_FIELDS.unpack_from(body, 0))
        else:
            others.append((tag, bytes(body)))
        offset += size
    return NavdataPacket(state, seq, vision, demo, tuple(others))


def flight_mode(packet: NavdataPacket) -> FlightMode:
    """imavctl's flight mode from the emergency bit and the demo option's control state."""
    if packet.has(State.EMERGENCY):
        return FlightMode.EMERGENCY
    control = packet.demo.control_state if packet.demo is not None else None
    if control is None:
        return FlightMode.FLYING if packet.has(State.FLYING) else FlightMode.LANDED
    return _FLIGHT_MODE[control]


def to_navdata(packet: NavdataPacket, time_s: float) -> Navdata | None:
    """imavctl's Navdata (docs/frames.md) from a packet with a demo option, else None.

    Native x forward, y right, z down, theta > 0 nose up, psi > 0 clockwise, becomes FLU with
    ZYX angles: pitch = -theta, roll = phi, yaw = -psi, vy_left = -vy_right.
    """
    demo = packet.demo
    if demo is None:
        return None
    mdeg = math.pi / 180_000.0
    return Navdata(
        time_s=time_s,
        mode=flight_mode(packet),
        roll_rad=demo.phi_mdeg * mdeg,
        pitch_rad=-demo.theta_mdeg * mdeg,
        yaw_rad=-demo.psi_mdeg * mdeg,
        altitude_m=demo.altitude_mm / 1000.0,
        vx_body_mps=demo.vx_mmps / 1000.0,
        vy_body_mps=-demo.vy_mmps / 1000.0,
        battery_pct=float(demo.battery_pct),
    )


def demo_from_navdata(
    navdata: Navdata, ctrl_state: ControlState, vz_up_mps: float = 0.0
) -> NavdataDemo:
    """The inverse of :func:`to_navdata` (used by the emulator): imavctl's frames to native."""
    mdeg = 180_000.0 / math.pi
    return NavdataDemo(
        ctrl_state=int(ctrl_state) << 16,
        battery_pct=max(0, min(100, round(navdata.battery_pct))),
        theta_mdeg=-navdata.pitch_rad * mdeg,
        phi_mdeg=navdata.roll_rad * mdeg,
        psi_mdeg=-navdata.yaw_rad * mdeg,
        altitude_mm=round(navdata.altitude_m * 1000.0),
        vx_mmps=navdata.vx_body_mps * 1000.0,
        vy_mmps=-navdata.vy_body_mps * 1000.0,
        vz_mmps=-vz_up_mps * 1000.0,
    )
