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
