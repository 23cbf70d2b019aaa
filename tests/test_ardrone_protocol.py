"""AR.Drone 2.0 wire protocol: byte layouts written out by hand, and round trips (hypothesis)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.messages import DroneCommand, FlightMode, Navdata
from imavctl.platform import ardrone_pave as pave
from imavctl.platform import ardrone_protocol as p


def test_float_arguments_travel_as_their_int32_bits():
    # The SDK's own examples: -0.8 and 0.5.
    assert p.float_arg(-0.8) == -1085485875
    assert p.float_arg(0.5) == 1056964608
    assert p.float_from_arg(1056964608) == 0.5


def test_ref_arguments_match_the_sdk_constants():
    assert p.ref_argument(takeoff=False) == 290717696
    assert p.ref_argument(takeoff=True) == 290718208
    assert p.ref_argument(takeoff=False, emergency=True) == 290717952


def test_encoder_numbers_commands_strictly_increasing_from_one():
    enc = p.AtEncoder()
    lines = [
        enc.line("FTRIM"),
        enc.ref(takeoff=True),
        enc.line("COMWDG"),
        enc.line("CONFIG", "general:navdata_demo", "TRUE"),
    ]
    assert lines[0] == "AT*FTRIM=1\r"
    assert lines[1] == "AT*REF=2,290718208\r"
    assert lines[2] == "AT*COMWDG=3\r"
    assert lines[3] == 'AT*CONFIG=4,"general:navdata_demo","TRUE"\r'
    with pytest.raises(p.ProtocolError):
        enc.line("CONFIG", 'bad"key', "x")


def test_pcmd_maps_imavctl_signs_to_the_drones():
    # pitch_cmd > 0 (nose down, forward) is PCMD pitch < 0; yaw_rate_cmd > 0 (CCW) is PCMD yaw < 0.
    flag, roll, pitch, gaz, yaw = p.pcmd_arguments(DroneCommand(0.5, 0.25, 0.75, -0.5))
    assert (flag, roll, pitch, gaz, yaw) == (1, 0.25, -0.5, -0.5, -0.75)
    assert p.pcmd_arguments(None) == (0, 0.0, 0.0, 0.0, 0.0)
    assert p.pcmd_arguments(DroneCommand(3.0, -7.0, math.nan, 0.0))[1:] == (-1.0, -1.0, 0.0, 0.0)
    line = p.AtEncoder(seq=9).pcmd(DroneCommand(pitch_cmd=0.5))
    assert line == f"AT*PCMD=10,1,0,{p.float_arg(-0.5)},0,0\r"


def test_at_parser_accepts_cr_and_lf_and_drops_bad_lines():
    data = b'AT*REF=1,290718208\rAT*PCMD=2,1,0,-1090519040,0,0\nAT*CONFIG=3,"a:b","c"\rgarbage\rAT*X=\r'
    result = p.parse_at_datagram(data)
    assert [(c.name, c.seq) for c in result.commands] == [("REF", 1), ("PCMD", 2), ("CONFIG", 3)]
    assert result.commands[2].args == ("a:b", "c")
    assert p.float_from_arg(int(result.commands[1].args[2])) == -0.5
    assert len(result.rejected) == 2
    assert p.parse_at_datagram(b"AT*COMWDG=1\r" * 100).rejected  # over 1024 bytes: dropped whole
    assert p.parse_at_datagram(b"\xff\xfe").rejected


_SMALL = st.integers(min_value=-(2**31), max_value=2**31 - 1)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(
        st.one_of(
            _SMALL, st.text(st.characters(codec="ascii", exclude_characters='"\r\n,'), max_size=8)
        ),
        max_size=5,
    )
)
def test_at_lines_round_trip(args):
    enc = p.AtEncoder(seq=41)
    line = enc.line("CONFIG", *args)
    (command,) = p.parse_at_datagram(line.encode()).commands
    assert command.seq == 42 and list(command.args) == args


def _hand_made_demo_packet() -> bytes:
    header = struct.pack("<IIIi", 0x55667788, (1 << 10) | 1, 7, 0)
    demo_body = struct.pack(
        "<IIfffifffI", 4 << 16, 87, 1500.0, -2500.0, 90000.0, 1234, 100.0, -200.0, 50.0, 3
    )
    demo = struct.pack("<HH", 0, 148) + demo_body + bytes(148 - 4 - len(demo_body))
    payload = header + demo
    return payload + struct.pack("<HHI", 0xFFFF, 8, sum(payload) & 0xFFFFFFFF)


def test_demo_packet_decodes_and_converts_to_imavctl_frames():
    packet = p.decode_navdata(_hand_made_demo_packet())
    assert packet.seq == 7 and packet.has(p.State.NAVDATA_DEMO) and packet.has(p.State.FLYING)
    assert packet.demo is not None and packet.demo.control_state is p.ControlState.HOVERING
    nav = p.to_navdata(packet, time_s=2.0)
    assert nav is not None
    assert nav.mode is FlightMode.HOVERING and nav.battery_pct == 87.0
    assert nav.pitch_rad == pytest.approx(-math.radians(1.5))  # theta 1.5 deg nose up
    assert nav.roll_rad == pytest.approx(math.radians(-2.5))
    assert nav.yaw_rad == pytest.approx(-math.radians(90.0))  # psi 90 deg clockwise
    assert nav.altitude_m == pytest.approx(1.234)
    assert (nav.vx_body_mps, nav.vy_body_mps) == pytest.approx((0.1, 0.2))  # 0.2 m/s to the right


def test_bad_packets_are_refused_with_the_reason():
    good = _hand_made_demo_packet()
    with pytest.raises(p.ProtocolError, match="checksum"):
        p.decode_navdata(good[:-1] + bytes([good[-1] ^ 1]))
    with pytest.raises(p.ProtocolError, match="magic"):
        p.decode_navdata(b"\0" * 16 + good[16:])
    with pytest.raises(p.ProtocolError, match="shorter"):
        p.decode_navdata(good[:10])
    with pytest.raises(p.ProtocolError, match="without a checksum"):
        p.decode_navdata(good[:16])
    with pytest.raises(p.ProtocolError, match="bad size"):
        p.decode_navdata(good[:16] + struct.pack("<HH", 0, 4000) + good[20:])


def test_emergency_bit_wins_over_the_control_state():
    packet = p.decode_navdata(_hand_made_demo_packet())
    emergency = p.NavdataPacket(packet.state | p.State.EMERGENCY, packet.seq, demo=packet.demo)
    assert p.flight_mode(emergency) is FlightMode.EMERGENCY
    bootstrap = p.decode_navdata(p.encode_navdata(p.NavdataPacket(p.State.NAVDATA_BOOTSTRAP, 1)))
    assert bootstrap.demo is None and p.to_navdata(bootstrap, 0.0) is None


_angle = st.floats(min_value=-3.0, max_value=3.0)


@settings(max_examples=200, deadline=None)
@given(
    _angle,
    _angle,
    _angle,
    st.floats(0.0, 5.0),
    st.floats(-3.0, 3.0),
    st.floats(-3.0, 3.0),
    st.integers(0, 100),
)
def test_navdata_round_trip(roll, pitch, yaw, alt, vx, vy, battery):
    nav = Navdata(0.0, FlightMode.FLYING, roll, pitch, yaw, alt, vx, vy, float(battery))
    demo = p.demo_from_navdata(nav, p.ControlState.FLYING)
    packet = p.NavdataPacket(
        p.State.FLYING | p.State.NAVDATA_DEMO, 3, demo=demo, other_options=((26, b"\1\2\3\4"),)
    )
    back = p.decode_navdata(p.encode_navdata(packet))
    assert back.other_options == ((26, b"\1\2\3\4"),)
    out = p.to_navdata(back, 0.0)
    assert out is not None and out.mode is FlightMode.FLYING
    # float32 on the wire: about 7 significant digits of millidegrees
    assert (out.roll_rad, out.pitch_rad, out.yaw_rad) == pytest.approx((roll, pitch, yaw), abs=1e-6)
    assert out.altitude_m == pytest.approx(alt, abs=5e-4) and out.battery_pct == battery
    assert (out.vx_body_mps, out.vy_body_mps) == pytest.approx((vx, vy), abs=1e-6)


def test_pave_header_is_64_bytes_at_the_documented_offsets():
    frame = pave.encode_pave(
        pave.PaveHeader(
            payload_size=3, frame_number=5, timestamp_ms=160, frame_type=pave.FrameType.IDR
        ),
        b"abc",
    )
    assert len(frame) == 67 and frame[:4] == b"PaVE" and frame[4] == 2 and frame[5] == 4
    assert struct.unpack_from("<HI", frame, 6) == (64, 3)
    assert struct.unpack_from("<HHHH", frame, 12) == (640, 368, 640, 360)
    assert struct.unpack_from("<II", frame, 20) == (5, 160)
    assert frame[30] == 1


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=6),
    st.binary(max_size=40),
    st.integers(1, 97),
)
def test_pave_parser_splits_any_chunking_and_skips_garbage(payloads, garbage, chunk):
    stream = garbage.replace(b"PaVE", b"PaVx") + b"".join(
        pave.encode_pave(pave.PaveHeader(payload_size=len(x), frame_number=i), x)
        for i, x in enumerate(payloads)
    )
    parser = pave.PaveParser()
    frames = []
    for start in range(0, len(stream), chunk):
        frames += parser.feed(stream[start : start + chunk])
    assert [payload for _, payload in frames] == payloads
    assert [h.frame_number for h, _ in frames] == list(range(len(payloads)))
    assert parser.skipped_bytes == len(garbage)


def test_pave_parser_counts_impossible_headers():
    parser = pave.PaveParser(max_payload=100)
    bogus = b"PaVE" + bytes([2, 4]) + struct.pack("<HI", 64, 10_000) + bytes(52)
    good = pave.encode_pave(pave.PaveHeader(payload_size=2), b"ok")
    assert [payload for _, payload in parser.feed(bogus + good)] == [b"ok"]
    assert parser.bad_headers == 1
