"""The live Foxglove sink of a recording process: the port the OS chose is written for the
launcher to read, a busy port is a clear usage error, and `run --foxglove` without a recording
is refused before anything starts."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("foxglove")

from imavctl.cli.main import app
from imavctl.errors import UsageError
from imavctl.record.live import FoxgloveSink, open_live_sink, read_live_url


def test_the_ready_file_names_the_port_the_os_chose(tmp_path):
    ready = tmp_path / "foxglove.ready"
    assert read_live_url(ready) is None  # before the child has written it
    sink = open_live_sink("127.0.0.1:0", ready)
    assert sink is not None
    try:
        assert sink.port > 0
        assert read_live_url(ready) == f"ws://127.0.0.1:{sink.port}" == sink.url
        assert json.loads(ready.read_text()) == {"url": sink.url}
        assert not list(tmp_path.glob("*.partial"))
    finally:
        sink.close()
    assert open_live_sink(None, ready) is None


def test_a_busy_port_is_a_usage_error_naming_it():
    first = FoxgloveSink("127.0.0.1", 0)
    try:
        with pytest.raises(UsageError, match=f"cannot serve Foxglove on 127.0.0.1:{first.port}"):
            FoxgloveSink("127.0.0.1", first.port)
    finally:
        first.close()


def test_run_foxglove_without_a_recording_is_refused_before_anything_runs(root, tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(
        app,
        [
            "run",
            str(root / "examples" / "short.imav"),
            "--foxglove",
            "--no-record",
            "--out",
            str(out),
        ],
    )
    assert result.exit_code == 2, result.output
    assert "--no-record and --foxglove conflict" in result.output
    assert "Traceback" not in result.output
    assert not out.exists()
