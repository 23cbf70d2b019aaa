"""The rendered camera's sensor noise: N(0, sigma) per pixel, drawn from the frame's generator.

A frame's noise is ``rng.standard_normal(shape, dtype=np.float32)`` times sigma, plus the pixel
(times the exposure gain), + 0.5 and clipped to 0..255 before the truncation to uint8 (so that
it rounds). Two kernels do it: ``_standard_normals_pcg64`` draws the normals, bit for bit the
ones numpy draws, and leaves the generator in the state numpy leaves it in, for numpy's default
bit generator PCG64 (the PCG XSL-RR 128/64 step of O'Neill 2014 and numpy's float32 ziggurat of
256 strips, Marsaglia and Tsang 2000), faster than numpy's own loop because the step is inlined
(no call through the bit generator's function pointer) and the sign is applied without a
branch. ``_noisy_frame`` does the arithmetic on them, in numpy's float32 order. Any other bit
generator: numpy draws the normals.

The PCG64 kernel checks itself once per process against numpy (a few thousand draws, through
the ziggurat's rejection and tail branches): if numpy's stream ever changed, numpy draws them.
The ziggurat's tables are numpy's, as numba ships them (``numba.np.random._constants``), loaded
with numba (importing this module imports neither).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray

from imavctl.jit import njit, warmup

_U64 = np.uint64
_LOW32 = _U64(0xFFFFFFFF)
# PCG64's 128-bit multiplier (high and low words)
_MUL_HI = _U64(2549297995355413924)
_MUL_LO = _U64(4865540595714422341)
_SIGN = np.array([1.0, -1.0], dtype=np.float32)  # * +-1 is exact: no branch on a random bit
_R = np.float32(3.6541528853610087963519472518)  # the base strip's right edge
_INV_R = np.float32(0.27366123732975827203338247596)


@functools.cache
def _ziggurat_tables() -> tuple[NDArray[np.uint32], NDArray[np.float32], NDArray[np.float32]]:
    """numpy's float32 ziggurat tables: ki (strip thresholds), wi (strip widths / 2**23), fi."""
    from numba.np.random import _constants as zig

    return (
        np.ascontiguousarray(zig.ki_float, dtype=np.uint32),
        np.ascontiguousarray(zig.wi_float, dtype=np.float32),
        np.ascontiguousarray(zig.fi_float, dtype=np.float32),
    )


# The generator's state in the kernels: six uint64 scalars (kept in registers; an array would
# be stored and reloaded around every write of the output): PCG64's state and increment (high
# and low words), and numpy's kept half of the last 64-bit output (has_uint32, uinteger).
@njit(inline="always")
def _next32(s_hi, s_lo, i_hi, i_lo, has, kept):
    """numpy's PCG64 ``next_uint32``: the kept high half of the last 64-bit output if there is
    one, else a step whose low half is returned and high half kept. Returns (r, s_hi, s_lo,
    has, kept)."""
    if has != _U64(0):
        return np.uint32(kept), s_hi, s_lo, _U64(0), kept
    # one PCG64 step: state = state * multiplier + inc (mod 2**128), from 32-bit halves
    a_lo, a_hi = s_lo & _LOW32, s_lo >> _U64(32)
    b_lo, b_hi = _MUL_LO & _LOW32, _MUL_LO >> _U64(32)
    lo_lo, hi_lo, lo_hi = a_lo * b_lo, a_hi * b_lo, a_lo * b_hi
    cross = (lo_lo >> _U64(32)) + (hi_lo & _LOW32) + lo_hi
    high_of_lo = a_hi * b_hi + (hi_lo >> _U64(32)) + (cross >> _U64(32))
    lo = s_lo * _MUL_LO
    new_lo = lo + i_lo
    new_hi = high_of_lo + s_lo * _MUL_HI + s_hi * _MUL_LO + i_hi
    if new_lo < lo:
        new_hi += _U64(1)
    # XSL-RR output
    x, rot = new_hi ^ new_lo, new_hi >> _U64(58)
    out = (x >> rot) | (x << ((_U64(64) - rot) & _U64(63)))
    return np.uint32(out & _LOW32), new_hi, new_lo, _U64(1), out >> _U64(32)


@njit(inline="always")
def _to_float(r: np.uint32) -> np.float32:
    """numpy's ``next_float`` of the uint32 ``r``: its top 24 bits over 2**24."""
    return np.float32(r >> np.uint32(8)) * np.float32(1.0 / 16777216.0)


@njit
def _standard_normals_pcg64(
    state: NDArray[np.uint64],
    out: NDArray[np.float32],
    ki: NDArray[np.uint32],
    wi: NDArray[np.float32],
    fi: NDArray[np.float32],
) -> None:
    """``out`` (1-D) filled in order with numpy's float32 standard normals
    (``random_standard_normal_f``) of the PCG64 ``state`` ([state_hi, state_lo, inc_hi, inc_lo,
    has_uint32, uinteger]), which is advanced; ``ki, wi, fi``: :func:`_ziggurat_tables`."""
    s_hi, s_lo, i_hi, i_lo, has, kept = state[0], state[1], state[2], state[3], state[4], state[5]
    for i in range(out.size):
        while True:
            r, s_hi, s_lo, has, kept = _next32(s_hi, s_lo, i_hi, i_lo, has, kept)
            idx = r & np.uint32(0xFF)
            rabs = (r >> np.uint32(9)) & np.uint32(0x7FFFFF)
            x = np.float32(rabs) * wi[idx] * _SIGN[(r >> np.uint32(8)) & np.uint32(1)]
            if rabs < ki[idx]:  # 99 % of the draws
                break
            if idx == 0:  # the tail beyond _R
                while True:
                    u, s_hi, s_lo, has, kept = _next32(s_hi, s_lo, i_hi, i_lo, has, kept)
                    xx = -_INV_R * np.log1p(-_to_float(u))
                    u, s_hi, s_lo, has, kept = _next32(s_hi, s_lo, i_hi, i_lo, has, kept)
                    yy = -np.log1p(-_to_float(u))
                    if yy + yy > xx * xx:
                        break
                x = -(_R + xx) if (rabs >> np.uint32(8)) & np.uint32(1) else _R + xx
                break
            # the wedge: numpy compares in double
            u, s_hi, s_lo, has, kept = _next32(s_hi, s_lo, i_hi, i_lo, has, kept)
            f = (fi[idx - 1] - fi[idx]) * _to_float(u) + fi[idx]
            if np.float64(f) < math.exp(-0.5 * np.float64(x) * np.float64(x)):
                break
        out[i] = x
    state[0], state[1], state[4], state[5] = s_hi, s_lo, has, kept


@njit
def _noisy_frame(
    image: NDArray[np.uint8],
    draws: NDArray[np.float32],
    sigma: np.float32,
    gain: np.float32,
    out: NDArray[np.uint8],
) -> None:
    """``out`` = ``image`` with the noise of ``draws`` (one standard normal a pixel; all three
    1-D, one size), numpy's float32 operations in their order: draw * sigma + pixel * gain (* 1
    is exact: gain 1 adds the pixel itself), + 0.5, clipped to 0..255, truncated."""
    for i in range(image.size):
        v = draws[i] * sigma + np.float32(image[i]) * gain
        v = v + np.float32(0.5)
        if v < np.float32(0.0):
            v = np.float32(0.0)
        elif v > np.float32(255.0):
            v = np.float32(255.0)
        out[i] = np.uint8(v)


def _pcg64_state(rng: np.random.Generator) -> NDArray[np.uint64]:
    s = rng.bit_generator.state
    value, inc = s["state"]["state"], s["state"]["inc"]
    mask = (1 << 64) - 1
    return np.array(
        [value >> 64, value & mask, inc >> 64, inc & mask, s["has_uint32"], s["uinteger"]],
        dtype=np.uint64,
    )


def _set_pcg64_state(rng: np.random.Generator, state: NDArray[np.uint64]) -> None:
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {
            "state": (int(state[0]) << 64) | int(state[1]),
            "inc": (int(state[2]) << 64) | int(state[3]),
        },
        "has_uint32": int(state[4]),
        "uinteger": int(state[5]),
    }


_PCG64_MATCHES_NUMPY: bool | None = None


def _pcg64_matches_numpy() -> bool:
    """Does the kernel's stream equal numpy's here (draws and the generator's state after)?"""
    global _PCG64_MATCHES_NUMPY
    if _PCG64_MATCHES_NUMPY is None:
        ours, theirs = np.random.default_rng(20131), np.random.default_rng(20131)
        theirs.standard_normal(1, dtype=np.float32)  # start on a kept half, as frames do
        ours.bit_generator.state = theirs.bit_generator.state
        expected = theirs.standard_normal(4096, dtype=np.float32)
        state = _pcg64_state(ours)
        got = np.empty(4096, dtype=np.float32)
        _standard_normals_pcg64(state, got, *_ziggurat_tables())
        _set_pcg64_state(ours, state)
        _PCG64_MATCHES_NUMPY = bool(
            np.array_equal(got.view(np.uint32), expected.view(np.uint32))
            and ours.bit_generator.state == theirs.bit_generator.state
        )
    return _PCG64_MATCHES_NUMPY


def add_pixel_noise(
    image: NDArray[np.uint8], rng: np.random.Generator, sigma: float, gain: float = 1.0
) -> NDArray[np.uint8]:
    """A new frame: ``image`` (uint8, 2-D) times ``gain`` plus N(0, ``sigma``) grey levels a
    pixel, rounded and clipped to 0..255; the normals are ``rng``'s next
    ``standard_normal(image.shape, dtype=np.float32)`` and ``rng`` is advanced past them."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if type(rng.bit_generator) is np.random.PCG64 and _pcg64_matches_numpy():
        draws = np.empty(image.size, dtype=np.float32)
        state = _pcg64_state(rng)
        _standard_normals_pcg64(state, draws, *_ziggurat_tables())
        _set_pcg64_state(rng, state)
    else:
        draws = rng.standard_normal(size=image.size, dtype=np.float32)
    out = np.empty_like(image)
    _noisy_frame(image.reshape(-1), draws, np.float32(sigma), np.float32(gain), out.reshape(-1))
    return out


@warmup
def _warm_up_kernels() -> None:
    """Compile (or load) both kernels (the self-check runs the PCG64 one)."""
    _pcg64_matches_numpy()
    image = np.zeros(4, dtype=np.uint8)
    draws = np.zeros(4, dtype=np.float32)
    _noisy_frame(image, draws, np.float32(1.0), np.float32(1.0), np.empty_like(image))
