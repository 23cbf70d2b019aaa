"""Estimator benchmark: one odometry EKF step and one localization correction.

- ``ekf_step_us``: ``PoseEstimator.step`` at 30 Hz while FLYING (one 1/30 s prediction with a
  command + the navdata correction), the per-navdata cost in every agent.
- ``localization_update_us``: ``Localization.correct`` with 3 known markers seen (a 6-state
  EKF update with a stacked 18-row measurement), the per-frame cost when markers are in view
  (the IMAV arena never shows 3 known markers at once, so the arena copy with all markers known);
  ``localization_update_mapped_us``: the same 3 markers unknown and already mapped (24-state SLAM);
  ``localization_predict_us``: ``Localization.predict`` with one odometry increment.
- ``marker_sensor_us_per_frame``: ``GeometricMarkerSensor.observe`` from the same pose (visibility,
  occlusion by walls and poles, pixel noise, PnP per visible marker), the simulator's camera.
Times are the median over 5 batches of the mean per call, process CPU time (wall time too).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmarks import time_per_call_us

ROOT = Path(__file__).resolve().parents[1]
ARENA = ROOT / "arenas" / "imav2013.toml"


def _arena():
    from imavctl.arena import load_arena

    return load_arena(ARENA)


def view_with_markers(arena, sensor, count: int = 3, max_range_m: float = 3.5):
    """A deterministic pose (grid search) from which ``count`` markers are seen within
    ``max_range_m`` (closer than Localization's 4 m mapping range, so unknown ones get mapped)."""
    rng = np.random.default_rng(0)
    for y in np.arange(1.0, 12.0, 0.5):
        for x in np.arange(-1.0, 9.5, 0.5):
            for yaw_deg in range(0, 360, 30):
                pose = (float(x), float(y), 1.5, math.radians(yaw_deg), 0.0, 0.0)
                obs = sensor.observe(pose, rng, 0.0)
                near = [o for o in obs.observations if o.range_m <= max_range_m]
                if len(near) >= count:
                    return pose, near[:count]
    raise RuntimeError(f"no pose sees {count} markers")


def bench_ekf(min_time_s: float) -> dict:
    from imavctl.agent.pose_estimator import PoseEstimator
    from imavctl.messages import DroneCommand, FlightMode, Navdata

    est = PoseEstimator()
    nav = Navdata(
        time_s=0.0,
        mode=FlightMode.FLYING,
        roll_rad=0.01,
        pitch_rad=-0.02,
        yaw_rad=1.2,
        altitude_m=1.5,
        vx_body_mps=0.3,
        vy_body_mps=-0.1,
        battery_pct=90.0,
    )
    est.start(0.0, nav, (6.8, -3.5, 0.0, math.pi / 2, 0.0, 0.0))
    cmd = DroneCommand(pitch_cmd=0.1, roll_cmd=-0.05, yaw_rate_cmd=0.02, climb_rate_cmd=0.0)
    clock = [0.0]

    def step():
        clock[0] += 1.0 / 30.0
        est.step(clock[0], nav, cmd)

    return time_per_call_us(step, min_time_s)


def bench_localization(min_time_s: float) -> dict:
    from imavctl.agent.localization import Localization
    from imavctl.messages import MarkerObservations, OdometryEstimate
    from imavctl.platform.camera import CameraModel
    from imavctl.sim.marker_sensor import GeometricMarkerSensor

    arena = _arena()
    sensor = GeometricMarkerSensor(arena, CameraModel())
    pose, seen = view_with_markers(arena, sensor, 3)
    obs = MarkerObservations(time_s=0.0, observations=tuple(seen))
    # at most 2 known (pole) markers are ever in view in this arena: for the 6-state update with
    # 3 known markers, the same arena with every marker known (a surveyed arena)
    surveyed = arena.model_copy(
        update={"markers": [m.model_copy(update={"known": True}) for m in arena.markers]}
    )
    loc = Localization(surveyed, pose)
    correct = time_per_call_us(lambda: loc.correct(obs), min_time_s)
    used = loc.markers_used
    # SLAM case: the same 3 markers unknown, mapped by the first correction (state 6 + 6 per marker)
    loc_m = Localization(arena, pose)
    loc_m.correct(obs)
    mapped_state = int(loc_m.x.shape[0])
    mapped = time_per_call_us(lambda: loc_m.correct(obs), min_time_s)

    loc2 = Localization(arena, pose)
    clock = [0.0]

    def predict():
        clock[0] += 1.0 / 30.0
        p = (pose[0] + 0.01 * math.sin(clock[0]), pose[1], pose[2], pose[3], 0.0, 0.0)
        loc2.predict(
            OdometryEstimate(
                time_s=clock[0], pose=p, velocity_mps=(0.0, 0.0, 0.0), yaw_rate_radps=0.0
            )
        )

    predict_t = time_per_call_us(predict, min_time_s)

    rng = np.random.default_rng(1)
    observe = time_per_call_us(lambda: sensor.observe(pose, rng, 0.0), min_time_s)
    return {
        "correct": correct,
        "mapped": mapped,
        "mapped_state": mapped_state,
        "predict": predict_t,
        "observe": observe,
        "pose": [round(v, 3) for v in pose],
        "marker_ids": [o.marker_id for o in seen],
        "markers_used": used,
        "markers_seen_by_sensor": len(sensor.observe(pose, rng, 0.0).observations),
    }


def run(quick: bool = False) -> dict:
    from imavctl.jit import warm_up

    warm_up()  # compiled kernels loaded before anything is timed
    t = 0.3 if quick else 2.0
    ekf = bench_ekf(t)
    loc = bench_localization(t)
    return {
        "ekf_step_us": round(ekf["cpu_us"], 2),
        "ekf_step_wall_us": round(ekf["wall_us"], 2),
        "localization_update_us": round(loc["correct"]["cpu_us"], 2),
        "localization_update_wall_us": round(loc["correct"]["wall_us"], 2),
        "localization_update_mapped_us": round(loc["mapped"]["cpu_us"], 2),
        "localization_mapped_state_size": loc["mapped_state"],
        "localization_predict_us": round(loc["predict"]["cpu_us"], 2),
        "localization_markers": loc["marker_ids"],
        "localization_markers_accepted": loc["markers_used"] > 0,
        "marker_sensor_us_per_frame": round(loc["observe"]["cpu_us"], 2),
        "marker_sensor_wall_us_per_frame": round(loc["observe"]["wall_us"], 2),
        "marker_sensor_markers_in_view": loc["markers_seen_by_sensor"],
        "estimator_pose": loc["pose"],
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run(quick="--quick" in sys.argv), indent=2))
