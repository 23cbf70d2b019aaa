"""`imavctl validate`: exit codes, compiler-style output, --json, --emit graph, --arena."""

from __future__ import annotations

import json
import re
from pathlib import Path

from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.dsl.taskgraph import TaskGraph

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "missions" / "imav2013.imav")
ARENA = str(ROOT / "arenas" / "imav2013.toml")
runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, ["validate", *args])


def test_imav2013_is_valid_with_summary():
    result = run(MISSION)
    assert result.exit_code == 0, result.output
    out = result.output
    assert "valid" in out and "imav2013-indoor" in out
    assert re.search(r"tasks\s+8", out) and re.search(r"waypoints\s+13 \(9 in laps\)", out)
    assert re.search(r"path length\s+63\.\d m", out)
    assert re.search(r"laps\s+5 in a 5 min 00 s budget", out)
    assert "estimated duration" in out


def test_findings_exit_1_with_compiler_format():
    result = run(str(ROOT / "examples" / "broken" / "small_window.imav"))
    assert result.exit_code == 1
    out = result.output
    assert re.search(
        r"small_window\.imav:6:6: error\[E303\]: this leg goes through small_window", out
    )
    assert "   6 | goto (6.35, 1.7) facing 90 deg" in out
    assert "     |      ^~~~~~~~~~~" in out
    assert "help: go through big_window" in out


def test_warnings_only_exit_0():
    result = run(str(ROOT / "examples" / "broken" / "look_at_unknown_pole.imav"))
    assert result.exit_code == 0
    assert "warning[W501]" in result.output and "(1 warning)" in result.output


def test_json_document():
    result = run(str(ROOT / "examples" / "broken" / "unknown_pole.imav"), "--json")
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    assert doc["valid"] is False and doc["summary"] is None
    first = doc["diagnostics"][0]
    assert set(first) == {
        "file",
        "line",
        "col",
        "end_line",
        "end_col",
        "severity",
        "code",
        "message",
        "hint",
    }
    assert (first["line"], first["col"], first["end_line"], first["end_col"]) == (4, 28, 4, 30)
    assert first["severity"] == "error" and first["code"] == "E104"
    ok = json.loads(run(MISSION, "--json").stdout)
    assert ok["valid"] is True and ok["diagnostics"] == [] and ok["summary"]["laps"] == 5


def test_emit_graph_is_the_task_graph():
    result = run(MISSION, "--emit", "graph")
    assert result.exit_code == 0
    graph = TaskGraph.model_validate_json(result.stdout)
    assert graph.mission == "imav2013-indoor" and len(graph.flat_moves()) == 13
    both = json.loads(run(MISSION, "--json", "--emit", "graph").stdout)
    assert TaskGraph.model_validate(both["graph"]) == graph


def test_explicit_arena(tmp_path):
    lab = str(ROOT / "examples" / "lab_small.toml")
    assert run(str(ROOT / "examples" / "lab_short.imav"), "--arena", lab).exit_code == 0
    mismatch = run(MISSION, "--arena", lab)
    assert mismatch.exit_code == 1 and "error[E103]" in mismatch.output
    # a mission outside the repository finds nothing by name but works with --arena
    copy = tmp_path / "m.imav"
    copy.write_text((ROOT / "missions" / "imav2013.imav").read_text())
    assert run(str(copy), "--arena", ARENA).exit_code == 0


def test_usage_and_unreadable_exit_2(tmp_path):
    assert run(str(tmp_path / "missing.imav")).exit_code == 2
    assert run(MISSION, "--arena", str(tmp_path / "missing.toml")).exit_code == 2
    assert run(str(tmp_path)).exit_code == 2
    assert run(MISSION, "--emit", "dot").exit_code == 2
    bad_arena = tmp_path / "bad.toml"
    bad_arena.write_text("name = 'x'\n[bounds]\nx_min = nan\n")
    result = run(MISSION, "--arena", str(bad_arena))
    assert result.exit_code == 1 and "bad.toml" in result.output and "bounds.x_min" in result.output


def test_no_traceback_on_junk(tmp_path):
    for name, data in {
        "empty.imav": b"",
        "bin.imav": bytes(range(256)) * 4,
        "nul.imav": b'mission "a" in arena "imav2013"\n\x00\x00',
        "huge.imav": b'mission "a" in arena "imav2013"\ntake-off\nhover '
        + b"9" * 5000
        + b"\nland\n",
    }.items():
        path = tmp_path / name
        path.write_bytes(data)
        result = run(str(path), "--arena", ARENA)
        assert result.exit_code == 1, (name, result.output)
        assert "Traceback" not in result.output
        assert re.search(r":\d+:\d+: error\[E\d{3}\]", result.output), (name, result.output)
