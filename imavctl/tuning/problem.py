"""The tuning NLP: choose the controller's saturations (and position gain) by IPOPT.

Single shooting: the closed loop of ``model.py`` is rolled out symbolically (casadi SX, step
``dt_s``) over a few scenarios, and IPOPT minimizes

    J = w_time * legs_time_s + w_rms * (rms_ct_legs_m + rms_ct_offset_m) + w_reg * sum((p/p0 - 1)^2)

- ``legs_time_s``: the sum over the legs of max(time until the along-track distance to the goal is
  within the move tolerance, time until a yaw step of the leg's yaw change is within the yaw tolerance);
- ``rms_ct_legs_m``: time-weighted RMS cross-track error over the legs; ``rms_ct_offset_m``: RMS of a
  leg started from rest with a lateral offset (how fast the loop kills an offset);
- the regularization (default weight 0.01) only makes flat directions well posed: it pulls a parameter
  that does not change the cost back to its default.

Scenarios: an *offset leg* (representative length, from rest, ``initial_offset_m`` to the side); its
state when the move is accepted seeds every *lap leg*, rotated by that leg's turn (0 deg = straight on,
90 deg = corner); a *yaw step* per distinct yaw change.

Constraints (each step of every rollout, plus static ones):
- yaw rate: peak model yaw rate and yaw_rate_max_cmd x 1.75 rad/s (driver) <= blur-limited rate
  ``max_blur_px / (fx_px * exposure_s)`` (or ``max_yaw_rate_radps`` if given);
- speed: peak speed and v_at_max + v_ct_max (the 2-D reference limit) <= optical-flow limit;
- tilt: peak pitch/roll <= the driver's euler_angle_max (0.21 rad) (pitch_max_cmd x 23.7 deg/cmd is a
  static check: pitch_max is not a decision variable);
- cross-track: peak |d| on every leg <= the planner's safety inflation (arena drone safety margin).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import casadi as ca
import numpy as np

from imavctl.tuning import model as M
from imavctl.tuning.spec import TUNABLE, TuneConstraints, TuneSpec, profile_params


@dataclasses.dataclass(frozen=True)
class Scenarios:
    source_length_m: float
    leg_groups: list[tuple[float, float, int]]  # (length_m, turn_deg, count)
    yaw_groups: list[tuple[float, int]]  # (yaw_change_deg, count)
    leg_index: list[tuple[int, int]]  # per leg: (leg group, yaw group or -1)
    leg_steps: int  # horizon of the offset leg (the representative length)
    yaw_steps: int  # horizon of the largest yaw step
    dt_s: float = 0.05

    def steps_for_leg(self, length_m: float) -> int:
        """Long enough to arrive at the slowest allowed v_at_max, plus 5 s of transients."""
        return math.ceil((length_m / TUNABLE["v_at_max_mps"][2] + 5.0) / self.dt_s)

    def steps_for_yaw(self, change_deg: float) -> int:
        rate = TUNABLE["yaw_rate_max_cmd"][2] * M.YAW_RADPS_PER_CMD
        return math.ceil((math.radians(change_deg) / rate + 3.0) / self.dt_s)


def scenarios_for(spec: TuneSpec) -> Scenarios:
    legs = spec.legs
    groups: dict[tuple[float, float], int] = {}
    ygroups: dict[float, int] = {}
    index = []
    tol_yaw = spec.constraints.yaw_tolerance_deg
    for leg in legs:
        key = (round(leg.length_m, 1), round(leg.turn_deg / 5.0) * 5.0)
        gi = groups.setdefault(key, len(groups))
        yi = -1
        if leg.yaw_change_deg > tol_yaw:
            yi = ygroups.setdefault(round(leg.yaw_change_deg), len(ygroups))
        index.append((gi, yi))
    counts = [0] * len(groups)
    ycounts = [0] * len(ygroups)
    for gi, yi in index:
        counts[gi] += 1
        if yi >= 0:
            ycounts[yi] += 1
    leg_groups = [(k[0], k[1], counts[i]) for k, i in sorted(groups.items(), key=lambda kv: kv[1])]
    yaw_groups = [(k, ycounts[i]) for k, i in sorted(ygroups.items(), key=lambda kv: kv[1])]
    lengths = [g[0] for g in leg_groups if g[0] > spec.constraints.tolerance_m]
    source = float(np.median(lengths)) if lengths else 4.3
    out = Scenarios(source, leg_groups, yaw_groups, index, 0, 0, spec.dt_s)
    biggest = max([g[0] for g in yaw_groups] + [0.0])
    return dataclasses.replace(
        out, leg_steps=out.steps_for_leg(source), yaw_steps=out.steps_for_yaw(biggest)
    )


# ----------------------------------------------------------------------------- numpy evaluation


def evaluate(
    params: dict[str, float], spec: TuneSpec, scen: Scenarios | None = None
) -> dict[str, Any]:
    """Hard-saturation numpy rollouts of every scenario: predicted times, errors and constraint values."""
    scen = scen or scenarios_for(spec)
    c, dt = spec.constraints, spec.dt_s
    tol, tol_yaw = c.tolerance_m, math.radians(c.yaw_tolerance_deg)
    x0 = M.LegState(d_m=c.initial_offset_m).as_list()
    src = M.leg_rollout_np(params, x0, scen.source_length_m, scen.leg_steps, dt)
    k_src = M.arrival_index(scen.source_length_m - src[:, 0], tol)
    if k_src is None:
        k_src = scen.leg_steps
    offset_rms = float(np.sqrt(np.mean(src[: k_src + 1, 5] ** 2)))
    peaks = {"speed": 0.0, "tilt": 0.0, "cross_track": 0.0, "yaw_rate": 0.0}

    def _peaks(r: np.ndarray, upto: int) -> None:
        r = r[: upto + 1]
        peaks["speed"] = max(peaks["speed"], float(np.max(np.hypot(r[:, 1], r[:, 6]))))
        peaks["tilt"] = max(peaks["tilt"], float(np.max(np.abs(r[:, [2, 7]]))))
        peaks["cross_track"] = max(peaks["cross_track"], float(np.max(np.abs(r[:, 5]))))

    _peaks(src, k_src)
    legs_peak_ct = 0.0
    group_times, group_rms2, group_n = [], [], []
    arrived_all = True
    for length, turn, _count in scen.leg_groups:
        xs = M.rotate_state(list(src[k_src]), math.radians(turn))
        n_steps = scen.steps_for_leg(length)
        r = M.leg_rollout_np(params, xs, length, n_steps, dt)
        k = M.arrival_index(length - r[:, 0], tol)
        if k is None:
            arrived_all = False
            k = n_steps
        group_times.append(k * dt)
        group_rms2.append(float(np.sum(r[: k + 1, 5] ** 2)))
        group_n.append(k + 1)
        _peaks(r, k)
        legs_peak_ct = max(legs_peak_ct, float(np.max(np.abs(r[: k + 1, 5]))))
    yaw_times = []
    for change_deg, _count in scen.yaw_groups:
        dpsi = math.radians(change_deg)
        n_steps = scen.steps_for_yaw(change_deg)
        r = M.yaw_rollout_np(params, dpsi, n_steps, dt)
        k = M.arrival_index(np.abs(dpsi - r[:, 0]), tol_yaw)
        if k is None:
            arrived_all = False
            k = n_steps
        yaw_times.append(k * dt)
        peaks["yaw_rate"] = max(peaks["yaw_rate"], float(np.max(np.abs(r[:, 1]))))
    leg_times = []
    rms_num = rms_den = 0.0
    for gi, yi in scen.leg_index:
        t = group_times[gi]
        if yi >= 0:
            t = max(t, yaw_times[yi])
        leg_times.append(t)
        rms_num += group_rms2[gi]
        rms_den += group_n[gi]
    legs_rms = math.sqrt(rms_num / rms_den) if rms_den else 0.0
    legs_time = float(sum(leg_times))
    w = spec.weights
    return {
        "legs_time_s": legs_time,
        "leg_times_s": leg_times,
        "rms_cross_track_m": legs_rms,
        "offset_leg_rms_cross_track_m": offset_rms,
        "offset_leg_time_s": k_src * dt,
        "peak_cross_track_m": peaks["cross_track"],
        "peak_cross_track_legs_m": legs_peak_ct,
        "peak_speed_mps": peaks["speed"],
        "peak_tilt_rad": peaks["tilt"],
        "peak_yaw_rate_radps": peaks["yaw_rate"],
        "all_arrived": arrived_all,
        "cost_without_regularization": w.time_per_s * legs_time
        + w.rms_cross_track_per_m * (legs_rms + offset_rms),
        "constraints": constraint_table(params, peaks, c),
    }


def constraint_table(
    params: dict[str, float], peaks: dict[str, float], c: TuneConstraints
) -> list[dict[str, Any]]:
    """Each constraint: value, limit and margin (limit - value; >= 0 means satisfied)."""
    w_lim = c.yaw_rate_limit_radps
    rows = [
        (
            "yaw rate, driver (yaw_rate_max_cmd x 1.75 rad/s)",
            params["yaw_rate_max_cmd"] * M.DRIVER.control_yaw_radps,
            w_lim,
            "rad/s",
        ),
        ("yaw rate, model peak", peaks["yaw_rate"], w_lim, "rad/s"),
        (
            "speed reference (v_at_max + v_ct_max)",
            params["v_at_max_mps"] + params["v_ct_max_mps"],
            c.flow_max_speed_mps,
            "m/s",
        ),
        ("speed, model peak (flow / translational blur)", peaks["speed"], c.speed_limit_mps, "m/s"),
        (
            "tilt, pitch_max_cmd x 23.7 deg/cmd",
            params["pitch_max_cmd"] * M.PITCH_RAD_PER_CMD,
            c.tilt_max_rad,
            "rad",
        ),
        (
            "tilt, roll_max_cmd x 25.2 deg/cmd",
            params["roll_max_cmd"] * M.ROLL_RAD_PER_CMD,
            c.tilt_max_rad,
            "rad",
        ),
        ("tilt, model peak", peaks["tilt"], c.tilt_max_rad, "rad"),
        ("cross-track, model peak", peaks["cross_track"], c.cross_track_max_m, "m"),
    ]
    if c.blur_speed_limit_mps is not None:
        rows.insert(
            3,
            (
                f"along-track limit v_at_max, blur at {c.marker_range_min_m:g} m",
                params["v_at_max_mps"],
                c.blur_speed_limit_mps,
                "m/s",
            ),
        )
    return [
        {"name": n, "value": float(v), "limit": float(lim), "margin": float(lim - v), "unit": u}
        for n, v, lim, u in rows
    ]


# ----------------------------------------------------------------------------- the NLP

KS_BLOCK = 25
KS_RHO = 100.0
# Rollout constraints are imposed at 99 % of their limits: the hard-saturation (numpy, simulator) loop
# differs from the smooth one IPOPT sees by up to ~0.5 % in peak values.
DYNAMIC_BACKOFF = 0.99


def ks_blocks(row: Any, block: int = KS_BLOCK, rho: float = KS_RHO) -> Any:
    """Smooth per-block maxima (Kreisselmeier-Steinhauser) of a 1 x N row of normalized constraints.

    KS >= max and exceeds it by at most log(block)/rho (3 % here), so the aggregate is conservative;
    it keeps IPOPT's KKT system small (one constraint per 25 steps instead of one per step).
    """
    n = row.shape[1]
    out = []
    for start in range(0, n, block):
        seg = row[:, start : min(n, start + block)] / DYNAMIC_BACKOFF**2
        m = ca.mmax(seg)
        out.append(m + ca.log(ca.sum2(ca.exp(rho * (seg - m)))) / rho)
    return ca.vertcat(*out)


@dataclasses.dataclass(frozen=True)
class SolveOutput:
    values: dict[str, float]
    status: str
    success: bool
    iterations: int


def _initial_guess(
    free: list[str], base: dict[str, float], c: TuneConstraints, shrink: float
) -> list[float]:
    """Defaults pulled inside the static constraints (``shrink`` x each limit), in parameter units."""
    guess = {name: base[name] for name in free}
    if "yaw_rate_max_cmd" in guess:
        guess["yaw_rate_max_cmd"] = min(
            guess["yaw_rate_max_cmd"], shrink * c.yaw_rate_limit_radps / M.DRIVER.control_yaw_radps
        )
    if "v_at_max_mps" in guess:
        v_ct = guess.get("v_ct_max_mps", base["v_ct_max_mps"])
        guess["v_at_max_mps"] = min(
            guess["v_at_max_mps"],
            shrink * (c.flow_max_speed_mps - v_ct),
            shrink * c.speed_limit_mps,
        )
    return [guess[name] for name in free]


def solve(spec: TuneSpec) -> SolveOutput:
    """Build the single-shooting NLP (casadi ``mapaccum`` rollouts) and solve it with IPOPT.

    Parameters
    ----------
    spec : TuneSpec
        Base profile, legs, constraints, weights and the names of the free parameters.

    Returns
    -------
    SolveOutput
        The tuned values (profile units: m/s, normalized commands, gains), IPOPT's status,
        success flag and iterations.

    Raises
    ------
    ValueError
        A free parameter is not in ``TUNABLE``.
    """
    scen = scenarios_for(spec)
    base = profile_params(spec.base)
    free = list(dict.fromkeys(spec.free))
    for name in free:
        if name not in TUNABLE:
            raise ValueError(f"unknown tunable {name!r}")
    z = ca.MX.sym("z", len(free))  # scaled: parameter = default * z
    scale = [base[name] for name in free]
    pvals: list[Any] = []
    for key in M.PARAM_KEYS:
        pvals.append(base[key] * z[free.index(key)] if key in free else base[key])
    pv = ca.vertcat(*pvals)
    c, dt, w = spec.constraints, spec.dt_s, spec.weights
    tol, tol_yaw = c.tolerance_m, math.radians(c.yaw_tolerance_deg)
    eps_s, eps_psi = 0.01, math.radians(0.5)
    leg_step = M.leg_step_function(dt)
    rolls: dict[int, ca.Function] = {}

    def leg_roll(x0: Any, pv: Any, length: float) -> Any:
        n_steps = scen.steps_for_leg(length)
        if n_steps not in rolls:
            rolls[n_steps] = leg_step.mapaccum(f"leg_roll_{n_steps}", n_steps)
        return rolls[n_steps](x0, pv, length)

    g: list[Any] = []

    def sig(v: Any) -> Any:
        return 0.5 * (1.0 + ca.tanh(0.5 * v))

    def leg_constraints(xs: Any) -> None:
        g.append(ks_blocks((xs[1, :] ** 2 + xs[6, :] ** 2) / c.speed_limit_mps**2))
        g.append(ks_blocks((xs[2, :] / c.tilt_max_rad) ** 2))
        g.append(ks_blocks((xs[7, :] / c.tilt_max_rad) ** 2))
        g.append(ks_blocks((xs[5, :] / c.cross_track_max_m) ** 2))

    x0 = ca.DM(M.LegState(d_m=c.initial_offset_m).as_list())
    src = ca.horzcat(x0, leg_roll(x0, pv, scen.source_length_m))  # 10 x (N + 1)
    leg_constraints(src[:, 1:])
    moving = sig((scen.source_length_m - src[0, :] - tol) / eps_s)
    arrived = 1.0 - moving
    weights = arrived[1:] - arrived[:-1]
    x_switch = ca.mtimes(src[:, 1:], weights.T) / ca.sum2(weights)
    offset_rms = ca.sqrt(ca.sum2(moving * src[5, :] ** 2) / ca.sum2(moving) + 1e-8)

    group_t, group_e2, group_n = [], [], []
    for length, turn, _count in scen.leg_groups:
        xs0 = ca.vertcat(*M.rotate_state([x_switch[j] for j in range(10)], math.radians(turn)))
        xs = ca.horzcat(xs0, leg_roll(xs0, pv, length))
        leg_constraints(xs[:, 1:])
        mv = sig((length - xs[0, :] - tol) / eps_s)
        group_t.append(dt * ca.sum2(mv[1:]))
        group_e2.append(ca.sum2(mv * xs[5, :] ** 2))
        group_n.append(ca.sum2(mv))
    yaw_t = []
    yaw_step = M.yaw_step_function(dt)
    for change_deg, _count in scen.yaw_groups:
        dpsi = math.radians(change_deg)
        yaw_roll = yaw_step.mapaccum(f"yaw_roll_{change_deg:g}", scen.steps_for_yaw(change_deg))
        ys = ca.horzcat(ca.DM.zeros(3), yaw_roll(ca.DM.zeros(3), pv, dpsi))
        g.append(ks_blocks((ys[1, 1:] / c.yaw_rate_limit_radps) ** 2))
        mv = sig((ca.sqrt((dpsi - ys[0, :]) ** 2 + 1e-6) - tol_yaw) / eps_psi)
        yaw_t.append(dt * ca.sum2(mv[1:]))
    p = {k: pvals[i] for i, k in enumerate(M.PARAM_KEYS)}
    g.append(p["yaw_rate_max_cmd"] * M.DRIVER.control_yaw_radps / c.yaw_rate_limit_radps)
    g.append((p["v_at_max_mps"] + p["v_ct_max_mps"]) / c.flow_max_speed_mps)
    if c.blur_speed_limit_mps is not None:
        g.append(p["v_at_max_mps"] / c.blur_speed_limit_mps)

    legs_time: Any = 0
    e2: Any = 0
    n: Any = 0
    for gi, yi in scen.leg_index:
        t = group_t[gi]
        if yi >= 0:
            t = M._smax(t, yaw_t[yi], 0.05)
        legs_time = legs_time + t
        e2 = e2 + group_e2[gi]
        n = n + group_n[gi]
    legs_rms = ca.sqrt(e2 / n + 1e-8)
    reg = ca.sumsqr(z - 1.0)
    cost = (
        w.time_per_s * legs_time
        + w.rms_cross_track_per_m * (legs_rms + offset_rms)
        + w.regularization * reg
    )

    lbx = [TUNABLE[nm][2] / s for nm, s in zip(free, scale)]
    ubx = [TUNABLE[nm][3] / s for nm, s in zip(free, scale)]
    gg = ca.vertcat(*g)
    nlp = {"x": z, "f": cost, "g": gg}
    opts: dict[str, Any] = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.max_iter": 300,
        "ipopt.tol": 1e-6,
        "ipopt.hessian_approximation": "limited-memory",
    }
    solver = ca.nlpsol("tune", "ipopt", nlp, opts)
    for shrink in (0.9, 0.5, 0.25):  # start inside the static bounds; retry from slower starts
        z0 = _initial_guess(free, base, c, shrink)
        z0 = [min(max(v / s, lo), hi) for v, s, lo, hi in zip(z0, scale, lbx, ubx)]
        sol = solver(x0=z0, lbx=lbx, ubx=ubx, lbg=-ca.inf, ubg=1.0)
        stats = solver.stats()
        if stats.get("success"):
            break
    zs = np.array(sol["x"]).ravel()
    values = {nm: float(zs[i] * scale[i]) for i, nm in enumerate(free)}
    return SolveOutput(
        values=values,
        status=str(stats.get("return_status")),
        success=bool(stats.get("success")),
        iterations=int(stats.get("iter_count", -1)),
    )
