"""The 6-DOF camera model: the planar camera as its special case, OpenCV's lens model, analytic
Jacobians, the GTSAM Pose3 chart, backprojection, validation and what a path makes observable."""

from __future__ import annotations

import re

import cv2
import gtsam
import numpy as np
import pytest

from slacbench.core import models as m
from slacbench.core.errors import InputError

POINT_HEIGHT = 0.3

#: A wide lens with visible barrel distortion, fx != fy, and some tangential distortion.
WIDE = m.LensIntrinsics(fx=300.0, fy=305.0, cx=322.0, cy=236.0, k1=-0.28, k2=0.09,
                        p1=1e-3, p2=-5e-4, k3=-0.01)
#: A long lens with pincushion distortion.
PINCUSHION = m.LensIntrinsics(fx=520.0, fy=515.0, cx=318.0, cy=244.0, k1=0.12, k2=-0.03,
                              p1=-8e-4, p2=6e-4)

#: A ceiling camera looking straight down (pitch 90 deg, the Euler angles' gimbal lock).
STRAIGHT_DOWN = np.array([0.5, -1.0, 2.8, 0.0, np.pi / 2, 0.7])


def random_tilted_camera(rng: np.random.Generator) -> np.ndarray:
    """A wall or ceiling camera: 1.5-3 m up, pitched 10-80 deg down, rolled a little."""
    return np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(1.5, 3.0),
                     rng.uniform(-0.25, 0.25), np.radians(rng.uniform(10, 80)),
                     rng.uniform(-np.pi, np.pi)])


def visible_floor_points(camera6: np.ndarray, lens: m.LensIntrinsics, n: int,
                         rng: np.random.Generator) -> np.ndarray:
    """``(n, 3)`` robot poses whose detected point the camera sees (drawn through backprojection
    of pixels inside the image, so they cover the whole frame including its distorted edges)."""
    px = np.stack([rng.uniform(5, lens.width - 5, 4 * n), rng.uniform(5, lens.height - 5, 4 * n)], -1)
    xy, _ = m.backproject6(px[:, None], camera6[None], lens, POINT_HEIGHT)
    xy = xy[:, 0][np.all(np.isfinite(xy[:, 0]), axis=1)][:n]
    assert len(xy) == n
    return np.column_stack([xy, rng.uniform(-np.pi, np.pi, n)])


def central_difference(f, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    f0 = np.asarray(f(x))
    jac = np.zeros(f0.shape + x.shape)
    for i in range(x.size):
        d = np.zeros_like(x)
        d[i] = eps
        jac[..., i] = (np.asarray(f(x + d)) - np.asarray(f(x - d))) / (2 * eps)
    return jac


def opencv_extrinsics(camera6: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``rvec, tvec`` of ``x_optical = R x_world + t`` for ``cv2.projectPoints``."""
    r_optical_world = m.OPTICAL_FROM_BODY @ m.camera6_rotations(camera6).T
    rvec, _ = cv2.Rodrigues(r_optical_world)
    return rvec, -r_optical_world @ camera6[:3]


def test_planar_camera_is_the_special_case():
    """Zero roll and pitch, z = h + point height, no distortion: today's `project`, to 1e-9 px."""
    rng = np.random.default_rng(0)
    intr = m.CameraIntrinsics(f=420.0, skew=1.5, cx=321.0, cy=239.0)
    lens = m.LensIntrinsics.from_pinhole(intr)
    planar = np.column_stack([rng.uniform(-4, 4, (6, 2)), rng.uniform(-np.pi, np.pi, 6)])
    heights = rng.uniform(0.5, 2.5, 6)
    cameras6 = np.column_stack([planar[:, :2], heights + POINT_HEIGHT, np.zeros((6, 2)), planar[:, 2]])
    robots = np.column_stack([rng.uniform(-6, 6, (400, 2)), rng.uniform(-np.pi, np.pi, 400)])
    px6, depth6, view6 = m.project6(robots, cameras6, lens, POINT_HEIGHT)
    jr6, jc6 = m.project6_jacobians(robots, cameras6, lens, POINT_HEIGHT)
    # The planar [x, y, yaw] are the Euler-vector entries 0, 1 and 5.
    jc6_params = (jc6 @ m.camera6_params_to_tangent(cameras6))[..., [0, 1, 5]]
    for k in range(6):
        px, depth, view = m.project(robots, planar[k], intr, heights[k])
        jr, jc = m.project_jacobians(robots, planar[k], intr, heights[k])
        front = depth > m.MIN_DEPTH
        assert np.abs(px6[front, k] - px[front]).max() < 1e-9
        assert np.abs(depth6[:, k] - depth).max() < 1e-12
        assert np.array_equal(view6[:, k], view)
        scale = np.abs(jr[front]).max()
        assert np.abs(jr6[front, k] - jr[front]).max() < 1e-9 * scale
        assert np.abs(jc6_params[front, k] - jc[front]).max() < 1e-9 * np.abs(jc[front]).max()
    assert view6.any() and not view6.all()


@pytest.mark.parametrize("lens", [WIDE, PINCUSHION], ids=["barrel", "pincushion"])
def test_pixels_match_opencv_project_points(lens):
    rng = np.random.default_rng(1)
    for cam in [STRAIGHT_DOWN, *(random_tilted_camera(rng) for _ in range(8))]:
        robots = visible_floor_points(cam, lens, 60, rng)
        px, depth, view = m.project6(robots, cam, lens, POINT_HEIGHT)
        assert view.all() and (depth > 0).all()
        world = np.column_stack([robots[:, :2], np.full(len(robots), POINT_HEIGHT)])
        ref, _ = cv2.projectPoints(world, *opencv_extrinsics(cam), lens.matrix(), lens.distortion())
        assert np.abs(px[:, 0] - ref[:, 0]).max() < 1e-8
        assert np.allclose(m.project_lens_points(m.camera6_frame(world, cam), lens), px[:, 0],
                           atol=1e-12, rtol=0)


@pytest.mark.parametrize("lens", [WIDE, PINCUSHION], ids=["barrel", "pincushion"])
def test_jacobians_match_central_differences(lens):
    rng = np.random.default_rng(2)
    for cam in [STRAIGHT_DOWN, *(random_tilted_camera(rng) for _ in range(6))]:
        robots = visible_floor_points(cam, lens, 4, rng)
        jr, jc = m.project6_jacobians(robots, cam, lens, POINT_HEIGHT)
        assert jr.shape == (4, 1, 2, 3) and jc.shape == (4, 1, 2, 6)
        for i, robot in enumerate(robots):
            nr = central_difference(
                lambda r, c=cam: m.project6(r, c, lens, POINT_HEIGHT)[0][0, 0], robot)
            nc = central_difference(
                lambda xi, c=cam, r=robot: m.project6(r, m.camera6_retract(c, xi), lens,
                                                      POINT_HEIGHT)[0][0, 0], np.zeros(6))
            assert np.allclose(jr[i, 0], nr, rtol=0, atol=1e-6 * np.abs(nr).max())
            assert np.allclose(jc[i, 0], nc, rtol=0, atol=1e-6 * np.abs(nc).max())
            assert not jr[i, 0, :, 2].any()  # a centroid has no heading


def test_pixels_and_jacobians_match_gtsam_pinhole_camera():
    """GTSAM's PinholeCamera<Cal3DS2> (no k3) on the world-from-optical Pose3 is the same model:
    same pixels, same point Jacobian, and its pose Jacobian is ours in the optical frame."""
    rng = np.random.default_rng(9)
    lens = m.LensIntrinsics(fx=300.0, fy=305.0, cx=322.0, cy=236.0, skew=0.7, k1=-0.28, k2=0.09,
                            p1=1e-3, p2=-5e-4)
    calibration = gtsam.Cal3DS2(lens.fx, lens.fy, lens.skew, lens.cx, lens.cy, lens.k1, lens.k2,
                                lens.p1, lens.p2)
    to_optical = np.kron(np.eye(2), m.OPTICAL_FROM_BODY)
    for _ in range(5):
        cam = random_tilted_camera(rng)
        camera = gtsam.PinholeCameraCal3DS2(gtsam.Pose3(m.camera6_world_from_optical(cam)), calibration)
        robots = visible_floor_points(cam, lens, 5, rng)
        px, _, _ = m.project6(robots, cam, lens, POINT_HEIGHT)
        jr, jc = m.project6_jacobians(robots, cam, lens, POINT_HEIGHT)
        for i, robot in enumerate(robots):
            d_pose, d_point = np.zeros((2, 6), order="F"), np.zeros((2, 3), order="F")
            expected = camera.project(np.array([robot[0], robot[1], POINT_HEIGHT]), d_pose, d_point,
                                      np.zeros((2, 9), order="F"))
            assert np.allclose(px[i, 0], expected, rtol=0, atol=1e-9)
            assert np.allclose(jr[i, 0, :, :2], d_point[:, :2], rtol=1e-9, atol=1e-9)
            assert np.allclose(jc[i, 0], d_pose @ to_optical, rtol=1e-9, atol=1e-9)


def test_euler_parameter_jacobian_and_covariance_maps():
    rng = np.random.default_rng(3)
    cam = random_tilted_camera(rng)
    robot = visible_floor_points(cam, WIDE, 1, rng)[0]
    _, jc = m.project6_jacobians(robot, cam, WIDE, POINT_HEIGHT)
    numeric = central_difference(lambda c: m.project6(robot, c, WIDE, POINT_HEIGHT)[0][0, 0], cam)
    chained = jc[0, 0] @ m.camera6_params_to_tangent(cam)
    assert np.allclose(chained, numeric, rtol=0, atol=1e-6 * np.abs(numeric).max())
    # The tangent-to-parameters map is the derivative of the retraction, and the inverse map.
    to_params = m.camera6_tangent_to_params(cam)
    retract = central_difference(lambda xi: m.camera6_retract(cam, xi), np.zeros(6))
    assert np.allclose(to_params, retract, atol=1e-8)
    assert np.allclose(to_params @ m.camera6_params_to_tangent(cam), np.eye(6), atol=1e-12)


def test_per_particle_cameras_and_per_camera_lenses():
    rng = np.random.default_rng(4)
    cams = np.stack([random_tilted_camera(rng) for _ in range(3)])
    lenses = (WIDE, PINCUSHION, m.LensIntrinsics())
    robots = np.column_stack([rng.uniform(-2, 2, (5, 2)), np.zeros(5)])
    particles = cams[None] + rng.normal(0, 0.05, (5, 3, 6))
    px, depth, view = m.project6(robots, particles, lenses, POINT_HEIGHT)
    jr, jc = m.project6_jacobians(robots, particles, lenses, POINT_HEIGHT)
    assert px.shape == (5, 3, 2) and depth.shape == view.shape == (5, 3) and jc.shape == (5, 3, 2, 6)
    for i in range(5):
        for k in range(3):
            one = m.project6(robots[i], particles[i, k], lenses[k], POINT_HEIGHT)
            assert np.array_equal(one[0][0, 0], px[i, k]) and one[2][0, 0] == view[i, k]
            one_j = m.project6_jacobians(robots[i], particles[i, k], lenses[k], POINT_HEIGHT)
            assert np.allclose(one_j[1][0, 0], jc[i, k], rtol=1e-12, atol=1e-9)


def test_retract_local_and_euler_match_gtsam():
    rng = np.random.default_rng(5)
    for scale in (1e-7, 0.3, 2.0, 3.1):
        for _ in range(10):
            cam = random_tilted_camera(rng)
            xi = rng.normal(0, 1, 6)
            xi[:3] *= scale / np.linalg.norm(xi[:3])
            pose = gtsam.Pose3(gtsam.Rot3.Ypr(cam[5], cam[4], cam[3]), gtsam.Point3(*cam[:3]))
            assert np.allclose(pose.rotation().matrix(), m.camera6_rotations(cam), atol=1e-14)
            moved = m.camera6_retract(cam, xi)
            expected = pose.retract(xi)
            assert np.allclose(moved[:3], expected.translation(), atol=1e-12)
            assert np.allclose(m.camera6_rotations(moved), expected.rotation().matrix(), atol=1e-12)
            assert np.allclose(m.camera6_local(cam, moved), pose.localCoordinates(expected), atol=1e-9)
            assert np.allclose(m.camera6_local(cam, moved), xi, atol=1e-9)


def test_rotation_conversions_round_trip():
    rng = np.random.default_rng(6)
    rpy = np.column_stack([rng.uniform(-np.pi, np.pi, 200), rng.uniform(-1.55, 1.55, 200),
                           rng.uniform(-np.pi, np.pi, 200)])
    assert np.allclose(m.euler_from_rotation(m.rotation_from_euler(rpy)), rpy, atol=1e-10)
    # Straight down (pitch pi/2): roll and yaw are not separate, the rotation still round-trips.
    down = np.array([[0.4, np.pi / 2, 1.1], [-0.2, -np.pi / 2, -2.0]])
    rot = m.rotation_from_euler(down)
    assert np.allclose(m.rotation_from_euler(m.euler_from_rotation(rot)), rot, atol=1e-12)
    # Rotation vectors of every size, up to pi, where the axis comes from the symmetric part.
    axes = rng.normal(0, 1, (300, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([np.geomspace(1e-10, 1e-2, 100), rng.uniform(0, np.pi, 190),
                             np.pi - np.geomspace(1e-12, 1e-3, 10)])
    w = axes * angles[:, None]
    rot = m.so3_exp(w)
    assert np.allclose(rot @ np.swapaxes(rot, 1, 2), np.eye(3), atol=1e-14)
    back = m.so3_log(rot)
    assert np.allclose(m.so3_exp(back), rot, atol=1e-12)
    assert np.allclose(back[:-10], w[:-10], atol=1e-9)
    assert np.allclose(np.linalg.norm(back, axis=1), angles, atol=1e-9)
    assert np.allclose(rot, np.stack([cv2.Rodrigues(v)[0] for v in w]), atol=1e-12)


@pytest.mark.parametrize("lens", [WIDE, PINCUSHION], ids=["barrel", "pincushion"])
def test_backprojection_inverts_projection(lens):
    rng = np.random.default_rng(7)
    cams = np.stack([random_tilted_camera(rng) for _ in range(4)])
    robots = np.concatenate([visible_floor_points(c, lens, 50, rng) for c in cams])
    px, depth, view = m.project6(robots, cams, lens, POINT_HEIGHT)
    points, depth_back = m.backproject6(px, cams[None], lens, POINT_HEIGHT)
    xy = np.broadcast_to(robots[:, None, :2], points.shape)
    assert np.abs(points[view] - xy[view]).max() < 1e-9
    assert np.abs(depth_back[view] - depth[view]).max() < 1e-9
    # The lens model alone inverts to 1e-12 in normalized coordinates.
    normalized = m.undistort_pixels(px[view[:, 0], 0], lens)
    optical = m.camera6_frame(np.column_stack([robots[view[:, 0], :2],
                                               np.full(view[:, 0].sum(), POINT_HEIGHT)]), cams[0])
    assert np.abs(normalized - optical[:, :2] / optical[:, 2:]).max() < 1e-12
    assert np.allclose(m.distort_normalized(normalized, lens),
                       lens.pixel_to_distorted(px[view[:, 0], 0]), atol=1e-14)


def test_undistortion_inverts_every_valid_lens():
    """Random calibrations (barrel to pincushion, with tangential terms): every lens that passes
    validation maps every pixel of its image, corners included, back to a direction."""
    rng = np.random.default_rng(8)
    u, v = np.meshgrid(np.linspace(0, 640, 33), np.linspace(0, 480, 25))
    pixels = np.stack([u, v], axis=-1)
    accepted = 0
    for _ in range(60):
        fx = rng.uniform(150, 800)
        kwargs = dict(fx=fx, fy=fx * rng.uniform(0.97, 1.03), cx=rng.uniform(250, 390),
                      cy=rng.uniform(190, 290), k1=rng.uniform(-0.6, 0.4), k2=rng.uniform(-0.3, 0.3),
                      k3=rng.uniform(-0.1, 0.1), p1=rng.uniform(-5e-3, 5e-3), p2=rng.uniform(-5e-3, 5e-3))
        try:
            lens = m.LensIntrinsics(**kwargs)
        except InputError as err:
            assert "folds back" in str(err)
            continue
        accepted += 1
        normalized = m.undistort_pixels(pixels, lens)
        assert np.isfinite(normalized).all()
        assert np.abs(m.distort_normalized(normalized, lens) - lens.pixel_to_distorted(pixels)).max() < 1e-14
    assert accepted >= 30


def test_pixels_above_the_horizon_and_beyond_the_lens_give_nan():
    cam = np.array([0.0, 0.0, 2.0, 0.0, np.radians(20), 0.0])
    lens = m.LensIntrinsics()
    # The top row looks 20 deg - atan(240/400) above the horizontal: it never meets the floor.
    points, depth = m.backproject6(np.array([[[320.0, 0.0]], [[320.0, 479.0]]]), cam[None], lens,
                                   POINT_HEIGHT)
    assert np.isnan(points[0]).all() and np.isnan(depth[0]).all()
    assert np.isfinite(points[1]).all() and depth[1, 0] > 0
    # k1 = -0.1 folds at r = 1.83 (distorted 1.22), outside this image (corner 1.0): a direction at
    # r = 2.85 would land at distorted radius 0.54, inside the image, as a ghost. It is not in view.
    barrel = m.LensIntrinsics(k1=-0.1)
    assert barrel.fold_radius() == pytest.approx(np.sqrt(1 / 0.3))
    level = np.array([0.0, 0.0, 2.85 * 0.5 + POINT_HEIGHT, 0.0, 0.0, 0.0])
    ghost = np.array([[0.5, 0.0, 0.0]])  # 0.5 m ahead, 1.425 m down: r = 2.85
    px, _, view = m.project6(ghost, level, barrel, POINT_HEIGHT)
    assert 0 <= px[0, 0, 1] < barrel.height and 0 <= px[0, 0, 0] < barrel.width and not view[0, 0]
    assert np.isnan(m.undistort_pixels([[320.0, 240.0 + 400 * 1.3]], barrel)).all()


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"fx": 0.0}, "fx"), ({"fy": -300.0}, "fy"), ({"fx": float("nan")}, "fx"),
    ({"cx": float("inf")}, "cx"), ({"skew": "0"}, "skew"), ({"k1": float("nan")}, "k1"),
    ({"p2": None}, "p2"), ({"width": 0}, "width"), ({"height": 480.5}, "height"),
    ({"width": True}, "width"), ({"k1": -0.5}, "no direction reaches pixel"),
    ({"k2": -0.2}, "no direction reaches pixel"),
    # Radially monotonic inside the image, but the tangential terms bend the map over.
    ({"k1": -0.456, "k2": 0.0996, "p1": 0.003, "p2": 0.02}, "folds back inside the image at"),
])
def test_bad_intrinsics_are_one_line_input_errors(kwargs, field):
    with pytest.raises(InputError, match=field) as err:
        m.LensIntrinsics(**kwargs)
    assert "\n" not in str(err.value)


def test_mismatched_cameras_and_lenses_are_bugs_not_input_errors():
    """A rig's lenses and cameras come from one validated source: a mismatch keeps its traceback."""
    cams = np.zeros((2, 6))
    for call, error in [(lambda: m.project6(np.zeros(3), cams, (WIDE,), POINT_HEIGHT), "2 cameras"),
                        (lambda: m.project6(np.zeros(3), np.zeros((2, 3)), WIDE, POINT_HEIGHT), "(C, 6)")]:
        with pytest.raises(ValueError, match=re.escape(error)) as err:
            call()
        assert not isinstance(err.value, InputError)
    with pytest.raises(TypeError, match="LensIntrinsics"):
        m.project6(np.zeros(3), cams[0], m.CameraIntrinsics(), POINT_HEIGHT)


def _path_jacobians(path: np.ndarray, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whitened Jacobians of every pixel (2 px noise) and odometry residual (1 cm, 0.01 rad)
    over ``[robot poses (3 T), camera tangent (6)]``: ``(pixel rows, odometry rows)``."""
    t = len(path)
    jr, jc = m.project6_jacobians(path, cam, WIDE, POINT_HEIGHT)
    pixel = np.zeros((2 * t, 3 * t + 6))
    for k in range(t):
        pixel[2 * k:2 * k + 2, 3 * k:3 * k + 3] = jr[k, 0] / 2.0
        pixel[2 * k:2 * k + 2, 3 * t:] = jc[k, 0] / 2.0
    odometry = np.zeros((3 * (t - 1), 3 * t + 6))
    for k in range(1, t):
        # The increment R(a)^T (b - a), yaw_b - yaw_a of frame k-1 (a) to frame k (b).
        a, b = path[k - 1], path[k]
        c, s = np.cos(a[2]), np.sin(a[2])
        rt = np.array([[c, s], [-s, c]])
        d = b[:2] - a[:2]
        rows = slice(3 * (k - 1), 3 * k)
        block = np.zeros((3, 6))
        block[:2, :2] = -rt
        block[:2, 2] = np.array([[-s, c], [-c, -s]]) @ d
        block[:2, 3:5] = rt
        block[2, 2], block[2, 5] = -1.0, 1.0
        odometry[rows, 3 * (k - 1):3 * k + 3] = block / np.array([0.01, 0.01, 0.01])[:, None]
    return pixel, odometry


def test_a_path_fixes_the_full_6dof_camera_and_only_the_planar_gauge_stays():
    """With known robot poses the image of a curved path gives a camera's 6 parameters full rank;
    with metric odometry instead, the joint system loses exactly the planar SE(2) gauge."""
    cam = np.array([1.0, -0.5, 2.8, 0.1, np.radians(55), 0.3])
    centre = m.backproject6(np.array([[[WIDE.cx, WIDE.cy]]]), cam[None], WIDE, POINT_HEIGHT)[0][0, 0]
    s = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    path = np.column_stack([centre[0] + 0.8 * np.cos(s), centre[1] + 0.5 * np.sin(2 * s),
                            np.arctan2(np.cos(2 * s), -0.8 * np.sin(s))])
    assert m.project6(path, cam, WIDE, POINT_HEIGHT)[2].all()
    pixel, odometry = _path_jacobians(path, cam)
    t = len(path)
    camera_only = np.linalg.svd(pixel[:, 3 * t:], compute_uv=False)
    assert camera_only[-1] > 1e-3 * camera_only[0]
    joint = np.vstack([pixel, odometry])
    sv = np.linalg.svd(joint, compute_uv=False)
    assert sv[-3] < 1e-10 * sv[0] and sv[-4] > 1e-6 * sv[0]
    # The null space is the SE(2) gauge: moving the world by (dx, dy) or turning it about z.
    rot_t = m.camera6_rotations(cam).T
    gauge = np.zeros((3 * t + 6, 3))
    for axis in range(2):
        gauge[axis:3 * t:3, axis] = 1.0
        gauge[3 * t + 3:, axis] = rot_t[:, axis]
    gauge[0:3 * t:3, 2], gauge[1:3 * t:3, 2], gauge[2:3 * t:3, 2] = -path[:, 1], path[:, 0], 1.0
    gauge[3 * t:3 * t + 3, 2] = rot_t[:, 2]
    gauge[3 * t + 3:, 2] = rot_t @ np.array([-cam[1], cam[0], 0.0])
    assert np.abs(joint @ gauge).max() < 1e-9 * np.abs(joint).max()
