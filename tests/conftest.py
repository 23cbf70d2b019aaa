from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def imav_arena():
    from imavctl.arena import load_arena

    return load_arena(ROOT / "arenas" / "imav2013.toml")


@pytest.fixture(scope="session")
def lab_arena():
    from imavctl.arena import load_arena

    return load_arena(ROOT / "examples" / "lab_small.toml")


# Whole files whose every test is slow (flies simulations, solves, benchmarks) or starts
# processes / real network sessions; single tests elsewhere carry their own marks. Then
# `python -m pytest -m "not slow and not process"` runs the fast unit tests alone.
_PROCESS_FILES = {
    "test_run_swarm.py",
    "test_run_interrupt.py",
    "test_run_kill.py",
    "test_zenoh_bus.py",
    "test_zenoh_driver.py",
    "test_benchmarks_smoke.py",
}
_SLOW_FILES = {
    "test_swarm.py",
    "test_benchmarks_smoke.py",
    "test_tuning_cli.py",  # casadi solves and short simulations
    "test_tuning_problem.py",
    "test_dsl_properties.py",  # hypothesis over whole programs
    "test_report_plots.py",  # renders every figure
}
# Single tests of several seconds each (measured on a 2-core machine), by file::name prefix.
_SLOW_TESTS = (
    "test_sim_dynamics.py::test_kernel_matches_the_numpy_reference_through_every_mode",
    "test_sim_dynamics.py::test_step_equals_the_previous_implementation_through_every_mode",
    "test_marker_sensor.py::test_kernel_visibility_equals_the_reference",
    "test_marker_sensor_kernel.py::test_kernel_equals_reference_when_aimed_at_markers",
    "test_localization_kernels.py::test_kernels_equal_the_numpy_reference_on_a_flown_lap",
    "test_trajectory_planner_kernels.py::test_path_check_kernel_distance_and_cover",
    "test_geometry.py::test_compiled_compose_inverse_and_jacobians_equal_the_python_functions",
    "test_codec.py::test_every_message_round_trips_exactly",
    "test_marker_sensor_kernel.py::test_kernel_equals_the_textbook_rules",
    "test_marker_sensor_kernel.py::test_kernel_equals_reference_in_other_arenas",
    "test_marker_sensor.py::test_kernel_visibility_equals_the_textbook_rules",
    "test_cascade_pid.py::test_cascade_matches_the_textbook_cascade",
    "test_dsl_generated.py::test_generated_missions_validate_and_their_legs_are_reachable",
    "test_planning_astar.py::test_astar_cost_equals_dijkstra",
    "test_pose_estimator_oracle.py::test_transition_matches_the_continuous_model",
    "test_trajectory_planner_path_check.py::test_path_check_against_brute_force",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        if name in _PROCESS_FILES:
            item.add_marker(pytest.mark.process)
        if name in _SLOW_FILES or f"{name}::{item.name}".startswith(_SLOW_TESTS):
            item.add_marker(pytest.mark.slow)
