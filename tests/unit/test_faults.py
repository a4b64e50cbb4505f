"""Faults injected by the simulator: each changes exactly what it should."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slacbench.core.models import project, project6, relative_increments
from slacbench.datasets.faults import (
    cylinder_silhouette_area,
    fault_streams,
    person_paths,
    person_presence,
)
from slacbench.datasets.scenario import (
    BumpConfig,
    ClocksConfig,
    KidnapConfig,
    PeopleConfig,
    ScenarioError,
    WheelsConfig,
    load_scenario,
    scenario_from_dict,
)
from slacbench.datasets.simulator import (
    camera_heights,
    camera_intrinsics_of,
    camera_lenses,
    false_detection_rate,
    point_pixels,
    sight_crossed,
    simulate,
)
from slacbench.datasets.sources import SourceError, SourceSpec


@pytest.fixture(scope="module")
def tiny():
    return load_scenario("tiny-2cam")


def _with(scenario, **sections):
    return dataclasses.replace(scenario, **sections)


def _planar_pixels(rec, scenario, xy, camera, k):
    return project(xy, camera, camera_intrinsics_of(scenario), camera_heights(scenario)[k])[0]


def test_no_fault_sections_and_default_sections_give_the_same_recording(tiny):
    plain = simulate(tiny, 4)
    off = simulate(_with(tiny, bump=BumpConfig(), clocks=ClocksConfig(), wheels=WheelsConfig(),
                         kidnap=KidnapConfig()), 4)
    np.testing.assert_array_equal(plain.odometry, off.odometry)
    np.testing.assert_array_equal(plain.cameras.detections, off.cameras.detections)
    np.testing.assert_array_equal(plain.ground_truth.robot, off.ground_truth.robot)
    assert off.ground_truth.camera_track is None and off.ground_truth.odometry_scale is None


def test_a_bumped_camera_jumps_and_its_detections_follow_the_new_pose(tiny):
    sc = _with(tiny, cameras=dataclasses.replace(tiny.cameras, pixel_sigma=1e-9),
               bump=BumpConfig(camera=1, time_s=10.0, translation_m=0.1, rotation_deg=5.0))
    rec = simulate(sc, 2)
    gt = rec.ground_truth
    before, after = gt.camera_track[0], gt.camera_track[-1]
    np.testing.assert_array_equal(gt.cameras, after)
    np.testing.assert_array_equal(before[0], after[0])  # the other camera stays
    assert math.isclose(np.linalg.norm(after[1, :2] - before[1, :2]), 0.1)
    assert math.isclose(abs(after[1, 2] - before[1, 2]), math.radians(5.0))
    k0 = int(np.searchsorted(rec.timestamps, 10.0))
    assert np.array_equal(gt.camera_track[k0 - 1], before)
    assert np.array_equal(gt.camera_track[k0], after)
    seen = np.flatnonzero(rec.cameras.detected[:, 1])
    late, early = seen[seen >= k0], seen[seen < k0]
    assert late.size and early.size
    robot = gt.robot[:, :2]
    np.testing.assert_allclose(rec.cameras.detections[late, 1],
                               _planar_pixels(rec, sc, robot[late], after[1], 1), atol=1e-6)
    np.testing.assert_allclose(rec.cameras.detections[early, 1],
                               _planar_pixels(rec, sc, robot[early], before[1], 1), atol=1e-6)


def test_a_knocked_6dof_camera_moves_all_six_numbers():
    sc = load_scenario("ceiling-4cam")
    sc = _with(sc, robot=dataclasses.replace(sc.robot, duration=8.0),
               bump=BumpConfig(camera=2, time_s=4.0, knock=True))
    rec = simulate(sc, 0)
    before, after = rec.ground_truth.camera_track[0], rec.ground_truth.camera_track[-1]
    assert np.all(before[2] != after[2])
    np.testing.assert_array_equal(np.delete(before, 2, axis=0), np.delete(after, 2, axis=0))
    assert math.isclose(np.linalg.norm(after[2, :3] - before[2, :3]), 0.3)


def test_explicit_bump_steps_move_by_those_amounts(tiny):
    rec = simulate(_with(tiny, bump=BumpConfig(camera=0, time_s=5.0, dx=0.05, dyaw_deg=-2.0)), 0)
    step = rec.ground_truth.camera_track[-1] - rec.ground_truth.camera_track[0]
    np.testing.assert_allclose(step[0], [0.05, 0.0, math.radians(-2.0)], atol=1e-12)


def test_clock_offsets_show_the_robot_at_the_interpolated_time(tiny):
    sc = _with(tiny, cameras=dataclasses.replace(tiny.cameras, pixel_sigma=1e-9),
               clocks=ClocksConfig(offset_s=[0.1, 0.15]))
    rec = simulate(sc, 1)
    np.testing.assert_array_equal(rec.ground_truth.camera_time_offset, [0.1, 0.15])
    t, truth = rec.timestamps, rec.ground_truth.robot
    for k, offset in enumerate((0.1, 0.15)):
        seen = np.flatnonzero(rec.cameras.detected[:, k])
        when = t[seen] - offset
        xy = np.column_stack([np.interp(when, t, truth[:, 0]), np.interp(when, t, truth[:, 1])])
        want = _planar_pixels(rec, sc, xy, rec.ground_truth.cameras[k], k)
        np.testing.assert_allclose(rec.cameras.detections[seen, k], want, atol=1e-6)
        assert not rec.cameras.detected[0, k]  # before the recording began


def test_dropped_frames_and_jitter(tiny):
    rec = simulate(_with(tiny, clocks=ClocksConfig(jitter_s=0.02, drop_probability=0.3)), 1)
    plain = simulate(tiny, 1)
    kept = rec.cameras.detected.sum() / plain.cameras.detected.sum()
    assert 0.55 < kept < 0.85
    assert not np.any(rec.cameras.detected & ~plain.cameras.detected)


def test_wheel_errors_scale_the_odometry(tiny):
    sc = _with(tiny, odometry=dataclasses.replace(tiny.odometry, trans_floor=1e-9,
                                                  trans_per_m=0.0, rot_floor=1e-9,
                                                  rot_per_rad=0.0, rot_per_m=0.0),
               wheels=WheelsConfig(scale_error=0.02, wheelbase_error=0.01))
    rec = simulate(sc, 0)
    np.testing.assert_allclose(rec.ground_truth.odometry_scale, [1.02, 1 / 1.01])
    true_u = relative_increments(rec.ground_truth.robot)[1:]
    moved = np.linalg.norm(true_u[:, :2], axis=1)
    turned = np.abs(true_u[:, 2]) > 1e-3
    ratio = np.linalg.norm(rec.odometry[1:, :2], axis=1) / moved
    np.testing.assert_allclose(ratio, 1.02, rtol=1e-6)
    np.testing.assert_allclose(rec.odometry[1:, 2][turned] / true_u[turned, 2], 1 / 1.01,
                               rtol=1e-4)


def test_the_odometry_sections_wheel_scale_error_is_the_same_truth(tiny):
    sc = _with(tiny, odometry=dataclasses.replace(tiny.odometry, wheel_scale_error=0.03))
    np.testing.assert_allclose(simulate(sc, 0).ground_truth.odometry_scale, [1.03, 1.0])
    same = simulate(_with(tiny, wheels=WheelsConfig(scale_error=0.03)), 0)
    np.testing.assert_array_equal(simulate(sc, 0).odometry, same.odometry)


def test_wheel_slips_shorten_the_translation(tiny):
    rec = simulate(_with(tiny, wheels=WheelsConfig(slip_rate_per_min=20.0,
                                                   slip_translation_max=0.3)), 0)
    plain = simulate(tiny, 0)
    short = np.linalg.norm(rec.odometry[:, :2], axis=1) < 0.31 * np.linalg.norm(
        plain.odometry[:, :2], axis=1)
    assert short.sum() >= 5
    np.testing.assert_array_equal(rec.odometry[~short, :2], plain.odometry[~short, :2])


def test_kidnapping_moves_the_truth_not_the_odometry(tiny):
    sc = _with(tiny, kidnap=KidnapConfig(time_s=8.0, x=4.5, y=3.5, yaw_deg=90.0))
    rec, plain = simulate(sc, 0), simulate(tiny, 0)
    k0 = 40
    np.testing.assert_array_equal(rec.ground_truth.robot[:k0], plain.ground_truth.robot[:k0])
    np.testing.assert_allclose(rec.ground_truth.robot[k0], [4.5, 3.5, math.pi / 2])
    np.testing.assert_array_equal(rec.odometry[:k0 + 1], plain.odometry[:k0 + 1])
    jump = np.linalg.norm(rec.ground_truth.robot[k0, :2] - rec.ground_truth.robot[k0 - 1, :2])
    assert jump > 1.0 and np.linalg.norm(rec.odometry[k0, :2]) < 0.2
    random_put = simulate(_with(tiny, kidnap=KidnapConfig(time_s=8.0)), 0).ground_truth.robot
    assert np.linalg.norm(random_put[k0, :2] - plain.ground_truth.robot[k0, :2]) > 1e-3


def test_same_seed_same_faulty_recording():
    sc = load_scenario("ceiling-4cam")
    sc = _with(sc, robot=dataclasses.replace(sc.robot, duration=6.0),
               bump=BumpConfig(camera=0, time_s=3.0, translation_m=0.05, rotation_deg=3.0),
               clocks=ClocksConfig(offset_s=0.05, jitter_s=0.01, drop_probability=0.1),
               wheels=WheelsConfig(scale_error=0.01, slip_rate_per_min=10.0))
    a, b = simulate(sc, 5), simulate(sc, 5)
    np.testing.assert_array_equal(a.cameras.detections, b.cameras.detections)
    np.testing.assert_array_equal(a.odometry, b.odometry)
    np.testing.assert_array_equal(a.ground_truth.camera_track, b.ground_truth.camera_track)
    seen = np.flatnonzero(a.cameras.detected[:, 1])
    when = a.timestamps[seen] - 0.05
    assert when.size
    lenses = camera_lenses(sc)
    px = project6(np.column_stack([np.interp(when, a.timestamps, a.ground_truth.robot[:, j])
                                   for j in (0, 1, 2)]),
                  a.ground_truth.cameras[1:2], lenses[1], sc.robot.detected_point_height)[0]
    # jitter of 10 ms at under 1 m/s and 2 px noise: within a few px
    assert np.median(np.linalg.norm(a.cameras.detections[seen, 1] - px[:, 0], axis=1)) < 8.0


@pytest.mark.parametrize(("section", "table", "needle"), [
    ("bump", {"camera": 7, "translation_m": 0.1}, "[bump] camera 7"),
    ("bump", {"translation_m": -0.1}, "[bump] translation_m"),
    ("bump", {"knock": True, "translation_m": 0.1}, "only one"),
    ("bump", {"dz": 0.1}, "planar"),
    ("bump", {"translation_m": 0.1, "time_s": 99.0}, "past the drive"),
    ("clocks", {"offset_s": [0.1]}, "2 cameras"),
    ("clocks", {"offset_s": "late"}, "[clocks] offset_s"),
    ("clocks", {"drop_probability": 1.0}, "drop_probability"),
    ("wheels", {"scale_error": 0.7}, "[wheels] scale_error"),
    ("wheels", {"slip_translation_min": 0.6, "slip_translation_max": 0.5}, "slip_translation"),
    ("kidnap", {"time_s": 5.0, "x": 1.0}, "[kidnap]"),
    ("kidnap", {"time_s": float("nan")}, "[kidnap] time_s"),
    ("people", {"count": -1}, "[people] count"),
    ("people", {"speed_spread": 2.0}, "speed_spread"),
])
def test_bad_fault_values_give_one_line_errors(section, table, needle):
    data = {"name": "t", "room": {"width": 6.0, "depth": 5.0},
            "robot": {"duration": 20.0},
            "cameras": {"mounts": [{"x": 0.0, "y": 2.5, "yaw_deg": 0.0},
                                   {"x": 6.0, "y": 1.0, "yaw_deg": 160.0}]},
            section: table}
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(data)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_both_wheel_scale_keys_are_refused():
    with pytest.raises(ScenarioError, match="give one"):
        scenario_from_dict({"name": "t", "odometry": {"wheel_scale_error": 0.02},
                            "wheels": {"scale_error": 0.02}})


def test_fault_settings_are_sweep_edits():
    spec = SourceSpec(source="tiny-2cam", scenario_set=(("bump.translation_m", 0.1),
                                                       ("clocks.offset_s", 0.1)))
    rec = spec.load(0)
    assert rec.ground_truth.camera_track is not None
    np.testing.assert_array_equal(rec.ground_truth.camera_time_offset, [0.1, 0.1])
    with pytest.raises(SourceError, match="bump"):
        SourceSpec(source="tiny-2cam", scenario_set=(("bump.camera", 5),
                                                    ("bump.translation_m", 0.1))).load(0)


def _people_recording(scenario, seed, **people):
    sc = _with(scenario, cameras=dataclasses.replace(scenario.cameras, pixel_sigma=1e-9),
               people=PeopleConfig(**people))
    return sc, simulate(sc, seed)


def test_people_are_blobs_at_their_projected_centroids(tiny):
    sc, rec = _people_recording(tiny, 3, count=2, presence=0.6)
    rng = fault_streams(3)["people"]
    paths = person_paths(sc.people, sc.room, rec.n_frames, sc.robot.rate, rng)
    present = person_presence(sc.people, rec.n_frames, sc.robot.rate, rng)
    blobs = rec.cameras.blobs
    matched = 0
    for p in range(2):
        for k in range(rec.n_cameras):
            px, _, vis = point_pixels(paths[p], np.repeat(rec.ground_truth.cameras[k:k + 1],
                                                         rec.n_frames, axis=0),
                                      k, 0.5 * sc.people.height, sc)
            for f in np.flatnonzero(vis & present[p]):
                sl = blobs.at_frame(int(f))
                mine = blobs.pixel[sl][blobs.camera[sl] == k]
                assert np.min(np.linalg.norm(mine - px[f], axis=1)) < 1e-6
                matched += 1
            for f in np.flatnonzero(~present[p]):
                sl = blobs.at_frame(int(f))
                mine = blobs.pixel[sl][blobs.camera[sl] == k]
                assert mine.size == 0 or np.min(np.linalg.norm(mine - px[f], axis=1)) > 1e-3
    assert matched > 50


def test_the_detection_is_the_largest_blob_and_some_are_false(tiny):
    plain = simulate(dataclasses.replace(tiny, cameras=dataclasses.replace(
        tiny.cameras, pixel_sigma=1e-9)), 3)
    _, rec = _people_recording(tiny, 3, count=1)
    blobs = rec.cameras.blobs
    robot_frames = 0
    for f in range(rec.n_frames):
        sl = blobs.at_frame(f)
        for k in range(rec.n_cameras):
            mine = blobs.camera[sl] == k
            assert rec.cameras.detected[f, k] == mine.any()
            if mine.any():
                i = int(np.argmax(np.where(mine, blobs.area[sl], -1.0)))
                np.testing.assert_array_equal(rec.cameras.detections[f, k], blobs.pixel[sl][i])
            if plain.cameras.detected[f, k]:
                robot_frames += bool(np.any(np.all(blobs.pixel[sl][mine]
                                                   == plain.cameras.detections[f, k], axis=1)))
    assert robot_frames > 0  # the robot is among the blobs where no one hides it
    rate = false_detection_rate(rec.cameras.detections, rec.cameras.detected,
                                plain.cameras.detections)
    # one person of 1.7 m always in this small room is the larger blob most of the time
    assert 0.5 < rate < 0.95
    _, fewer = _people_recording(tiny, 3, count=1, presence=0.3)
    assert false_detection_rate(fewer.cameras.detections, fewer.cameras.detected,
                                plain.cameras.detections) < rate


def test_a_person_on_the_sight_line_hides_the_robot():
    cam, robot = np.array([[0.0, 0.0]]), np.array([[4.0, 0.0]])
    on_line = sight_crossed(cam, 1.2, robot, 0.25, np.array([[2.0, 0.1]]), 0.25, 1.7)
    beside = sight_crossed(cam, 1.2, robot, 0.25, np.array([[2.0, 0.5]]), 0.25, 1.7)
    behind = sight_crossed(cam, 1.2, robot, 0.25, np.array([[5.0, 0.0]]), 0.25, 1.7)
    # from a ceiling camera at 3 m the line is above a person's head far from the robot
    overhead = sight_crossed(cam, 3.0, robot, 0.25, np.array([[0.5, 0.0]]), 0.25, 1.7)
    near_robot = sight_crossed(cam, 3.0, robot, 0.25, np.array([[3.5, 0.0]]), 0.25, 1.7)
    assert on_line[0] and near_robot[0]
    assert not (beside[0] or behind[0] or overhead[0])


def test_cylinder_silhouette_of_a_horizontal_view():
    f, depth, r, h = 400.0, 4.0, 0.25, 1.7
    area = cylinder_silhouette_area(np.array([320.0, 300.0]), np.array([320.0, 300 - h * f / depth]),
                                    np.array(depth), r, f)
    width = 2 * r * f / depth
    assert math.isclose(float(area), width * h * f / depth + math.pi * (width / 2) ** 2)


def test_people_in_a_6dof_scenario_and_with_every_fault():
    sc = load_scenario("ceiling-4cam")
    sc = _with(sc, robot=dataclasses.replace(sc.robot, duration=6.0),
               people=PeopleConfig(count=3), bump=BumpConfig(camera=1, knock=True),
               clocks=ClocksConfig(offset_s=0.1, drop_probability=0.1),
               wheels=WheelsConfig(scale_error=0.02), kidnap=KidnapConfig(time_s=4.0))
    a, b = simulate(sc, 2), simulate(sc, 2)
    assert a.cameras.blobs.size > a.cameras.detected.sum()  # more blobs than detections
    np.testing.assert_array_equal(a.cameras.blobs.pixel, b.cameras.blobs.pixel)
    assert np.all(a.cameras.blobs.area > 0)
