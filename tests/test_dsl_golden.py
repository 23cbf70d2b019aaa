"""Golden diagnostics: every broken example under examples/broken/ gives exactly its expected output.

Regenerate after an intended change with IMAV_UPDATE_GOLDEN=1 (then review the diff).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from imavctl.dsl.compiler import compile_mission
from imavctl.dsl.diagnostics import render

ROOT = Path(__file__).resolve().parents[1]
BROKEN = sorted((ROOT / "examples" / "broken").glob("*.imav"))

# the check each example exists for: (code that must appear, exit status the CLI gives)
PURPOSE = {
    "small_window": ("E303", 1),
    "inside_pole": ("E302", 1),
    "unknown_pole": ("E104", 1),
    "missing_land": ("E403", 1),
    "after_land": ("E404", 1),
    "takeoff_not_first": ("E401", 1),
    "zero_duration": ("E202", 1),
    "out_of_bounds": ("E301", 1),
    "duplicate_name": ("E105", 1),
    "syntax_error": ("E001", 1),
    "unknown_arena": ("E103", 1),
    "unknown_pole_warning": ("E307", 1),
    "look_at_unknown_pole": ("W501", 0),
    "landing_leg_blind": ("E308", 1),
    "short_blind_leg": ("W506", 0),
    "no_marker_in_view": ("W507", 0),
    "battery_reserve": ("E309", 1),
    "short_grace": ("W505", 0),
    "window_height": ("E304", 1),
    "bad_indent": ("E002", 1),
    "not_finite": ("E201", 1),
    "bad_settings": ("E203", 1),
    "missing_header": ("E101", 1),
    "empty": ("E004", 1),
    "bad_tolerance": ("E204", 1),
    "no_landing_zone": ("E305", 1),
    "duration_overflow": ("E207", 1),
    "fullwidth_digits": ("E001", 1),
    "unit_typo": ("E001", 1),
    "window_clearance": ("E304", 1),
    "other_wall_window": ("E304", 1),
}


def rendered(path: Path) -> tuple[str, list[str], bool]:
    rel = path.relative_to(ROOT).as_posix()
    result = compile_mission(path, file_name=rel)
    lines = result.source.split("\n")
    text = "\n\n".join(render(d, lines) for d in result.diagnostics) + "\n"
    return text, [d.code for d in result.diagnostics], result.valid


def test_every_example_has_a_purpose():
    assert {p.stem for p in BROKEN} == set(PURPOSE)


@pytest.mark.parametrize("path", BROKEN, ids=lambda p: p.stem)
def test_golden(path: Path):
    text, codes, valid = rendered(path)
    expected_file = path.with_suffix(".expected")
    if os.environ.get("IMAV_UPDATE_GOLDEN") == "1":
        expected_file.write_text(text, encoding="utf-8")
    assert text == expected_file.read_text(encoding="utf-8")
    code, status = PURPOSE[path.stem]
    assert code in codes
    assert valid == (status == 0)
    # each example is about its own check: every error it gives is of that family
    errors = [c for c in codes if c.startswith("E")]
    if status == 0:
        assert errors == []
    else:
        assert {c[:2] for c in errors} == {code[:2]}


def test_golden_locations_are_located():
    """Every diagnostic of every example has a 1-based line:col inside the file (or line 1 when empty)."""
    for path in BROKEN:
        result = compile_mission(path)
        n_lines = max(1, len(result.source.split("\n")))
        for d in result.diagnostics:
            assert d.span is not None, (path.name, d)
            assert 1 <= d.span.line <= n_lines and d.span.col >= 1
            assert (d.span.end_line, d.span.end_col) > (d.span.line, d.span.col)
