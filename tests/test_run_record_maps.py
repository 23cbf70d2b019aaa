"""`run` records each drone's map as `sim` does (so `run --foxglove` serves it): the mapped
markers and the poles an agent's status carries go into run.mcap; malformed ones are counted as
rejected, never raised."""

from __future__ import annotations

from imavctl.comms.zenoh_bus import RejectCounter
from imavctl.record.reader import read_run
from imavctl.record.recorder import RunRecorder
from imavctl.runtime.sim_record import record_status_extras


def test_the_map_in_a_status_is_recorded_and_read_back(tmp_path, imav_arena):
    extras = {
        "landmarks": [
            {"marker_id": 17, "pose": [1.0, 2.0, 1.2, 0.5, 0.0, 0.0], "known": False, "observations": 9}
        ],
        "obstacles": [
            {"name": "P2", "center_xy": [1.2, 3.2], "radius_m": 0.1, "known": True},
            {"name": "U1", "center_xy": [-2.5, 1.0], "radius_m": 0.15, "known": False},
        ],
    }  # fmt: skip
    rejects = RejectCounter("test")
    with RunRecorder(tmp_path / "run.mcap", imav_arena) as recorder:
        record_status_extras(recorder, rejects, 1, 12.5, extras)
    assert rejects.count == 0
    drone = read_run(tmp_path).drones[1]
    (t_s, markers), = drone.landmarks  # fmt: skip
    assert t_s == 12.5
    assert [(m.marker_id, m.pose, m.known, m.observations) for m in markers] == [
        (17, (1.0, 2.0, 1.2, 0.5, 0.0, 0.0), False, 9)
    ]
    (_, poles), = drone.obstacles  # fmt: skip
    assert [(p.name, p.center_xy, p.radius_m, p.known) for p in poles] == [
        ("P2", (1.2, 3.2), 0.1, True),
        ("U1", (-2.5, 1.0), 0.15, False),
    ]


def test_a_malformed_map_is_counted_not_raised(tmp_path, imav_arena):
    rejects = RejectCounter("test")
    with RunRecorder(tmp_path / "run.mcap", imav_arena) as recorder:
        for bad in (
            {"landmarks": [{"marker_id": "x", "pose": [0, 0, 0, 0, 0, 0]}]},
            {"landmarks": [{"marker_id": 3, "pose": [0, 0]}]},
            {"obstacles": [{"name": "P", "center_xy": None, "radius_m": 0.1}]},
            {"obstacles": [7]},
        ):
            record_status_extras(recorder, rejects, 1, 1.0, bad)
    assert rejects.count == 4
    drone = read_run(tmp_path).drones.get(1)
    assert drone is None or (not drone.landmarks and not drone.obstacles)
