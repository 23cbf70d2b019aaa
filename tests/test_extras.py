"""A missing optional dependency names its extra (exit 2), never a traceback."""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from imavctl.cli.main import app
from imavctl.extras import MissingExtraError, require

ROOT = Path(__file__).resolve().parents[1]


def test_require_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi -> ImportError
    with pytest.raises(MissingExtraError) as info:
        require("casadi", "tune", "imavctl tune")
    assert info.value.hint == "pip install 'imavctl[tune]'"
    assert info.value.exit_code == 2
    assert require("json", "none", "x").__name__ == "json"


def test_tune_without_casadi_says_which_extra(monkeypatch):
    for name in [m for m in sys.modules if m == "casadi" or m.startswith("imavctl.tuning.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "casadi", None)
    result = CliRunner().invoke(app, ["tune"])
    assert result.exit_code == 2, result.output
    assert "pip install 'imavctl[tune]'" in result.output
    assert "Traceback" not in result.output


def test_the_core_does_not_need_the_extras_and_test_pulls_them_all():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    core = " ".join(project["dependencies"])
    extras = project["optional-dependencies"]
    for package in ["casadi", "djitellopy", "dask", "foxglove"]:
        assert package not in core
    assert "imavctl[all]" in extras["test"]
    assert set(extras) - {"all", "test"} <= set(
        extras["all"][0].split("[")[1].rstrip("]").split(",")
    )
