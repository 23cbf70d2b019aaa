"""`imavctl emulate`: one emulator per fleet entry, each saying where it listens."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from imavctl.cli import emulate as emulate_cli
from imavctl.errors import UsageError
from imavctl.platform.fleet import load_fleet

FLEET = """
arena = "imav2013"
[[drones]]
id = 1
platform = "ardrone2"
address = "127.0.0.1"
ports = { at = 0, navdata = 0, video = 0 }
pad = 1
[drones.emulator]
seed = 3
video_fps = 0
battery_pct = 55
[[drones]]
id = 2
platform = "tello"
address = "127.0.0.6"
pad = 2
"""


class _Fake:
    def __init__(self) -> None:
        self.closed = False

    def close(self) -> None:
        self.closed = True


def test_starts_each_emulator_and_closes_them_on_failure(tmp_path: Path, imav_arena, monkeypatch):
    path = tmp_path / "fleet.toml"
    path.write_text(FLEET)
    fleet = load_fleet(path, arena_pads=len(imav_arena.pads))
    fakes: list[_Fake] = []

    def fake_tello(arena, drone):
        fakes.append(_Fake())
        return fakes[-1], f"fake on {drone.address}"

    monkeypatch.setitem(emulate_cli.EMULATORS, "tello", fake_tello)
    lines: list[str] = []
    emulators = emulate_cli.start_emulators(fleet, imav_arena, print_line=lines.append)
    try:
        assert len(emulators) == 2
        match = re.search(r"AT udp 127\.0\.0\.1:(\d+), navdata udp 127\.0\.0\.1:(\d+)", lines[0])
        assert match is not None and int(match.group(1)) > 0, lines  # the OS chose the ports
        assert lines[0].startswith("drone 1 (ardrone2, pad 1) listening:")
        assert lines[1] == "drone 2 (tello, pad 2) listening: fake on 127.0.0.6"
        assert emulators[0].world.battery_pct(0) == pytest.approx(55.0)
    finally:
        for emulator in emulators:
            emulator.close()

    def broken(arena, drone):
        raise OSError("address in use")

    monkeypatch.setitem(emulate_cli.EMULATORS, "tello", broken)
    with pytest.raises(UsageError, match=r"drone 2: cannot listen on 127\.0\.0\.6"):
        emulate_cli.start_emulators(fleet, imav_arena, print_line=lines.append)
    monkeypatch.delitem(emulate_cli.EMULATORS, "tello")
    monkeypatch.setitem(emulate_cli.EMULATORS, "ardrone2", fake_tello)
    with pytest.raises(UsageError, match="no emulator for platform 'tello'"):
        emulate_cli.start_emulators(fleet, imav_arena, print_line=lines.append)
    assert fakes[-1].closed  # the one started before the failure was closed
