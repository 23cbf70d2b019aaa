"""`imavctl sweep` parameters, run keys and the resumable store (no simulation flies here)."""

import json

import pytest

from imavctl.dsl.compiler import compile_mission
from imavctl.errors import UsageError
from imavctl.runtime.sweep import (
    MISSION_SETTINGS,
    SweepTask,
    config_models,
    known_params,
    make_tasks,
    resolve_params,
    run_sweep,
    run_task,
)


def _texts(root):
    mission = (root / "examples" / "short.imav").read_text()
    arena = (root / "arenas" / "imav2013.toml").read_text()
    return mission, arena


def test_every_mission_setting_name_is_one_the_language_accepts(root, imav_arena):
    mission, _ = _texts(root)
    values = {
        "altitude": "1.6",
        "tolerance": "0.3",
        "offline timeout": "4",
        "offline grace": "20",
        "cruise speed": "0.4",
    }
    assert set(values) == set(MISSION_SETTINGS)
    for name, value in values.items():
        result = compile_mission(mission + f"\n{name} {value}\n", arena=imav_arena)
        assert not result.errors, (name, result.errors)
    appended = compile_mission(mission + "\noffline grace 20\n", arena=imav_arena)
    assert appended.graph is not None and appended.graph.settings.offline_grace_s == 20.0


def test_unknown_names_are_refused_with_the_close_matches():
    with pytest.raises(UsageError) as err:
        resolve_params(["planner.neighbor_radius_m=2,3"])
    assert "'planner.neighbor_radius_m'" in str(err.value)
    assert "planner.neighbour_radius_m" in str(err.value)
    with pytest.raises(UsageError, match="offline grace"):
        resolve_params(["offline grase=5"])
    with pytest.raises(UsageError, match="NAME=V1"):
        resolve_params(["offline grace"])
    with pytest.raises(UsageError, match="twice"):
        resolve_params(["offline grace=5", "offline grace=20"])


def test_config_values_are_checked_before_anything_runs_naming_the_key():
    with pytest.raises(UsageError, match=r"planner\.neighbour_radius_m: .*greater than 0"):
        resolve_params(["planner.neighbour_radius_m=2,-1"])
    with pytest.raises(UsageError, match=r"controller\.saturations\.v_at_max_mps"):
        resolve_params(["controller.saturations.v_at_max_mps=fast"])
    assert resolve_params(["offline grace=5,20", "agent.rates.planner_hz=10"]) == [
        ("offline grace", ["5", "20"]),
        ("agent.rates.planner_hz", ["10"]),
    ]


def test_config_parameters_reach_their_models_and_keep_the_other_defaults():
    models = config_models(
        [
            ("planner.neighbour_radius_m", "2.5"),
            ("planner.roadmap.sample_step_m", "0.2"),
            ("controller.position.kp", "0.3"),
            ("offline grace", "5"),
        ]
    )
    assert set(models) == {"planner", "controller"}
    planner = models["planner"]
    assert planner.neighbour_radius_m == 2.5 and planner.roadmap.sample_step_m == 0.2
    assert planner.k_connect == type(planner)().k_connect
    assert models["controller"].position.kp == 0.3
    assert models["controller"].position.kd == pytest.approx(0.124)
    assert all(
        name in known_params()
        for name in (
            "planner.roadmap.sample_step_m",
            "controller.position.kp",
            "agent.use_localization",
        )
    )


def test_the_cross_product_and_run_keys_depend_on_every_input(root):
    mission, arena = _texts(root)
    params = [("offline grace", ["5", "20"]), ("cruise speed", ["0.3", "0.5", "0.7"])]
    tasks = make_tasks(mission, arena, params, [1, 2], 3, 15.0, None)
    assert len(tasks) == 2 * 3 * 2 * 3
    assert len({t.key for t in tasks}) == len(tasks)
    again = make_tasks(mission, arena, params, [1, 2], 3, 15.0, None)
    assert [t.key for t in again] == [t.key for t in tasks]
    base = tasks[0]
    variants = [
        SweepTask(mission + "\n", arena, base.params, base.drones, base.seed, 15.0, None),
        SweepTask(mission, arena + "\n", base.params, base.drones, base.seed, 15.0, None),
        SweepTask(mission, arena, base.params, base.drones, base.seed, 10.0, None),
        SweepTask(mission, arena, base.params, base.drones, base.seed, 15.0, 30.0),
    ]
    assert base.key not in {v.key for v in variants}


def test_a_failing_run_is_recorded_and_the_store_skips_finished_runs(root, tmp_path):
    mission, arena = _texts(root)
    # 99 m/s is a valid float but out of the language's range: caught when the run starts
    tasks = make_tasks(mission, arena, [("cruise speed", ["99"])], [1], 2, 15.0, 5.0)
    row = run_task(tasks[0])
    assert row["status"] == "failed" and "E206" in row["error"] and row["run_key"] == tasks[0].key
    assert row["cruise speed"] == "99" and (row["drones"], row["seed"]) == (1, 1)

    # a finished run in the store (written here by hand) is skipped; failed ones run again
    done = {"status": "ok", "run_key": tasks[1].key, "drones": 1, "seed": 2, "marker": 1}
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / f"{tasks[1].key}.json").write_text(json.dumps(done))
    seen = []
    rows, skipped = run_sweep(tasks, tmp_path, jobs=1, progress=lambda *a: seen.append(a))
    assert skipped == 1 and rows[1] == done
    assert rows[0]["status"] == "failed" and "E206" in rows[0]["error"]
    assert seen[0] == (1, 2, 1) and seen[-1] == (2, 2, 1)
    stored = json.loads((tmp_path / "runs" / f"{tasks[0].key}.json").read_text())
    assert stored == rows[0]
    rows, skipped = run_sweep(tasks, tmp_path, jobs=1)
    assert skipped == 1 and rows[0]["status"] == "failed"


def test_the_scheduler_option_without_a_scheduler_is_a_clear_error(root, tmp_path, monkeypatch):
    # Dask retries a refused connection until its timeout: a short one, since nothing listens
    monkeypatch.setattr("imavctl.runtime.sweep.SCHEDULER_CONNECT_TIMEOUT_S", 2.0)
    mission, arena = _texts(root)
    tasks = make_tasks(mission, arena, [], [1], 1, 15.0, 5.0)
    with pytest.raises(UsageError, match="cannot reach the Dask scheduler"):
        # port 1 is privileged: nothing of ours listens there, and nothing is bound here
        run_sweep(tasks, tmp_path, scheduler="tcp://127.0.0.1:1", progress=None)
