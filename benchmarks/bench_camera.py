"""Camera benchmark: render one 640x360 frame and run the ArUco detector on it.

Poses: a fixed set of 8 views along the IMAV lap (markers of known poles, the window wall and the
unknown poles in view from most of them), rendered with pixel noise (seeded). ``render_ms_per_frame``
is ``CameraRenderer.render``; ``detect_ms_per_frame`` is ``MarkerDetector.detect`` (ArUco
detection + PnP per marker) on those frames. Median over 5 batches of the mean per frame, process
CPU time (wall time too); ``detect_markers_per_frame`` says how much work the frames carried.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmarks import time_per_call_us

ROOT = Path(__file__).resolve().parents[1]
ARENA = ROOT / "arenas" / "imav2013.toml"
POSES = [
    (1.2, -3.0, 1.5, math.radians(90), 0.0, 0.0),  # window_front, facing the wall
    (-0.3, 1.7, 1.5, math.atan2(1.5, 1.5), 0.0, 0.0),  # lap corner looking at P2
    (-0.3, 6.0, 1.5, math.radians(-20), 0.0, 0.0),
    (4.0, 10.3, 1.5, math.radians(-45), 0.03, 0.0),
    (8.3, 10.3, 1.5, math.radians(-135), 0.0, 0.02),
    (8.3, 6.0, 1.5, math.radians(200), 0.0, 0.0),
    (4.0, 1.7, 1.5, math.radians(10), 0.02, -0.02),
    (5.0, 2.0, 1.5, math.radians(80), 0.0, 0.0),  # unknown poles ahead
]


def run(quick: bool = False) -> dict:
    from imavctl.agent.marker_detector import MarkerDetector
    from imavctl.arena import load_arena
    from imavctl.platform.camera import CameraModel
    from imavctl.sim.camera_render import CameraRenderer

    arena = load_arena(ARENA)
    camera = CameraModel()
    renderer = CameraRenderer(arena, camera)
    detector = MarkerDetector(camera, sizes_by_id={m.id: m.size_m for m in arena.markers})
    rng = np.random.default_rng(7)
    frames = [renderer.render(p, rng=rng) for p in POSES]
    counts = [len(detector.detect(f, 0.0).observations) for f in frames]
    k = [0]

    def render():
        k[0] += 1
        renderer.render(POSES[k[0] % len(POSES)], rng=rng)

    def detect():
        k[0] += 1
        detector.detect(frames[k[0] % len(frames)], 0.0)

    t = 0.5 if quick else 3.0
    r, d = time_per_call_us(render, t), time_per_call_us(detect, t)
    return {
        "render_ms_per_frame": round(r["cpu_us"] / 1e3, 3),
        "render_wall_ms_per_frame": round(r["wall_us"] / 1e3, 3),
        "detect_ms_per_frame": round(d["cpu_us"] / 1e3, 3),
        "detect_wall_ms_per_frame": round(d["wall_us"] / 1e3, 3),
        "detect_markers_per_frame": round(sum(counts) / len(counts), 2),
        "frame_px": [camera.width_px, camera.height_px],
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
