"""The layer contract at run time: what importing the agent (or the language, or the planner) loads.

``lint-imports`` checks the static imports (pyproject.toml); this checks the modules a fresh
interpreter really holds afterwards, lazy imports included.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

FORBIDDEN = ("imavctl.sim", "imavctl.runtime", "imavctl.analysis", "imavctl.cli")


@pytest.mark.process
@pytest.mark.parametrize(
    "module", ["imavctl.agent.agent", "imavctl.dsl.compiler", "imavctl.planning"]
)
def test_importing_loads_no_simulator_or_runner(module):
    code = f"import json, sys, {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert module in loaded
    offending = [m for m in loaded if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert offending == []
