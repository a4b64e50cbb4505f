"""Frames of 6-DOF cameras through distorting lenses, their MOG2 detections, and 6-DOF rigs."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from slacbench.core.models import LensIntrinsics, project6
from slacbench.core.recording import load_recording
from slacbench.datasets.centroid_bias import (
    CentroidBiasModel,
    SilhouetteCorrection,
    centroid_residuals,
)
from slacbench.datasets.detector import DetectionError, DetectionTrack, detect_streams
from slacbench.datasets.footage import read_detections_csv
from slacbench.datasets.image_pipeline import image_detections, with_detections
from slacbench.datasets.render import (
    CameraRenderer,
    RenderConfig,
    RenderError,
    RenderScene,
    lens_canvas,
    render_frames,
)
from slacbench.datasets.scenario import Box, RoomConfig, load_scenario
from slacbench.datasets.simulator import simulate, true_cameras6
from slacbench.eval.cli import main

#: A small wide lens with visible barrel distortion (the ceiling scenario's, at half size).
LENS = LensIntrinsics(fx=150.0, fy=150.0, cx=160.0, cy=120.0, width=320, height=240,
                      k1=-0.25, k2=0.07, p1=0.001, p2=-0.001)
PINHOLE = dataclasses.replace(LENS, k1=0.0, k2=0.0, p1=0.0, p2=0.0)
ROOM = RoomConfig(width=8.0, depth=6.0, wall_height=3.2,
                  furniture=(Box(5.0, 3.5, 6.0, 4.5, height=0.8),))
#: A tilted ceiling camera in a corner and one looking nearly straight down.
CAMERAS = np.array([[0.5, 0.5, 2.8, math.radians(2.0), math.radians(50.0), math.radians(35.0)],
                    [4.0, 3.0, 3.0, 0.0, math.radians(80.0), math.radians(90.0)]])
POINT_HEIGHT = 0.25
#: No texture and no noise: pixel colours are exact where geometry is compared.
PLAIN = RenderConfig(texture_grain=0.0, sensor_noise=0.0, baseboard_height=0.3)


def _scene(lens: LensIntrinsics = LENS, cameras: np.ndarray = CAMERAS) -> RenderScene:
    return RenderScene(room=ROOM, cameras=cameras, lenses=(lens,) * cameras.shape[0],
                       robot_radius=0.2, robot_height=0.5)


def _renderer(lens: LensIntrinsics = LENS, k: int = 0, config: RenderConfig = PLAIN) -> CameraRenderer:
    return CameraRenderer(_scene(lens), k, config, np.random.default_rng(0))


def test_distorted_frame_is_the_pinhole_frame_through_the_lens():
    pose = np.array([3.0, 2.5, 0.0])
    distorted = _renderer(LENS).clean_frame(pose)
    pinhole = _renderer(PINHOLE).clean_frame(pose)
    assert distorted.shape == pinhole.shape == (240, 320, 3)
    # OpenCV's own undistortion of the lens's frame gives the pinhole camera's frame back.
    undone = cv2.undistort(distorted, LENS.matrix(), LENS.distortion())
    diff = np.abs(undone.astype(int) - pinhole.astype(int)).max(axis=2)[20:-20, 20:-20]
    assert diff.mean() < 5.0 and (diff > 40).mean() < 0.02
    # ... while the frames themselves differ: the lens bends the room.
    raw = np.abs(distorted.astype(int) - pinhole.astype(int)).max(axis=2)[20:-20, 20:-20]
    assert raw.mean() > 10.0


def test_straight_walls_bend_as_the_lens_model_says():
    # The baseboard along the far wall (y = 6 m), halfway up it: a straight line in the room.
    xs = np.linspace(1.0, 7.5, 30)
    line = np.column_stack([xs, np.full(xs.size, 6.0), np.zeros(xs.size)])
    base = np.array(PLAIN.baseboard_color)

    def on_baseboard(image: np.ndarray, lens: LensIntrinsics) -> np.ndarray:
        px, _, seen = project6(line, CAMERAS[0], lens, 0.5 * PLAIN.baseboard_height)
        assert seen.all()
        uv = np.round(px[:, 0]).astype(int)
        return np.abs(image[uv[:, 1], uv[:, 0]].astype(int) - base).max(axis=1) < 12

    distorted = _renderer(LENS).clean_frame(None)
    pinhole = _renderer(PINHOLE).clean_frame(None)
    px, _, _ = project6(line, CAMERAS[0], LENS, 0.0)
    assert np.ptp(px[:, 0, 1]) > 40.0  # the line's image is far from straight
    assert on_baseboard(distorted, LENS).mean() > 0.9
    assert on_baseboard(pinhole, PINHOLE).mean() > 0.9
    # Where the lens model puts the curve, the pinhole frame shows no baseboard.
    assert on_baseboard(pinhole, LENS).mean() < 0.2


@pytest.mark.parametrize("k", [0, 1])
def test_robot_silhouette_covers_the_projected_point(k):
    renderer = _renderer(LENS, k)
    for x, y in [(3.0, 2.5), (2.0, 4.0), (5.5, 2.0)]:
        pose = np.array([x, y, 0.4])
        mask = renderer.robot_mask(pose)
        px, depth, seen = project6(pose[None], CAMERAS[k], LENS, POINT_HEIGHT)
        assert seen[0, 0]
        vs, us = np.nonzero(mask)
        # The body's image spans the detected point, and its size is the body's at that depth.
        assert us.min() < px[0, 0, 0] < us.max() and vs.min() < px[0, 0, 1] < vs.max()
        diameter = 2 * 0.2 * LENS.fx / depth[0, 0]
        assert 0.5 * diameter < us.max() - us.min() + 1 < 3.0 * diameter


def test_undistorted_6dof_lens_draws_straight_into_its_image():
    renderer = _renderer(PINHOLE)
    assert renderer.background.shape == (240, 320, 3)
    canvas = lens_canvas(LENS)
    # The canvas holds every imaged direction: wider than the image, at the lens's focal length.
    assert canvas.pinhole.width > LENS.width and canvas.pinhole.height > LENS.height
    assert canvas.pinhole.fx == LENS.fx


def test_ceiling_camera_frames_through_mog2_find_the_robot():
    scene = _scene()
    path = np.column_stack([np.linspace(2.0, 5.0, 12), np.linspace(2.0, 3.0, 12), np.zeros(12)])
    poses = np.concatenate([np.full((6, 3), np.nan), path])
    frames = render_frames(scene, poses, np.arange(poses.shape[0]) * 0.2, RenderConfig(),
                           np.random.default_rng(4))
    warm = [next(frames) for _ in range(6)]
    track = detect_streams(frames, 2, warmup=warm)
    px, _, seen = project6(path, CAMERAS, LENS, POINT_HEIGHT)
    ok = track.detected & seen
    assert ok.mean() > 0.8
    error = np.linalg.norm(track.pixels[ok] - px[ok], axis=-1)
    # Seen from above the blob is the top disc and the near side: its centroid lies within a
    # third of the body's image of the detected point (the bias is measured in centroid_bias).
    assert error.max() < 8.0


def test_render_scene_refuses_a_mixed_or_short_rig():
    with pytest.raises(RenderError, match="one lens per camera"):
        RenderScene(room=ROOM, cameras=CAMERAS, lenses=(LENS,), robot_radius=0.2, robot_height=0.5)
    with pytest.raises(RenderError, match="no intrinsics or mount heights"):
        RenderScene(room=ROOM, cameras=CAMERAS, lenses=(LENS, LENS), mount_heights=np.ones(2),
                    robot_radius=0.2, robot_height=0.5)
    with pytest.raises(RenderError, match="planar cameras need"):
        RenderScene(room=ROOM, cameras=CAMERAS[:, :3], mount_heights=np.ones(2),
                    robot_radius=0.2, robot_height=0.5)


#: A small 6-DOF rig: a tilted wall camera and a ceiling camera behind barrel-distorting
#: lenses (the wall camera with its own), in the keys of a scenario file.
RIG6 = """
name = "rig6"
[room]
width = 6.0
depth = 5.0
wall_height = 3.0
[robot]
path = "loop"
speed = 0.4
duration = 4.0
rate = 5.0
margin = 1.2
[cameras]
f = 150.0
cx = 160.0
cy = 120.0
width = 320
height = 240
k1 = -0.25
k2 = 0.07
pixel_sigma = 2.0
[[cameras.mounts]]
x = 0.1
y = 2.5
z = 1.8
roll_deg = 1.0
pitch_deg = 20.0
yaw_deg = 0.0
fx = 160.0
fy = 161.0
k1 = -0.2
k2 = 0.05
p1 = 0.001
[[cameras.mounts]]
x = 3.0
y = 4.4
z = 2.8
roll_deg = -2.0
pitch_deg = 60.0
yaw_deg = -90.0
"""


@pytest.fixture(scope="module")
def rig6(tmp_path_factory):
    path = tmp_path_factory.mktemp("rig6") / "rig6.toml"
    path.write_text(RIG6)
    return path


def test_image_pipeline_detects_through_6dof_lenses(rig6):
    scenario = load_scenario(rig6)
    recording = simulate(scenario, seed=3)
    track = image_detections(recording, scenario, np.random.default_rng(5), warmup_frames=6)
    res = centroid_residuals(recording, track)
    assert res.camera.size > 0.6 * recording.n_frames * recording.n_cameras
    assert np.abs(res.residual).max() < 8.0
    out = with_detections(recording, track)
    assert out.cameras is not None and out.cameras.camera_dim == 6
    assert out.cameras.lenses == recording.cameras.lenses
    assert out.cameras.point_height == recording.cameras.point_height
    # The pooled bias model lowers the rig's one detected point by its offset.
    model = CentroidBiasModel.fit([(recording, res)], "height", pooled=True)
    fixed = model.apply(out)
    assert fixed.cameras.point_height == pytest.approx(
        out.cameras.point_height - model.coefficients[0][0])
    with pytest.raises(DetectionError, match="pooled"):
        CentroidBiasModel.fit([(recording, res)], "height")
    with pytest.raises(DetectionError, match="6-DOF"):
        CentroidBiasModel.fit([(recording, res)], "depth", pooled=True)


def test_point_height_bias_model_recovers_an_offset(rig6):
    scenario = load_scenario(rig6)
    recording = simulate(scenario, seed=4)
    rig, gt = recording.cameras, recording.ground_truth
    # Detections of a point 3 cm lower than the rig says, with 0.3 px noise.
    px, _, seen = project6(gt.robot, gt.cameras, rig.lenses, rig.point_height - 0.03)
    inside = seen & np.all((px >= 0) & (px < [320, 240]), axis=-1)
    px = px + np.random.default_rng(0).normal(0.0, 0.3, px.shape)
    track = DetectionTrack(pixels=np.where(inside[..., None], px, np.nan), detected=inside,
                           area=np.zeros(inside.shape, dtype=np.int64))
    model = CentroidBiasModel.fit([(recording, centroid_residuals(recording, track))], "height",
                                  pooled=True)
    assert model.coefficients[0][0] == pytest.approx(0.03, abs=0.003)


def test_detect_rig_with_6dof_mounts_round_trips(rig6, tmp_path):
    scenario = load_scenario(rig6)
    frames = tmp_path / "frames"
    assert main(["detect", "--simulate", str(rig6), "--seed", "1", "--warmup", "6",
                 "--frames", str(frames), "--recording", str(tmp_path / "sim")]) == 0
    simulated = load_recording(tmp_path / "sim")
    assert simulated.cameras.camera_dim == 6
    # Detect the written videos, then build a recording from the CSV, odometry and the rig.
    det = tmp_path / "det.csv"
    assert main(["detect", str(frames / "cam0.avi"), str(frames / "cam1.avi"),
                 "--background", "first-frame", "--out", str(det)]) == 0
    table = read_detections_csv(det)
    truth = simulated.ground_truth.robot
    t = np.arange(6 + truth.shape[0]) / scenario.robot.rate
    poses = np.vstack([np.repeat(truth[:1], 6, axis=0), truth])
    odo = tmp_path / "odo.csv"
    odo.write_text("time_s,x_m,y_m,yaw_rad\n" + "\n".join(
        f"{a:.3f},{b:.6f},{c:.6f},{d:.6f}" for a, (b, c, d) in zip(t, poses, strict=True)))
    assert main(["detect", "--from-csv", str(det), "--odometry", str(odo), "--rig", str(rig6),
                 "--recording", str(tmp_path / "rec"), "--height-offset", "0.02"]) == 0
    rec = load_recording(tmp_path / "rec")
    assert rec.camera_dim == 6 and rec.n_frames == 6 + truth.shape[0]
    assert rec.cameras.lenses == tuple(scenario.cameras.lens(k) for k in range(2))
    assert rec.cameras.lenses[0].fx == 160.0 and rec.cameras.lenses[0].p1 == 0.001
    np.testing.assert_allclose(rec.prior.camera_mean, true_cameras6(scenario))
    assert rec.prior.camera_cov.shape == (2, 6, 6)
    assert rec.cameras.point_height == pytest.approx(scenario.robot.detected_point_height - 0.02)
    np.testing.assert_array_equal(rec.cameras.detected, table.detected.reshape(2, -1).T)
    # The videos' detections are the in-process ones (frame k of the run is video frame 6 + k).
    run = rec.cameras.detected[6:]
    both = run & simulated.cameras.detected
    assert both.sum() > 0.8 * simulated.cameras.detected.sum()
    np.testing.assert_allclose(rec.cameras.detections[6:][both],
                               simulated.cameras.detections[both], atol=1.5)


def test_silhouette_bias_is_the_rendered_body_centroid():
    renderer = _renderer(LENS, 1)
    correction = SilhouetteCorrection(radius=0.2, body_height=0.5, sides=96)
    floor = np.array([[3.0, 2.5], [2.0, 4.0], [5.5, 2.0], [4.2, 3.4], [1.5, 3.0], [6.5, 3.0]])
    bias, area = correction.silhouette(floor, CAMERAS[1], LENS, POINT_HEIGHT)
    point, _, _ = project6(floor, CAMERAS[1], LENS, POINT_HEIGHT)
    for i, xy in enumerate(floor):
        vs, us = np.nonzero(renderer.robot_mask(np.array([xy[0], xy[1], 0.0])))
        np.testing.assert_allclose(point[i, 0] + bias[i], [us.mean(), vs.mean()], atol=0.4)
        assert area[i] == pytest.approx(us.size, rel=0.1)
    # Seen from nearly straight above, the body's top and the lens pull the centroid off the
    # point (by 2-10 px at the full-size ceiling-4cam lens).
    assert np.abs(bias).max() > 1.0


def test_silhouette_correction_returns_detections_to_the_point(rig6):
    scenario = load_scenario(rig6)
    recording = simulate(scenario, seed=2)
    rig, gt = recording.cameras, recording.ground_truth
    correction = SilhouetteCorrection(scenario.robot.radius, scenario.robot.body_height)
    ideal, _, seen = project6(gt.robot, gt.cameras, rig.lenses, rig.point_height)
    blob = ideal.copy()
    area = np.zeros(ideal.shape[:2])
    for k, lens in enumerate(rig.lenses):
        bias, area[:, k] = correction.silhouette(gt.robot[:, :2], gt.cameras[k], lens,
                                                 rig.point_height)
        blob[:, k] += bias
    inside = seen & np.all((blob >= 0) & (blob < [319, 239]), axis=-1)
    track = DetectionTrack(pixels=np.where(inside[..., None], blob, np.nan), detected=inside,
                           area=np.zeros(inside.shape, dtype=np.int64))
    # Hand-measured cameras equal to the truth: the correction is then exact up to its
    # fixed-point steps.
    exact = dataclasses.replace(recording, prior=dataclasses.replace(recording.prior,
                                                                     camera_mean=gt.cameras))
    fixed = correction.apply(with_detections(exact, track))
    ok = fixed.cameras.detected
    assert ok.sum() > 0.95 * inside.sum()
    np.testing.assert_allclose(fixed.cameras.detections[ok], ideal[ok], atol=0.05)
    assert np.abs(blob[ok] - ideal[ok]).max() > 1.0
    # A blob of half the body's image is a body half hidden (by furniture): dropped.
    hidden = np.zeros(inside.shape, dtype=bool)
    hidden[::3] = True
    seen_area = np.where(hidden, 0.5, 1.0) * area
    kept = correction.apply(with_detections(exact, track), area=seen_area).cameras.detected
    np.testing.assert_array_equal(kept, ok & ~hidden)
    with pytest.raises(DetectionError, match="areas"):
        correction.apply(with_detections(exact, track), area=seen_area[1:])
    with pytest.raises(DetectionError, match="radius"):
        SilhouetteCorrection(radius=0.0, body_height=0.5)


def test_detect_silhouette_option_corrects_6dof_detections_only(rig6, tmp_path, capsys):
    assert main(["detect", "--simulate", str(rig6), "--seed", "1", "--warmup", "6",
                 "--recording", str(tmp_path / "raw")]) == 0
    assert main(["detect", "--simulate", str(rig6), "--seed", "1", "--warmup", "6",
                 "--silhouette", "--recording", str(tmp_path / "fixed")]) == 0
    raw, fixed = load_recording(tmp_path / "raw"), load_recording(tmp_path / "fixed")
    both = raw.cameras.detected & fixed.cameras.detected
    assert both.sum() > 0.95 * raw.cameras.detected.sum()
    moved = np.linalg.norm(fixed.cameras.detections[both] - raw.cameras.detections[both], axis=-1)
    assert 0.0 < moved.max() < 8.0
    assert fixed.cameras.point_height == raw.cameras.point_height
    capsys.readouterr()
    assert main(["detect", "--simulate", "tiny-2cam", "--warmup", "2", "--silhouette",
                 "--recording", str(tmp_path / "planar")]) == 2
    assert "6-DOF" in capsys.readouterr().err
