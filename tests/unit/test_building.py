"""The building generator: layout by seed, a drive clear of every wall through every room,
cameras that see the robot, one-line errors, camera-count prefixes and the TOML table."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slacbench.datasets.building import (
    BuildingConfig,
    CameraView,
    building_scenario,
    clearance,
    draw_layout,
)
from slacbench.datasets.scenario import (
    Box,
    CameraMount,
    CamerasConfig,
    RoomConfig,
    Scenario,
    ScenarioError,
    check_placement,
    load_scenario,
)
from slacbench.datasets.simulator import (
    camera_intrinsics_of,
    simulate,
    simulate_detections,
    simulate_trajectory,
)
from slacbench.datasets.sources import SourceSpec

#: A small building (four rooms, twelve cameras, about 150 s of drive) the tests simulate fast.
SMALL: dict[str, Any] = {"width": 18.0, "depth": 14.0, "rooms": 4, "cameras_per_room": 2,
         "cameras_per_corridor": 4, "furniture_per_room": 1, "layout_seed": 3}


def _toml(name: str, building: dict[str, Any], extra: str = "") -> str:
    table = "\n".join(f"{k} = {v!r}" for k, v in building.items())
    return f'name = "{name}"\n\n[building]\n{table}\n{extra}'


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "b.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def small() -> Scenario:
    return building_scenario(BuildingConfig(**SMALL), Scenario("small"))


def _spaces(scenario: Scenario, config: BuildingConfig) -> list[tuple[float, float, float, float]]:
    """The free rectangles (x0, y0, x1, y1) (m) of the corridor, then the rooms, of the layout
    ``scenario`` was built from."""
    view = CameraView(camera_intrinsics_of(scenario), config.camera_mount_height,
                      scenario.robot.detected_point_height)
    layout = draw_layout(config, scenario.robot.radius, view)
    return [(s.x0, s.y0, s.x1, s.y1) for s in (layout.corridor, *layout.rooms)]


def test_the_layout_is_a_function_of_its_seed(small):
    config = BuildingConfig(**SMALL)
    draw_layout.cache_clear()  # drawn afresh, not the cached layout
    assert building_scenario(config, Scenario("small")) == small
    other = building_scenario(dataclasses.replace(config, layout_seed=4), Scenario("small"))
    assert other.room.furniture != small.room.furniture
    assert other.cameras.mounts != small.cameras.mounts


def test_the_drive_stays_clear_of_walls_and_visits_every_room_and_the_corridor(small):
    config = BuildingConfig(**SMALL)
    path = simulate_trajectory(small.robot, small.room, np.random.default_rng(0))
    assert path.shape == (small.robot.n_frames, 3)
    assert clearance(path[:, :2], small.room).min() >= small.robot.radius
    walls = [b for b in small.room.furniture if b.height == small.room.wall_height]
    assert len(walls) >= 4 + 2  # partitions and corridor walls split by the doors
    for x0, y0, x1, y1 in _spaces(small, config):
        inside = ((path[:, 0] > x0 + 1.0) & (path[:, 0] < x1 - 1.0)
                  & (path[:, 1] > y0 + 0.5) & (path[:, 1] < y1 - 0.5))
        assert inside.sum() > 10 * small.robot.rate, (x0, y0, x1, y1)
    # one tour at the configured speed: the duration is the route's length over the speed
    step = np.hypot(*np.diff(path[:, :2], axis=0).T)
    assert np.isclose(np.median(step) * small.robot.rate, config.speed, rtol=0.02)


def test_every_camera_sees_the_robot_and_walls_hide_it(small):
    rec = simulate(small, 0)
    seen = rec.cameras.detected.sum(axis=0)
    assert rec.n_cameras == 2 * 4 + 4
    assert seen.min() >= 10 * small.robot.rate  # at least 10 s each
    # a room camera never sees the robot deep inside another room
    config = BuildingConfig(**SMALL)
    spaces = _spaces(small, config)
    truth = rec.ground_truth.robot
    for k, m in enumerate(small.cameras.mounts):
        home = [i for i, (x0, y0, x1, y1) in enumerate(spaces)
                if x0 <= m.x <= x1 and y0 <= m.y <= y1]
        assert len(home) == 1
        if home[0] == 0:
            continue  # corridor cameras look through the doors into the rooms
        for i, (x0, y0, x1, y1) in enumerate(spaces[1:], start=1):
            if i != home[0]:
                deep = ((truth[:, 0] > x0 + 2) & (truth[:, 0] < x1 - 2)
                        & (truth[:, 1] > y0 + 2) & (truth[:, 1] < y1 - 2))
                assert not (rec.cameras.detected[:, k] & deep).any()


def test_a_thin_full_height_wall_hides_the_robot_at_any_distance():
    room = RoomConfig(width=40.0, depth=10.0, wall_height=2.5)
    mount = CameraMount(0.0, 5.0, 0.0, 1.2)
    scenario = Scenario("wall", room=room, cameras=CamerasConfig(mounts=(mount,),
                                                                miss_probability=0.0))
    truth = np.column_stack([np.linspace(30.0, 38.0, 50), np.full(50, 5.0), np.zeros(50)])
    _, open_view = simulate_detections(truth, scenario, np.random.default_rng(0))
    assert open_view.all()
    walled = dataclasses.replace(scenario, room=dataclasses.replace(
        room, furniture=(Box(17.0, 0.0, 17.05, 10.0, height=2.5),)))
    _, behind_wall = simulate_detections(truth, walled, np.random.default_rng(0))
    assert not behind_wall.any()
    # a low box on the floor halfway does not hide the robot: the sight line passes above it
    low = dataclasses.replace(scenario, room=dataclasses.replace(
        room, furniture=(Box(17.0, 4.0, 18.0, 6.0, height=0.5),)))
    _, over_box = simulate_detections(truth, low, np.random.default_rng(0))
    assert over_box.all()


@pytest.mark.parametrize(("building", "extra", "named"), [
    ({"rooms": 0}, "", "rooms"),
    ({"width": -3.0}, "", "width"),
    ({"width": float("nan")}, "", "width"),
    ({"rooms": 2.5}, "", "rooms"),
    ({"rooms": "six"}, "", "rooms"),
    ({"ceiling_cameras_per_room": 2}, "", "ceiling_cameras_per_room"),
    ({"flors": 3}, "", "flors"),
    ({"rooms": 40}, "", "rooms"),
    ({"depth": 8.0}, "", "depth"),
    ({"door_width": 2.8}, "", "door_width"),
    ({"camera_mount_height": 3.0}, "", "camera_mount_height"),
    ({"duration": 20.0}, "", "duration"),
    ({"duration": -1.0}, "", "duration"),
    ({"furniture_per_room": 30}, "", "furniture_per_room"),
    ({}, "[room]\nwidth = 5.0\n", "[room]"),
    ({}, "[robot]\nspeed = 0.3\n", "speed"),
    ({}, "[cameras]\nmounts = []\n", "mounts"),
    ({}, "[robot]\ndetected_point_height = 0.45\nbody_height = 0.5\n"
         "[prior]\ncamera_sigma_xy = -1.0\n", "prior"),
])
def test_bad_building_values_are_one_line_errors_naming_the_field(tmp_path, building, extra,
                                                                   named):
    path = _write(tmp_path, _toml("bad", {**SMALL, **building}, extra))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message
    assert named in message


def test_a_first_n_cameras_prefix_is_spread_over_the_building(tmp_path, small):
    path = _write(tmp_path, _toml("small", SMALL))
    config = BuildingConfig(**SMALL)
    spaces = _spaces(small, config)
    n = len(spaces)  # corridor and every room
    cut = SourceSpec(str(path), n_cameras=n).scenario()
    assert cut.cameras.mounts == small.cameras.mounts[:n]
    homes = {next(i for i, (x0, y0, x1, y1) in enumerate(spaces)
                  if x0 <= m.x <= x1 and y0 <= m.y <= y1) for m in cut.cameras.mounts}
    assert homes == set(range(n))
    # sweep edits apply to the laid-out scenario as to any other
    longer = SourceSpec(str(path), scenario_set=(("robot.duration", 300.0),
                                                 ("cameras.pixel_sigma", 1.0))).scenario()
    assert longer.robot.duration == 300.0 and longer.cameras.pixel_sigma == 1.0
    assert longer.room == small.room
    assert SourceSpec(str(path), n_cameras=3).load(0).n_cameras == 3


def test_the_toml_table_round_trips_to_the_scenario_built_in_code(tmp_path, small):
    text = _toml("small", SMALL, "[odometry]\ntrans_per_m = 0.03\n[cameras]\npixel_sigma = 1.5\n"
                                 "[robot]\nradius = 0.2\n[laser]\nenabled = false\n")
    loaded = load_scenario(_write(tmp_path, text))
    base = load_scenario(_write(tmp_path, 'name = "small"\n[odometry]\ntrans_per_m = 0.03\n'
                                          '[cameras]\npixel_sigma = 1.5\n[robot]\nradius = 0.2\n'
                                          '[laser]\nenabled = false\n'))
    built = building_scenario(BuildingConfig(**SMALL), base)
    assert loaded == built
    assert loaded.odometry.trans_per_m == 0.03 and loaded.cameras.pixel_sigma == 1.5
    assert loaded.robot.radius == 0.2 and loaded.section("laser") == {"enabled": False}
    # the defaults of the table are those of BuildingConfig
    assert load_scenario(_write(tmp_path, _toml("small", SMALL))) == small


def test_the_built_in_buildings():
    b24 = load_scenario("building-24cam")
    assert len(b24.cameras.mounts) == 24 and (b24.room.width, b24.room.depth) == (30.0, 20.0)
    assert b24.robot.rate == 5.0
    b100 = load_scenario("building-100cam")
    assert len(b100.cameras.mounts) == 100
    assert b100.robot.n_frames == 3001 and math.isclose(b100.robot.speed, 0.5)


@pytest.mark.parametrize("rooms", [1, 3])
def test_a_building_of_one_or_an_odd_number_of_rooms(rooms):
    config = BuildingConfig(width=16.0, depth=12.0, rooms=rooms, cameras_per_room=1,
                            cameras_per_corridor=2, furniture_per_room=0)
    scenario = building_scenario(config, Scenario("few"))
    assert len(scenario.cameras.mounts) == rooms + 2
    path = simulate_trajectory(scenario.robot, scenario.room, np.random.default_rng(0))
    assert clearance(path[:, :2], scenario.room).min() >= scenario.robot.radius
    rooms_seen = [((path[:, 0] > x0) & (path[:, 0] < x1) & (path[:, 1] > y0)
                   & (path[:, 1] < y1)).any() for x0, y0, x1, y1 in _spaces(scenario, config)[1:]]
    assert len(rooms_seen) == rooms and all(rooms_seen)


@settings(max_examples=12, deadline=None, derandomize=True, database=None)
@given(width=st.floats(8.0, 40.0), depth=st.floats(8.0, 24.0), rooms=st.integers(1, 8),
       corridor_width=st.floats(1.2, 3.5), door_width=st.floats(0.6, 2.0),
       cameras_per_room=st.integers(0, 4), cameras_per_corridor=st.integers(0, 5),
       furniture_per_room=st.integers(0, 3), route_margin=st.floats(0.8, 2.2),
       speed=st.floats(0.2, 0.6), layout_seed=st.integers(0, 1000))
def test_any_building_lays_out_or_is_one_line_error(**building):
    try:
        scenario = building_scenario(BuildingConfig(**building), Scenario("fuzz"))
    except ScenarioError as exc:
        assert str(exc).startswith("[building]") and "\n" not in str(exc)
        return
    check_placement(scenario)
    assert len(scenario.cameras.mounts) == (building["rooms"] * building["cameras_per_room"]
                                            + building["cameras_per_corridor"])
    assert scenario.robot.n_frames >= 2


@pytest.mark.parametrize(("key", "value", "message"), [
    ("width", 5000.0, "[building] width 5000 m is above the 200 m the layout takes"),
    ("cameras_per_room", 400, "[building] cameras_per_room 400 is above the 20 the layout takes"),
    ("rooms", 1000, "[building] rooms 1000 is above the 50 the layout takes"),
])
def test_a_building_too_large_to_lay_out_is_refused_at_once(key, value, message) -> None:
    with pytest.raises(ScenarioError) as info:
        BuildingConfig(**{key: value})
    assert str(info.value) == message
