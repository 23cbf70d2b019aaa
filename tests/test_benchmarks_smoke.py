"""Smoke test of the benchmark harness: each benchmark runs at trivial sizes and returns its keys.

No timing assertions (speed is what the harness reports, not what tests check)."""

import math

import numpy as np

from benchmarks import __main__ as cli
from benchmarks import bench_estimators, bench_sim, bench_zenoh, percentile
from imavctl.arena import load_arena
from imavctl.arena.geometry import obstacles_from_arena

ARENA = bench_sim.ROOT / "arenas" / "imav2013.toml"


def test_bench_pads_for_30_drones_are_apart_and_free():
    arena = load_arena(ARENA)
    assert bench_sim.arena_with_pads(arena, 8) is arena  # the file's 8 pads are used as they are
    big = bench_sim.arena_with_pads(arena, 30)
    xy = np.array([(p.x, p.y) for p in big.pads])
    assert len(xy) == 30
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(30) * 99
    assert d.min() >= 1.6 - 1e-9
    assert obstacles_from_arena(big).clearance(xy).min() > big.drone.inflation_radius_m


def test_sim_child_reports_rates_and_memory():
    from imavctl.jit import warm_up

    warm_up()  # compile (or load) the kernels here, so the child loads them from the cache
    # the child's limit only catches a hang: a cold, loaded CI machine is slow, never stuck
    r = bench_sim.run_child(
        {"drones": 2, "duration_s": 0.5, "core": bench_sim.default_core()}, timeout_s=900
    )
    assert "error" not in r, r.get("error")
    assert r["drones"] == 2 and abs(r["sim_time_s"] - 0.5) < 0.01
    for k in ("rtf", "rtf_cpu", "roadmap_build_s", "peak_rss_mb", "wall_s", "cpu_s"):
        assert isinstance(r[k], float) and r[k] > 0, k
    assert r["peak_rss_mb"] > 20  # an interpreter with numpy is never smaller
    assert r["launched"] == 1  # stagger 1 s: the second drone starts at t = 1 s


def test_estimators_and_zenoh_keys():
    r = bench_estimators.run(quick=True)
    for k in ("ekf_step_us", "localization_update_us", "marker_sensor_us_per_frame"):
        assert r[k] > 0, k
    assert len(r["localization_markers"]) == 3 and r["localization_markers_accepted"]
    z = bench_zenoh.run(count=20)
    assert "zenoh_error" not in z, z
    assert z["zenoh_pose_latency_ms_received"] == 20
    assert 0 < z["zenoh_pose_latency_ms_p50"] <= z["zenoh_pose_latency_ms_p99"]


def test_targets_report_pass_miss_and_na():
    doc = {
        "sim_rtf": {"5": 55.0, "30": 5.0},
        "sim_rtf_cpu": {"5": 60.0, "30": 15.0},
        "replan_ms_p99": 2.0,
    }
    by_key = {t["key"]: t for t in cli.targets(doc)}
    assert by_key["sim_rtf.5"]["result"] == "pass"
    assert (
        by_key["sim_rtf.30"]["result"] == "miss"
        and by_key["sim_rtf.30"]["result_cpu_time"] == "pass"
    )
    assert by_key["replan_ms_p99"]["result"] == "pass"
    assert by_key["zenoh_pose_latency_ms_p99"]["result"] == "n/a"
    assert percentile([1.0, 2.0, 3.0, 4.0], 50) == 2.5
    assert math.isclose(percentile(list(range(101)), 99), 99.0)


def test_inputs_benchmark_validates_the_whole_big_mission(monkeypatch):
    from benchmarks import bench_inputs

    monkeypatch.setattr(bench_inputs, "MISSION_BYTES", 20_000)
    r = bench_inputs.run(quick=True)
    assert 19_000 < r["validate_5mb_bytes"] <= 20_000
    assert r["validate_5mb_rc"] == 1  # the battery error: every stage ran
    assert r["validate_5mb_outcome"] == "big.imav: 1 error, 0 warnings"
    assert r["validate_5mb_cpu_s"] > 0 and r["validate_5mb_s"] > 0


def test_startup_benchmark_keys(tmp_path, monkeypatch):
    from benchmarks import bench_startup

    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(bench_startup, "REPEATS", 1)
    r = bench_startup.run(quick=True, first_run=False)
    for k in ("cli_help_s", "cli_help_cpu_s", "cli_validate_s", "cli_validate_cpu_s"):
        assert isinstance(r[k], float) and r[k] > 0, k
    assert r["startup_runs"]["help"]["rc"] == 0 and r["startup_runs"]["validate"]["rc"] == 0


def test_table_shows_targets_and_the_baseline_next_to_each_value():
    doc = {
        "quick": True,
        "started_utc": "now",
        "git_commit": "new",
        "machine": {
            "cpu_model": "cpu",
            "cores": 2,
            "python": "3",
            "numpy": "2",
            "load_avg_1min": 0,
        },
        "cli_help_s": 0.2,
        "cli_help_cpu_s": 0.1,
        "sim_rtf": {"5": 60.0},
        "sim_rtf_cpu": {"5": 61.0},
        "sim7_peak_rss_mb": 230.0,
        "baseline": {"git_commit": "old", "cli_help_s": 1.0, "sim_rtf": {"5": 23.0}},
    }
    rows = {r[0]: r for r in cli.table_rows(doc)}
    assert rows["imavctl --help (fresh process)"][5] == "pass"
    assert rows["imavctl --help (fresh process)"][6].startswith("1")
    assert rows["sim 5 drones (one core)"][5] == "pass" and rows["sim 5 drones (one core)"][6]
    assert rows["peak RSS, 7-drone sim"][5] == "miss"
    text = cli.markdown_table(doc)
    assert "baseline: commit old" in text and "| baseline |" in text


def test_first_run_benchmark_installs_a_clean_copy(tmp_path):
    """The tree a fresh install gets: tracked and new files, none that git ignores (caches)."""
    import subprocess

    from benchmarks import bench_startup

    tree = tmp_path / "tree"
    (tree / "pkg" / "__pycache__").mkdir(parents=True)
    (tree / ".gitignore").write_text("__pycache__/\n")
    (tree / "pkg" / "a.py").write_text("a = 1\n")
    (tree / "pkg" / "__pycache__" / "a.f-1.py311.nbi").write_bytes(b"cache")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run([*git, "init", "-q"], cwd=tree, check=True)
    subprocess.run([*git, "add", "."], cwd=tree, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "a"], cwd=tree, check=True)
    (tree / "pkg" / "b.py").write_text("b = 1\n")  # not committed yet: a clone of the work tree
    copy = bench_startup.clean_copy(tree, tmp_path / "copy")
    files = sorted(p.relative_to(copy).as_posix() for p in copy.rglob("*") if p.is_file())
    assert files == [".gitignore", "pkg/a.py", "pkg/b.py"]
    log = "  imavctl build: kernels compiled in 27.5 s (numba 0.68.1, llvmlite 0.50.0, numpy 2.4.6)"
    assert float(bench_startup.COMPILED.search(log).group(1)) == 27.5
