"""Arena files: layout checked (inside the bounds, windows and their markers on their walls),
non-UTF-8 and non-regular files are located errors; arena-file discovery."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

from imavctl.arena.files import find_arena_file, known_arena_names
from imavctl.arena.model import Arena, layout_problems, load_arena
from imavctl.config import parse_model
from imavctl.errors import ConfigError, UsageError

ROOT = Path(__file__).resolve().parents[1]
IMAV = (ROOT / "arenas" / "imav2013.toml").read_text(encoding="utf-8")


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "arena.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _arena_files() -> list[Path]:
    """Every arena file in the repository (examples/ also holds fleet and camera files)."""
    examples = [
        p
        for p in (ROOT / "examples").rglob("*.toml")
        if not p.name.startswith("fleet-") and "cameras" not in p.parts
    ]
    return [*(ROOT / "arenas").glob("*.toml"), *examples]


def test_bundled_arenas_have_a_clean_layout():
    files = _arena_files()
    assert {p.name for p in files} >= {"imav2013.toml", "warehouse.toml", "lab_small.toml"}
    for path in files:
        assert layout_problems(load_arena(path)) == [], path


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("center = [6.8, 3.2]", "center = [16.8, 3.2]", "poles[0] (P1).center"),
        # only partly outside: the centre inside, 0.1 m of the radius beyond x_max
        ("center = [6.8, 3.2]", "center = [9.9, 3.2]", "poles[0] (P1).radius_m"),
        # pad2 0.3 m from pad1: two AR Drones (0.52 m) standing there would overlap
        ('name = "pad2"\nx = 5.0', 'name = "pad2"\nx = 6.5', "pads[1] (pad2)"),
        ('name = "pad1"\nx = 6.8', 'name = "pad1"\nx = 26.8', "pads[0] (pad1)"),
        (
            "top_m = 2.10\nknown = false\nleft_marker_ids = [1, 2]",
            "top_m = 3.5\nknown = false\nleft_marker_ids = [1, 2]",
            "walls[0] (window_wall).windows[0] (big_window).top_m",
        ),
        ("id = 1\nx = 0.8\ny = 0.0", "id = 1\nx = 0.8\ny = -1.0", "markers[0] (1).x"),
        (
            "start = [0.0, 0.125]\nend = [8.0, 0.125]",
            "start = [0.0, 0.125]\nend = [18.0, 0.125]",
            "walls[0] (window_wall).end",
        ),
    ],
)
def test_misplaced_things_are_located_errors(tmp_path, old, new, key):
    assert old in IMAV
    path = _write(tmp_path, IMAV.replace(old, new, 1))
    with pytest.raises(ConfigError) as err:
        load_arena(path)
    assert err.value.where is not None and err.value.where.key == key
    assert err.value.where.file == str(path)


@pytest.mark.parametrize(("x", "bad"), [(9.8, False), (9.81, True)])
def test_a_pole_must_keep_its_whole_radius_inside(x, bad):
    """Tangent to x_max (10.0) is inside, as a centre on the boundary is; 0.01 m more is not."""
    data = tomllib.loads(IMAV)
    data["poles"][0]["center"] = [x, 3.2]
    problems = [p for p in layout_problems(parse_model(Arena, data, "a.toml")) if "poles" in p[0]]
    assert problems == (
        [
            (
                "poles[0] (P1).radius_m",
                "the pole's 0.2 m radius around (9.81, 3.2) reaches 0.01 m "
                "outside the bounds (x -2..10, y -5..15 m)",
            )
        ]
        if bad
        else []
    )


def test_pads_nearer_than_the_drone_are_refused_and_farther_ones_kept(tmp_path):
    # the threshold is the arena's drone size: 0.52 m for the AR Drone (pad1 is at x 6.8)
    near = IMAV.replace('name = "pad2"\nx = 5.0', 'name = "pad2"\nx = 6.29', 1)
    with pytest.raises(ConfigError, match=r"0\.51 m from pad 'pad1': two drones standing on them"):
        load_arena(_write(tmp_path, near))
    load_arena(_write(tmp_path, near.replace("x = 6.29", "x = 6.28")))


def test_non_utf8_arena_is_a_located_config_error(tmp_path):
    path = tmp_path / "arena.toml"
    path.write_bytes(b'name = "x"\n# caf\xe9\n')
    with pytest.raises(ConfigError) as err:
        load_arena(path)
    assert "UTF-8" in err.value.message
    assert (err.value.where.line, err.value.where.col) == (2, 6)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_fifo_and_directory_are_refused_without_blocking(tmp_path):
    fifo = tmp_path / "arena.toml"
    os.mkfifo(fifo)
    with pytest.raises(UsageError, match="FIFO"):
        load_arena(fifo)  # a blocking open would hang here forever
    with pytest.raises(UsageError, match="directory"):
        load_arena(tmp_path)


def test_discovery_keeps_its_search_order(tmp_path):
    (tmp_path / "arenas").mkdir()
    (tmp_path / "arenas" / "my_lab.toml").write_text("x", encoding="utf-8")
    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "my-lab.toml").write_text("x", encoding="utf-8")
    mission = tmp_path / "m" / "a.imav"
    # the mission's directory's arenas/ first, then <name>.toml next to it, then the parents
    assert find_arena_file("my-lab", mission) == tmp_path / "m" / "my-lab.toml"
    assert find_arena_file("my_lab", tmp_path / "x.imav") == tmp_path / "arenas" / "my_lab.toml"
    assert find_arena_file("../arenas/my_lab", mission) is None
    assert "my_lab" in known_arena_names(mission)
