"""Property tests: generated programs and mutated missions never raise and are always located.

Bounded example counts keep this file well under 30 s.
"""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from imavctl.arena import load_arena
from imavctl.cli.main import app
from imavctl.dsl.compiler import compile_mission
from imavctl.dsl.parser import grammar_terminals, parse

ROOT = Path(__file__).resolve().parents[1]
ARENA = load_arena(ROOT / "arenas" / "imav2013.toml")
MISSION_LINES = (ROOT / "missions" / "imav2013.imav").read_text(encoding="utf-8").split("\n")
runner = CliRunner()
LOCATED = re.compile(r"^\S.*:\d+:\d+: (error|warning)\[[EW]\d{3}\]: ", re.M)

# ---------------------------------------------------------------------------------------------
# valid-ish programs built from the grammar's statements

numbers = st.one_of(
    st.floats(-20, 20, allow_nan=False).map(lambda v: f"{v:.3g}"),
    st.integers(-5, 400).map(str),
    st.sampled_from(["0", "-0.0", "1e400", "-1e999", "1e-400", ".5", "3."]),
)
names = st.sampled_from(
    ["P1", "P2", "P3", "P4", "C5", "C6", "window_front", "final_landing", "a", "b", "P9", "zz"]
)
point = st.one_of(
    st.tuples(numbers, numbers).map(lambda p: f"({p[0]}, {p[1]})"),
    st.tuples(numbers, numbers, numbers).map(lambda p: f"({p[0]}, {p[1]}, {p[2]} m)"),
)
target = st.one_of(point, names)
look = st.one_of(
    st.just(""),
    st.tuples(numbers, st.sampled_from(["", " deg", " rad"])).map(
        lambda a: f" facing {a[0]}{a[1]}"
    ),
    target.map(lambda t: f" looking at {t}"),
)
duration = st.tuples(numbers, st.sampled_from(["", " s", " min"])).map(lambda d: f"{d[0]}{d[1]}")
simple = st.one_of(
    st.just("take-off"),
    st.just("land"),
    look.map(lambda lk: f"land in landing zone{lk}"),
    st.tuples(target, look).map(lambda t: f"goto {t[0]}{t[1]}"),
    st.tuples(numbers, look).map(lambda t: f"climb to {t[0]} m{t[1]}"),
    duration.map(lambda d: f"hover {d}"),
    duration.map(lambda d: f"sleep {d}"),
    numbers.map(lambda v: f"altitude {v} m"),
    st.tuples(numbers, numbers).map(lambda t: f"tolerance {t[0]} m, {t[1]} deg"),
    duration.map(lambda d: f"offline timeout {d}"),
    duration.map(lambda d: f"offline grace {d}"),
    numbers.map(lambda v: f"cruise speed {v} m/s"),
    st.tuples(st.sampled_from(["a", "b", "P1"]), point).map(lambda t: f"point {t[0]} = {t[1]}"),
    st.sampled_from(['mission "m" in arena "imav2013"', 'mission "m" in arena "imav2031"']),
)
laps = st.tuples(
    duration,
    st.lists(st.tuples(target, look), min_size=1, max_size=4),
    st.sampled_from([2, 4, "\t"]),
).map(
    lambda t: (
        f"laps for {t[0]}:\n"
        + "\n".join((t[2] if isinstance(t[2], str) else " " * t[2]) + f"{p}{lk}" for p, lk in t[1])
    )
)
programs = st.lists(st.one_of(simple, simple, simple, laps), max_size=12).map(
    lambda stmts: 'mission "gen" in arena "imav2013"\n' + "\n".join(stmts) + "\n"
)


def assert_located(diags, text: str) -> None:
    n_lines = len(text.replace("\r\n", "\n").replace("\r", "\n").split("\n")) + 1
    for d in diags:
        assert d.span is not None, d
        assert 1 <= d.span.line <= n_lines, (d, n_lines)
        assert d.span.col >= 1
        assert d.message and d.code[0] in "EW"


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(programs)
def test_generated_programs_compile_or_fail_located(text):
    result = compile_mission(text, arena=ARENA)
    assert_located(result.diagnostics, text)
    errors = [d for d in result.diagnostics if d.is_error]
    if errors:
        assert result.graph is None
    else:
        assert result.graph is not None
        assert result.graph.tasks[0].kind == "take_off" and result.graph.tasks[-1].kind == "land"


# valid by construction: free points on the poles' side of the wall, any order, any look

FREE = [
    (-0.3, 1.7),
    (-0.3, 6.0),
    (-0.3, 10.3),
    (4.0, 10.3),
    (8.3, 10.3),
    (8.3, 6.0),
    (8.3, 1.7),
    (4.0, 1.7),
]
free_point = st.tuples(st.sampled_from(FREE), st.booleans()).map(
    lambda t: (
        t[0],
        f"({t[0][0] * 100:g} cm, {t[0][1] * 100:g} cm)" if t[1] else f"({t[0][0]}, {t[0][1]})",
    )
)
good_look = st.one_of(
    st.just(""),
    st.integers(-720, 720).map(lambda a: f" facing {a} deg"),
    st.sampled_from(["P1", "P2", "P3", "P4", "(4.0, 6.0)"]).map(lambda n: f" looking at {n}"),
)
good_move = st.tuples(free_point, good_look)
good_programs = st.tuples(
    st.lists(good_move, max_size=5),
    st.lists(
        st.tuples(st.integers(1, 600), st.lists(good_move, min_size=1, max_size=5)), max_size=2
    ),
    st.sampled_from(["land", "land in landing zone", "land facing -90 deg"]),
    st.floats(1.3, 1.7).map(lambda z: round(z, 2)),  # inside the windows less the clearance
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(good_programs)
def test_valid_programs_compile_to_their_tasks(parts):
    moves, laps_blocks, land, altitude = parts
    text = f'mission "ok" in arena "imav2013"\naltitude {altitude} m\ntake-off\n'
    text += "goto (1.8, -1.5) facing 90 deg\ngoto (1.8, 1.7)\n"  # through the big window
    text += "".join(f"goto {src}{lk}\n" for (xy, src), lk in moves)
    for budget, body in laps_blocks:
        text += f"laps for {budget} s:\n" + "".join(f"    {src}{lk}\n" for (xy, src), lk in body)
    text += land + "\n"
    # the structure only: random looks and budgets may fly blind or past the battery (E307-E309)
    result = compile_mission(text, arena=ARENA, flight_checks=False)
    assert result.valid, [d.message for d in result.diagnostics]
    tasks = result.graph.tasks
    assert len(tasks) == 1 + 2 + len(moves) + len(laps_blocks) + 1
    for task, ((xy, _), _) in zip(tasks[3 : 3 + len(moves)], moves):
        assert task.target[0] == pytest.approx(xy[0], abs=1e-9) and task.target[1] == pytest.approx(
            xy[1], abs=1e-9
        )
        assert task.target[2] == altitude
    for task, (budget, body) in zip(tasks[3 + len(moves) : -1], laps_blocks):
        assert task.kind == "laps" and task.budget_s == budget and len(task.body) == len(body)
    for task in result.graph.flat_moves():
        if task.look_at.kind == "direction":
            assert -180.0 < task.look_at.yaw_deg <= 180.0


# ---------------------------------------------------------------------------------------------
# random token sequences derived from the grammar's own terminals

_TERMS = grammar_terminals()
_REGEX_SAMPLES = {
    "NUMBER": st.from_regex(_TERMS["NUMBER"], fullmatch=True),
    "NAME": st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,6}", fullmatch=True),
    "STRING": st.from_regex(r'"[a-z0-9 -]{0,8}"', fullmatch=True),
    "_NL": st.sampled_from(["\n", "\n    ", "\n  ", "\n\t", "  # c\n"]),
    "TAKE_OFF": st.sampled_from(["take-off", "takeoff", "take off"]),
    "COMMENT": st.just("# note"),
    "LENGTH_UNIT": st.sampled_from(["m", "cm"]),
    "TIME_UNIT": st.sampled_from(["s", "min"]),
    "ANGLE_UNIT": st.sampled_from(["deg", "rad"]),
    "SPEED_UNIT": st.just("m/s"),
}


def _token(name: str):
    if name in _REGEX_SAMPLES:
        return _REGEX_SAMPLES[name]
    return st.just(_TERMS[name])


_token_names = sorted(n for n in _TERMS if not n.startswith("__"))
tokens = st.sampled_from(_token_names).flatmap(_token)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(tokens, max_size=30))
def test_random_token_sequences_parse_or_fail_located(seq):
    text = " ".join(seq)
    program, diags = parse(text, "gen.imav")
    assert (program is None) == bool(diags)
    assert_located(diags, text)
    result = compile_mission(text, arena=ARENA)  # the checks never raise either
    assert_located(result.diagnostics, text)


@settings(max_examples=100, deadline=None)
@given(st.text(max_size=200))
def test_arbitrary_text_never_raises(text):
    result = compile_mission(text, arena=ARENA)
    assert_located(result.diagnostics, text)


# ---------------------------------------------------------------------------------------------
# mutations of the real mission, through the CLI


def _mutate(lines: list[str], data) -> str:
    lines = list(lines)
    for _ in range(data.draw(st.integers(1, 4), label="n_mutations")):
        op = data.draw(
            st.sampled_from(["delete", "duplicate", "swap", "flip", "number", "indent"]), label="op"
        )
        i = data.draw(st.integers(0, len(lines) - 1), label="line")
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = data.draw(st.integers(0, len(lines) - 1), label="other")
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "flip" and lines[i]:
            k = data.draw(st.integers(0, len(lines[i]) - 1), label="col")
            ch = data.draw(st.characters(codec="utf-8", exclude_categories=("Cs",)), label="char")
            lines[i] = lines[i][:k] + ch + lines[i][k + 1 :]
        elif op == "number":
            numbers_in = list(re.finditer(r"-?\d+(\.\d+)?", lines[i]))
            if numbers_in:
                m = data.draw(st.sampled_from(numbers_in), label="which")
                new = data.draw(
                    st.sampled_from(
                        [
                            "1e400",
                            "-1e400",
                            "nan",
                            "inf",
                            "0",
                            "-0",
                            "1e-400",
                            "99999999",
                            "9" * 400,
                        ]
                    )
                )
                lines[i] = lines[i][: m.start()] + new + lines[i][m.end() :]
        elif op == "indent":
            lines[i] = data.draw(st.sampled_from(["  ", "\t", "      "])) + lines[i]
        if not lines:
            lines = [""]
    return "\n".join(lines)


_TMP = Path(tempfile.mkdtemp(prefix="imav-mutations-"))


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutations_exit_0_or_1_with_located_diagnostics(data):
    text = _mutate(MISSION_LINES, data)
    path = _TMP / "mutated.imav"
    path.write_text(text, encoding="utf-8")
    result = runner.invoke(
        app, ["validate", str(path), "--arena", str(ROOT / "arenas" / "imav2013.toml")]
    )
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert result.exit_code in (0, 1), result.output
    assert "Traceback" not in result.output
    if result.exit_code == 1:
        assert LOCATED.search(result.output), result.output
    else:
        assert "valid" in result.output


def test_flipped_bytes_through_the_cli():
    """Byte-level corruption (invalid UTF-8) is a located finding too, exit 1."""
    raw = (ROOT / "missions" / "imav2013.imav").read_bytes()
    path = _TMP / "bytes.imav"
    for k in (0, 100, 700, len(raw) - 2):
        path.write_bytes(raw[:k] + b"\xc3\x28" + raw[k + 1 :])
        result = runner.invoke(
            app, ["validate", str(path), "--arena", str(ROOT / "arenas" / "imav2013.toml")]
        )
        assert result.exit_code == 1 and "error[E003]" in result.output


def test_text_that_looks_like_a_file_name_is_still_text():
    # found by hypothesis in CI: the str ".imav" was read as a path and raised
    result = compile_mission(".imav", arena=ARENA)
    assert not result.valid and all(d.span is not None for d in result.diagnostics)
