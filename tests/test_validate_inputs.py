"""Input hygiene of `imavctl validate`: regular files only, bounded sizes and messages, ASCII
numbers, durations that cannot overflow."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.dsl.compiler import compile_mission
from imavctl.dsl.diagnostics import EXCERPT_CHARS
from imavctl.errors import UsageError
from imavctl.inputs import read_input_file

runner = CliRunner()
HEAD = 'mission "m" in arena "imav2013"\n'


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_a_fifo_exits_2_at_once(tmp_path):
    fifo = tmp_path / "m.imav"
    os.mkfifo(fifo)
    res = runner.invoke(app, ["validate", str(fifo)])
    assert res.exit_code == 2 and "FIFO" in res.stderr


@pytest.mark.parametrize("path", ["/dev/zero", "/dev/null"])
def test_a_device_exits_2(path):
    if not Path(path).exists():
        pytest.skip("no such device")
    res = runner.invoke(app, ["validate", path])
    assert res.exit_code == 2 and "device" in res.stderr


def test_a_directory_exits_2(tmp_path):
    res = runner.invoke(app, ["validate", str(tmp_path)])
    assert res.exit_code == 2 and "directory" in res.stderr


def test_size_limit(tmp_path):
    big = tmp_path / "big.imav"
    big.write_bytes(b"#" * 101)
    with pytest.raises(UsageError, match="too large"):
        read_input_file(big, "mission file", max_bytes=100)
    assert read_input_file(big, "mission file", max_bytes=101) == b"#" * 101


def test_messages_quote_a_bounded_excerpt(imav_arena):
    name = "x" * 100_000
    number = "9" * 100_000
    text = HEAD + f"take-off\ngoto {name}\nhover {number}e9999 s\nland\n"
    result = compile_mission(text, arena=imav_arena)
    assert {d.code for d in result.errors} == {"E104", "E201"}
    for d in result.diagnostics:
        assert len(d.message) < 200 + EXCERPT_CHARS and len(d.hint or "") < 400


@pytest.mark.parametrize("digits", ["\uff11.\uff15", "1.\uff15", "\u0661"])
def test_numbers_are_ascii(imav_arena, digits):
    result = compile_mission(HEAD + f"take-off\ngoto ({digits}, -1.5)\nland\n", arena=imav_arena)
    assert not result.valid
    first = result.errors[0]
    assert first.code == "E001" and first.span is not None and first.span.line == 3
    assert "ASCII" in (first.hint or "")


def test_durations_that_overflow_together_are_one_error(imav_arena):
    text = HEAD + "take-off\n" + "hover 1e306 min\n" * 3 + "land\n"
    result = compile_mission(text, arena=imav_arena)
    assert [d.code for d in result.errors] == ["E207"]
    assert result.errors[0].span.line == 3


@pytest.mark.parametrize(
    ("line", "hint"),
    [
        ("hover 5 sec", "did you mean 's'?"),
        ("goto (1.8, -1.5) facing 90 degrees", "did you mean 'deg'?"),
        ("hover 1 h", "60 min"),
        ("goto (1.8, -1.5) faceing 90 deg", "did you mean 'facing'?"),
    ],
)
def test_did_you_mean_for_units_and_keywords(imav_arena, line, hint):
    result = compile_mission(HEAD + f"take-off\n{line}\nland\n", arena=imav_arena)
    assert result.errors[0].code == "E001" and hint in (result.errors[0].hint or "")
