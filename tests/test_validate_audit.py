"""validate against unusual inputs and arenas: big machine-made missions, repeated findings,
hints that must be flyable, arena files placed or encoded wrongly."""

from __future__ import annotations

import gc
from pathlib import Path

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
