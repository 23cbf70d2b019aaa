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
_SLOW_FILES = {"test_swarm.py", "test_benchmarks_smoke.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        if name in _PROCESS_FILES:
            item.add_marker(pytest.mark.process)
        if name in _SLOW_FILES:
            item.add_marker(pytest.mark.slow)
