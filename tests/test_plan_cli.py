"""`imavctl plan`: JSON path through the big window, located errors, exit codes."""

from __future__ import annotations

import itertools
import json

import pytest
from typer.testing import CliRunner

from imavctl.arena.geometry import obstacles_from_arena
from imavctl.cli.main import app

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, ["plan", *args])


def test_json_path_through_the_big_window_clear_of_every_inflated_obstacle(root, imav_arena):
    res = _run(
        "--arena",
        str(root / "arenas" / "imav2013.toml"),
        "--from",
        "6.35,-2.0",
        "--to",
        "6.35,2.0",
        "--json",
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["ok"] and data["windows"] == ["big_window"]
    pts = [tuple(p[:2]) for p in data["waypoints"]]
    assert pts[0] == (6.35, -2.0) and pts[-1] == (6.35, 2.0)
    obs = obstacles_from_arena(imav_arena)
    for a, b in itertools.pairwise(pts):
        assert obs.segment_clearance(a, b, 0.01)[0] > 0.5  # inflation radius
    assert data["min_clearance_m"] > data["inflation_m"] == 0.5
    assert 8.0 < data["length_m"] < 12.0


def test_a_goal_in_the_small_window_is_refused_like_validate_does(root):
    res = _run(
        "--arena",
        str(root / "arenas" / "imav2013.toml"),
        "--from",
        "6.35,-2.0",
        "--to",
        "6.35,0.125",
    )
    assert res.exit_code == 2
    assert "small_window" in res.stderr and "E302" in res.stderr and "--to" in res.stderr


@pytest.mark.parametrize(
    ("point", "what"),
    [
        ("1.2,3.2", "pole P2"),
        ("4,0.125", "window_wall"),
        ("6.35,0.125", "small_window"),
        ("-2,-5", "arena boundary"),
        ("20,3", "outside the arena"),
    ],
)
def test_a_start_the_drone_cannot_be_at_exits_2(root, point, what):
    res = _run("--arena", str(root / "arenas" / "imav2013.toml"), "--from", point, "--to", "5,-3")
    assert res.exit_code == 2, res.output
    assert what in res.stderr and res.stderr.startswith("--from")


@pytest.mark.parametrize(
    ("args", "drone"),
    [
        (["--from", "3,3", "--to", "5,-3", "--drone", "3,3"], "drone 1"),
        (["--from", "1.77,-2.5", "--to", "1.77,2", "--drone", "1.77,-1.0"], "drone 1"),
    ],
)
def test_a_blocking_drone_is_named(root, args, drone):
    res = _run("--arena", str(root / "arenas" / "imav2013.toml"), *args, "--json")
    assert res.exit_code == 1, res.output
    data = json.loads(res.stdout)
    assert data["blocking"] == drone, data


def test_a_goal_beside_an_unknown_pole_is_refused_naming_it(root):
    res = _run(
        "--arena", str(root / "arenas" / "imav2013.toml"), "--from", "4.0,10.3", "--to", "3.4,8.1"
    )
    assert res.exit_code == 2
    assert "pole C5" in res.stderr and res.stderr.startswith("--to")


def test_other_drone_on_the_goal_exits_1(root):
    res = _run(
        "--arena",
        str(root / "arenas" / "imav2013.toml"),
        "--from",
        "6.8,-3.5",
        "--to",
        "5.3,14",
        "--drone",
        "5.3,13.5",
    )
    assert res.exit_code == 1 and "keep-out of drone 1" in res.stderr


def test_other_drone_makes_the_path_go_around(root):
    base = json.loads(
        _run(
            "--arena",
            str(root / "arenas" / "imav2013.toml"),
            "--from",
            "8.3,10.3",
            "--to",
            "-0.3,10.3",
            "--json",
        ).stdout
    )
    res = _run(
        "--arena",
        str(root / "arenas" / "imav2013.toml"),
        "--from",
        "8.3,10.3",
        "--to",
        "-0.3,10.3",
        "--drone",
        "4.0,10.3",
        "--json",
    )
    assert res.exit_code == 0
    around = json.loads(res.stdout)
    assert base["length_m"] == 8.6 and around["length_m"] > 8.9


def test_bad_point_is_a_located_usage_error(root):
    res = _run("--arena", str(root / "arenas" / "imav2013.toml"), "--from", "6.35;x", "--to", "1,1")
    assert res.exit_code == 2 and "--from" in res.stderr and "X,Y" in res.stderr


def test_point_outside_the_arena_is_exit_2(root):
    res = _run("--arena", str(root / "arenas" / "imav2013.toml"), "--from", "1,1", "--to", "50,1")
    assert res.exit_code == 2 and "--to" in res.stderr and "outside" in res.stderr


def test_missing_arena_file_is_exit_2(tmp_path):
    res = _run("--arena", str(tmp_path / "nope.toml"), "--from", "1,1", "--to", "2,2")
    assert res.exit_code == 2 and "nope.toml" in res.stderr


def test_human_output_lists_waypoints_length_clearance_windows(root):
    res = _run(
        "--arena", str(root / "arenas" / "imav2013.toml"), "--from", "1.2,-3.0", "--to", "-0.3,1.7"
    )
    assert res.exit_code == 0
    assert (
        "length" in res.stdout and "minimum clearance" in res.stdout and "big_window" in res.stdout
    )
    assert "ground truth" in res.stdout
