"""Pre-flight checks: every check's figure and threshold, against fakes and the AR Drone emulator."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from imavctl.platform.calibration import calibration_from_camera
from imavctl.platform.camera import CameraModel
from imavctl.platform.fleet import load_fleet
from imavctl.runtime.preflight import checklist_lines, run_preflight
from imavctl.sim.camera_render import CameraRenderer
from tests.fake_fleet import FakeDriver

ROOT = Path(__file__).resolve().parents[1]


DEFAULT_CAMERA = CameraModel()


def fleet_file(folder: Path, camera: CameraModel | None = DEFAULT_CAMERA, n: int = 1) -> Path:
    if camera is not None:
        (folder / "cam.toml").write_text(calibration_from_camera(camera).to_toml())
    text = 'arena = "imav2013"\n'
    for i in range(1, n + 1):
        text += (
            f'[[drones]]\nid = {i}\nplatform = "ardrone2"\naddress = "127.0.0.{i + 1}"\n'
            f"pad = {i}\n" + ('camera = "cam.toml"\n' if camera is not None else "")
        )
    path = folder / "fleet.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def pad_views(imav_arena) -> dict[int, np.ndarray]:
    """What the front camera sees standing on pads 1 and 2 (640x360)."""
    renderer = CameraRenderer(imav_arena, CameraModel())
    views = {}
    for k in (0, 1):
        pad = imav_arena.pad_for(k)
        pose = (pad.x, pad.y, 0.05, math.radians(pad.yaw_deg), 0.0, 0.0)
        views[k + 1] = renderer.render(pose, rng=np.random.default_rng(k))
    return views


def checks(result) -> dict[str, tuple[bool, str]]:
    return {c.name: (c.ok, c.measured) for c in result.checks}


def test_everything_passes_on_the_right_pad(tmp_path, imav_arena, pad_views):
    fleet = load_fleet(fleet_file(tmp_path, n=2), arena_pads=len(imav_arena.pads))
    drivers = {}

    def opener(drone):
        drivers[drone.id] = FakeDriver(pad_views[drone.pad])
        return drivers[drone.id]

    results = run_preflight(fleet, imav_arena, opener, window_s=1.0)
    lines = "\n".join(checklist_lines(results))
    assert all(r.ok for r in results), lines
    assert set(checks(results[0])) == {
        "link",
        "navdata rate",
        "battery",
        "calibration",
        "frames decoded",
        "localized on its pad",
    }
    assert "needs >= 10.5 Hz" in lines and "needs >= 30 %" in lines
    assert all(d.closed and not d.modes and not d.commands for d in drivers.values())


def test_failures_are_reported_with_figures(tmp_path, imav_arena, pad_views):
    fleet = load_fleet(fleet_file(tmp_path, n=2), arena_pads=len(imav_arena.pads))

    def opener(drone):
        # drone 1 stands on pad 2; drone 2 has a flat battery and a slow navdata stream
        if drone.id == 1:
            return FakeDriver(pad_views[2])
        return FakeDriver(pad_views[2], navdata_hz=4.0, battery_pct=12.0)

    one, two = run_preflight(fleet, imav_arena, opener, window_s=1.0)
    assert not one.ok and not two.ok
    assert checks(one)["localized on its pad"][0] is False
    assert "m off" in checks(one)["localized on its pad"][1]
    assert checks(one)["battery"][0] is True
    assert checks(two)["battery"] == (False, "12 %")
    assert checks(two)["navdata rate"][0] is False
    assert checks(two)["localized on its pad"][0] is True


def test_frame_size_and_missing_calibration_fail(tmp_path, imav_arena, pad_views):
    big = CameraModel(width_px=1280, height_px=720)
    fleet = load_fleet(fleet_file(tmp_path, camera=big), arena_pads=4)
    (result,) = run_preflight(fleet, imav_arena, lambda d: FakeDriver(pad_views[1]), window_s=0.6)
    assert checks(result)["calibration"] == (False, "frames 640x360 px")
    assert checks(result)["localized on its pad"][0] is False
    nocam = tmp_path / "nocam"
    nocam.mkdir()
    fleet = load_fleet(fleet_file(nocam, camera=None), arena_pads=4)
    (result,) = run_preflight(fleet, imav_arena, lambda d: FakeDriver(pad_views[1]), window_s=0.6)
    assert checks(result)["calibration"][0] is False
    assert "no camera calibration" in checks(result)["calibration"][1]


def test_link_down_stops_the_checks(tmp_path, imav_arena, monkeypatch):
    import imavctl.runtime.preflight as preflight

    monkeypatch.setattr(preflight, "LINK_WAIT_S", 0.2)
    fleet = load_fleet(fleet_file(tmp_path), arena_pads=4)
    (result,) = run_preflight(fleet, imav_arena, lambda d: FakeDriver(None, link=False))
    assert [(c.name, c.ok) for c in result.checks] == [("link", False)]


@pytest.mark.slow
def test_preflight_against_the_ardrone_emulator(tmp_path, imav_arena):
    """The real driver and the real protocol: the emulated drone on pad 1 passes."""
    from imavctl.emulate.ardrone import ArdroneEmulator
    from imavctl.platform.ardrone_driver import ArdroneDriver

    fleet = load_fleet(fleet_file(tmp_path), arena_pads=4)
    with ArdroneEmulator(
        imav_arena, 0, host="127.0.0.1", at_port=0, navdata_port=0, video_port=0, video_fps=10.0
    ) as emulator:

        def opener(drone):
            return ArdroneDriver(
                "127.0.0.1",
                at_port=emulator.at_port,
                navdata_port=emulator.navdata_port,
                video_port=emulator.video_port,
            )

        (result,) = run_preflight(fleet, imav_arena, opener, window_s=3.0)
    assert result.ok, "\n".join(checklist_lines([result]))
    pad = next(c for c in result.checks if c.name == "localized on its pad")
    assert pad.warning  # on the ground the camera sees no whole marker of this arena
    assert "[warn] localized on its pad" in "\n".join(checklist_lines([result]))


class _StallingDriver(FakeDriver):
    """The first frame, then nothing for ``stall_s`` (a busy host, a WiFi hiccup), then 10 Hz."""

    def __init__(self, image: np.ndarray, stall_s: float, **kwargs):
        super().__init__(image, **kwargs)
        self.stall_s = stall_s
        self.first_s = 0.0

    def frame(self):
        if self.frames_sent == 1:
            now = time.monotonic()
            if now - self.first_s < self.stall_s:  # timed from the first frame, not from start
                return None
            self.t0 = now - self.frame_period_s  # resumes at its rate from here, no burst
        frame = super().frame()
        if frame is not None and self.frames_sent == 1:
            self.first_s = time.monotonic()
        return frame


def test_a_rate_dip_is_measured_again_and_a_slow_stream_still_fails(
    tmp_path, imav_arena, pad_views
):
    fleet = load_fleet(fleet_file(tmp_path, n=2), arena_pads=len(imav_arena.pads))

    def opener(drone):
        if drone.id == 1:
            return _StallingDriver(pad_views[1], stall_s=1.2)
        return FakeDriver(pad_views[2], frame_hz=3.0)  # below 5 Hz in every window

    one, two = run_preflight(fleet, imav_arena, opener, window_s=1.0)
    ok, measured = checks(one)["frames decoded"]
    assert ok and "best of" in measured, measured
    ok, measured = checks(two)["frames decoded"]
    assert not ok and measured.endswith("best of 3 windows)"), measured
    assert checks(two)["navdata rate"][0] is True  # measured in the same windows, and it passed
