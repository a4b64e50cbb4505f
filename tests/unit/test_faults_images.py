"""Faults on rendered images: people MOG2 sees as blobs of their own (larger than the robot
when nearer or taller, hiding it when in front), a bumped camera, clock offsets and dropped
frames; a clean recording's detections stay what they were."""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest

from slacbench.datasets.detector import DetectionError, DetectorConfig, detect_streams
from slacbench.datasets.faults import positions_at
from slacbench.datasets.image_pipeline import (
    image_detections,
    image_rng,
    off_robot_rate,
    robot_pixels,
    simulated_frames,
    simulated_motion,
    with_detections,
    with_image_detections,
)
from slacbench.datasets.render import (
    CameraRenderer,
    RenderConfig,
    RenderError,
    RenderScene,
    SceneMotion,
    render_motion,
)
from slacbench.datasets.scenario import (
    SCENARIO_DIR,
    BumpConfig,
    ClocksConfig,
    PeopleConfig,
    load_scenario,
    scenario_from_dict,
)
from slacbench.datasets.simulator import point_pixels, simulate


@pytest.fixture(scope="module")
def small():
    """tiny-2cam at 320x240 for 8 s, its cameras 1.6 m up: quick rendered runs."""
    data = tomllib.loads((SCENARIO_DIR / "tiny-2cam.toml").read_text())
    data["robot"]["duration"] = 8.0
    data["cameras"].update(f=200.0, cx=160.0, cy=120.0, width=320, height=240)
    for mount in data["cameras"]["mounts"]:
        mount["mount_height"] = 1.6
    return scenario_from_dict(data)


def _still(scene: RenderScene, robot_xy, people_xy, frames: int = 4, warmup: int = 4):
    """Detections of camera 0 watching the robot and people standing at fixed places, after
    a warm-up on the empty room (no sensor noise or lighting change: exact silhouettes)."""
    cfg = RenderConfig(sensor_noise=0.0, light_amplitude=0.0, flicker_probability=0.0)
    n, p = scene.n_cameras, len(people_xy)
    robot = np.full((warmup + frames, n, 2), np.nan)
    robot[warmup:] = robot_xy
    people = np.zeros((p, warmup + frames, n, 2))
    people[:, warmup:] = np.asarray(people_xy, dtype=float).reshape(p, 1, 1, 2)
    present = np.zeros((p, warmup + frames), dtype=bool)
    present[:, warmup:] = True
    motion = SceneMotion(robot=robot, people=people, present=present)
    stream = render_motion(scene, motion, np.arange(warmup + frames) * 0.2, cfg,
                           np.random.default_rng(0), cameras=[0])
    groups = list(stream)
    track = detect_streams(iter(groups[warmup:]), 1, DetectorConfig(), warmup=iter(groups[:warmup]))
    assert track.blobs is not None
    last = track.blobs.at_frame(frames - 1)
    return track, track.blobs.pixel[last], track.blobs.area[last]


def _pixel(scenario, xy, z, k=0):
    cams = RenderScene.from_scenario(scenario).cameras
    return point_pixels(np.array([xy], dtype=float), cams[k:k + 1], k, z, scenario)[0][0]


def test_a_nearer_taller_person_is_a_second_larger_blob(small):
    scene = RenderScene.from_scenario(small)
    robot, person = (5.0, 3.0), (3.5, 1.8)
    track, pixels, areas = _still(scene, robot, [person])
    assert pixels.shape == (2, 2)
    # Largest first: the 1.7 m person 2.5 m away, then the 0.5 m robot 4.5 m away.
    assert areas[0] > 3 * areas[1]
    person_px = _pixel(small, person, 0.85)
    robot_px = _pixel(small, robot, small.robot.body_height / 2)
    assert np.linalg.norm(pixels[0] - person_px) < 3.0
    assert np.linalg.norm(pixels[1] - robot_px) < 3.0
    # The robot's blob is its visible silhouette.
    renderer = CameraRenderer(scene, 0, RenderConfig(), np.random.default_rng(0))
    silhouette = renderer.robot_mask(np.array([*robot, 0.0]))
    assert abs(areas[1] - silhouette.sum()) < 0.15 * silhouette.sum()
    # The paper's all-pixel centroid (the detection) is neither blob.
    detection = track.pixels[-1, 0]
    assert min(np.linalg.norm(pixels - detection, axis=1)) > 5.0


def test_a_person_in_front_hides_the_robot(small):
    scene = RenderScene.from_scenario(small)
    robot = (5.0, 2.5)
    front, behind = (3.5, 2.5), (5.7, 2.5)
    renderer = CameraRenderer(scene, 0, RenderConfig(), np.random.default_rng(0))
    pose = np.array([*robot, 0.0])
    whole = renderer.robot_mask(pose).sum()
    assert whole > 100
    assert renderer.robot_mask(pose, np.array([front])).sum() == 0
    assert renderer.robot_mask(pose, np.array([behind])).sum() == whole
    _, pixels, _ = _still(scene, robot, [front])
    assert pixels.shape[0] == 1  # one blob: the person; the robot behind them is not seen
    assert np.linalg.norm(pixels[0] - _pixel(small, front, 0.85)) < 3.0


def test_a_6dof_camera_sees_people_through_its_lens():
    sc = load_scenario("ceiling-4cam")
    scene = RenderScene.from_scenario(sc)
    k = 0
    person = (2.5, 2.0)
    cfg = RenderConfig(sensor_noise=0.0, light_amplitude=0.0, flicker_probability=0.0)
    renderer = CameraRenderer(scene, k, cfg, np.random.default_rng(0))
    empty = renderer.clean_frame(None)
    shown = renderer.clean_frame(None, np.array([person]), 0.25, 1.7)
    changed = np.any(empty != shown, axis=-1)
    vs, us = np.nonzero(changed)
    assert us.size > 200
    # The silhouette spans the lens's images of the person's feet and head.
    feet = point_pixels(np.array([person]), scene.cameras[k:k + 1], k, 0.0, sc)[0][0]
    head = point_pixels(np.array([person]), scene.cameras[k:k + 1], k, 1.7, sc)[0][0]
    for end in (feet, head):
        assert np.min(np.hypot(us - end[0], vs - end[1])) < 4.0


def _people(scenario, **people):
    return dataclasses.replace(scenario, people=PeopleConfig(**people))


def test_the_rendered_people_are_the_ideal_detections_people(small):
    sc = _people(small, count=1, visit_s=2.0, presence=0.6)
    rec = simulate(sc, 4)
    motion, lost = simulated_motion(rec, sc)
    assert not lost.any() and motion.n_people == 1
    track = image_detections(rec, sc, image_rng(4), warmup_frames=8)
    out = with_detections(rec, track)
    assert out.cameras.blobs is track.blobs and track.blobs.size > rec.n_frames
    ideal = rec.cameras.blobs
    near = 0
    for f in range(rec.n_frames):
        sl, mine = ideal.at_frame(f), track.blobs.at_frame(f)
        for k in range(2):
            image_blobs = track.blobs.pixel[mine][track.blobs.camera[mine] == k]
            for px, area in zip(ideal.pixel[sl][ideal.camera[sl] == k],
                                ideal.area[sl][ideal.camera[sl] == k], strict=True):
                if area > 1500 and image_blobs.size:  # a person well inside the image
                    near += np.min(np.linalg.norm(image_blobs - px, axis=1)) < 12.0
    assert near > 20
    # Where nobody is in the room, the blobs are the robot's alone (or nothing).
    away = ~motion.present[0]
    counts = np.zeros((rec.n_frames, 2), dtype=int)
    np.add.at(counts, (track.blobs.frame, track.blobs.camera), 1)
    assert counts[away].max() <= 1 and counts[~away].max() >= 2
    pixels, in_view = robot_pixels(rec, sc, motion)
    rate = off_robot_rate(track, np.where(in_view[..., None], pixels, np.nan))
    clean = image_detections(simulate(small, 4), small, image_rng(4), warmup_frames=8)
    assert off_robot_rate(clean, np.where(in_view[..., None], pixels, np.nan)) < 0.05 < rate
    # The truth's frames that imaged the robot are those with a blob on it in the images.
    rendered = with_image_detections(rec, sc, image_rng(4), warmup_frames=8)
    seen = rendered.ground_truth.robot_seen
    np.testing.assert_array_equal(rendered.cameras.detections, track.pixels)
    # frames where the ideal detections have the robot's blob too (which also counts a
    # robot the border cuts or a person's silhouette merges with: 60 frames, 33 here)
    assert seen.sum() > 20 and np.mean(rec.ground_truth.robot_seen[seen]) > 0.9
    for f, k in zip(*np.nonzero(seen), strict=True):
        sl = track.blobs.at_frame(int(f))
        mine = track.blobs.pixel[sl][track.blobs.camera[sl] == k]
        assert np.min(np.linalg.norm(mine - pixels[f, k], axis=1)) <= 10.0
    assert not seen[~in_view].any()


def test_a_clean_recording_gives_the_detections_and_no_blob_table(small):
    rec = simulate(small, 2)
    track = image_detections(rec, small, image_rng(2), warmup_frames=8)
    assert with_detections(rec, track).cameras.blobs is None
    # The frames slac detect --simulate writes are those the pipeline detects on.
    warm, run = simulated_frames(rec, small, image_rng(2), warmup_frames=8)
    again = detect_streams(run, 2, warmup=warm)
    np.testing.assert_array_equal(again.pixels, track.pixels)
    # Every detection of a frame with a single blob is that blob.
    counts = np.zeros(track.detected.shape, dtype=int)
    np.add.at(counts, (track.blobs.frame, track.blobs.camera), 1)
    single = track.detected & (counts == 1)
    assert single.sum() > 0.8 * track.detected.sum()
    for f, k in zip(*np.nonzero(single), strict=True):
        sl = track.blobs.at_frame(int(f))
        blob = track.blobs.pixel[sl][track.blobs.camera[sl] == k][0]
        np.testing.assert_allclose(blob, track.pixels[f, k], atol=1e-9)


def test_a_clock_offset_shows_the_robot_where_the_camera_saw_it(small):
    offset = 0.6
    sc = dataclasses.replace(small, clocks=ClocksConfig(offset_s=offset))
    rec = simulate(sc, 1)
    motion, lost = simulated_motion(rec, sc)
    t = rec.timestamps
    np.testing.assert_allclose(motion.robot[:, 0], positions_at(rec.ground_truth.robot, t,
                                                                 t - offset)[0])
    assert lost[:3].all() and not lost[3:].any()  # before the recording began
    track = image_detections(rec, sc, image_rng(1), warmup_frames=8)
    assert not track.detected[lost].any()
    shifted, in_view = robot_pixels(rec, sc, motion)
    on_time, _ = robot_pixels(rec, small, simulated_motion(rec, small)[0])
    ok = track.detected & in_view
    to_shifted = np.linalg.norm(track.pixels[ok] - shifted[ok], axis=1)
    to_on_time = np.linalg.norm(track.pixels[ok] - on_time[ok], axis=1)
    # 0.6 s at 0.4 m/s is 24 cm: several pixels at these depths.
    assert np.median(to_shifted) < 3.0 < np.median(to_on_time)


def test_dropped_frames_have_no_detection_and_no_blob(small):
    sc = dataclasses.replace(_people(small, count=1),
                             clocks=ClocksConfig(drop_probability=0.3))
    rec = simulate(sc, 5)
    _, lost = simulated_motion(rec, sc)
    assert 0.15 < lost.mean() < 0.45
    np.testing.assert_array_equal(lost, ~rec.cameras.detected & lost)
    track = image_detections(rec, sc, image_rng(5), warmup_frames=8)
    assert not track.detected[lost].any()
    assert not lost[track.blobs.frame, track.blobs.camera].any()
    # The same frames are rendered with and without drops (the people and the rendering's
    # noise do not depend on them); the frames that arrive give the same detections, but
    # for the background model's missed updates.
    full = image_detections(simulate(_people(small, count=1), 5), _people(small, count=1),
                            image_rng(5), warmup_frames=8)
    assert np.mean(track.detected[~lost] == full.detected[~lost]) > 0.95
    both = track.detected & full.detected
    assert both.sum() > 10
    assert np.median(np.linalg.norm(track.pixels[both] - full.pixels[both], axis=1)) < 0.5


def test_a_bumped_camera_renders_from_its_moved_pose(small):
    sc = dataclasses.replace(small, bump=BumpConfig(camera=0, time_s=1.0, dx=0.3, dyaw_deg=10.0))
    rec = simulate(sc, 6)
    motion, _ = simulated_motion(rec, sc)
    track = rec.ground_truth.camera_track
    assert motion.camera_track is not None and not np.array_equal(track[0, 0], track[-1, 0])
    cfg = RenderConfig(sensor_noise=0.0, light_amplitude=0.0, flicker_probability=0.0)
    scene = RenderScene.from_scenario(sc)
    frames = list(render_motion(scene, motion, rec.timestamps, cfg, np.random.default_rng(0)))
    moved = dataclasses.replace(scene, cameras=track[-1])
    for f in (0, rec.n_frames - 1):
        cams = dataclasses.replace(scene, cameras=track[f])
        # The same texture stream as render_motion's first child for camera 0.
        grain = np.random.default_rng(0).spawn(2)[0]
        expected = CameraRenderer(cams, 0, cfg, grain).frame(motion.robot[f, 0], 1.0,
                                                            np.random.default_rng(1))
        np.testing.assert_array_equal(frames[f][0], expected)
    assert np.any(frames[-1][0] != CameraRenderer(scene, 0, cfg, np.random.default_rng(0).spawn(
        2)[0]).frame(motion.robot[-1, 0], 1.0, np.random.default_rng(1)))
    assert not np.array_equal(moved.cameras, scene.cameras)
    # Camera 1 did not move: its frames are those of the fixed scene.
    fixed = list(render_motion(scene, dataclasses.replace(motion, camera_track=None),
                               rec.timestamps, cfg, np.random.default_rng(0)))
    np.testing.assert_array_equal(frames[-1][1], fixed[-1][1])


def test_people_of_a_window_cannot_be_redrawn(small):
    sc = _people(small, count=1)
    rec = simulate(sc, 0).window(5, 30)
    with pytest.raises(DetectionError, match="needs the whole recording"):
        simulated_motion(rec, sc)


def test_scene_motion_and_person_colours_are_validated():
    with pytest.raises(RenderError, match=r"\(T, n, 2\)"):
        SceneMotion(robot=np.zeros((3, 2)))
    with pytest.raises(RenderError, match="people must be"):
        SceneMotion(robot=np.zeros((3, 2, 2)), people=np.zeros((1, 3, 2, 2)),
                    present=np.zeros((1, 4), dtype=bool))
    with pytest.raises(RenderError, match="person_colors"):
        RenderConfig(person_colors=())
    cfg = RenderConfig.from_mapping({"person_colors": [[1, 2, 3]]})
    assert cfg.person_colors == ((1, 2, 3),)
