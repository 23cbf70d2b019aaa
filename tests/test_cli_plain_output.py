"""Plain output where no terminal reads it: through pipes no command writes an escape code
(colour, bold, progress bar, spinner), `--json` is one JSON document on stdout, and NO_COLOR
(https://no-color.org) removes the colour on a terminal. The controls: FORCE_COLOR and a real
pseudo-terminal do give colour, so each check could fail."""

from __future__ import annotations

import json
import os
import pty
import re
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 1800  # hang catchers only: a sim run after a kernel change compiles them cold (minutes)
MISSION = str(ROOT / "examples" / "short.imav")
BROKEN = str(ROOT / "examples" / "broken" / "unknown_pole.imav")
ARENA = str(ROOT / "arenas" / "imav2013.toml")
_SGR = re.compile(rb"\x1b\[([0-9;]*)m")


def _env(**extra: str) -> dict[str, str]:
    """The caller's environment without any colour preference, plus ``extra``."""
    env = {
        k: v
        for k, v in os.environ.items()
        if k
        not in {"NO_COLOR", "FORCE_COLOR", "CLICOLOR_FORCE", "TTY_COMPATIBLE", "TTY_INTERACTIVE"}
    }
    return {**env, "PYTHONPATH": str(ROOT), "TERM": "xterm-256color", **extra}


def _argv(*args: str) -> list[str]:
    return [
        sys.executable,
        "-c",
        "from imavctl.cli.main import app; app(prog_name='imavctl')",
        *args,
    ]


def _piped(cwd: Path, *args: str, **env: str) -> subprocess.CompletedProcess[bytes]:
    return subprocess.run(
        _argv(*args), capture_output=True, env=_env(**env), cwd=cwd, timeout=HANG_S, check=False
    )


def _in_a_terminal(cwd: Path, *args: str, **env: str) -> tuple[int, bytes]:
    """Run with stdin, stdout and stderr on a pseudo-terminal; its exit code and all it wrote."""
    master, slave = pty.openpty()
    child = subprocess.Popen(
        _argv(*args), stdin=slave, stdout=slave, stderr=slave, env=_env(**env), cwd=cwd
    )
    os.close(slave)
    out = b""
    deadline = time.monotonic() + HANG_S
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # EIO: the child closed the terminal
                    break
                if not chunk:
                    break
                out += chunk
            elif child.poll() is not None:
                break
        return child.wait(HANG_S), out
    finally:
        os.close(master)
        if child.poll() is None:
            child.kill()


def _colours(text: bytes) -> list[bytes]:
    """The SGR escape sequences of ``text`` that set a foreground or background colour."""
    found = []
    for match in _SGR.finditer(text):
        codes = [int(c) for c in match.group(1).split(b";") if c]
        if any(30 <= c <= 49 or 90 <= c <= 107 for c in codes):
            found.append(match.group(0))
    return found


# (arguments, exit code): the main commands, their error paths (coloured on a terminal) included
PLAIN = [
    (("--version",), 0),
    (("arenas",), 0),
    (("validate", BROKEN), 1),
    (("plan", "--arena", ARENA, "--from", "1.2,3.2", "--to", "1,1"), 2),
    (("sim", MISSION, "--duration", "2", "--out", "run"), 1),
]
JSON = [
    (("validate", MISSION, "--json"), 0),
    (("plan", "--arena", ARENA, "--from", "6.8,-3.5", "--to", "1.2,-3.0", "--json"), 0),
    (("arenas", "--json"), 0),
    (("sim", MISSION, "--duration", "2", "--json", "--out", "run"), 1),
    (("sweep", MISSION, "--drones", "1", "--seeds", "1", "--duration", "2", "--json"), 0),
]
BAR = "\u2501".encode()  # the heavy line rich draws progress bars with (on stderr)


def _ids(cases: list[tuple[tuple[str, ...], int]]) -> list[str]:
    return [" ".join(Path(a).name if "/" in a else a for a in args) for args, _ in cases]


@pytest.mark.parametrize(("args", "code"), PLAIN + JSON, ids=_ids(PLAIN + JSON))
def test_no_escape_codes_through_pipes_and_json_alone_on_stdout(tmp_path, args, code):
    done = _piped(tmp_path, *args)
    assert done.returncode == code, done.stderr.decode()
    assert done.stdout.strip() or done.stderr.strip()
    assert b"\x1b" not in done.stdout, done.stdout[:2000]
    assert b"\x1b" not in done.stderr, done.stderr[:2000]
    assert b"Traceback" not in done.stderr, done.stderr.decode()
    assert BAR not in done.stderr, done.stderr.decode()  # no progress bar drawn at the end
    if args[0] == "sweep":  # progress as plain lines instead
        assert b"sweep: 1/1 runs done" in done.stderr.splitlines(), done.stderr.decode()
    if "--json" in args:
        json.loads(done.stdout)  # nothing else on stdout: verdicts and diagnostics go to stderr
        if args[0] == "sim":
            assert done.stderr.decode().startswith("FAILED: drone 1:"), done.stderr.decode()


def test_colour_is_forced_or_on_a_terminal_and_no_color_removes_it(tmp_path):
    forced = _piped(tmp_path, "validate", BROKEN, FORCE_COLOR="1")
    assert forced.returncode == 1
    assert _colours(forced.stderr), forced.stderr[:2000]  # the control: FORCE_COLOR colours

    code, shown = _in_a_terminal(tmp_path, "validate", BROKEN)
    assert code == 1
    assert _colours(shown), shown[:2000]  # the control: a terminal gets colour

    code, plain = _in_a_terminal(tmp_path, "validate", BROKEN, NO_COLOR="1")
    assert code == 1
    assert b"error" in plain and not _colours(plain), plain[:2000]
