"""Parser: statements, units and their defaults, spans, and syntax errors in words."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imavctl.dsl import ast
from imavctl.dsl.parser import parse


def one(text: str):
    program, diags = parse(text)
    assert diags == [], [d.message for d in diags]
    assert program is not None
    return program.statements


def test_units_and_defaults():
    s = one("altitude 150 cm\nhover 2 min\nsleep 3\ngoto (1, 2) facing 1 rad\nclimb to 1.2\n")
    assert s[0].values[0].value == pytest.approx(1.5, abs=1e-12)
    assert s[1].duration.value == pytest.approx(120.0)
    assert s[2].duration.value == pytest.approx(3.0)  # default unit s
    assert s[3].look.yaw.value == pytest.approx(57.29577951, abs=1e-6)  # rad -> deg
    assert s[4].altitude.value == pytest.approx(1.2)  # default unit m


def test_points_names_and_looks():
    s = one(
        "goto (1.2, -3.0, 1.0)\ngoto front looking at P2\ngoto (0, 0 m) looking at (1.2, 8.8)\n"
    )
    p = s[0].target
    assert (p.x.value, p.y.value, p.z.value) == (1.2, -3.0, 1.0)
    assert isinstance(s[1].target, ast.NameRef) and s[1].target.name == "front"
    assert isinstance(s[1].look, ast.LookingAt) and s[1].look.target.name == "P2"
    assert isinstance(s[2].look.target, ast.PointLit) and s[2].look.target.y.value == 8.8


def test_take_off_spellings_and_land_forms():
    s = one("take-off\ntakeoff\ntake off\nland\nland in landing zone facing -90 deg\n")
    assert [type(x).__name__ for x in s] == ["TakeOff"] * 3 + ["Land", "Land"]
    assert s[3].in_zone is False and s[3].look is None
    assert s[4].in_zone is True and s[4].look.yaw.value == -90.0
    assert s[3].hover_before is None


def test_land_after_hover_form():
    s = one("land after hover 500 s\nland in landing zone facing -90 deg after hover 0.5 min\n")
    assert s[0].in_zone is False and s[0].look is None and s[0].hover_before.value == 500.0
    assert s[1].in_zone is True and s[1].look.yaw.value == -90.0 and s[1].hover_before.value == 30.0


def test_laps_block_with_comments_blank_lines_and_optional_goto():
    text = "laps for 5 min:   # budget\n    (0, 1) looking at P2\n\n    # a comment\n    goto (2, 3)\nland\n"
    s = one(text)
    laps = s[0]
    assert laps.budget.value == 300.0 and len(laps.body) == 2
    assert laps.body[1].target.x.value == 2.0
    # the waypoint's span is its own text, not the blank lines after it
    assert (laps.body[0].span.line, laps.body[0].span.col, laps.body[0].span.end_line) == (2, 5, 2)
    assert isinstance(s[1], ast.Land)


def test_spans_are_one_based_end_exclusive():
    (stmt,) = one('mission "demo" in arena "imav2013"\n')
    assert (stmt.arena_span.line, stmt.arena_span.col, stmt.arena_span.end_col) == (1, 25, 35)
    assert stmt.arena == "imav2013" and stmt.mission == "demo"


def test_huge_numbers_parse_as_inf_for_the_checker():
    (stmt,) = one("hover 1e400 s\n")
    assert math.isinf(stmt.duration.value)


@pytest.mark.parametrize(
    "text, fragment, line, col",
    [
        ("goto )\n", "expected a point like (1.2, -3.0) or a point name after 'goto'", 1, 6),
        ("take-off\nhover\n", "expected a number after 'hover'", 2, 6),
        ("goto (nan, 1)\n", "unexpected 'nan': expected a number after '('", 1, 7),
        ("goto (1, 2) looking P2\n", "expected 'at'", 1, 21),
        ("laps for 5 min\n  (1, 2)\n", "expected ':' after 'min'", 1, 15),
        ("goto facing 90\n", "unexpected 'facing': expected a point", 1, 6),
        ("take-off\n  land\n", "unexpected indentation", 2, 1),
        ("\x01\n", "unexpected character '\\u0001'", 1, 1),
    ],
)
def test_syntax_errors_in_words(text, fragment, line, col):
    program, diags = parse(text, "m.imav")
    assert program is None
    d = diags[0]
    assert d.code == "E001"
    assert fragment in d.message
    assert (d.span.line, d.span.col) == (line, col)
    for token_name in ("LPAR", "NUMBER", "_NL", "NAME", "$END", "__ANON"):
        assert token_name not in d.message


def test_misspelt_keyword_gets_a_suggestion():
    _, diags = parse("hoover 1 s\n")
    assert diags[0].hint == "did you mean 'hover'?"


def test_several_syntax_errors_in_one_run():
    _, diags = parse("goto\nhover x\nland\nsleep (\n")
    assert [d.span.line for d in diags] == [1, 2, 4]


def test_bad_dedent_is_located():
    _, diags = parse("laps for 5:\n    (1, 2)\n  (3, 4)\nland\n")
    assert diags[0].code == "E002" and diags[0].span.line == 3


def test_empty_and_whitespace_only():
    assert one("") == ()
    assert one("\n\n   \n# only a comment") == ()


def test_windows_newlines_and_bom():
    s = one("\ufefftake-off\r\nland\r\n")
    assert len(s) == 2 and s[1].span.line == 2


def test_deep_nesting_and_long_lines_do_not_raise():
    _, diags = parse("goto " + "(" * 5000 + "\n")
    assert diags[0].code == "E001"
    deep = "laps for 1:\n" + "".join(" " * (k + 1) + "(1, 2)\n" for k in range(300))
    _, diags = parse(deep)
    assert diags and diags[0].span.line == 3
    _, diags = parse("hover " + "9" * 20000 + " s\n")
    assert diags == []


_num = st.one_of(
    st.floats(-50, 50, allow_nan=False).map(lambda v: f"{v:.3g}"),
    st.sampled_from(["0", "-0.0", "1e400", ".5", "3.", "+2", "1E-3"]),
)
_ws = st.sampled_from(["", " ", "  ", "\t"])


@settings(max_examples=200, deadline=None)
@given(
    parts=st.tuples(
        _ws,
        _num,
        st.sampled_from(["", " m", " cm", "cm"]),
        _ws,
        _num,
        st.sampled_from(["", ", 1.2", ",3 m", " , 1e1 cm"]),
        _ws,
        st.sampled_from(["", " facing ", "facing ", " facing"]),
        _num,
        st.sampled_from(["", " deg", " rad", "deg"]),
        st.sampled_from(["", "  # c", "#x"]),
    )
)
def test_the_fast_goto_path_builds_the_ast_lark_builds(parts):
    """parser._fast_goto is a shortcut for one statement form: same AST and spans as Lark."""
    from imavctl.dsl.parser import _to_program, lark_parser, normalize_source

    w1, x, ux, w2, y, z, w3, facing, a, ua, comment = parts
    look = f"{facing}{a}{ua}" if facing else ""
    line = f"goto{w1}({x}{ux},{w2}{y}{z}){w3}{look}{comment}"
    text = f'mission "m" in arena "imav2013"\n{line}\nhover 1 s\n{line}\n'
    try:
        slow = _to_program(lark_parser().parse(normalize_source(text)))
    except Exception:  # not in the language: the fast path must not accept it either
        program, diags = parse(text)
        assert program is None and diags
        return
    fast, diags = parse(text)
    assert diags == [] and fast == slow
