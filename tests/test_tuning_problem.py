"""The tuning NLP: constraints respected (checked by independent hard-saturation numpy rollouts),
known answers found, the model's physics sane."""

from __future__ import annotations

import math

import numpy as np
import pytest

from imavctl.agent.controller_profile import load_controller_profile
from imavctl.tuning import model as M
from imavctl.tuning.legs import Leg, imav2013_lap_legs
from imavctl.tuning.problem import evaluate, scenarios_for, solve
from imavctl.tuning.spec import (
    TuneConstraints,
    TuneSpec,
    TuneWeights,
    apply_params,
    profile_params,
)

BASE = load_controller_profile().model_dump(mode="json")


@pytest.fixture(scope="module")
def default_solution():
    spec = TuneSpec(base=BASE, legs=imav2013_lap_legs())
    return spec, solve(spec)


def test_drag_law_steady_speed_matches_reference():
    # at 23.7 deg of pitch the steady speed is about 4 m/s [ref §5.1]
    p = dict(
        profile_params(BASE),
        pitch_max_cmd=1.0,
        speed_kp=50.0,
        speed_ki=0.0,
        v_at_max_mps=10.0,
        a_max_mps2=50.0,
    )
    x = M.LegState().as_list()
    x[3] = 1.0  # filtered cmd already at 1.0
    theta = M.PITCH_RAD_PER_CMD
    v = 0.0
    for _ in range(4000):
        ar = M.AR_DRONE
        v += 0.005 * ar.ktr * (ar.g_mps2 * math.sin(theta) - ar.ki * (abs(v) + ar.ci) * v)
    assert v == pytest.approx(4.04, abs=0.05)
    assert math.degrees(theta) == pytest.approx(23.66, abs=0.01)
    del p


def test_yaw_model_dc_gain_is_93_deg_per_s_per_cmd():
    ad, bd = M.yaw_discrete(0.05)
    x = np.zeros(2)
    for _ in range(200):
        x = ad @ x + bd * 1.0
    assert math.degrees(x[0]) == pytest.approx(100.0 * 0.92985, rel=1e-3)


def test_solution_respects_every_constraint_in_numpy(default_solution):
    spec, out = default_solution
    assert out.success, out.status
    params = profile_params(apply_params(BASE, out.values))
    pred = evaluate(params, spec)
    assert pred["all_arrived"]
    c = spec.constraints
    for row in pred["constraints"]:
        assert row["value"] <= row["limit"] * (1 + 1e-6), row
    # and each constraint recomputed here, independently of the table
    assert params["yaw_rate_max_cmd"] * 1.75 <= c.yaw_rate_limit_radps * (1 + 1e-6)
    assert c.yaw_rate_limit_radps == pytest.approx(3.0 / (564.4 * 0.010), rel=1e-9)  # 0.5315 rad/s
    assert params["v_at_max_mps"] + params["v_ct_max_mps"] <= c.flow_max_speed_mps
    scen = scenarios_for(spec)
    src = M.leg_rollout_np(
        params,
        M.LegState(d_m=c.initial_offset_m).as_list(),
        scen.source_length_m,
        scen.leg_steps,
        spec.dt_s,
    )
    k = M.arrival_index(scen.source_length_m - src[:, 0], c.tolerance_m)
    assert k is not None
    for length, turn, _ in scen.leg_groups:
        r = M.leg_rollout_np(
            params,
            M.rotate_state(list(src[k]), math.radians(turn)),
            length,
            scen.steps_for_leg(length),
            spec.dt_s,
        )
        kk = M.arrival_index(length - r[:, 0], c.tolerance_m)
        r = r[: kk + 1]
        assert np.max(np.hypot(r[:, 1], r[:, 6])) <= c.speed_limit_mps * 1.001
        assert np.max(np.abs(r[:, [2, 7]])) <= c.tilt_max_rad
        assert np.max(np.abs(r[:, 5])) <= c.cross_track_max_m
    y = M.yaw_rollout_np(params, math.radians(107.0), 400, spec.dt_s)
    assert np.max(np.abs(y[:, 1])) <= c.yaw_rate_limit_radps * 1.001


def test_tuned_beats_default_in_the_model(default_solution):
    spec, out = default_solution
    d = evaluate(profile_params(BASE), spec)
    t = evaluate(profile_params(apply_params(BASE, out.values)), spec)
    assert t["legs_time_s"] < 0.9 * d["legs_time_s"]  # measured: 65.0 -> 49.4 s
    assert t["rms_cross_track_m"] < d["rms_cross_track_m"]


def test_yaw_rate_known_answer_is_the_blur_limit(default_solution):
    # only the blur bound limits yaw_rate_max (faster re-pointing always helps): it must sit on
    # limit / 1.75 rad/s per cmd = 0.5315 / 1.75 = 0.3037 (the driver bound binds before the model peak)
    _, out = default_solution
    assert out.values["yaw_rate_max_cmd"] == pytest.approx(3.0 / (564.4 * 0.010) / 1.75, rel=0.01)


def _peak_speed_np(v_at: float, spec: TuneSpec) -> float:
    params = dict(profile_params(BASE), v_at_max_mps=v_at)
    return evaluate(params, spec)["peak_speed_mps"]


def test_speed_known_answer_hits_the_optical_flow_bound():
    # One long leg, time-only objective, only v_at_max free, blur bound off, flow limit 0.9 m/s:
    # lap time falls with v_at_max, so the answer is the largest v_at_max whose (numpy) peak speed
    # is within 0.9 m/s, found here by bisection on the independent rollout.
    cons = TuneConstraints(
        flow_max_speed_mps=0.9,
        marker_range_min_m=None,
        cross_track_max_m=1.0,
        max_yaw_rate_radps=10.0,
    )
    spec = TuneSpec(
        base=BASE,
        legs=[Leg(length_m=8.0)],
        constraints=cons,
        weights=TuneWeights(rms_cross_track_per_m=0.0, regularization=0.0),
        free=["v_at_max_mps"],
    )
    out = solve(spec)
    assert out.success
    lo, hi = 0.3, 0.9 - BASE["saturations"]["v_ct_max_mps"]
    if _peak_speed_np(hi, spec) > 0.9:
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _peak_speed_np(mid, spec) <= 0.9 else (lo, mid)
    expected = hi
    assert out.values["v_at_max_mps"] == pytest.approx(expected, rel=0.01)


def test_cross_track_constraint_binds_when_tight():
    # A 90 deg corner entered at speed overshoots: 0.078 m at v_at_max 2.0 with the default gains,
    # 0.062 m at 0.3 m/s with kp 0.75. With a 6.8 cm margin the optimizer must trade speed for it.
    cons = TuneConstraints(
        cross_track_max_m=0.068,
        initial_offset_m=0.0,
        marker_range_min_m=None,
        max_yaw_rate_radps=10.0,
    )
    legs = [Leg(length_m=4.3, turn_deg=-90.0)]
    spec = TuneSpec(base=BASE, legs=legs, constraints=cons, free=["v_at_max_mps", "position_kp"])
    out = solve(spec)
    assert out.success, out.status
    free_run = evaluate(profile_params(apply_params(BASE, {"v_at_max_mps": 2.0})), spec)
    assert free_run["peak_cross_track_m"] > 0.068  # unconstrained speed would violate it
    pred = evaluate(profile_params(apply_params(BASE, out.values)), spec)
    assert pred["peak_cross_track_m"] <= 0.068 * 1.001
    assert pred["peak_cross_track_m"] >= 0.068 * 0.95  # active: the optimizer went up to it
    assert 0.3 < out.values["v_at_max_mps"] < 2.0


def test_lap_legs_geometry():
    legs = imav2013_lap_legs()
    assert len(legs) == 8
    assert all(leg.length_m == pytest.approx(4.3) for leg in legs)
    assert sorted(abs(leg.turn_deg) for leg in legs) == pytest.approx([0.0] * 4 + [90.0] * 4)


@pytest.mark.parametrize("exposure_s, blur_px", [(0.008, 2.0), (0.012, 3.0), (0.020, 2.5)])
def test_solves_and_respects_constraints_across_camera_settings(exposure_s, blur_px):
    cons = TuneConstraints(exposure_s=exposure_s, max_blur_px=blur_px)
    spec = TuneSpec(
        base=BASE, legs=[Leg(length_m=4.3, turn_deg=-90.0, yaw_change_deg=90.0)], constraints=cons
    )
    out = solve(spec)
    assert out.success, out.status
    pred = evaluate(profile_params(apply_params(BASE, out.values)), spec)
    for row in pred["constraints"]:
        assert row["value"] <= row["limit"] * (1 + 1e-6), row
    # the blur limits scale as blur / exposure: the yaw saturation sits on its bound
    assert out.values["yaw_rate_max_cmd"] == pytest.approx(
        blur_px / (564.4 * exposure_s) / 1.75, rel=0.01
    )
