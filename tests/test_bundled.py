"""Bundled arenas and missions: found by name from any directory; a local file still wins."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from imavctl.arena.files import find_arena_file
from imavctl.bundled import bundled_files, find_bundled_mission, resolve_mission_path
from imavctl.cli.main import app

ROOT = Path(__file__).resolve().parents[1]


def test_the_checkout_folders_are_the_bundled_ones():
    assert {p.name for p in bundled_files("arenas")} == {
        p.name for p in (ROOT / "arenas").glob("*.toml")
    }
    assert find_bundled_mission("imav2013") == (ROOT / "missions" / "imav2013.imav").resolve()
    assert find_bundled_mission("imav2013.imav") == find_bundled_mission("imav2013")


def test_names_that_are_paths_or_unknown_are_not_looked_up():
    for name in ["", "../imav2013", "missions/imav2013", ".imav2013", "nope", "a\x00b"]:
        assert find_bundled_mission(name) is None


def test_a_file_in_the_working_directory_wins(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert resolve_mission_path(Path("imav2013")) == find_bundled_mission("imav2013")
    (tmp_path / "imav2013").write_text("local", encoding="utf-8")
    assert resolve_mission_path(Path("imav2013")) == Path("imav2013")
    # a missing path with a directory stays as typed (its error names it)
    assert resolve_mission_path(Path("sub/imav2013")) == Path("sub/imav2013")


def test_arenas_are_found_by_name_from_an_unrelated_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    found = find_arena_file("imav2013", tmp_path / "m.imav")
    assert found is not None and found.parent == (ROOT / "arenas").resolve()


def test_arenas_command_lists_both_with_their_files(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["arenas", "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    assert {a["name"] for a in doc["arenas"]} >= {"imav2013", "warehouse"}
    imav = next(m for m in doc["missions"] if m["name"] == "imav2013")
    assert imav["arena"] == "imav2013" and Path(imav["file"]).is_file()
    text = CliRunner().invoke(app, ["arenas"])
    assert text.exit_code == 0 and "imav2013-indoor" in text.output
