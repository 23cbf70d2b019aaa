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


@pytest.mark.process
def test_a_geometric_simulation_loads_neither_opencv_nor_zenoh(root):
    """OpenCV (~25 MB resident) is for rendered frames and real cameras, zenoh for ``run``: a
    simulation with the geometric camera (the default) has neither in memory."""
    code = (
        "import json, sys\n"
        "from imavctl.dsl.compiler import load_mission\n"
        "from imavctl.jit import warm_up\n"
        "from imavctl.runtime.lockstep import SimOptions, run_simulation\n"
        "graph, arena = load_mission('examples/lab_short.imav')\n"
        "warm_up()\n"
        "report = run_simulation(graph, arena, SimOptions(drones=1, seed=1, duration_s=3.0)).report\n"
        "print(json.dumps([report['sim_time_s'], sorted(sys.modules)]))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        timeout=1800,  # a hang catcher: warm_up may compile every kernel cold first
        cwd=root,
    )
    sim_time_s, loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert sim_time_s >= 3.0 and "imavctl.runtime.lockstep" in loaded
    assert not {"cv2", "zenoh"} & set(loaded)
