"""Binary camera frames on the wire (`run --camera render`): round trip, and strict decoding."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.comms import codec
from imavctl.errors import MessageError


def _frame() -> np.ndarray:
    rng = np.random.default_rng(3)
    image = np.full((360, 640), 120, dtype=np.uint8)
    image[100:200, 300:420] = 20  # a dark square, as a marker's border
    image += rng.integers(0, 4, size=image.shape, dtype=np.uint8)
    return image


def test_frame_round_trip_keeps_time_size_and_pixels_within_jpeg_error():
    image = _frame()
    raw = codec.encode_frame(12.25, image)
    assert raw[:4] == b"IMF1" and len(raw) < 100_000
    time_s, back = codec.decode_frame(raw)
    assert time_s == 12.25 and back.shape == (360, 640) and back.dtype == np.uint8
    assert np.abs(back.astype(int) - image.astype(int)).mean() < 2.0


@pytest.mark.parametrize(
    "bad",
    [
        b"",
        b"IMF1",
        b"JSON{}",
        b"IMF1" + b"\x00" * 12 + b"not a jpeg",
    ],
)
def test_malformed_frames_are_message_errors(bad):
    with pytest.raises(MessageError, match="malformed frame"):
        codec.decode_frame(bad)


def test_header_and_image_must_agree():
    raw = codec.encode_frame(1.0, _frame())
    lying = (
        struct.pack(codec.FRAME_HEADER, codec.FRAME_MAGIC, 1.0, 320, 240)
        + raw[struct.calcsize(codec.FRAME_HEADER) :]
    )
    with pytest.raises(MessageError, match="header says 320x240"):
        codec.decode_frame(lying)
    nan_time = struct.pack(codec.FRAME_HEADER, codec.FRAME_MAGIC, float("nan"), 640, 360) + raw[16:]
    with pytest.raises(MessageError, match="time"):
        codec.decode_frame(nan_time)
    with pytest.raises(MessageError, match="2-D uint8"):
        codec.encode_frame(1.0, np.zeros((4, 4, 3), dtype=np.uint8))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.booleans())
def test_any_bytes_decode_to_a_frame_or_a_message_error(data, with_magic):
    raw = (b"IMF1" + data) if with_magic else data
    try:
        time_s, image = codec.decode_frame(raw)
    except MessageError:
        return
    assert image.ndim == 2 and np.isfinite(time_s)
