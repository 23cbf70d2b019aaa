"""imavctl/cache.py: bounded caches (eviction of the least recently used entries) and the parse
cache of the compiler (an unchanged mission is not parsed again)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from imavctl import cache
from imavctl.dsl import parser
from imavctl.dsl.compiler import compile_mission

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "imav2013.imav"


@pytest.fixture
def cache_root(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv("IMAVCTL_CACHE_DIR", str(root))
    return root


def _age(path: Path, seconds_ago: float) -> None:
    t = path.stat().st_mtime - seconds_ago
    os.utime(path, (t, t))


def test_a_kind_keeps_only_its_most_recently_used_entries(cache_root, monkeypatch):
    monkeypatch.setattr(cache, "MAX_ENTRIES", 4)
    for k in range(4):
        assert cache.write_json("t", f"k{k}", k)
        _age(cache_root / "t" / f"k{k}.json", 100 - k)  # k0 oldest
    assert cache.read_json("t", "k0") == 0  # a hit: k0 is now the most recently used
    assert cache.write_json("t", "k4", 4)  # one too many: the least recently used goes (k1)
    names = sorted(p.stem for p in (cache_root / "t").glob("*.json"))
    assert names == ["k0", "k2", "k3", "k4"]
    assert cache.read_json("t", "k1") is None  # evicted: a miss, never an error


def test_eviction_of_an_unreadable_directory_is_no_error(tmp_path):
    assert cache.evict(tmp_path / "missing") == 0


def test_pickle_entries_round_trip_and_damage_is_a_miss(cache_root):
    assert cache.write_pickle("p", "a", {"x": (1, 2.5)})
    assert cache.read_pickle("p", "a") == {"x": (1, 2.5)}
    assert cache.read_pickle("p", "b") is None
    (cache_root / "p" / "a.pickle").write_bytes(b"\x80\x05garbage")
    assert cache.read_pickle("p", "a") is None
    # an entry under another key's name (a renamed file) is not this key's
    assert cache.write_pickle("p", "c", 3)
    (cache_root / "p" / "c.pickle").rename(cache_root / "p" / "d.pickle")
    assert cache.read_pickle("p", "d") is None


def test_an_unchanged_mission_is_not_parsed_again(cache_root, monkeypatch, tmp_path):
    mission = tmp_path / "m.imav"
    source = MISSION.read_text()
    mission.write_text(source)
    cold = compile_mission(mission)
    assert cold.valid and list((cache_root / "ast").glob("*.pickle"))

    def refuse(*args, **kwargs):
        raise AssertionError("parsed although cached")

    real_parse = parser.parse
    monkeypatch.setattr(parser, "parse", refuse)
    warm = compile_mission(mission)
    assert [d.to_dict() for d in warm.diagnostics] == [d.to_dict() for d in cold.diagnostics]
    assert warm.graph == cold.graph
    # an edited mission is parsed again
    mission.write_text(source.replace("laps for 5 min:", "laps for 4 min:", 1))
    with pytest.raises(AssertionError, match="parsed although cached"):
        compile_mission(mission)
    # a syntax error is never cached: the same broken text is parsed (and reported) each time
    monkeypatch.setattr(parser, "parse", real_parse)
    mission.write_text(source + "\ngoto (1 m, \n")
    first = compile_mission(mission)
    assert not first.valid
    monkeypatch.setattr(parser, "parse", refuse)
    with pytest.raises(AssertionError, match="parsed although cached"):
        compile_mission(mission)
