"""Start-up of everyday commands: the on-disk caches (roadmap, leg checks, knowledge replay) hit,
miss when their inputs change and survive a damaged or unwritable cache; `imavctl --help` and a
cached `validate` import neither numba nor OpenCV. No timing assertions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from imavctl import cache
from imavctl.arena import load_arena
from imavctl.dsl import knowledge
from imavctl.dsl.compiler import compile_mission
from imavctl.planning import reachability, roadmap
from imavctl.planning.roadmap import RoadmapConfig, build_roadmap, get_roadmap

ROOT = Path(__file__).resolve().parents[1]
ARENA = ROOT / "arenas" / "imav2013.toml"
MISSION = ROOT / "missions" / "imav2013.imav"
HANG_S = 600  # hang catcher only: a cold machine compiles kernels
# coarse settings: a build costs a fraction of the default one
SMALL = RoadmapConfig(spacing_m=0.9, k_neighbours=6, landmarks=2, window_nodes=False)


@pytest.fixture
def cache_root(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(root))
    monkeypatch.setattr(roadmap, "_CACHE", {})
    monkeypatch.setattr(reachability, "_LEG_MEMOS", {})
    return root


def _builds(monkeypatch) -> list[str]:
    """Record every real build (the cache's misses)."""
    calls: list[str] = []

    def counting(arena, config=None):
        calls.append(arena.name)
        return build_roadmap(arena, config)

    monkeypatch.setattr(roadmap, "build_roadmap", counting)
    return calls


def _same_roadmap(a, b) -> None:
    for name in roadmap._ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name
    assert a.adjacency == b.adjacency and a.nodes_list == b.nodes_list
    assert (a.inflation_m, a.bounds) == (b.inflation_m, b.bounds)


def test_roadmap_cache_hits_and_misses_on_a_changed_arena_or_config(cache_root, monkeypatch):
    builds = _builds(monkeypatch)
    arena = load_arena(ARENA)
    first = get_roadmap(arena, SMALL)
    assert builds == ["imav2013"] and len(list((cache_root / "roadmap").glob("*.npz"))) == 1
    monkeypatch.setattr(roadmap, "_CACHE", {})  # a new process: only the disk is left
    again = get_roadmap(arena, SMALL)
    assert builds == ["imav2013"], "the stored roadmap was not used"
    _same_roadmap(first, again)
    _same_roadmap(again, build_roadmap(arena, SMALL))
    # another planner setting, another arena content: rebuilt, each under its own key
    get_roadmap(arena, SMALL.model_copy(update={"seed": 3}))
    moved = arena.model_copy(
        update={"drone": arena.drone.model_copy(update={"safety_margin_m": 0.2})}
    )
    get_roadmap(moved, SMALL)
    assert len(builds) == 3 and len(list((cache_root / "roadmap").glob("*.npz"))) == 3


def test_roadmap_cache_key_follows_the_code_that_builds_it(cache_root, monkeypatch):
    arena = load_arena(ARENA)
    key = roadmap.disk_key(arena, SMALL)
    monkeypatch.setattr(cache, "code_digest", lambda *files: "edited source")
    monkeypatch.setattr(roadmap, "code_digest", cache.code_digest)
    assert roadmap.disk_key(arena, SMALL) != key


def test_a_corrupt_or_unwritable_roadmap_cache_is_rebuilt_never_an_error(
    cache_root, monkeypatch, tmp_path
):
    builds = _builds(monkeypatch)
    arena = load_arena(ARENA)
    reference = get_roadmap(arena, SMALL)
    (path,) = (cache_root / "roadmap").glob("*.npz")
    for damage in (b"", b"not a zip file", path.read_bytes()[:5000]):
        path.write_bytes(damage)
        monkeypatch.setattr(roadmap, "_CACHE", {})
        _same_roadmap(get_roadmap(arena, SMALL), reference)
    assert len(builds) == 4
    monkeypatch.setattr(roadmap, "_CACHE", {})
    _same_roadmap(get_roadmap(arena, SMALL), reference)  # the last rebuild was stored again
    assert len(builds) == 4
    blocker = tmp_path / "a-file"
    blocker.write_text("the cache directory cannot be created under a file")
    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(blocker))
    monkeypatch.setattr(roadmap, "_CACHE", {})
    _same_roadmap(get_roadmap(arena, SMALL), reference)
    assert len(builds) == 5


def _diagnostics(result) -> list[dict]:
    return [d.to_dict() for d in result.diagnostics]


def test_validate_analyses_are_cached_per_mission_content(cache_root, monkeypatch, tmp_path):
    mission = tmp_path / "lap.imav"
    source = MISSION.read_text()
    mission.write_text(source)
    arena_file = ARENA
    cold = compile_mission(mission, arena_path=arena_file)
    assert cold.valid
    assert list((cache_root / "knowledge").glob("*.pickle"))
    assert list((cache_root / "legs").glob("*.json"))

    def refuse(*args, **kwargs):
        raise AssertionError("recomputed although cached")

    monkeypatch.setattr(reachability, "_LEG_MEMOS", {})
    monkeypatch.setattr(reachability, "_check_leg", refuse)
    monkeypatch.setattr(knowledge.KnowledgeReplay, "run", refuse)
    warm = compile_mission(mission, arena_path=arena_file)
    assert _diagnostics(warm) == _diagnostics(cold) and warm.valid
    # an edited mission is replayed again (here: a shorter lap budget changes the compiled graph)
    mission.write_text(source.replace("laps for 5 min:", "laps for 4 min:", 1))
    assert "laps for 4 min:" in mission.read_text()
    with pytest.raises(AssertionError, match="recomputed"):
        compile_mission(mission, arena_path=arena_file)


def test_a_damaged_analysis_cache_entry_is_recomputed(cache_root, tmp_path):
    cold = compile_mission(MISSION)
    for path in (cache_root / "legs").glob("*"):
        doc = json.loads(path.read_text())
        doc["value"] = {k: [1] for k in doc["value"]}
        path.write_text(json.dumps(doc))
    (entry,) = (cache_root / "knowledge").glob("*.pickle")
    key = entry.stem
    cache.write_pickle("knowledge", key, [["E999"]])  # readable, but not findings
    reachability._LEG_MEMOS.clear()
    assert _diagnostics(compile_mission(MISSION)) == _diagnostics(cold)
    entry.write_bytes(b"not a pickle")  # unreadable
    assert _diagnostics(compile_mission(MISSION)) == _diagnostics(cold)
    (cache_root / "knowledge").rename(tmp_path / "gone")
    (cache_root / "knowledge").write_text("a file where the directory was")  # unwritable
    assert _diagnostics(compile_mission(MISSION)) == _diagnostics(cold)


def test_aruco_dictionary_constant_is_opencvs():
    import cv2

    from imavctl.platform.camera import ARUCO_DICTIONARY

    assert cv2.aruco.DICT_ARUCO_ORIGINAL == ARUCO_DICTIONARY


def _modules_after(args: list[str], env: dict[str, str]) -> set[str]:
    code = (
        "import sys\n"
        "from imavctl.cli.main import app\n"
        "try:\n"
        f"    app({args!r}, prog_name='imavctl')\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "print('MODULES', ' '.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
        timeout=HANG_S,
        check=True,
    ).stdout
    line = next(x for x in out.splitlines() if x.startswith("MODULES "))
    return set(line.split()[1:])


@pytest.mark.process
def test_help_and_a_cached_validate_import_neither_numba_nor_opencv(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "IMAVCTL_CACHE_DIR": str(tmp_path / "c")}
    help_modules = _modules_after(["--help"], env)
    assert not {"numba", "cv2", "numpy", "zenoh", "casadi"} & help_modules
    assert "imavctl.cli.validate" not in help_modules  # no command module for the listing
    first = _modules_after(["validate", str(MISSION)], env)  # fills the caches
    assert "numba" in first  # the analysis ran: its kernels were needed
    cached = _modules_after(["validate", str(MISSION)], env)
    assert not {"numba", "cv2", "zenoh", "casadi", "lark"} & cached  # the parse is cached too
    assert "imavctl.cli.sim" not in cached and "imavctl.runtime" not in cached
