"""The AR.Drone 2.0's video framing: PaVE headers around H.264 frames on TCP 5555 (no I/O here).

Each frame travels behind a 64-byte PaVE header ("PaVE", version 2, codec 4 = H.264) that gives
its size, frame number, time stamp and type (IDR, I, P). ``encode_pave`` writes one (the
emulator), ``PaveParser`` splits a byte stream back into frames, resynchronising after garbage
(the driver). Facts and sources: docs/reference.md, the AR.Drone 2.0 section.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, field

from imavctl.platform.ardrone_protocol import ProtocolError

PAVE_SIGNATURE = b"PaVE"
PAVE_HEADER = struct.Struct("<4sBBHIHHHHIIBBBBIIHBBBB2xI12x")  # 64 bytes
CODEC_H264 = 4


class FrameType(enum.IntEnum):
    IDR = 1  # with SPS/PPS
    I = 2  # noqa: E741 (the protocol's own name)
    P = 3


@dataclass(frozen=True)
class PaveHeader:
    payload_size: int
    encoded_width: int = 640
    encoded_height: int = 368
    display_width: int = 640
    display_height: int = 360
    frame_number: int = 0
    timestamp_ms: int = 0
    frame_type: int = FrameType.P
    version: int = 2
    codec: int = CODEC_H264
    header_size: int = PAVE_HEADER.size


def encode_pave(header: PaveHeader, payload: bytes) -> bytes:
    """A PaVE header (64 bytes) followed by the payload."""
    if header.payload_size != len(payload):
        raise ProtocolError("PaVE payload_size does not match the payload")
    size = len(payload)
    frame = (header.frame_number, header.timestamp_ms)
    # chunks (total, index), frame type, control, stream position (lo, hi), stream id,
    # slices (total, index), SPS and PPS sizes, then the advertised size
    layout = (1, 0, header.frame_type, 0, 0, 0, 0, 1, 0, 0, 0, size)
    head = PAVE_HEADER.pack(
        PAVE_SIGNATURE,
        header.version,
        header.codec,
        PAVE_HEADER.size,
        size,
        header.encoded_width,
        header.encoded_height,
        header.display_width,
        header.display_height,
        *frame,
        *layout,
    )
    return head + payload


@dataclass
class PaveParser:
    """Splits a TCP byte stream into ``(PaveHeader, payload)`` frames.

    Bytes before a "PaVE" signature are skipped and counted (``skipped_bytes``), so the parser
    resynchronises after garbage or a reconnect; a header that claims an impossible size is
    counted in ``bad_headers`` and skipped. ``max_payload`` bounds memory.
    """

    max_payload: int = 4 << 20
    skipped_bytes: int = 0
    bad_headers: int = 0
    _buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[tuple[PaveHeader, bytes]]:
        self._buffer += data
        frames: list[tuple[PaveHeader, bytes]] = []
        buf = self._buffer
        while True:
            start = buf.find(PAVE_SIGNATURE)
            if start < 0:
                keep = len(PAVE_SIGNATURE) - 1  # a signature may straddle two reads
                if len(buf) > keep:
                    self.skipped_bytes += len(buf) - keep
                    del buf[: len(buf) - keep]
                break
            if start:
                self.skipped_bytes += start
                del buf[:start]
            if len(buf) < 12:
                break
            header_size, payload_size = struct.unpack_from("<HI", buf, 6)
            if header_size < 12 or header_size > 256 or payload_size > self.max_payload:
                self.bad_headers += 1
                del buf[:1]
                continue
            if len(buf) < header_size + payload_size:
                break
            f = PAVE_HEADER.unpack_from(bytes(buf[:64]).ljust(64, b"\0"), 0)
            header = PaveHeader(
                payload_size=payload_size,
                encoded_width=f[5],
                encoded_height=f[6],
                display_width=f[7],
                display_height=f[8],
                frame_number=f[9],
                timestamp_ms=f[10],
                frame_type=f[13],
                version=f[1],
                codec=f[2],
                header_size=header_size,
            )
            frames.append((header, bytes(buf[header_size : header_size + payload_size])))
            del buf[: header_size + payload_size]
        return frames
