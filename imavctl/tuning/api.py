"""Library entry points: build a tuning spec, solve it (cached), write the tuned profile, predict.

``tune(spec)`` returns a ``TuneResult``; ``predict(profile_like)`` gives the model's predictions for
any profile so reports can print predicted next to simulated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Any

import tomli_w

from imavctl.agent.controller_profile import ControllerProfile, load_controller_profile
from imavctl.cache import cache_dir as cache_folder
from imavctl.cache import code_digest, key_of, read_json, write_json
from imavctl.errors import ConfigError, ImavError, SourceLocation
from imavctl.tuning.legs import Leg, imav2013_lap_legs, legs_from_taskgraph
from imavctl.tuning.problem import evaluate, solve
from imavctl.tuning.spec import (
    DEFAULT_FREE,
    TUNABLE,
    TuneConstraints,
    TuneSpec,
    TuneWeights,
    apply_params,
    profile_params,
)

REPRESENTATIVE_LEGS = (
    "representative IMAV 2013 lap (8 legs of 4.3 m, 4 corners of 90 deg; [ref §3.7])"
)
# Bump when the meaning of a result changes; the key also hashes the tuner's own source files, so an
# edited model or NLP never reuses old results.
MODEL_VERSION = "tune-model-1"


@dataclasses.dataclass(frozen=True)
class TuneResult:
    """Outcome of a tuning run (cached or fresh)."""

    key: str
    cached: bool
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    default_values: dict[str, float]
    tuned_values: dict[str, float]
    profile: dict[str, Any]  # the tuned ControllerProfile, model_dump()
    predicted_default: dict[str, Any]
    predicted_tuned: dict[str, Any]
    spec: dict[str, Any]
    cache_path: str | None = None

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def spec_key(spec_dump: dict[str, Any]) -> str:
    """The cache key of a solve: SHA-256 hex of the model version, the tuner's code and the
    inputs (canonical JSON)."""
    return key_of([MODEL_VERSION, code_digest("tuning"), json.dumps(spec_dump, sort_keys=True)])


def _as_profile(profile_like: Any) -> ControllerProfile:
    if profile_like is None:
        return load_controller_profile()
    if isinstance(profile_like, ControllerProfile):
        return profile_like
    if isinstance(profile_like, dict):
        return ControllerProfile.model_validate(profile_like)
    if isinstance(profile_like, (str, Path)):
        return load_controller_profile(profile_like)
    raise TypeError(f"cannot make a ControllerProfile from {type(profile_like).__name__}")


def build_spec(
    base: ControllerProfile | None = None,
    *,
    arena: Any = None,
    graph: Any = None,
    mission_label: str | None = None,
    max_yaw_rate_radps: float | None = None,
    free: list[str] | None = None,
    constraints: TuneConstraints | None = None,
    weights: TuneWeights | None = None,
) -> TuneSpec:
    """Inputs of a solve: base profile, legs (mission or representative), constraints.

    Parameters
    ----------
    base : ControllerProfile, optional
        Profile to start from (default: the packaged IMAV 2013 profile).
    arena : Arena, optional
        Its drone's safety margin (m) bounds the cross-track error.
    graph : TaskGraph, optional
        The compiled mission: its goto legs replace the representative IMAV lap, its tolerances
        (m, deg) become the acceptance tolerances.
    mission_label : str, optional
        Name of the mission, for messages and ``legs_source``.
    max_yaw_rate_radps : float, optional
        Upper bound on the yaw rate in rad/s (default: the motion-blur limit).
    free : list of str, optional
        Names of the parameters to tune (``spec.TUNABLE``; default ``DEFAULT_FREE``).
    constraints, weights : optional
        Overrides of the defaults of ``TuneConstraints`` and ``TuneWeights``.

    Returns
    -------
    TuneSpec
        Everything the solve depends on (its hash is the cache key).

    Raises
    ------
    ImavError
        The mission has fewer than two goto moves.
    """
    base = base or load_controller_profile()
    cons = constraints or TuneConstraints()
    updates: dict[str, Any] = {}
    if arena is not None:
        updates["cross_track_max_m"] = float(arena.drone.safety_margin_m)
    if graph is not None:
        tol = graph.settings.tolerance
        updates["tolerance_m"] = float(min(tol.x_m, tol.y_m))
        updates["yaw_tolerance_deg"] = float(tol.yaw_deg)
    if max_yaw_rate_radps is not None:
        updates["max_yaw_rate_radps"] = float(max_yaw_rate_radps)
    if updates:
        cons = TuneConstraints.model_validate({**cons.model_dump(), **updates})
    if cons.cross_track_max_m <= cons.initial_offset_m:
        cons = TuneConstraints.model_validate(
            {**cons.model_dump(), "initial_offset_m": 0.5 * cons.cross_track_max_m}
        )
    legs: list[Leg]
    source = REPRESENTATIVE_LEGS
    if graph is not None:
        legs = [
            leg
            for leg in legs_from_taskgraph(graph)
            if leg.length_m > 0.0 or leg.yaw_change_deg > 0.0
        ]
        if not legs:
            raise ImavError(
                "the mission has fewer than two goto moves: nothing to tune on",
                SourceLocation(mission_label or graph.source_file or graph.mission),
                hint="tune without --mission to use the representative IMAV 2013 lap",
            )
        source = f"mission {mission_label or graph.mission} ({len(legs)} legs)"
    else:
        legs = imav2013_lap_legs()
    return TuneSpec(
        base=base.model_dump(mode="json"),
        legs=legs,
        constraints=cons,
        weights=weights or TuneWeights(),
        free=list(free or DEFAULT_FREE),
        legs_source=source,
    )


def predict(profile_like: Any = None, spec: TuneSpec | None = None) -> dict[str, Any]:
    """The model's predictions for a profile, without solving.

    Parameters
    ----------
    profile_like : ControllerProfile, dict, str or Path, optional
        The profile, its dump, or a TOML path; None is the packaged default.
    spec : TuneSpec, optional
        Legs and constraints (default: ``build_spec`` of the profile).

    Returns
    -------
    dict
        ``legs_time_s`` (s), ``leg_times_s``, ``rms_cross_track_m`` and peak cross-track (m),
        ``peak_speed_mps``, ``peak_tilt_rad``, ``peak_yaw_rate_radps``, the constraint table and
        ``legs_source``.
    """
    profile = _as_profile(profile_like)
    spec = spec or build_spec(profile)
    out = evaluate(profile_params(profile.model_dump()), spec)
    out["legs_source"] = spec.legs_source
    return out


def _tuned_profile(spec: TuneSpec, values: dict[str, float], key: str) -> dict[str, Any]:
    dump = apply_params(spec.base, values)
    base_name = spec.base.get("name", "profile")
    dump["name"] = f"{base_name}-tuned"
    dump["source"] = (
        f"imavctl tune: IPOPT on the identified AR Drone model [ref §5.1] from base profile '{base_name}', "
        f"legs: {spec.legs_source}; yaw rate <= {spec.constraints.yaw_rate_limit_radps:.3f} rad/s, "
        f"speed <= {spec.constraints.speed_limit_mps:.3f} m/s (flow, translational blur), tilt <= {spec.constraints.tilt_max_rad:g} rad, "
        f"cross-track <= {spec.constraints.cross_track_max_m:g} m; inputs sha256 {key[:16]}"
    )
    try:
        return ControllerProfile.model_validate(dump).model_dump(mode="json")
    except (
        Exception
    ) as exc:  # pydantic ValidationError: a tuned value outside the profile's own bounds
        raise ConfigError(
            f"tuned values do not make a valid profile: {exc}", SourceLocation("<tuned profile>")
        ) from None


def _clean(values: dict[str, float]) -> dict[str, float]:
    """Round down to 1e-4 (clean profile numbers; IPOPT may sit 1e-9 outside a static bound; all the
    constraints are upper bounds that grow with these parameters) and keep within the variable bounds."""
    out = {}
    for name, value in values.items():
        lo, hi = TUNABLE[name][2], TUNABLE[name][3]
        out[name] = min(max(math.floor(value * 1e4) / 1e4, lo), hi)
    return out


def tune(spec: TuneSpec, cache_dir: Path | str | None = None, use_cache: bool = True) -> TuneResult:
    """Solve (or fetch from the cache) and return the tuned profile with predictions.

    Parameters
    ----------
    spec : TuneSpec
        From ``build_spec``.
    cache_dir : Path or str, optional
        Cache directory (default: the ``tune`` kind of ``imavctl.cache.cache_dir``).
    use_cache : bool
        False: always solve, and store nothing.

    Returns
    -------
    TuneResult
        Tuned values and profile, the model's predictions for the default and tuned profiles,
        IPOPT's status and iterations, the solve time in s, and whether it came from the cache.
    """
    spec_dump = spec.model_dump(mode="json")
    key = spec_key(spec_dump)
    directory = cache_folder(Path(cache_dir).expanduser() if cache_dir is not None else "tune")
    if use_cache:
        hit = read_json(directory, key)
        if isinstance(hit, dict):
            hit = {
                k: v
                for k, v in hit.items()
                if k in {f.name for f in dataclasses.fields(TuneResult)}
            }
            hit.update(cached=True, key=key, cache_path=str(directory / f"{key}.json"))
            try:
                return TuneResult(**hit)
            except TypeError:
                pass  # an entry from another layout: recompute
    t0 = time.perf_counter()
    out = solve(spec)
    out = dataclasses.replace(out, values=_clean(out.values))
    base_params = profile_params(spec.base)
    default_values = {name: float(base_params[name]) for name in out.values}
    profile = _tuned_profile(spec, out.values, key)
    result = TuneResult(
        key=key,
        cached=False,
        success=out.success,
        status=out.status,
        iterations=out.iterations,
        solve_time_s=time.perf_counter() - t0,
        default_values=default_values,
        tuned_values=dict(out.values),
        profile=profile,
        predicted_default=evaluate(base_params, spec),
        predicted_tuned=evaluate(profile_params(profile), spec),
        spec=spec_dump,
    )
    stored = use_cache and out.success and write_json(directory, key, result.to_json())
    return dataclasses.replace(
        result, cache_path=str(directory / f"{key}.json") if stored else None
    )


def write_profile(profile: dict[str, Any], path: Path) -> None:
    """Write a profile dump as TOML (same schema as the packaged default).

    Parameters
    ----------
    profile : dict
        A ``ControllerProfile`` dump; validated before writing.
    path : Path
        Destination; missing parent directories are created.

    Raises
    ------
    UsageError
        The file cannot be written.
    """
    ControllerProfile.model_validate(profile)
    header = "# Controller profile written by `imavctl tune` (schema: imavctl.agent.controller_profile).\n"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(header + tomli_w.dumps(profile), encoding="utf-8")
    except OSError as exc:
        from imavctl.errors import UsageError

        raise UsageError(
            f"cannot write the profile: {exc.strerror or exc}", SourceLocation(str(path))
        ) from None


def _sim_metric(report: dict[str, Any] | None, key: str) -> float | None:
    """Mean of a per-drone metric of a ``sim`` report.json (None when absent)."""
    if not report:
        return None
    values = [d.get(key) for d in report.get("per_drone", [])]
    values = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return sum(values) / len(values) if values else None


def compare_with_simulation(
    predicted_default: dict[str, Any],
    predicted_tuned: dict[str, Any],
    sim_default: dict[str, Any] | None = None,
    sim_tuned: dict[str, Any] | None = None,
) -> list[dict[str, Any]]:
    """Rows {metric, predicted_default, predicted_tuned, predicted_change, simulated_default,
    simulated_tuned, simulated_change} (changes as fractions) for a report printing predicted next to
    simulated. Simulated values come from ``sim`` report.json dicts (per-drone means): the mission
    completion time against the predicted legs time, and the RMS cross-track error."""
    pairs = [
        ("time s", "legs_time_s", "completion_time_s"),
        ("RMS cross-track m", "rms_cross_track_m", "rms_cross_track_m"),
    ]
    rows = []
    for label, pkey, skey in pairs:
        pd, pt = float(predicted_default[pkey]), float(predicted_tuned[pkey])
        sd, st = _sim_metric(sim_default, skey), _sim_metric(sim_tuned, skey)
        rows.append(
            {
                "metric": label,
                "predicted_default": pd,
                "predicted_tuned": pt,
                "predicted_change": (pt - pd) / pd if pd else None,
                "simulated_default": sd,
                "simulated_tuned": st,
                "simulated_change": (st - sd) / sd if (sd and st is not None) else None,
            }
        )
    return rows
