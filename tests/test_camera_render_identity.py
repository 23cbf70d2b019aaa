"""The renderer's frustum test and compiled noise change no pixel: frames bitwise equal to the
reference painter's loop and numpy noise (tests/oracles/camera_render.py), and the generator left
in the same state, on the benchmark's views, random poses and the edge cases (markers partly
outside the frame, behind the camera or the near plane, edge-on; the camera next to or inside a
pole, against a wall, looking up or down)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from oracles.camera_render import ReferenceRenderer

from benchmarks.bench_camera import POSES
from imavctl.arena import load_arena
from imavctl.platform.camera import CameraModel
from imavctl.sim import camera_noise
from imavctl.sim.camera_geometry import FILL_MARGIN_PX
from imavctl.sim.camera_render import CameraRenderer
from imavctl.sim.realism import RenderEffects


def _random_poses(arena, g: np.random.Generator, n: int) -> list[tuple]:
    b = arena.bounds
    return [
        (
            g.uniform(b.x_min - 2.0, b.x_max + 2.0),
            g.uniform(b.y_min - 2.0, b.y_max + 2.0),
            g.uniform(0.1, 3.5),
            g.uniform(-math.pi, math.pi),
            g.uniform(-0.5, 0.5),
            g.uniform(-0.5, 0.5),
        )
        for _ in range(n)
    ]


def _look(position, target, g: np.random.Generator, spread_rad: float) -> tuple:
    """A pose at ``position`` looking at ``target`` (yaw and pitch), give or take ``spread_rad``."""
    d = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    yaw = math.atan2(d[1], d[0]) + g.uniform(-spread_rad, spread_rad)
    pitch = -math.atan2(d[2], math.hypot(d[0], d[1])) + g.uniform(-spread_rad, spread_rad)
    return (*map(float, position), yaw, pitch, g.uniform(-0.3, 0.3))


def _edge_cases(arena, g: np.random.Generator) -> list[tuple]:
    poses = []
    for m in arena.markers[::2]:
        c = np.array([m.x, m.y, m.z])
        yaw = math.radians(m.yaw_deg)
        normal = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        side = np.array([-normal[1], normal[0], 0.0])
        # close in front: the marker partly out of the frame, some corners behind the near plane
        near = c + normal * g.uniform(0.02, 0.4) + side * g.uniform(-0.3, 0.3)
        poses.append(_look(near, c + side * g.uniform(-0.5, 0.5), g, 0.6))
        # edge-on: in the marker's plane (or a hair in front or behind), looking along it
        along = c + side * g.choice([-1.0, 1.0]) * g.uniform(0.3, 4.0)
        for offset in (0.0, 1e-4, -1e-4):
            poses.append(_look(along + normal * offset, c, g, 0.05))
        # the marker just behind the camera
        poses.append(_look(c + normal * g.uniform(0.05, 1.0), c + 3.0 * normal, g, 0.3))
    for p in arena.poles:
        c = np.array([p.center[0], p.center[1], g.uniform(0.3, 2.5)])
        for gap in (0.01, 0.1, 0.5):
            a = g.uniform(-math.pi, math.pi)
            at = c + (p.radius_m + gap) * np.array([math.cos(a), math.sin(a), 0.0])
            poses.append(_look(at, c, g, 1.0))
        poses.append(_look(c + 0.5 * p.radius_m * np.array([1.0, 0.0, 0.0]), c + 1.0, g, 3.0))
    for w in arena.walls:
        s, e = np.array([*w.start, 0.0]), np.array([*w.end, 0.0])
        point = s + g.uniform(0.1, 0.9) * (e - s) + np.array([0.0, 0.0, g.uniform(0.2, 2.8)])
        u = (e - s) / np.linalg.norm(e - s)
        n = np.array([-u[1], u[0], 0.0])
        for gap in (0.05, -0.05, 0.3):
            poses.append(_look(point + gap * n, point, g, 0.8))
        poses.append(_look(point + 0.2 * n, point + 5.0 * u, g, 0.2))  # along the wall
    for pitch in (-1.5, -1.0, 1.0, 1.5):  # floor filling the frame, or none of it
        x, y, z, yaw, _, roll = _random_poses(arena, g, 1)[0]
        poses.append((x, y, z, yaw, pitch, roll))
    return poses


def _assert_same(new, old, poses, seed: int, **kw) -> None:
    for k, pose in enumerate(poses):
        rng_new, rng_old = np.random.default_rng([seed, k]), np.random.default_rng([seed, k])
        a = new.render(pose, rng=rng_new, **kw)
        b = old.render(pose, rng=rng_old, **kw)
        if not np.array_equal(a, b):
            diff = int(np.abs(a.astype(int) - b.astype(int)).max())
            pytest.fail(f"pose {k} {pose}: {int((a != b).sum())} pixels differ (max {diff})")
        assert rng_new.bit_generator.state == rng_old.bit_generator.state


@pytest.mark.parametrize("arena_file", ["imav2013.toml", "warehouse.toml"])
def test_frames_equal_the_reference(root, arena_file):
    arena = load_arena(root / "arenas" / arena_file)
    camera = CameraModel()
    new, old = CameraRenderer(arena, camera), ReferenceRenderer(arena, camera)
    g = np.random.default_rng(22)
    poses = _edge_cases(arena, g) + _random_poses(arena, g, 60)
    if arena_file == "imav2013.toml":
        poses = list(POSES) + poses
    _assert_same(new, old, poses, seed=1, yaw_rate_radps=0.4)
    # no noise (the drawing alone), and a fast yaw (the box blur)
    for pose in poses[::8]:
        assert np.array_equal(new.render(pose), old.render(pose))
        assert np.array_equal(new.render(pose, 3.0), old.render(pose, 3.0))


def test_frames_with_effects_equal_the_reference(imav_arena):
    """The exposure gain (noise times a gain) and the velocity blur (the markers' mean depth)."""
    effects = RenderEffects(exposure_changes=True, velocity_blur=True, lens_blur_sigma_px=0.6)
    camera = CameraModel()
    new = CameraRenderer(imav_arena, camera, effects=effects)
    old = ReferenceRenderer(imav_arena, camera, effects=effects)
    poses = list(POSES) + _edge_cases(imav_arena, np.random.default_rng(5))[:30]
    for k, pose in enumerate(poses):
        kw = {"rates_radps": (0.3, -0.2, 1.0), "velocity_mps": (1.0, 0.5, 0.2), "time_s": 0.1 * k}
        rng_new, rng_old = np.random.default_rng(k), np.random.default_rng(k)
        a = new.render(pose, 1.0, rng=rng_new, **kw)
        assert np.array_equal(a, old.render(pose, 1.0, rng=rng_old, **kw)), k
        assert rng_new.bit_generator.state == rng_old.bit_generator.state


def test_noise_draws_are_numpys_stream():
    """The kernel's PCG64 normals equal numpy's bit for bit (the ziggurat's wedges and tail
    included), from a kept half or a fresh step, and leave the generator where numpy does."""
    for seed, skip in ((0, 0), (1, 1), (2013, 5)):
        ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
        ours.standard_normal(skip, dtype=np.float32)
        theirs.standard_normal(skip, dtype=np.float32)
        want = theirs.standard_normal(1_000_000, dtype=np.float32)
        state = camera_noise._pcg64_state(ours)
        got = np.empty(1_000_000, dtype=np.float32)
        camera_noise._standard_normals_pcg64(state, got, *camera_noise._ziggurat_tables())
        camera_noise._set_pcg64_state(ours, state)
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
        assert ours.bit_generator.state == theirs.bit_generator.state
        assert np.abs(want).max() > 3.66  # the tail beyond the base strip was drawn
        assert ours.random() == theirs.random()  # and the stream goes on the same


@pytest.mark.parametrize("bit_generator", [np.random.PCG64, np.random.MT19937])
@pytest.mark.parametrize("gain", [1.0, 0.7, 1.9])
def test_pixel_noise_equals_numpys_float32_arithmetic(bit_generator, gain):
    image = np.random.default_rng(3).integers(0, 256, (37, 53)).astype(np.uint8)
    ours, theirs = np.random.Generator(bit_generator(4)), np.random.Generator(bit_generator(4))
    got = camera_noise.add_pixel_noise(image, ours, 2.0, gain)
    noisy = theirs.standard_normal(size=image.shape, dtype=np.float32) * np.float32(2.0)
    noisy += image.astype(np.float32) * np.float32(gain)
    noisy += np.float32(0.5)
    want = np.clip(noisy, 0.0, 255.0).astype(np.uint8)
    assert np.array_equal(got, want)
    assert np.array_equal(ours.random(8), theirs.random(8))  # the generator advanced the same
    assert got.min() == 0 or gain < 1.5  # clipping exercised at both ends over the cases
    assert got.max() == 255 or gain < 1.5


def test_polygons_beyond_the_fill_margin_draw_nothing():
    """The frustum test's premise: cv2.fillPoly (anti-aliased, 1/16 px) of a polygon wholly
    FILL_MARGIN_PX beyond a side of the frame touches no pixel (its edges reach about a pixel
    out: one half a pixel beyond the right edge does touch it)."""
    g = np.random.default_rng(8)
    h, w = 360, 640
    for _ in range(300):
        side = g.integers(4)
        n = int(g.integers(3, 6))
        depth = g.uniform(FILL_MARGIN_PX, FILL_MARGIN_PX + 40.0, n)
        spread = g.uniform(-300.0, w + h + 300.0, n)
        # (u, v) beyond the left, right, top or bottom edge's pixel centres by ``depth``
        u = [-depth, w - 1 + depth, spread, spread][side]
        v = [spread, spread, -depth, h - 1 + depth][side]
        poly = np.round(np.stack([u, v], axis=1) * 16).astype(np.int32)
        img = np.zeros((h, w), dtype=np.uint8)
        cv2.fillPoly(img, [poly], 255, lineType=cv2.LINE_AA, shift=4)
        assert not img.any(), poly / 16
    img = np.zeros((h, w), dtype=np.uint8)
    near = np.array([[w - 0.5, 10], [w - 0.5, 90], [w + 30, 50]])
    cv2.fillPoly(img, [np.round(near * 16).astype(np.int32)], 255, cv2.LINE_AA, shift=4)
    assert img.any()


def test_the_warm_up_compiles_what_a_frame_runs(imav_arena):
    """Every kernel of a frame has exactly the signature its warm-up compiled (none compiled in
    the middle of a run, after ``imavctl.jit.warm_up``)."""
    from imavctl.jit import _load_numba
    from imavctl.sim import camera_geometry

    _load_numba()
    camera_noise._warm_up_kernels()
    camera_geometry._warm_up_kernels()
    renderer = CameraRenderer(imav_arena, CameraModel())
    renderer.render(POSES[0], rng=np.random.default_rng(1))
    kernels = [camera_noise._standard_normals_pcg64, camera_noise._noisy_frame]
    kernels += [camera_geometry.project_polygons, camera_geometry.marker_windows]
    kernels += [camera_geometry.pole_silhouettes, camera_geometry.beyond_a_wall]
    for kernel in kernels:
        assert len(kernel.signatures) == 1, (kernel, kernel.signatures)
