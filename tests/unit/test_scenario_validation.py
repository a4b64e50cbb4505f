"""A scenario that cannot be physically true is refused in one line naming the key.

The cases of a user trial: a robot driven faster than its room allows went through the walls
and was scored as normal; keys of another path type were dropped without a word. The drive is
checked as the simulator integrates it (every sub-step, split finer for a fast robot), so a
robot cannot step over a thin wall between two frames, and the built-in scenarios' drives
stay inside their rooms.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from typing import Any

import numpy as np
import pytest
from assertions import one_line  # noqa: E402  (tests/unit is on the path)

from slacbench.datasets.scenario import (
    SCENARIO_DIR,
    Box,
    RobotConfig,
    RoomConfig,
    Scenario,
    ScenarioError,
    builtin_scenarios,
    load_scenario,
    scenario_from_dict,
)
from slacbench.datasets.simulator import (
    clearance,
    drive_exit,
    drive_path,
    simulate,
    simulate_trajectory,
)
from slacbench.eval.cli import main


def builtin(name: str) -> dict[str, Any]:
    return tomllib.loads((SCENARIO_DIR / f"{name}.toml").read_text())


def edited(name: str, **sections: dict[str, Any]) -> dict[str, Any]:
    data = copy.deepcopy(builtin(name))
    for section, keys in sections.items():
        table = data.setdefault(section, {})
        table.update(keys)
        for key in [k for k, v in keys.items() if v is None]:
            del table[key]  # None: the key is left out
    return data


# ----------------------------------------------------------------------------------------------
# 1. The drive stays in the free space
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "speed", "words"), [
    # at 2 m/s and 0.8 rad/s the robot turns on a 2.5 m radius: it cannot take the corners
    ("tiny-2cam", 2.0, ("leaves the 6 x 5 m room", "2.5 m radius")),
    ("paper-3cam", 2.0, ("runs into [room] furniture[0]", "6.9..7.9")),
    ("hall-5cam", 2.0, ("lawnmower drive", "leaves the 12 x 8 m room")),
    ("tiny-2cam", 5.0, ("leaves the 6 x 5 m room",)),
])
def test_a_drive_too_fast_for_its_room_is_refused(name: str, speed: float,
                                                  words: tuple[str, ...]) -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited(name, robot={"speed": speed}))
    text = one_line(exc, "[robot]", "speed", "max_turn_rate", "margin", *words)
    # where it left: a point and a time
    assert " m at " in text and " s (robot radius 0.25 m)" in text


def test_the_same_drive_built_in_code_is_refused_when_simulated() -> None:
    s = load_scenario("tiny-2cam")
    fast = dataclasses.replace(s, robot=dataclasses.replace(s.robot, speed=2.0))
    with pytest.raises(ScenarioError) as exc:
        simulate(fast, 0)
    one_line(exc, "leaves the 6 x 5 m room")


def test_slac_run_scenario_edit_of_a_speed_is_one_line_exit_2(tmp_path: Any,
                                                               capsys: Any) -> None:
    code = main(["run", "tiny-2cam", "-e", "dead-reckoning", "--out", str(tmp_path / "r"),
                 "--scenario", "robot.speed=2", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("error:") and "\n" not in err
    assert "[robot]" in err and "speed 2 m/s" in err and "leaves the 6 x 5 m room" in err


def test_a_step_over_a_thin_wall_between_frames_is_caught() -> None:
    """At 9 m/s and 0.5 Hz one frame is 18 m; the check splits each sub-step, so a wall
    1 cm thick across a custom path is found although no frame lands in it."""
    room = RoomConfig(width=40.0, depth=6.0, furniture=(Box(12.0, 0.0, 12.01, 6.0, 2.5),))
    robot = RobotConfig(path="custom", waypoints=((2.0, 3.0), (38.0, 3.0)), speed=9.0,
                        rate=0.5, duration=4.0, max_turn_rate=6.0)
    poses, track = drive_path(robot, room, np.random.default_rng(0))
    assert clearance(poses[:, :2], room).min() > robot.radius  # no frame is near the wall
    exit_ = drive_exit(track, robot, room)
    assert exit_ is not None and exit_.box == 0
    assert 11.7 <= exit_.x <= 12.0
    with pytest.raises(ScenarioError) as exc:
        simulate_trajectory(robot, room, np.random.default_rng(0))
    one_line(exc, "custom drive", "furniture[0]", "keep the path (waypoints)")


def test_a_box_on_a_loop_and_waypoints_outside_the_room_are_refused() -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("tiny-2cam", room={"furniture": [
            {"x0": 2.5, "y0": 1.2, "x1": 3.0, "y1": 1.8, "height": 0.5}]}))
    one_line(exc, "runs into [room] furniture[0]", "loop drive")
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("tiny-2cam", robot={
            "path": "custom", "margin": None, "waypoints": [[1.0, 1.0], [5.9, 1.0], [3.0, 4.0]]}))
    one_line(exc, "custom drive", "leaves the 6 x 5 m room")


def test_a_margin_below_the_robot_radius_is_refused() -> None:
    with pytest.raises(ScenarioError) as exc:
        RobotConfig(margin=0.1)
    one_line(exc, "[robot] margin 0.1 m", "radius (0.25 m)")


def test_a_random_path_into_a_wall_names_its_seed() -> None:
    """sparse-overlap at the default turn rate drove into a wall on seed 1 (its file now turns
    at 1.6 rad/s); the random path is the seed's, so the simulator refuses it naming it."""
    s = load_scenario("sparse-overlap")
    slow = dataclasses.replace(s, robot=dataclasses.replace(s.robot, max_turn_rate=0.8))
    with pytest.raises(ScenarioError) as exc:
        simulate(slow, 1)
    one_line(exc, "waypoints drive of seed 1", "leaves the 10 x 4 m room")


def test_the_kidnapped_robot_drives_on_inside_the_room() -> None:
    s = load_scenario("tiny-2cam")
    put = dataclasses.replace(s, kidnap=dataclasses.replace(s.kidnap, time_s=5.0, x=1.0, y=4.3,
                                                            yaw_deg=90.0))
    with pytest.raises(ScenarioError) as exc:
        simulate(put, 0)
    one_line(exc, "after the kidnap", "leaves the 6 x 5 m room")


@pytest.mark.parametrize(("key", "value", "words"), [
    ("speed", 20.0, ("[robot] speed 20 m/s", "at most 10 m/s")),
    ("max_turn_rate", 10.0, ("[robot] max_turn_rate 10 rad/s", "at most 6.28319 rad/s")),
    ("rate", 5000.0, ("[robot] rate 5000 Hz", "at most 1000 Hz")),
    ("speed", math.inf, ("speed",)),
    ("speed", math.nan, ("speed",)),
])
def test_impossible_speeds_turn_and_frame_rates_are_refused(key: str, value: float,
                                                            words: tuple[str, ...]) -> None:
    with pytest.raises(ScenarioError) as exc:
        RobotConfig(**{key: value})
    one_line(exc, *words)


def test_a_robot_taller_than_the_room_is_refused() -> None:
    with pytest.raises(ScenarioError) as exc:
        Scenario("tall", room=RoomConfig(wall_height=2.0),
                 robot=RobotConfig(body_height=2.2, detected_point_height=0.25))
    one_line(exc, "body_height 2.2 m", "wall_height 2 m")


def test_a_slow_frame_rate_does_not_make_the_controller_swing() -> None:
    """At 0.1 Hz a sub-step is 1 s; with the gain of 2 the heading error would flip sign every
    sub-step. The controller turns at most to the goal's bearing."""
    robot = RobotConfig(path="custom", waypoints=((1.0, 1.0), (7.0, 1.0)), speed=0.1,
                        rate=0.1, duration=100.0, max_turn_rate=6.0)
    poses, _ = drive_path(robot, RoomConfig(), np.random.default_rng(0))
    headings = poses[1:6, 2]
    assert np.allclose(headings, 0.0, atol=1e-9)


@pytest.mark.parametrize("name", builtin_scenarios())
def test_every_builtin_drive_stays_in_its_room(name: str) -> None:
    s = load_scenario(name)
    seeds = range(10) if s.robot.path == "waypoints" else range(1)
    for seed in seeds:
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(4)[0])
        _, track = drive_path(s.robot, s.room, rng)
        assert clearance(track, s.room).min() >= s.robot.radius, (name, seed)


# ----------------------------------------------------------------------------------------------
# 3. Keys of another path type
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("robot", "words"), [
    ({"path": "loop", "lane_spacing": 2.0}, ("key lane_spacing", "path type lawnmower, not loop")),
    ({"path": "custom", "margin": 1.0, "waypoints": [[2.0, 2.0], [4.0, 2.0]]},
     ("key margin", "loop or lawnmower or waypoints, not custom")),
    ({"path": "loop", "waypoints": [[2.0, 2.0], [4.0, 2.0]]}, ("key waypoints", "custom, not loop")),
])
def test_a_key_of_another_path_type_is_refused(robot: dict[str, Any],
                                               words: tuple[str, ...]) -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("tiny-2cam", robot=robot))
    one_line(exc, *words)


def test_a_path_key_at_its_default_is_taken_as_not_given() -> None:
    """A file that switches tiny-2cam's loop to a custom path keeps its margin = 1.5, the
    default: a config cannot tell that from a key not given, and it changes nothing."""
    custom = scenario_from_dict(edited("tiny-2cam", robot={
        "path": "custom", "waypoints": [[1.5, 1.5], [4.5, 1.5], [4.5, 3.5], [1.5, 3.5]]}))
    assert custom.robot.margin == 1.5


def test_the_path_keys_of_the_path_are_taken() -> None:
    hall = load_scenario("hall-5cam")
    assert (hall.robot.path, hall.robot.lane_spacing, hall.robot.margin) == ("lawnmower", 1.5, 1.8)
    custom = scenario_from_dict(edited("tiny-2cam", robot={
        "path": "custom", "margin": None,
        "waypoints": [[1.5, 1.5], [4.5, 1.5], [4.5, 3.5], [1.5, 3.5]]}))
    assert custom.robot.path == "custom"


def test_a_kidnap_pose_in_a_wall_or_without_a_time_is_refused() -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("paper-3cam", kidnap={"time_s": 10.0, "x": 7.4, "y": 5.4,
                                                        "yaw_deg": 0.0}))
    one_line(exc, "[kidnap] x, y (7.4, 5.4) m", "into a wall or box")
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("paper-3cam", kidnap={"x": 4.0, "y": 3.0, "yaw_deg": 0.0}))
    one_line(exc, "[kidnap]", "apply with time_s")


# ----------------------------------------------------------------------------------------------
# 2. Values no camera could have
# ----------------------------------------------------------------------------------------------

TILTED = {"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "z": 2.0, "pitch_deg": 20.0}


@pytest.mark.parametrize(("cameras", "words"), [
    ({"f": 0.0}, ("[cameras] f must be positive (px), got 0",)),
    ({"f": -400.0}, ("[cameras] f must be positive",)),
    ({"f": math.nan}, ("[cameras] f", "finite")),
    ({"cx": 700.0}, ("[cameras] cx 700 px", "outside the image", "width 640 px")),
    ({"cy": -1.0}, ("[cameras] cy -1 px", "outside the image")),
    ({"width": 0}, ("[cameras] width 0 px", "[1, 65536]")),
    ({"height": 100000}, ("[cameras] height 100000 px", "[1, 65536]")),
    ({"skew": 500.0}, ("[cameras] skew 500 px", "focal length")),
    ({"pixel_sigma": 0.0}, ("[cameras] pixel_sigma must be positive",)),
    ({"pixel_sigma": 1000.0}, ("[cameras] pixel_sigma 1000 px", "as large as the image")),
    ({"miss_probability": 1.0}, ("[cameras] miss_probability 1 must lie within [0, 1)",)),
    ({"outlier_probability": -0.1}, ("[cameras] outlier_probability",)),
    ({"fx": 0.0, "fy": 0.0}, ("[cameras] fx and fy must be positive",)),
    # a lens whose radial distortion stops growing inside the image (folds back)
    ({"k1": -0.6}, ("[cameras]", "folds back")),
    ({"k2": math.inf}, ("[cameras] k2", "finite")),
])
def test_impossible_shared_camera_values_are_refused(cameras: dict[str, Any],
                                                     words: tuple[str, ...]) -> None:
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(edited("tiny-2cam", cameras=cameras))
    one_line(exc, *words)


@pytest.mark.parametrize(("mount", "words"), [
    ({**TILTED, "cx": 900.0}, ("[cameras] mounts[1] cx 900 px", "outside the image")),
    ({**TILTED, "width": 320, "cx": 320.0 + 1.0}, ("mounts[1] cx 321 px", "width 320 px")),
    ({**TILTED, "pitch_deg": 120.0}, ("mounts[1]", "pitch_deg 120 deg", "[-90, 90]")),
    ({**TILTED, "roll_deg": 270.0}, ("mounts[1]", "roll_deg 270 deg", "[-180, 180]")),
    ({**TILTED, "yaw_deg": 720.0}, ("mounts[1]", "yaw_deg 720 deg", "[-360, 360]")),
    ({**TILTED, "z": math.nan}, ("mounts[1]", "z", "finite")),
    ({**TILTED, "fx": -300.0}, ("[cameras] mounts[1]", "fx must be positive")),
    ({**TILTED, "height": 0}, ("mounts[1]", "height 0 px")),
    ({**TILTED, "z": 2.6}, ("mounts[1]", "z 2.6", "above the walls")),
    ({"x": 7.0, "y": 2.5, "yaw_deg": 180.0}, ("mounts[1]", "(7, 2.5) m", "outside")),
])
def test_impossible_mounts_are_refused(mount: dict[str, Any], words: tuple[str, ...]) -> None:
    data = edited("tiny-2cam")
    data["cameras"]["mounts"] = [data["cameras"]["mounts"][0], mount]
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    one_line(exc, *words)


def test_a_camera_inside_a_box_is_refused_and_one_on_top_of_it_taken() -> None:
    data = edited("paper-3cam")
    data["cameras"]["mounts"][1] = {"x": 7.4, "y": 5.4, "yaw_deg": -135.0, "mount_height": 0.5}
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data)
    one_line(exc, "[cameras] mounts[1]", "inside [room] furniture[0]", "0.75 m")
    data["cameras"]["mounts"][1]["mount_height"] = 1.2  # above the box's top: on it
    assert scenario_from_dict(data).cameras.mounts[1].mount_height == 1.2


def test_the_shared_lens_of_every_builtin_is_a_camera_lens() -> None:
    for name in builtin_scenarios():
        s = load_scenario(name)
        for k in range(len(s.cameras.mounts)):
            lens = s.cameras.lens_values(k)
            assert 0 <= lens["cx"] <= lens["width"] and 0 <= lens["cy"] <= lens["height"]


def _camera_info(**kw: Any) -> Any:
    from types import SimpleNamespace

    fields = {"width": 640, "height": 480, "d": [0.0] * 5,
              "k": [400.0, 0.0, 320.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0]}
    return SimpleNamespace(**{**fields, **kw})


@pytest.mark.parametrize(("info", "words"), [
    ({"k": [400.0, 0.0, 900.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0]},
     ("/cam0/camera_info:", "cx 900 px", "outside the image")),
    ({"k": [400.0, 450.0, 320.0, 0.0, 400.0, 240.0, 0.0, 0.0, 1.0]}, ("skew 450 px",)),
    ({"width": 100000}, ("image size 100000x480", "no camera's")),
])
def test_a_bag_camera_info_no_camera_has_is_refused(info: dict[str, Any],
                                                    words: tuple[str, ...]) -> None:
    from slacbench.datasets.rosbag_import import BagError, intrinsics_from_camera_info

    with pytest.raises(BagError) as exc:
        intrinsics_from_camera_info(_camera_info(**info), "/cam0/camera_info", False)
    one_line(exc, *words)
    assert intrinsics_from_camera_info(_camera_info(), "/cam0/camera_info", False).cx == 320.0


def test_the_rig_file_of_import_bag_refuses_a_camera_outside_its_image(tmp_path: Any) -> None:
    """The rig of ``slac import-bag`` / ``slac detect --rig`` is a scenario file: the same
    camera checks."""
    rig = tmp_path / "rig.toml"
    rig.write_text('[cameras]\ncx = 1000.0\nmounts = [{ x = 0.0, y = 3.0, yaw_deg = 0.0 }]\n')
    with pytest.raises(ScenarioError) as exc:
        load_scenario(rig)
    one_line(exc, "[cameras] cx 1000 px", "outside the image")


# ----------------------------------------------------------------------------------------------
# 4. Declared once
# ----------------------------------------------------------------------------------------------


def _section_classes() -> list[type]:
    from slacbench.datasets import scenario as sc
    from slacbench.datasets.building import BuildingConfig
    from slacbench.datasets.detector import DetectorConfig
    from slacbench.datasets.render import RenderConfig
    from slacbench.datasets.rosbag_import import BagTopics

    return [sc.Box, sc.RoomConfig, sc.RobotConfig, sc.OdometryConfig, sc.CameraMount,
            sc.CamerasConfig, sc.PriorConfig, sc.BeaconsConfig, sc.PeopleConfig, sc.BumpConfig,
            sc.ClocksConfig, sc.WheelsConfig, sc.KidnapConfig, BuildingConfig, RenderConfig,
            DetectorConfig, BagTopics]


@pytest.mark.parametrize("cls", _section_classes(), ids=lambda c: c.__name__)
def test_every_field_is_declared_with_a_doc_and_its_numbers_with_a_unit(cls: type) -> None:
    from slacbench.core.settings import METADATA_KEY, field_specs

    for f in dataclasses.fields(cls):
        assert METADATA_KEY in f.metadata, (cls.__name__, f.name)
    for spec in field_specs(cls):
        assert spec.setting.doc, (cls.__name__, spec.name)
        if spec.kind == "float":
            assert spec.setting.unit, (cls.__name__, spec.name)


@pytest.mark.parametrize(("cls", "key", "value", "error", "words"), [
    ("RenderConfig", "floor_tile", -1.0, "RenderError", ("[render] floor_tile must be positive",)),
    ("RenderConfig", "robot_sides", 3, "RenderError", ("[render] robot_sides 3", ">= 6")),
    ("RenderConfig", "shadow_strength", 1.0, "RenderError", ("shadow_strength 1", "[0, 1)")),
    ("DetectorConfig", "history", 0, "DetectionError", ("[detection] history 0 frames",)),
    ("DetectorConfig", "blob", "biggest", "DetectionError", ("blob must be one of all, largest",)),
    ("DetectorConfig", "learning_rate", -0.5, "DetectionError", ("learning_rate must be -1",)),
    ("BagTopics", "sync_tolerance", -1.0, "BagError", ("sync_tolerance must not be negative",)),
])
def test_declared_bounds_of_render_detection_and_bag_settings(cls: str, key: str, value: Any,
                                                              error: str,
                                                              words: tuple[str, ...]) -> None:
    from slacbench.datasets import detector, render, rosbag_import

    modules = (render, detector, rosbag_import)
    config = next(getattr(m, cls) for m in modules if hasattr(m, cls))
    err = next(getattr(m, error) for m in modules if hasattr(m, error))
    extra = {"images": ("/cam0",)} if cls == "BagTopics" else {}
    with pytest.raises(err) as exc:
        config(**extra, **{key: value})
    one_line(exc, *words)


def test_defaults_are_what_they_were() -> None:
    """The accuracy baseline depends on the simulated recordings: every default as before."""
    assert RobotConfig() == RobotConfig(path="loop", speed=0.4, duration=60.0, rate=5.0,
                                        margin=1.5, lane_spacing=1.0, max_turn_rate=0.8,
                                        waypoints=(), radius=0.25, body_height=0.5,
                                        detected_point_height=0.25)
    s = Scenario("defaults")
    assert (s.cameras.f, s.cameras.cx, s.cameras.cy, s.cameras.width, s.cameras.height,
            s.cameras.pixel_sigma, s.cameras.miss_probability) == (400.0, 320.0, 240.0, 640,
                                                                   480, 2.0, 0.05)
    assert (s.room.width, s.room.depth, s.room.wall_height) == (8.0, 6.0, 2.5)
    assert (s.odometry.trans_floor, s.odometry.trans_per_m, s.odometry.rot_floor,
            s.odometry.rot_per_rad, s.odometry.rot_per_m) == (0.002, 0.05, 0.002, 0.05, 0.02)
    assert (s.prior.camera_sigma_xy, s.prior.camera_sigma_yaw_deg) == (0.5, 10.0)


#: Sum of tiny-2cam seed 0's true x and y (m), from the recording before this change.
TINY_TRUTH_SUM = 596.6434313278698


def test_tiny_2cam_simulates_to_its_pinned_arrays() -> None:
    """Seed 0 of tiny-2cam, pinned before the sections moved onto the declarations."""
    rec = simulate(load_scenario("tiny-2cam"), 0)
    assert rec.n_frames == 101
    assert rec.cameras is not None and int(rec.cameras.detected.sum()) == 191
    assert np.isclose(float(rec.ground_truth.robot[:, :2].sum()), TINY_TRUTH_SUM, rtol=0,
                      atol=1e-9)


# ----------------------------------------------------------------------------------------------
# 5. Long steps say what they do
# ----------------------------------------------------------------------------------------------


def test_slow_progress_lines_stay_quiet_for_a_short_step_and_then_report() -> None:
    import io

    from slacbench.datasets.detector import SlowProgressLines

    now = [0.0]
    out = io.StringIO()
    lines = SlowProgressLines("rendering", out, after=2.0, every=5.0, clock=lambda: now[0])
    for done, t in ((1, 0.5), (2, 1.9), (3, 2.1), (4, 3.0), (5, 7.5), (10, 8.0)):
        now[0] = t
        lines(done, 10)
    assert out.getvalue().splitlines() == ["rendering: 3/10 frames (30 %), 2 s",
                                           "rendering: 5/10 frames (50 %), 8 s",
                                           "rendering: 10/10 frames (100 %), 8 s"]
    quiet = io.StringIO()
    short = SlowProgressLines("rendering", quiet, clock=lambda: 1.0)
    short(10, 10)
    assert quiet.getvalue() == ""


def test_image_detections_report_every_frame_to_a_progress_callback() -> None:
    from slacbench.datasets.image_pipeline import image_detections, image_rng

    data = edited("tiny-2cam", robot={"duration": 1.0},
                  cameras={"width": 160, "height": 120, "cx": 80.0, "cy": 60.0, "f": 100.0})
    scenario = scenario_from_dict(data)
    recording = simulate(scenario, 0)
    calls: list[tuple[int, int]] = []
    track = image_detections(recording, scenario, image_rng(0), warmup_frames=2,
                             progress=lambda done, total: calls.append((done, total)))
    assert calls == [(k, recording.n_frames) for k in range(1, recording.n_frames + 1)]
    assert track.pixels.shape[0] == recording.n_frames
    # quiet on request, and (a test's stderr is no terminal) by default
    image_detections(recording, scenario, image_rng(0), warmup_frames=2, progress=False)
