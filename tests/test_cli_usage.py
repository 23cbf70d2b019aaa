"""Usage errors and conflicts of the CLI: refused before anything runs, exit 2, no traceback."""

import pytest
from typer.testing import CliRunner

from imavctl import __version__
from imavctl.cli.main import app

runner = CliRunner()


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if a simulation starts: these errors must be found before."""

    def refuse(*_args, **_kwargs):
        raise AssertionError("the simulation started")

    monkeypatch.setattr("imavctl.runtime.lockstep.run_simulation", refuse)
    monkeypatch.setattr("imavctl.jit.prepare_kernels", refuse)


def _usage_error(result, needle):
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


@pytest.mark.parametrize("command", ["sim", "run"])
def test_a_negative_seed_is_a_usage_error_and_leaves_no_run_folder(
    root, tmp_path, command, no_simulation
):
    out = tmp_path / "run"
    result = runner.invoke(
        app, [command, str(root / "examples" / "short.imav"), "--seed", "-1", "--out", str(out)]
    )
    _usage_error(result, "--seed")
    assert not out.exists()


@pytest.mark.parametrize("command", ["sim", "run"])
def test_out_naming_an_existing_file_is_a_usage_error(root, tmp_path, command, no_simulation):
    existing = tmp_path / "notes.txt"
    existing.write_text("keep me\n")
    result = runner.invoke(
        app, [command, str(root / "examples" / "short.imav"), "--out", str(existing)]
    )
    _usage_error(result, "is not a directory")
    assert existing.read_text() == "keep me\n"


def test_no_record_with_report_is_refused_before_the_simulation(root, tmp_path, no_simulation):
    out = tmp_path / "run"
    result = runner.invoke(
        app,
        [
            "sim",
            str(root / "examples" / "short.imav"),
            "--no-record",
            "--report",
            "--out",
            str(out),
        ],
    )
    _usage_error(result, "--no-record and --report conflict")
    assert "interrupted" not in result.output
    assert not out.exists()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"imavctl {__version__}"


def test_help_at_80_columns_is_wrapped_not_cut():
    result = runner.invoke(app, ["sim", "--help"], env={"COLUMNS": "80"}, terminal_width=80)
    assert result.exit_code == 0
    lines = result.output.splitlines()
    assert max(len(line) for line in lines) <= 80
    text = " ".join(result.output.split())
    assert "…" not in text
    assert "runs/<mission>-s<seed>-n<drones>-<time>" in text
    assert "loss:P[@D]" in text  # brackets printed as written, not eaten as markup
    top = runner.invoke(app, ["--help"], env={"COLUMNS": "80"}, terminal_width=80)
    commands = top.output.split("Commands:", 1)[1]
    assert top.exit_code == 0 and "..." not in commands and "…" not in commands
    assert max(len(line) for line in top.output.splitlines()) <= 80


def test_an_arena_given_as_controller_profile_says_so_in_one_line(root, no_simulation):
    result = runner.invoke(
        app,
        [
            "sim",
            str(root / "examples" / "short.imav"),
            "--controller",
            str(root / "arenas" / "imav2013.toml"),
        ],
    )
    assert result.exit_code == 1, result.output
    assert "this is an arena file, not a controller profile" in result.output
    assert "unknown key" not in result.output
    assert len([line for line in result.output.splitlines() if "error" in line]) == 1


@pytest.mark.process
def test_an_agent_started_by_hand_says_what_it_waits_for(root):
    import subprocess
    import sys

    from imavctl.comms.zenoh_bus import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there: the agent waits
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "imavctl.cli.main",
            "agent",
            "--id",
            "2",
            "--mission",
            "examples/short.imav",
            "--connect",
            endpoint,
        ],
        cwd=root,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()  # printed before the agent opens its session
        assert f"agent 2: connecting to {endpoint}; waiting for the world clock" in line
        assert "imav/swarm/world/clock" in line and "--external 2" in line
    finally:
        proc.kill()
        proc.wait(timeout=60)


def test_the_readme_test_command_is_what_ci_runs(root):
    readme = (root / "README.md").read_text()
    after = readme.split("this is exactly what `.ci/run` runs", 1)[1]
    command = after.split("```bash\n", 1)[1].split("\n", 1)[0]
    assert command.startswith("rm -rf .venv && python3 -m venv .venv")  # a fresh install
    ci = (root / ".ci" / "run").read_text().splitlines()
    assert command in ci
