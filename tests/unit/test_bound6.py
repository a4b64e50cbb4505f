"""Cramér-Rao bound for 6-DOF cameras: every field against dense inverses of an information
built independently from finite-difference Jacobians of ``project6``, the SE(2) gauge (the only
unobservable directions with metric odometry; the aligned bound removes exactly it), a 6-DOF
rig that is the planar one giving the planar bound, the rotation bounds, fingerprint and
save/load."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.models import LensIntrinsics, OdometryNoise
from slacbench.core.recording import CameraRig, GroundTruth, Prior, RangeMeasurements, Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.eval import bound as bd

POINT_HEIGHT = 0.3  # m above the floor
PIXEL_SIGMA = 2.0  # px
#: [x, y, z, roll, pitch, yaw] (m, rad): two ceiling cameras, two wall cameras tilted down.
TRUE_CAMERAS = np.array([
    [0.2, 0.1, 2.9, math.radians(2.0), math.radians(80.0), math.radians(30.0)],
    [-1.5, 1.8, 2.7, math.radians(-3.0), math.radians(50.0), math.radians(-60.0)],
    [-3.5, 0.0, 2.0, math.radians(1.0), math.radians(20.0), math.radians(4.0)],
    [3.2, -2.0, 2.2, math.radians(-2.0), math.radians(30.0), math.radians(145.0)],
])
LENSES = (LensIntrinsics(fx=300.0, fy=302.0, cx=322.0, cy=238.0, k1=-0.25, k2=0.06, p1=1e-3,
                         p2=-5e-4, k3=-0.005),
          LensIntrinsics(fx=300.0, fy=300.0, k1=-0.2, k2=0.04),
          LensIntrinsics(fx=420.0, fy=418.0, k1=-0.05, k2=0.01),
          LensIntrinsics(fx=400.0, fy=400.0))
BEACONS = np.array([[-3.0, 2.5], [3.0, 2.5]])
ANTENNA = np.array([0.1, 0.05])  # m in the robot frame
RANGE_SIGMA = 0.05  # m
#: Hand-measured priors: 0.3 m, 0.1 m in height, 5 deg on each angle (1-sigma).
PRIOR_SIGMAS = np.array([0.3, 0.3, 0.1, *np.radians([5.0, 5.0, 5.0])])
FD_STEP = 1e-6  # central differences: truncation and round-off both far below the tolerances


def _path(n_frames: int) -> np.ndarray:
    """A lap of radius 1.6 m about (0, 0.2) m, counter-clockwise: poses (T, 3)."""
    angle = np.linspace(0.0, 2.0 * np.pi, n_frames)
    return np.column_stack([1.6 * np.cos(angle), 0.2 + 1.6 * np.sin(angle),
                            models.wrap_angle(angle + 0.5 * np.pi)])


def _recording(n_frames: int = 40, beacons: bool = True) -> Recording:
    """A small 6-DOF recording (measured values are the truth: the bound does not read them)."""
    truth = _path(n_frames)
    pixels, _, seen = models.project6(truth, TRUE_CAMERAS, LENSES, POINT_HEIGHT)
    n = TRUE_CAMERAS.shape[0]
    rig = CameraRig(camera_dim=6, lenses=LENSES, point_height=POINT_HEIGHT,
                    pixel_cov=np.tile(PIXEL_SIGMA**2 * np.eye(2), (n, 1, 1)),
                    detections=np.where(seen[..., None], pixels, np.nan), detected=seen)
    ranges, calibration = None, np.zeros((0, 2))
    if beacons:
        frame = np.repeat(np.arange(0, n_frames, 3), 2)
        beacon = np.tile([0, 1], frame.size // 2)
        calibration = np.array([[1.03, 0.02]])
        value = models.predict_range(truth[frame], BEACONS[beacon], calibration[0], ANTENNA)
        ranges = RangeMeasurements(frame=frame, beacon=beacon, value=value, sigma=RANGE_SIGMA,
                                   beacon_ids=("a", "b"), antenna=ANTENNA, calibration_groups=1)
    prior = Prior(robot_mean=truth[0], robot_cov=np.diag([0.05, 0.05, math.radians(2.0)]) ** 2,
                  camera_mean=TRUE_CAMERAS, camera_cov=np.tile(np.diag(PRIOR_SIGMAS**2), (n, 1, 1)),
                  beacon_mean=BEACONS if beacons else np.zeros((0, 2)),
                  beacon_cov=np.tile(0.5**2 * np.eye(2), (len(BEACONS) if beacons else 0, 1, 1)),
                  range_calibration_mean=calibration,
                  range_calibration_cov=np.tile(np.diag([0.05, 0.1]) ** 2,
                                                (calibration.shape[0], 1, 1)))
    gt = GroundTruth(robot=truth, cameras=TRUE_CAMERAS,
                     beacons=BEACONS if beacons else None,
                     range_calibration=calibration if beacons else None)
    return Recording(name="bound-6dof", timestamps=0.2 * np.arange(n_frames),
                     odometry=models.relative_increments(truth), odometry_noise=OdometryNoise(),
                     prior=prior, cameras=rig, ranges=ranges, ground_truth=gt)


@cache
def _rec() -> Recording:
    return _recording()


@cache
def _bound() -> bd.CramerRaoBound:
    return bd.compute_bound(_rec())


def _numeric_jacobian(f, x: np.ndarray) -> np.ndarray:
    """``(r, len(x))`` central-difference Jacobian of ``f: (len(x),) -> (r,)``."""
    cols = []
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = FD_STEP
        cols.append((f(x + step) - f(x - step)) / (2.0 * FD_STEP))
    return np.stack(cols, axis=-1)


def _factors(rec: Recording, priors: bool = True) -> list[tuple[int, np.ndarray, np.ndarray,
                                                                  np.ndarray]]:
    """Every factor of ``rec`` at the truth as ``(last frame, state indices, Jacobian,
    covariance)``, the Jacobian from finite differences of the model's measurement functions
    (no analytic Jacobian, no tangent conversion). State: robot poses ``(3 T)``, then cameras
    ``[x, y, z, roll, pitch, yaw]``, beacons, calibration. Without ``priors`` only the robot's
    start prior is kept."""
    gt, p, rig = rec.ground_truth, rec.prior, rec.cameras
    robot = np.asarray(gt.robot)
    t, n, m = rec.n_frames, rec.n_cameras, rec.n_beacons
    cam0 = 3 * t
    beacon0 = cam0 + 6 * n
    cal0 = beacon0 + 2 * m
    out = [(0, np.arange(3), np.eye(3), p.robot_cov)]
    if priors:
        out += [(0, cam0 + 6 * j + np.arange(6), np.eye(6), p.camera_cov[j]) for j in range(n)]
        out += [(0, beacon0 + 2 * j + np.arange(2), np.eye(2), p.beacon_cov[j]) for j in range(m)]
        out += [(0, cal0 + 2 * j + np.arange(2), np.eye(2), c)
                for j, c in enumerate(p.range_calibration_cov)]
    u = models.relative_increments(robot)
    for k in range(1, t):
        def between(x: np.ndarray, k: int = k) -> np.ndarray:
            d = models.se2_between(x[:3], x[3:]) - u[k]
            return np.r_[d[:2], models.wrap_angle(d[2])]
        out.append((k, np.arange(3 * k - 3, 3 * k + 3),
                    _numeric_jacobian(between, np.r_[robot[k - 1], robot[k]]),
                    models.odometry_covariance(u[k:k + 1], rec.odometry_noise)[0]))
    cams = np.asarray(gt.cameras)
    for j in range(n):
        for k in np.flatnonzero(rig.detected[:, j]):
            def pixel(x: np.ndarray, j: int = j) -> np.ndarray:
                return models.project6(x[:3], x[3:], rig.lenses[j], rig.point_height)[0][0, 0]
            out.append((k, np.r_[3 * k + np.arange(3), cam0 + 6 * j + np.arange(6)],
                        _numeric_jacobian(pixel, np.r_[robot[k], cams[j]]), rig.pixel_cov[j]))
    r = rec.ranges
    for k, b in zip(r.frame, r.beacon, strict=True) if r is not None else ():
        def rng(x: np.ndarray) -> np.ndarray:
            return models.predict_range(x[:3], x[3:5], x[5:7], r.antenna)
        out.append((k, np.r_[3 * k + np.arange(3), beacon0 + 2 * b + np.arange(2),
                             cal0 + np.arange(2)],
                    _numeric_jacobian(rng, np.r_[robot[k], gt.beacons[b], gt.range_calibration[0]]),
                    np.array([[r.sigma**2]])))
    return out


def _dense_information(rec: Recording, frames: int, factors: list | None = None) -> np.ndarray:
    """Fisher information ``(3 frames + s, 3 frames + s)`` of the first ``frames`` frames at the
    truth: ``sum J^T C^-1 J`` over the :func:`_factors` (given, or of ``rec``) they hold."""
    factors = _factors(rec) if factors is None else factors
    t = rec.n_frames
    static = max(int(idx.max()) for _, idx, _, _ in factors) + 1 - 3 * t
    # A prefix keeps the robot rows of its frames and moves the static state up behind them.
    shift = 3 * (t - frames)
    info = np.zeros((3 * frames + static, 3 * frames + static))
    for last, idx, jac, cov in factors:
        if last < frames:
            at = np.where(idx < 3 * t, idx, idx - shift)
            info[np.ix_(at, at)] += jac.T @ np.linalg.solve(cov, jac)
    return info


def _blocks(cov: np.ndarray, start: int, count: int, d: int) -> np.ndarray:
    return np.stack([cov[start + d * j:start + d * j + d, start + d * j:start + d * j + d]
                     for j in range(count)])


def _assert_cov_close(got: np.ndarray, want: np.ndarray, rtol: float = 1e-6) -> None:
    """Covariances ``(..., d, d)`` equal entry by entry relative to ``sqrt(var_i var_j)``."""
    var = np.diagonal(want, axis1=-2, axis2=-1)
    assert np.all(var > 0)
    scale = np.sqrt(var[..., :, None] * var[..., None, :])
    assert float(np.max(np.abs(got - want) / scale)) < rtol


def _camera_map(positions: np.ndarray) -> np.ndarray:
    """The 6-DOF alignment map as specified: the planar map on (x, y, yaw), identity on
    (z, roll, pitch)."""
    k = positions.shape[0]
    planar = bd.gauge_alignment_map(positions, with_yaw=True)
    rows = (6 * np.arange(k)[:, None] + np.array([0, 1, 5])).ravel()
    out = np.eye(6 * k)
    out[np.ix_(rows, rows)] = planar
    return out


def test_6dof_bound_equals_dense_inverse_of_every_prefix() -> None:
    """Smoothing and filtering bounds of cameras, beacons, calibration and robot, absolute and
    aligned, against dense inverses of the finite-difference information of each prefix."""
    rec, b = _rec(), _bound()
    t, n, m = rec.n_frames, rec.n_cameras, rec.n_beacons
    assert np.all(rec.cameras.detected.sum(axis=0) >= 10)
    assert b.camera_cov.shape == (n, 6, 6) and b.camera_cov_per_update.shape == (t, n, 6, 6)
    cam_map = _camera_map(TRUE_CAMERAS[:, :2])
    np.testing.assert_array_equal(bd.gauge_alignment_map(TRUE_CAMERAS[:, :2], True, 6), cam_map)
    factors = _factors(rec)
    for k in (0, 9, 23, t - 1):
        cov = np.linalg.inv(_dense_information(rec, k + 1, factors))
        c0 = 3 * (k + 1)
        cams = cov[c0:c0 + 6 * n, c0:c0 + 6 * n]
        _assert_cov_close(b.camera_cov_per_update[k], _blocks(cams, 0, n, 6))
        _assert_cov_close(b.camera_cov_aligned_per_update[k],
                          _blocks(cam_map @ cams @ cam_map.T, 0, n, 6))
        _assert_cov_close(b.beacon_cov_per_update[k], _blocks(cov, c0 + 6 * n, m, 2))
        _assert_cov_close(b.robot_filter_cov[k], cov[3 * k:3 * k + 3, 3 * k:3 * k + 3])
    # The last prefix is the whole recording: the smoothing bound.
    _assert_cov_close(b.camera_cov, _blocks(cams, 0, n, 6))
    _assert_cov_close(b.camera_cov_aligned, _blocks(cam_map @ cams @ cam_map.T, 0, n, 6))
    _assert_cov_close(b.beacon_cov, _blocks(cov, c0 + 6 * n, m, 2))
    _assert_cov_close(b.calibration_cov, _blocks(cov, c0 + 6 * n + 2 * m, 1, 2))
    _assert_cov_close(b.robot_cov, _blocks(cov, 0, t, 3))
    pos = np.concatenate([[3 * k, 3 * k + 1] for k in range(t)])
    q_map = bd.gauge_alignment_map(rec.ground_truth.robot[:, :2], with_yaw=False)
    s_qq = cov[np.ix_(pos, pos)]
    assert b.robot_ate_aligned_m == pytest.approx(np.sqrt(np.trace(q_map @ s_qq @ q_map.T) / t),
                                                  rel=1e-6)
    # Information only accumulates.
    assert np.all(np.diff(b.camera_trans_per_update_m, axis=0) <= 1e-12)
    assert np.all(np.diff(b.camera_rot_per_update_deg, axis=0) <= 1e-9)


def test_only_the_planar_gauge_is_unobservable() -> None:
    """Without any prior the information of odometry and pixels has exactly three null
    directions, the SE(2) gauge (x, y and rotation about the vertical of robot and cameras
    together); the robot's start prior alone makes it full rank: z, roll and pitch of every
    camera come from the images."""
    rec = _recording(beacons=False)
    t, n = rec.n_frames, rec.n_cameras
    gauge = np.zeros((3, 3 * t + 6 * n))
    robot, cams = rec.ground_truth.robot, rec.ground_truth.cameras
    for rows, points, yaw in ((3 * np.arange(t), robot[:, :2], 2),
                              (3 * t + 6 * np.arange(n), cams[:, :2], 5)):
        gauge[0, rows] = 1.0
        gauge[1, rows + 1] = 1.0
        gauge[2, rows] = -points[:, 1]  # a small rotation about the origin moves (x, y) by J p
        gauge[2, rows + 1] = points[:, 0]
        gauge[2, rows + yaw] = 1.0
    prior_only = _dense_information(rec, t, _factors(rec, priors=False))
    start = np.zeros_like(prior_only)
    start[:3, :3] = np.linalg.inv(rec.prior.robot_cov)
    data = prior_only - start
    scale = 1.0 / np.sqrt(np.diagonal(data))
    unit = data * scale[:, None] * scale[None, :]
    eig = np.linalg.eigvalsh(unit)
    assert np.all(eig[:3] < 1e-9 * eig[-1]) and eig[3] > 1e-6 * eig[-1], eig[:5]
    # ... and those three are the gauge: it moves no residual.
    residual = np.linalg.norm(data @ gauge.T, axis=0) / np.linalg.norm(data, 2)
    assert np.all(residual < 1e-9 * np.linalg.norm(gauge, axis=1))
    full = np.linalg.eigvalsh(prior_only * scale[:, None] * scale[None, :])
    assert full[0] > 1e-7 * full[-1]


def test_weak_priors_leave_the_gauge_to_the_alignment() -> None:
    """With priors 100x weaker the absolute bound grows in x, y and yaw (the gauge), while z,
    roll and pitch stay small and are untouched by the alignment."""
    rec = _recording(beacons=False)
    weak = replace(rec, prior=replace(
        rec.prior, robot_cov=np.diag([5.0, 5.0, 0.5]) ** 2,
        camera_cov=np.tile(np.diag((100.0 * PRIOR_SIGMAS) ** 2), (rec.n_cameras, 1, 1))))
    b = bd.compute_bound(weak)
    std, std_al = b.camera_std, b.camera_std_aligned
    fixed_axes = [2, 3, 4]
    assert np.all(std_al[:, :2] < 0.01 * std[:, :2]), (std, std_al)
    # Camera 0 looks down at 80 deg, where roll and yaw nearly turn about the same axis: each
    # alone is known to degrees, their rotation to a fraction of one.
    assert np.all(std_al[:, 5] < 0.1 * std[:, 5]), (std, std_al)
    assert np.all(b.camera_yaw_deg > 20.0) and np.all(b.camera_rot_aligned_deg < 1.0)
    np.testing.assert_allclose(b.camera_cov_aligned[:, 2:5, 2:5], b.camera_cov[:, 2:5, 2:5],
                               rtol=1e-12, atol=0.0)
    np.testing.assert_allclose(b.camera_cov_aligned_per_update[..., 2:5, 2:5],
                               b.camera_cov_per_update[..., 2:5, 2:5], rtol=1e-12, atol=0.0)
    # The images fix height, roll and pitch: far below the (weak) priors, near the normal ones.
    assert np.all(std[:, fixed_axes] < 0.02 * 100.0 * PRIOR_SIGMAS[fixed_axes])
    normal = bd.compute_bound(rec)
    np.testing.assert_allclose(std[:, fixed_axes], normal.camera_std[:, fixed_axes], rtol=0.5)
    np.testing.assert_array_equal(b.camera_pitch_aligned_deg, b.camera_pitch_deg)


def test_rotation_and_position_bounds() -> None:
    b, rec = _bound(), _rec()
    cov = b.camera_cov
    np.testing.assert_allclose(b.camera_trans_m, np.sqrt(np.trace(cov[:, :3, :3], axis1=1,
                                                                   axis2=2)), rtol=1e-15)
    np.testing.assert_allclose(b.camera_roll_deg, np.degrees(np.sqrt(cov[:, 3, 3])), rtol=1e-15)
    np.testing.assert_allclose(b.camera_pitch_deg, np.degrees(np.sqrt(cov[:, 4, 4])), rtol=1e-15)
    np.testing.assert_allclose(b.camera_yaw_deg, np.degrees(np.sqrt(cov[:, 5, 5])), rtol=1e-15)
    # The rotation bound is the covariance of the tangent's rotation w: its trace (rad^2).
    to_tangent = models.camera6_params_to_tangent(rec.ground_truth.cameras)
    tangent_cov = to_tangent @ cov @ np.swapaxes(to_tangent, 1, 2)
    np.testing.assert_allclose(b.camera_rot_deg,
                               np.degrees(np.sqrt(np.trace(tangent_cov[:, :3, :3], axis1=1,
                                                           axis2=2))), rtol=1e-12)
    # Monte Carlo: the RMS geodesic angle of rotations drawn from the bound is the rotation bound.
    rng = np.random.default_rng(3)
    draws = rng.multivariate_normal(np.zeros(6), cov[1], size=4000)
    rotated = models.camera6_rotations(rec.ground_truth.cameras[1] + draws)
    angle = np.linalg.norm(models.so3_log(np.swapaxes(rotated, -1, -2)
                                          @ models.camera6_rotations(rec.ground_truth.cameras[1])),
                           axis=-1)
    assert np.degrees(np.sqrt(np.mean(angle**2))) == pytest.approx(b.camera_rot_deg[1], rel=0.05)
    per_update = b.camera_rot_per_update_deg
    assert per_update.shape == (rec.n_frames, rec.n_cameras)
    np.testing.assert_allclose(per_update[-1], b.camera_rot_deg, rtol=1e-6)
    assert np.all(b.camera_rot_aligned_per_update_deg[-1] < per_update[-1])


def test_a_6dof_rig_of_planar_cameras_gives_the_planar_bound() -> None:
    """tiny-2cam as 6-DOF cameras (zero roll and pitch, z = height + point height, the same
    pinhole) with z, roll and pitch pinned by their priors: the planar bound on x, y and yaw."""
    planar = simulate(load_scenario("tiny-2cam"), seed=2)
    rig, p, gt = planar.cameras, planar.prior, planar.ground_truth
    n = planar.n_cameras
    lift = np.zeros((n, 6))
    lift[:, [0, 1, 5]] = gt.cameras
    lift[:, 2] = rig.heights + POINT_HEIGHT
    pinned = 1e-6  # m, rad: far below what the images tell (mm, mrad)
    cov6 = np.tile(np.diag([0.0, 0.0, pinned**2, pinned**2, pinned**2, 0.0]), (n, 1, 1))
    xy_yaw = np.ix_(range(n), [0, 1, 5], [0, 1, 5])
    cov6[xy_yaw] = p.camera_cov
    prior_mean = lift.copy()
    prior_mean[:, [0, 1, 5]] = p.camera_mean
    rig6 = CameraRig(camera_dim=6, lenses=tuple(LensIntrinsics.from_pinhole(i) for i in rig.intrinsics),
                     point_height=POINT_HEIGHT, pixel_cov=rig.pixel_cov, detections=rig.detections,
                     detected=rig.detected)
    six = replace(planar, cameras=rig6, prior=replace(p, camera_mean=prior_mean, camera_cov=cov6),
                  ground_truth=replace(gt, cameras=lift))
    b3, b6 = bd.compute_bound(planar), bd.compute_bound(six)
    _assert_cov_close(b6.camera_cov[xy_yaw], b3.camera_cov, rtol=1e-5)
    _assert_cov_close(b6.camera_cov_aligned[xy_yaw], b3.camera_cov_aligned, rtol=1e-5)
    _assert_cov_close(b6.robot_cov, b3.robot_cov, rtol=1e-5)
    assert b6.robot_ate_aligned_m == pytest.approx(b3.robot_ate_aligned_m, rel=1e-5)
    assert b6.camera_trans_m == pytest.approx(b3.camera_trans_m, rel=1e-5)
    assert b6.camera_rot_deg == pytest.approx(b3.camera_rot_deg, rel=1e-5)


def test_planar_bound_has_the_new_rotation_names() -> None:
    b = bd.compute_bound(simulate(load_scenario("tiny-2cam"), seed=2))
    assert b.camera_dim == 3 and b.camera_euler_rate.shape == (0, 3, 3)
    np.testing.assert_array_equal(b.camera_rot_deg, b.camera_yaw_deg)
    np.testing.assert_array_equal(b.camera_rot_aligned_per_update_deg,
                                  b.camera_yaw_aligned_per_update_deg)
    for name in ("camera_roll_deg", "camera_pitch_aligned_deg", "camera_roll_per_update_deg",
                 "camera_pitch_aligned_per_update_deg"):
        value = getattr(b, name)
        assert np.isnan(value).all() and value.shape[-1] == 2


def test_fingerprint_and_save_load_of_a_6dof_bound(tmp_path) -> None:
    rec, b = _rec(), _bound()
    fp = bd.bound_fingerprint(rec)
    lenses = list(rec.cameras.lenses)
    lenses[2] = replace(lenses[2], k1=-0.06)
    other = replace(rec, cameras=replace(rec.cameras, lenses=tuple(lenses)))
    assert bd.bound_fingerprint(other) != fp
    higher = replace(rec, cameras=replace(rec.cameras, point_height=0.31))
    assert bd.bound_fingerprint(higher) != fp
    path = str(tmp_path / "bound6.npz")
    bd.save_bound(b, path)
    back = bd.load_bound(path)
    for name in bd._ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(b, name))
    np.testing.assert_array_equal(back.camera_rot_aligned_deg, b.camera_rot_aligned_deg)
    # A file whose camera arrays disagree in dimension is malformed, not a bound.
    arrays = dict(np.load(path))
    arrays["camera_cov_aligned"] = arrays["camera_cov_aligned"][:, :3, :3]
    bad = str(tmp_path / "bad.npz")
    np.savez(bad, **arrays)
    with pytest.raises(bd.BoundError, match="camera_cov_aligned must have shape"):
        bd.load_bound(bad)


def test_ceiling_bound_has_the_expected_size() -> None:
    """ceiling-4cam: the images fix each camera's height to about 1.5 cm and its roll and pitch
    to tenths of a degree; the absolute position and rotation carry the start prior's SE(2)
    gauge (5 cm, 2 deg), and alignment takes it away."""
    rec = simulate(load_scenario("ceiling-4cam"), seed=0)
    b = bd.compute_bound(rec)
    assert b.camera_cov.shape == (4, 6, 6) and b.camera_euler_rate.shape == (4, 3, 3)
    std = b.camera_std
    assert np.all(std[:, 2] < 0.03) and np.all(b.camera_roll_deg < 0.6)
    assert np.all(b.camera_pitch_deg < 0.3)
    assert np.all((b.camera_trans_m > 0.05) & (b.camera_trans_m < 0.25))
    assert np.all((b.camera_rot_deg > 0.8) & (b.camera_rot_deg < 2.0))
    assert np.all(b.camera_trans_aligned_m < 0.4 * b.camera_trans_m)
    assert np.all(b.camera_rot_aligned_deg < 0.2 * b.camera_rot_deg)
    assert 0 < b.robot_ate_aligned_m < 0.2 * b.robot_ate_m
    # The first update knows little more than the prior (0.3 m, 0.1 m in height, 5 deg).
    assert np.all(b.camera_trans_per_update_m[0] > 0.25)
