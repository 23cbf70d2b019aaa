"""validate against unusual inputs and arenas: big machine-made missions, repeated findings,
hints that must be flyable, arena files placed or encoded wrongly."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.dsl import compiler

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "examples" / "lab_small.toml"
HEAD = 'mission "m" in arena "lab-small"\naltitude 1.2 m\ntake-off\n'
runner = CliRunner()


def _mission(tmp_path: Path, body: str, name: str = "m.imav") -> Path:
    path = tmp_path / name
    path.write_text(HEAD + body, encoding="utf-8")
    return path


def test_big_missions_skip_the_ast_cache(tmp_path, monkeypatch):
    # pickling a machine-made mission's AST cost more than parsing it again (5 MB: 6.5 s)
    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(tmp_path / "cache"))
    text = HEAD + "goto (2.1, 1.2) facing 90 deg\nland\n"
    assert compiler.compile_mission(text, arena_path=LAB).valid
    assert any((tmp_path / "cache" / "ast").iterdir())  # a small one is cached
    monkeypatch.setattr(compiler, "AST_CACHE_MAX_CHARS", len(text) - 1)
    for entry in (tmp_path / "cache" / "ast").iterdir():
        entry.unlink()
    assert compiler.compile_mission(text, arena_path=LAB).valid
    assert not any((tmp_path / "cache" / "ast").iterdir())


def test_the_cycle_collector_is_paused_while_compiling(monkeypatch):
    # a big mission is millions of small acyclic objects: the collector's rescans of them as
    # they pile up were half of a 5 MB mission's validation
    seen: list[bool] = []
    check_legs = compiler.check_legs

    def spy(*args, **kwargs):
        seen.append(gc.isenabled())
        return check_legs(*args, **kwargs)

    monkeypatch.setattr(compiler, "check_legs", spy)
    assert gc.isenabled()
    result = compiler.compile_mission(
        HEAD + "goto (2.1, 1.2) facing 90 deg\nland\n", arena_path=LAB
    )
    assert result.valid and seen == [False]
    assert gc.isenabled()


def test_repeated_findings_are_counted_not_all_printed(tmp_path):
    path = _mission(tmp_path, "altitude 1.2 m\n" * 30 + "goto (2.1, 1.2) facing 90 deg\nland\n")
    result = runner.invoke(app, ["validate", str(path), "--arena", str(LAB)])
    assert result.exit_code == 0, result.output
    out = result.output
    assert out.count("warning[W502]") == 20  # the first 20 in full
    assert f"{path}:24:1: note: 10 more warnings[W502] not shown" in out  # line 4 + 20
    assert "(60 warnings)" in out  # the count is every finding
    doc = runner.invoke(app, ["validate", str(path), "--arena", str(LAB), "--json"]).stdout
    assert doc.count('"W502"') == 30


def _arena_file(tmp_path: Path, edit) -> Path:
    import tomllib

    data = tomllib.loads(LAB.read_text(encoding="utf-8"))
    edit(data)
    path = tmp_path / "arena.toml"
    path.write_text(_toml(data), encoding="utf-8")
    return path


def _toml(data: dict) -> str:
    """Just enough TOML for an arena's tables (numbers, strings, booleans, lists of them)."""
    import json

    def value(v) -> str:
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()

    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for key, v in data.items():
        if isinstance(v, dict):
            tables.append((key, v))
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            tables.extend((f"[{key}]", item) for item in v)
        else:
            lines.append(f"{key} = {value(v)}")
    for name, table in tables:
        lines.append(f"[{name}]")
        for key, v in table.items():
            if isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    lines.append(f"[[{name.strip('[]')}.{key}]]")
                    lines += [f"{k} = {value(x)}" for k, x in item.items()]
            else:
                lines.append(f"{key} = {value(v)}")
    return "\n".join(lines) + "\n"


def test_landing_spots_too_near_for_two_landing_drones_are_e310(tmp_path, imav_arena):
    from imavctl.agent import mission_scheduler
    from imavctl.dsl.checks import LANDING_RADIUS_M, landing_spot_spacing_m

    assert LANDING_RADIUS_M == mission_scheduler.LANDING_RADIUS_M  # the agent's landing rule
    assert landing_spot_spacing_m(imav_arena) == pytest.approx(2 * 0.15 + 0.52 + 0.20)
    need = 2 * 0.15 + 0.30 + 0.20  # the lab's drone is 0.30 m

    def spots(*xy):
        return lambda data: data["landing_zone"].update(spots=[list(p) for p in xy])

    body = "goto (2.1, 1.2) facing 90 deg\nland in landing zone\n"
    tight = _arena_file(tmp_path, spots((3.8, 4.5), (3.8 + need - 0.02, 4.5), (5.5, 2.9)))
    result = compiler.compile_mission(HEAD + body, arena_path=tight)
    found = [d for d in result.diagnostics if d.code == "E310"]
    assert len(found) == 1 and not result.valid
    assert found[0].span.line == 5 and "spots 1 (3.8, 4.5) and 2 (4.58, 4.5) are 0.78 m" in (
        found[0].message
    )
    assert "move landing_zone.spots[0] or [1] at least 0.02 m further apart" in found[0].hint
    roomy = _arena_file(tmp_path, spots((3.8, 4.5), (3.8 + need + 0.01, 4.5), (5.5, 2.9)))
    assert compiler.compile_mission(HEAD + body, arena_path=roomy).valid
    # a plain land does not use the zone's spots; one pad: one drone
    assert compiler.compile_mission(
        HEAD + body.replace(" in landing zone", ""), arena_path=tight
    ).valid

    def one_pad(data):
        spots((3.8, 4.5), (4.3, 4.5))(data)
        data["pads"] = data["pads"][:1]

    assert compiler.compile_mission(HEAD + body, arena_path=_arena_file(tmp_path, one_pad)).valid


def test_bundled_arenas_keep_their_landing_spots_apart():
    from imavctl.arena import load_arena
    from imavctl.dsl.checks import crowded_landing_spots

    for name in ("arenas/imav2013.toml", "arenas/warehouse.toml", "examples/lab_small.toml"):
        assert crowded_landing_spots(load_arena(ROOT / name)) == []


def test_arena_places_inside_obstacles_and_stray_pole_markers_are_errors(tmp_path):
    from imavctl.arena import load_arena
    from imavctl.errors import ConfigError

    def pad_in_pole(data):
        data["pads"][2].update(x=1.5, y=3.8)  # pole A's centre

    def spot_in_wall(data):
        data["landing_zone"]["spots"][0] = [3.0, 2.0]  # on the divider, in its solid part

    def marker_off_pole(data):
        data["markers"][2].update(x=1.5, y=1.0)  # marker 10, on pole A (1.5, 3.8)

    cases = (
        (pad_in_pole, "pads[2] (pad3)", "the pad (1.5, 3.8) is inside pole 'A'"),
        (spot_in_wall, "landing_zone.spots[0]", "the landing spot (3, 2) is inside wall 'divider'"),
        (
            marker_off_pole,
            "markers[2] (10).x",
            "marker 10 is on pole 'A' but (1.5, 1) z 1 m is not",
        ),
    )
    for edit, key, message in cases:
        with pytest.raises(ConfigError) as info:
            load_arena(_arena_file(tmp_path, edit))
        assert info.value.where.key == key and message in str(info.value), str(info.value)


TWO_WALLS = """
name = "two-walls"
[bounds]
x_min = 0.0
x_max = 10.0
y_min = 0.0
y_max = 12.0
ceiling_m = 3.0
[[walls]]
name = "south_wall"
start = [0.0, 4.0]
end = [10.0, 4.0]
thickness_m = 0.1
[[walls.windows]]
name = "low_win"
from_m = 2.0
to_m = 4.0
bottom_m = 1.0
top_m = 2.0
known = true
[[walls.windows]]
name = "narrow"
from_m = 7.0
to_m = 7.8
bottom_m = 0.5
top_m = 2.8
known = true
[[walls]]
name = "north_wall"
start = [0.0, 8.0]
end = [10.0, 8.0]
thickness_m = 0.1
[[walls.windows]]
name = "high_win"
from_m = 6.0
to_m = 8.0
bottom_m = 1.8
top_m = 2.9
known = true
[[pads]]
name = "pad1"
x = 2.0
y = 1.0
"""


def _two_walls(tmp_path: Path, body: str, altitude_m: float):
    arena = tmp_path / "two_walls.toml"
    arena.write_text(TWO_WALLS, encoding="utf-8")
    text = f'mission "m" in arena "two-walls"\naltitude {altitude_m} m\ntake-off\n{body}land\n'
    result = compiler.compile_mission(text, arena_path=arena)
    return [d for d in result.diagnostics if d.is_error], text, arena


def test_e304_hint_fits_every_window_of_the_leg_or_says_none_does(tmp_path):
    # through low_win (z 1.36-1.64 m) and, routed, high_win (2.16-2.54 m): each hint used to
    # suggest the other window's altitude, which then failed on the first one
    for z in (1.5, 2.35):
        errors, _, _ = _two_walls(
            tmp_path, f"goto (3.0, 3.0) facing 90 deg\ngoto (7.0, 10.0, {z})\n", 1.5
        )
        assert [d.code for d in errors] == ["E304"]
        assert errors[0].hint.startswith("no one altitude fits every window this leg passes (")
        assert "low_win 1.36-1.64 m" in errors[0].hint and "high_win 2.16-2.54 m" in errors[0].hint


def test_e303_hint_is_a_window_of_the_same_wall_and_flyable(tmp_path):
    import re

    leg = "goto (7.4, 3.0) facing 90 deg\ngoto (7.4, 5.0) facing 90 deg\n"
    # at 1.5 m: low_win of the same wall (it named high_win, of the other wall, before)
    errors, text, arena = _two_walls(tmp_path, leg, 1.5)
    assert [d.code for d in errors] == ["E303"]
    hint = errors[0].hint
    assert hint.startswith("go through low_win ") and "high_win" not in hint
    x, y = re.search(r"add a goto to \(([-\d.]+), ([-\d.]+)\)", hint).groups()
    fixed = text.replace("goto (7.4, 5.0)", f"goto ({x}, {y})\ngoto (7.4, 5.0)")
    assert compiler.compile_mission(fixed, arena_path=arena).valid
    # at 2.4 m no window of that wall fits: the hint gives the window's altitude for both points
    errors, text, arena = _two_walls(tmp_path, leg, 2.4)
    hint = errors[0].hint
    assert hint.startswith("go through low_win ") and "at z 1.5 m" in hint, hint
    x, y, z = re.search(r"add a goto to \(([-\d.]+), ([-\d.]+), ([-\d.]+)\)", hint).groups()
    assert f"give this point a z of {z}" in hint
    fixed = text.replace("goto (7.4, 5.0)", f"goto ({x}, {y}, {z})\ngoto (7.4, 5.0, {z})")
    assert compiler.compile_mission(fixed, arena_path=arena).valid


def test_an_arena_file_with_a_utf8_byte_order_mark_loads(tmp_path):
    # Windows editors write one; tomllib read it as an "invalid statement" at 1:1
    from imavctl.arena import load_arena

    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + LAB.read_bytes())
    assert load_arena(path).name == "lab-small"
