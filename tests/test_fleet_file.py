"""The fleet file: strict TOML (unknown keys, bad values and clashes named by key path)."""

from __future__ import annotations

from pathlib import Path

import pytest

from imavctl.cli.preflight import fleet_arena_path
from imavctl.errors import ConfigError
from imavctl.platform.calibration import calibration_from_camera
from imavctl.platform.camera import CameraModel
from imavctl.platform.fleet import load_fleet
from imavctl.platform.registry import PLATFORMS, platform_info

ROOT = Path(__file__).resolve().parents[1]

GOOD = """
arena = "imav2013"

[[drones]]
id = 1
platform = "ardrone2"
address = "192.168.1.1"
camera = "cam.toml"
pad = 1

[[drones]]
id = 2
platform = "tello"
address = "192.168.1.22"
ports = { state = 0, video = 0 }
camera = "cam.toml"
pad = 2
[drones.emulator]
seed = 4
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "cam.toml").write_text(calibration_from_camera(CameraModel()).to_toml())
    return tmp_path


def write(folder: Path, text: str) -> Path:
    path = folder / "fleet.toml"
    path.write_text(text)
    return path


def test_good_fleet(folder: Path):
    path = write(folder, GOOD)
    fleet = load_fleet(path, arena_pads=4)
    assert [d.platform for d in fleet.drones] == ["ardrone2", "tello"]
    first, second = fleet.drones
    assert second.ports == {"state": 0, "video": 0}
    assert second.emulator is not None and second.emulator.seed == 4
    assert first.camera == (folder / "cam.toml").resolve()  # relative to the file
    assert second.pad_index == 1
    arena = fleet_arena_path(fleet, path)
    assert arena is not None and arena.name == "imav2013.toml"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("pad = 1\n", "pad = 1\ncolour = 'red'\n"), r"drones\[0\] \(1\)\.colour"),
        (('platform = "tello"', 'platform = "parrot"'), r"drones\[1\] \(2\)\.platform.*parrot"),
        (('address = "192.168.1.22"', 'address = "drone-2"'), r"address.*IPv4"),
        (("state = 0", "at = 0"), r"ports \['at'\] are not ports of platform 'tello'"),
        (("state = 0", "state = 70000"), r"drones\[1\] \(2\)\.ports\.state.*65535"),
        (("id = 2", "id = 3"), r"drone ids must be 1..2"),
        (("pad = 2", "pad = 1"), r"same pad"),
        (('address = "192.168.1.22"', 'address = "192.168.1.1"'), r"share the address"),
        (("seed = 4", "seed = -1"), r"emulator\.seed"),
    ],
)
def test_bad_fleet_names_the_key(folder: Path, change: tuple[str, str], message: str):
    old, new = change
    assert old in GOOD
    with pytest.raises(ConfigError, match=message):
        load_fleet(write(folder, GOOD.replace(old, new, 1)))


def test_pad_and_camera_checked_against_the_arena_and_disk(folder: Path):
    with pytest.raises(ConfigError, match=r"drones\[1\] \(id 2\)\.pad: pad 2, but the arena has 1"):
        load_fleet(write(folder, GOOD), arena_pads=1)
    (folder / "cam.toml").unlink()
    with pytest.raises(ConfigError, match=r"drones\[0\] \(id 1\)\.camera: no calibration file"):
        load_fleet(write(folder, GOOD))


def test_registry():
    assert {"sim", "ardrone2", "tello", "mavlink"} <= set(PLATFORMS)
    assert platform_info("ardrone2").camera == CameraModel()
    with pytest.raises(Exception, match="known platforms"):
        platform_info("crazyflie")
    with pytest.raises(Exception, match="no driver to open"):
        platform_info("sim").open_driver("127.0.0.1", {})


@pytest.mark.parametrize(
    "name",
    ["fleet-emulated-ardrone.toml", "fleet-emulated-tello.toml", "fleet-emulated-mavlink.toml"],
)
def test_example_fleets_load(name: str):
    path = ROOT / "examples" / name
    fleet = load_fleet(path, arena_pads=4)
    assert len(fleet.drones) == 2 and [d.pad for d in fleet.drones] == [1, 2]
    assert len(fleet.platforms) == 1
    assert all(d.address.startswith("127.") and d.camera is not None for d in fleet.drones)
