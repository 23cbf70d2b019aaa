"""Shell completion: the script `imavctl --show-completion` prints, sourced in a real bash,
completes the sub-commands; file arguments fall back to the shell's file completion."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
HANG_S = 300  # hang catcher only


@pytest.fixture
def imavctl_bin(tmp_path: Path) -> Path:
    """A directory holding an `imavctl` launcher of this tree (the completion script calls the
    command by name, as an installed entry point is called)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    launcher = bin_dir / "imavctl"
    launcher.write_text(
        f"#!/bin/sh\nexec {sys.executable} -c "
        '\'from imavctl.cli.main import app; app(prog_name="imavctl")\' "$@"\n'
    )
    launcher.chmod(launcher.stat().st_mode | stat.S_IXUSR)
    return bin_dir


def _env(bin_dir: Path, **extra: str) -> dict[str, str]:
    return {
        **os.environ,
        "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        "PYTHONPATH": str(ROOT),
        **extra,
    }


def _imavctl(bin_dir: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_dir / "imavctl"), *args],
        capture_output=True,
        text=True,
        env=_env(bin_dir, **env),
        timeout=HANG_S,
        check=False,
    )


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_the_bash_script_completes_subcommands_and_leaves_files_to_bash(imavctl_bin, tmp_path):
    # --show-completion SHELL (shell detection off: the test's parent need not be a shell)
    shown = _imavctl(
        imavctl_bin, "--show-completion", "bash", _TYPER_COMPLETE_TEST_DISABLE_SHELL_DETECTION="1"
    )
    assert shown.returncode == 0, shown.stderr
    assert "complete -o default -F _imavctl_completion imavctl" in shown.stdout
    script = tmp_path / "imavctl.bash"
    script.write_text(shown.stdout)
    probe = (
        f"source {script}\n"
        "COMP_WORDS=(imavctl va); COMP_CWORD=1; _imavctl_completion imavctl\n"
        'echo "sub: ${COMPREPLY[*]}"\n'
        "COMP_WORDS=(imavctl validate exa); COMP_CWORD=2; _imavctl_completion imavctl\n"
        'echo "file: ${#COMPREPLY[@]}"\n'
    )
    done = subprocess.run(
        ["bash", "--norc", "--noprofile", "-c", probe],
        capture_output=True,
        text=True,
        env=_env(imavctl_bin),
        timeout=HANG_S,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert "sub: validate" in lines, done.stdout + done.stderr
    # no candidates of its own for a file argument: `-o default` gives bash's file names
    assert "file: 0" in lines, done.stdout + done.stderr


def test_zsh_is_told_to_complete_file_names_for_a_mission(imavctl_bin):
    done = _imavctl(
        imavctl_bin, _IMAVCTL_COMPLETE="complete_zsh", _TYPER_COMPLETE_ARGS="imavctl validate exa"
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "_files"
