"""Mission settings (``altitude``, ``tolerance``, ``offline timeout``/``grace``, ``cruise speed``):
range checks and the ``MissionSettings`` they make. The last value of a repeated setting wins."""

from __future__ import annotations

from imavctl.dsl import ast
from imavctl.dsl.checks import offline_grace_problem
from imavctl.dsl.context import Context, fmt_value
from imavctl.dsl.taskgraph import MissionSettings, Tolerance

# Range checks of mission settings (the schema only says > 0); origins in the comments.
OFFLINE_TIMEOUT_RANGE_S = (0.5, 60.0)  # paper: 5 s; original code: 2 s; < 0.5 s would flap at 20 Hz
OFFLINE_GRACE_RANGE_S = (0.0, 600.0)
STUCK_TIMEOUT_RANGE_S = (
    5.0,
    600.0,
)  # shorter than a few planner retries would land drones that wait their turn
CRUISE_SPEED_RANGE_MPS = (0.05, 3.0)  # original vxy_max 0.7 m/s; the AR Drone flies ~4 m/s flat out
TOLERANCE_RANGE_M = (0.01, 5.0)
TOLERANCE_RANGE_DEG = (0.1, 180.0)

# setting -> (MissionSettings field, low, high, code, unit, hint)
_SCALARS = {
    "offline_timeout": (
        "neighbour_timeout_s",
        *OFFLINE_TIMEOUT_RANGE_S,
        "E205",
        "s",
        "the paper drops a neighbour after 5 s without its pose (`offline timeout 5 s`)",
    ),
    "offline_grace": (
        "offline_grace_s",
        *OFFLINE_GRACE_RANGE_S,
        "E205",
        "s",
        "the paper drops a neighbour after 5 s without its pose (`offline timeout 5 s`)",
    ),
    "stuck_timeout": (
        "stuck_timeout_s",
        *STUCK_TIMEOUT_RANGE_S,
        "E208",
        "s",
        "a drone waiting or without a path this long lands at a safe spot (`stuck timeout 60 s`)",
    ),
    "cruise_speed": (
        "cruise_speed_mps",
        *CRUISE_SPEED_RANGE_MPS,
        "E206",
        "m/s",
        "the original flew at up to 0.7 m/s (`cruise speed 0.5 m/s`)",
    ),
}


def is_task(s: ast.Statement) -> bool:
    return isinstance(s, (ast.TakeOff, ast.Goto, ast.Climb, ast.Pause, ast.Laps, ast.Land))


def _tolerance(ctx: Context, s: ast.Setting) -> Tolerance | None:
    dist = s.values[0]
    good = ctx.finite(dist, "tolerance")
    lo, hi = TOLERANCE_RANGE_M
    if good and not lo <= dist.value <= hi:
        ctx.report(
            "E204",
            f"position tolerance {fmt_value(dist.value)} m is outside {lo}..{fmt_value(hi)} m",
            dist.span,
            "the original used 0.4 m",
        )
        good = False
    yaw = Tolerance().yaw_deg
    if len(s.values) > 1:
        ang = s.values[1]
        lo, hi = TOLERANCE_RANGE_DEG
        if not ctx.finite(ang, "yaw tolerance"):
            good = False
        elif not lo <= ang.value <= hi:
            ctx.report(
                "E204",
                f"yaw tolerance {fmt_value(ang.value)} deg is outside {lo}..{fmt_value(hi)} deg",
                ang.span,
                "the original used 20 deg",
            )
            good = False
        else:
            yaw = ang.value
    if not good:
        return None
    return Tolerance(x_m=dist.value, y_m=dist.value, z_m=dist.value, yaw_deg=yaw)


def collect_settings(ctx: Context, stmts: list[ast.Statement]) -> MissionSettings | None:
    """The mission's settings (W502 repeated, W503 after the first task); None after an error.

    Sets ``ctx.altitude_m`` to the cruise altitude for the passes that follow.
    """
    values: dict[str, object] = {}
    seen: dict[str, ast.Setting] = {}
    first_task = next((i for i, s in enumerate(stmts) if is_task(s)), len(stmts))
    ok = True
    for index, s in enumerate(stmts):
        if not isinstance(s, ast.Setting):
            continue
        words = s.name.replace("_", " ")
        if s.name in seen:
            ctx.report(
                "W502",
                f"'{words}' is set again (line {seen[s.name].span.line}); the last one wins",
                s.span,
            )
        seen[s.name] = s
        if index > first_task:
            ctx.report(
                "W503",
                f"'{words}' comes after the first task; it applies to the whole mission anyway",
                s.span,
                "put settings at the top, under the mission header",
            )
        if s.name == "altitude":
            alt = ctx.altitude(s.values[0], "cruise altitude")
            if alt is None:
                ok = False
            else:
                values["altitude_m"] = alt
                ctx.altitude_m = alt
        elif s.name == "tolerance":
            tolerance = _tolerance(ctx, s)
            if tolerance is None:
                ok = False
            else:
                values["tolerance"] = tolerance
        else:
            key, lo, hi, code, unit, hint = _SCALARS[s.name]
            q = s.values[0]
            if not ctx.finite(q, words):
                ok = False
            elif not lo <= q.value <= hi:
                ctx.report(
                    code,
                    f"{words} {fmt_value(q.value)} {unit} is outside "
                    f"{fmt_value(lo)}..{fmt_value(hi)} {unit}",
                    q.span,
                    hint,
                )
                ok = False
            else:
                values[key] = q.value
    if not ok:
        return None
    settings = MissionSettings.model_validate(values)
    if "offline_grace" in seen:
        problem = offline_grace_problem(
            settings.neighbour_timeout_s, settings.offline_grace_s, settings.altitude_m
        )
        if problem is not None:
            ctx.report("W505", problem[0], seen["offline_grace"].values[0].span, problem[1])
    return settings
