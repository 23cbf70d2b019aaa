"""The runs of ``imavctl sweep``: drones x seeds x parameter values of the lockstep sim.

A parameter is a mission setting (named as in the mission language: ``offline grace``,
``cruise speed``...) or an agent configuration value named by its key path in a config model
(``planner.neighbour_radius_m``, ``controller.saturations.v_at_max_mps``, ``agent.rates.planner_hz``).
Names and config values are checked before anything runs (:func:`resolve_params`); a mission
setting's range is checked by the compiler when its run starts (a failed run, recorded).

Each run (:class:`SweepTask`) carries the mission and arena TEXT, so it is a pure function of
its fields and runs the same in this process, a local process pool or on a Dask worker that has
only ``pip install imavctl[cluster]``. It is keyed by a hash of those fields: a finished run is
stored under ``OUT/runs/KEY.json`` and skipped when the sweep runs again (resumable).
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import os
import re
import tempfile
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from imavctl.agent.agent_config import AgentConfig
from imavctl.agent.controller_profile import load_controller_profile
from imavctl.analysis.sweep import failed_row, run_row
from imavctl.config import merge_dicts
from imavctl.errors import UsageError
from imavctl.planning import PlannerConfig

# The mission language's settings (dsl/settings.py); a bare number takes the setting's unit.
MISSION_SETTINGS = ("altitude", "tolerance", "offline timeout", "offline grace", "cruise speed")
# Config sections a parameter can name: "section.key.path" -> the model and its default.
CONFIG_SECTIONS: dict[str, Callable[[], BaseModel]] = {
    "agent": AgentConfig,
    "planner": PlannerConfig,
    "controller": load_controller_profile,
}
CLUSTER_HINT = "install the cluster extra: pip install 'imavctl[cluster]'"

# progress(done_runs, total_runs, skipped_runs)
SweepProgress = Callable[[int, int, int], None]


def _leaf_keys(model: type[BaseModel], prefix: str) -> list[str]:
    keys = []
    for name, field in model.model_fields.items():
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            keys.extend(_leaf_keys(sub, f"{prefix}{name}."))
        else:
            keys.append(prefix + name)
    return keys


def known_params() -> list[str]:
    """Every name ``--param`` accepts: the mission settings, then the config key paths."""
    names = list(MISSION_SETTINGS)
    for section, default in CONFIG_SECTIONS.items():
        names.extend(_leaf_keys(type(default()), section + "."))
    return [n for n in names if not n.endswith((".name", ".source"))]


def parse_param(text: str) -> tuple[str, list[str]]:
    """``'offline grace=5,20'`` -> ``('offline grace', ['5', '20'])``."""
    name, sep, values = text.partition("=")
    name = " ".join(name.split())
    items = [v.strip() for v in values.split(",")]
    if not sep or not name or not all(items):
        raise UsageError(f'--param {text!r}: expected NAME=V1,V2,... (e.g. "offline grace=5,20")')
    return name, items


def _nested(key_path: str, value: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    node = out
    parts = key_path.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value
    return out


def config_models(params: Iterable[tuple[str, str]]) -> dict[str, BaseModel]:
    """The config models with the config parameters applied (sections without one: absent).

    Raises
    ------
    UsageError
        A value the model rejects, naming the key path and the reason.
    """
    overrides: dict[str, dict[str, Any]] = {}
    for name, value in params:
        section, _, path = name.partition(".")
        if section in CONFIG_SECTIONS and path:
            overrides[section] = merge_dicts(overrides.get(section, {}), _nested(path, value))
    models: dict[str, BaseModel] = {}
    for section, data in overrides.items():
        default = CONFIG_SECTIONS[section]()
        try:
            models[section] = type(default).model_validate(merge_dicts(default.model_dump(), data))
        except ValidationError as exc:
            err = exc.errors()[0]
            key = ".".join(str(p) for p in (section, *err["loc"]))
            raise UsageError(f"--param {key}: {err['msg']}") from None
    return models


def resolve_params(texts: list[str]) -> list[tuple[str, list[str]]]:
    """Parse and check every ``--param`` before anything runs.

    Raises
    ------
    UsageError
        An unknown name (with the close matches), a name given twice, or a config value its
        model rejects.
    """
    known = known_params()
    resolved: list[tuple[str, list[str]]] = []
    for text in texts:
        name, values = parse_param(text)
        if name not in known:
            close = difflib.get_close_matches(name, known, n=5, cutoff=0.5)
            close += [k for k in known if name in k and k not in close][:5]
            raise UsageError(
                f"--param {name!r}: no mission setting or config key of that name"
                + (f"; close: {', '.join(close)}" if close else ""),
                hint="mission settings: "
                + ", ".join(MISSION_SETTINGS)
                + "; config keys: agent.*, planner.*, controller.* (docs/sweeps.md)",
            )
        if any(name == n for n, _ in resolved):
            raise UsageError(f"--param {name!r} is given twice: list all its values in one")
        if name not in MISSION_SETTINGS:
            for value in values:
                config_models([(name, value)])
        resolved.append((name, values))
    return resolved


@dataclass(frozen=True)
class SweepTask:
    """One run: everything it depends on, as text (it travels to a worker as it is)."""

    mission_text: str
    arena_text: str
    params: tuple[tuple[str, str], ...]
    drones: int
    seed: int
    stagger_s: float
    duration_s: float | None
    realism_json: str = ""
    """The simulator's realism profile (sim/realism.py) as JSON; empty: ideal."""

    @property
    def key(self) -> str:
        """A hash of every input: the run's name in the output directory and on the cluster."""
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]


def run_task(task: SweepTask) -> dict:
    """Fly one run (anywhere: it reads no file of ours); a failure is a row with its error."""
    try:
        return run_row(task.drones, task.seed, _simulate(task), dict(task.params), task.key)
    except Exception as exc:  # recorded in the table; the sweep goes on
        return _failed_row(task, exc)


def _failed_row(task: SweepTask, exc: BaseException) -> dict:
    return failed_row(task.drones, task.seed, dict(task.params), task.key, _error_text(exc))


def _collect(future: Any, task: SweepTask, finished: Callable[[dict], None]) -> None:
    """``finished`` with the future's row; a failed row when it raised (a worker that died, a
    lost worker or an unpicklable result: run_task itself never raises)."""
    try:
        row = future.result()
    except Exception as exc:
        row = _failed_row(task, exc)
    finished(row)


def _error_text(exc: BaseException) -> str:
    """One line; the run's temporary directory left out (the same text on every worker)."""
    text = (str(exc) or type(exc).__name__).replace("\n  help: ", "; help: ").replace("\n", " ")
    return f"{type(exc).__name__}: " + re.sub(r"\S*imavctl-sweep-[^/\s]+/", "", text)


def _simulate(task: SweepTask) -> dict:
    from imavctl.dsl.compiler import load_mission
    from imavctl.runtime.lockstep import SimOptions, run_simulation
    from imavctl.sim.realism import RealismProfile

    settings = [(n, v) for n, v in task.params if n in MISSION_SETTINGS]
    # the last value of a repeated setting wins: appended, they override the mission's own
    text = task.mission_text.rstrip("\n") + "\n" + "".join(f"{n} {v}\n" for n, v in settings)
    models = config_models(task.params)
    with tempfile.TemporaryDirectory(prefix="imavctl-sweep-") as tmp:
        mission_path, arena_path = Path(tmp, "mission.imav"), Path(tmp, "arena.toml")
        mission_path.write_text(text)
        arena_path.write_text(task.arena_text)
        graph, arena = load_mission(mission_path, arena_path)
    agent = models.get("agent")
    options = SimOptions(
        drones=task.drones,
        seed=task.seed,
        stagger_s=task.stagger_s,
        duration_s=task.duration_s,
        controller_profile=models.get("controller"),  # type: ignore[arg-type]
        agent_config=agent,  # type: ignore[arg-type]
        planner_config=models.get("planner"),  # type: ignore[arg-type]
        realism=(
            RealismProfile.model_validate_json(task.realism_json) if task.realism_json else None
        ),
    )
    return run_simulation(graph, arena, options).report


def make_tasks(
    mission_text: str,
    arena_text: str,
    params: list[tuple[str, list[str]]],
    drone_counts: list[int],
    seeds: int,
    stagger_s: float,
    duration_s: float | None,
    realism_json: str = "",
) -> list[SweepTask]:
    """The full cross product: parameter values x drone counts x seeds 1..K (every run with the
    realism profile ``realism_json``, a RealismProfile as JSON; empty: ideal)."""
    names = [n for n, _ in params]
    combos = list(itertools.product(*(values for _, values in params)))
    return [
        SweepTask(
            mission_text,
            arena_text,
            tuple(zip(names, combo, strict=True)),
            n,
            seed,
            stagger_s,
            duration_s,
            realism_json,
        )
        for combo in combos
        for n in drone_counts
        for seed in range(1, seeds + 1)
    ]


def run_sweep(
    tasks: list[SweepTask],
    out_dir: Path,
    jobs: int | None = None,
    scheduler: str | None = None,
    progress: SweepProgress | None = None,
) -> tuple[list[dict], int]:
    """Run every task not already finished in ``out_dir/runs`` (skipped), storing each as it
    finishes; returns the rows in the order of ``tasks`` and how many were skipped.

    Parameters
    ----------
    tasks
        The runs (:func:`make_tasks`).
    out_dir
        The sweep's output directory; ``runs/KEY.json`` holds each finished run.
    jobs
        Local worker processes (default: every core); 1 runs in this process.
    scheduler
        A Dask scheduler address (``tcp://host:8786``): run on that cluster instead.
    progress
        ``progress(done, total, skipped)`` after each finished run (and once at the start).
    """
    store = out_dir / "runs"
    store.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    for task in tasks:
        path = store / f"{task.key}.json"
        if path.is_file():
            try:
                row = json.loads(path.read_text())
            except (OSError, ValueError):
                continue  # a half-written file: run it again
            if row.get("status") == "ok":  # failed runs are tried again
                rows[task.key] = row
    skipped = len(rows)
    todo = list({t.key: t for t in tasks if t.key not in rows}.values())
    # largest swarms first: the longest runs start early, so the workers finish together
    todo.sort(key=lambda t: -t.drones)

    def finished(row: dict) -> None:
        rows[row["run_key"]] = row
        tmp = store / f"{row['run_key']}.json.tmp"
        tmp.write_text(json.dumps(row, indent=1, allow_nan=False) + "\n")
        tmp.replace(store / f"{row['run_key']}.json")
        if progress is not None:
            progress(len(rows), len(tasks), skipped)

    if progress is not None:
        progress(len(rows), len(tasks), skipped)
    if todo:
        if scheduler:
            _run_dask(todo, scheduler, finished)
        else:
            _run_local(todo, jobs, finished)
    return [rows[t.key] for t in tasks], skipped


def _run_local(todo: list[SweepTask], jobs: int | None, finished: Callable[[dict], None]) -> None:
    jobs = min(jobs or os.cpu_count() or 1, len(todo))
    if jobs == 1:
        for task in todo:
            finished(run_task(task))
        return
    from imavctl.jit import warm_up

    warm_up()  # compile once here: the workers then load the kernels from the cache
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run_task, task): task for task in todo}
        for future in as_completed(futures):
            _collect(future, futures[future], finished)


# How long to try reaching a scheduler before the clear error (Dask retries a refused
# connection until then).
SCHEDULER_CONNECT_TIMEOUT_S = 30.0


def _run_dask(todo: list[SweepTask], address: str, finished: Callable[[dict], None]) -> None:
    try:
        from dask.distributed import Client
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise UsageError("--scheduler needs dask.distributed", hint=CLUSTER_HINT) from None
    try:
        client = Client(address, timeout=f"{SCHEDULER_CONNECT_TIMEOUT_S}s")
    except (OSError, TimeoutError) as exc:
        raise UsageError(
            f"cannot reach the Dask scheduler at {address}: {exc}",
            hint="start one with `dask scheduler` and workers with `dask worker ADDRESS`",
        ) from None
    with client:
        # the run's key names the task: the same run submitted twice is computed once
        futures = client.map(run_task, todo, key=[f"imavctl-run-{t.key}" for t in todo])
        by_key = {f.key: t for f, t in zip(futures, todo, strict=True)}
        for future in dask_completed(futures):
            _collect(future, by_key[future.key], finished)
