"""`imavctl sweep` on Dask: a LocalCluster of two workers and real `dask scheduler` / `dask
worker` processes on 127.0.0.1 give the local run's table run for run; a second invocation
skips every run; a failing run is recorded and the sweep goes on. Short runs (--duration)."""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from imavctl.runtime.sweep import make_tasks, run_sweep

distributed = pytest.importorskip("distributed")

DURATION_S = 8.0  # simulated: enough to take off and start the first leg


def _tasks(root: Path):
    mission = (root / "examples" / "short.imav").read_text()
    arena = (root / "arenas" / "imav2013.toml").read_text()
    good = make_tasks(mission, arena, [("offline grace", ["5", "20"])], [1, 2], 1, 15.0, DURATION_S)
    # out of the language's range: fails when the run starts, on the worker
    bad = make_tasks(mission, arena, [("cruise speed", ["99"])], [1], 1, 15.0, DURATION_S)
    return good + bad


@pytest.fixture(scope="module")
def local_rows(root, tmp_path_factory):
    from imavctl.jit import warm_up

    warm_up()
    rows, skipped = run_sweep(_tasks(root), tmp_path_factory.mktemp("local"), jobs=1)
    assert skipped == 0
    return rows


@pytest.mark.slow
def test_a_local_cluster_of_two_workers_gives_the_local_table(root, tmp_path, local_rows):
    assert [r["status"] for r in local_rows] == ["ok"] * 4 + ["failed"]
    assert "E206" in local_rows[-1]["error"]
    # ":0": the dashboard on an OS-chosen port (None still binds 8787, shared with other runs)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=":0"
    ) as cluster:
        seen = []
        rows, skipped = run_sweep(
            _tasks(root),
            tmp_path,
            scheduler=cluster.scheduler_address,
            progress=lambda *a: seen.append(a),
        )
        assert skipped == 0 and rows == local_rows
        assert seen[-1] == (5, 5, 0)
        again, skipped = run_sweep(_tasks(root), tmp_path, scheduler=cluster.scheduler_address)
        assert skipped == 4 and again == local_rows  # the failed run was tried again


def _wait_for(path: Path, text: str, proc: subprocess.Popen, deadline_s: float = 300.0) -> str:
    """The first line of ``path`` containing ``text`` (the deadline only catches a hang)."""
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        assert proc.poll() is None, path.read_text()
        for line in path.read_text().splitlines():
            if text in line:
                return line
        time.sleep(0.2)
    raise AssertionError(f"no {text!r} in {path}: {path.read_text()}")


@pytest.mark.slow
@pytest.mark.process
def test_real_scheduler_and_worker_processes_give_the_local_table(root, tmp_path):
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    assert dask, "the dask command comes with dask[distributed]"
    env = dict(os.environ, PYTHONPATH=str(root))
    procs: list[subprocess.Popen] = []
    try:
        log = tmp_path / "scheduler.log"
        with log.open("w") as fh:
            procs.append(
                subprocess.Popen(
                    [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
            )
        # the OS picked the port; the scheduler says which
        address = _wait_for(log, "Scheduler at:", procs[0]).split("Scheduler at:")[1].strip()
        assert address.startswith("tcp://127.0.0.1:")
        for i in range(2):
            with (tmp_path / f"worker{i}.log").open("w") as fh:
                procs.append(
                    subprocess.Popen(
                        [
                            dask,
                            "worker",
                            address,
                            "--nthreads",
                            "1",
                            "--no-dashboard",
                            "--host",
                            "127.0.0.1",
                        ],
                        stdout=fh,
                        stderr=subprocess.STDOUT,
                        env=env,
                    )
                )
        with distributed.Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=300)

        def sweep(*extra: str) -> dict:
            cmd = [
                sys.executable,
                "-m",
                "imavctl.cli.main",
                "sweep",
                "examples/short.imav",
                "--drones",
                "1..2",
                "--seeds",
                "1",
                "--param",
                "offline grace=5,20",
                "--duration",
                str(DURATION_S),
                "--json",
                *extra,
            ]
            done = subprocess.run(
                cmd, cwd=root, env=env, capture_output=True, text=True, timeout=1800
            )
            assert done.returncode == 0, done.stderr
            return json.loads(done.stdout)

        out = tmp_path / "cluster"
        first = sweep("--scheduler", address, "--out", str(out))
        local = sweep("--jobs", "1", "--out", str(tmp_path / "local"))
        assert (first["runs"], first["skipped"], first["failed"]) == (4, 0, 0)
        runs = json.loads((out / "sweep_runs.json").read_text())["runs"]
        assert runs == json.loads((tmp_path / "local" / "sweep_runs.json").read_text())["runs"]
        assert first["summary"] == local["summary"]
        # the scheduler address may come from the environment too
        env["DASK_SCHEDULER_ADDRESS"] = address
        second = sweep("--out", str(out))
        assert (second["runs"], second["skipped"]) == (4, 4)
        assert json.loads((out / "sweep_runs.json").read_text())["runs"] == runs
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
