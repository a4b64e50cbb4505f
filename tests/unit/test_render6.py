"""Frames of 6-DOF cameras through distorting lenses, their MOG2 detections, and 6-DOF rigs."""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest

from slacbench.core.models import LensIntrinsics, project6
from slacbench.datasets.detector import detect_streams
from slacbench.datasets.render import (
    CameraRenderer,
    RenderConfig,
    RenderError,
    RenderScene,
    lens_canvas,
    render_frames,
)
from slacbench.datasets.scenario import Box, RoomConfig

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
