"""Cramér-Rao bound with the calibration states of issue 14: the odometry scale and one clock
offset per camera. Every field against dense inverses of an information built independently
from finite differences of the model's functions (planar and 6-DOF cameras, at a truth with a
wheel-scale error and clock offsets), the gauge null space, continuity towards the bound
without the states, and that without them the bound is what it always was."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.eval import bound as bd

FD_STEP = 1e-6
#: Wheels reading 2 % long with a 1 % wheelbase error, clocks 100 ms ahead.
FAULTS = (("wheels.scale_error", 0.02), ("wheels.wheelbase_error", 0.01),
          ("clocks.offset_s", 0.1))
BOTH = bd.BoundStates(odometry_scale=True, time_offsets=True)


@cache
def _planar() -> Recording:
    return SourceSpec(source="tiny-2cam", scenario_set=FAULTS).load(0).window(0, 40)


@cache
def _six() -> Recording:
    return SourceSpec(source="ceiling-4cam", scenario_set=FAULTS).load(0).window(0, 40)


def _numeric_jacobian(f, x: np.ndarray) -> np.ndarray:
    """``(r, len(x))`` central-difference Jacobian of ``f: (len(x),) -> (r,)``."""
    cols = []
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = FD_STEP
        cols.append((f(x + step) - f(x - step)) / (2.0 * FD_STEP))
    return np.stack(cols, axis=-1)


def _pixel(rec: Recording, j: int, robot: np.ndarray, camera: np.ndarray) -> np.ndarray:
    rig = rec.cameras
    if rig.camera_dim == 3:
        return models.project(robot[None], camera, rig.intrinsics[j], rig.heights[j])[0][0]
    return models.project6(robot, camera, rig.lenses[j], rig.point_height)[0][0, 0]


def _factors(rec: Recording, priors: bool = True) -> list[tuple[int, np.ndarray, np.ndarray,
                                                                  np.ndarray]]:
    """Every factor at the truth as ``(last frame, state indices, Jacobian, covariance)`` by
    finite differences of the model's functions. State: robot poses ``(3 T)``, cameras ``(d
    n)``, the odometry scale ``[s_t, s_r]``, one clock offset per camera. Without ``priors``
    only the robot's start prior is kept."""
    gt, p, rig = rec.ground_truth, rec.prior, rec.cameras
    robot, cams = np.asarray(gt.robot), np.asarray(gt.cameras)
    scale, offsets = np.asarray(gt.odometry_scale), np.asarray(gt.camera_time_offset)
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    cam0, scale0 = 3 * t, 3 * t + d * n
    offset0 = scale0 + 2
    out = [(0, np.arange(3), np.eye(3), p.robot_cov)]
    if priors:
        out += [(0, cam0 + d * j + np.arange(d), np.eye(d), p.camera_cov[j]) for j in range(n)]
        out.append((0, scale0 + np.arange(2), np.eye(2), np.diag(p.odometry_scale_std**2)))
        out += [(0, np.array([offset0 + j]), np.eye(1), np.array([[p.camera_time_offset_std**2]]))
                for j in range(n)]
    true_u = models.relative_increments(robot)
    measured = true_u * scale[[0, 0, 1]]  # what the wheels read
    for k in range(1, t):
        def between(x: np.ndarray, k: int = k) -> np.ndarray:
            e = models.se2_between(x[:3], x[3:6]) - models.calibrate_increments(measured[k], x[6:])
            return np.r_[e[:2], models.wrap_angle(e[2])]
        out.append((k, np.r_[np.arange(3 * k - 3, 3 * k + 3), scale0 + np.arange(2)],
                    _numeric_jacobian(between, np.r_[robot[k - 1], robot[k], scale]),
                    models.odometry_covariance(true_u[k:k + 1], rec.odometry_noise)[0]))
    velocity = models.body_velocity(true_u, rec.timestamps)
    for j in range(n):
        for k in np.flatnonzero(rig.detected[:, j]):
            def pixel(x: np.ndarray, j: int = j, k: int = k) -> np.ndarray:
                seen = models.shift_pose(x[:3], velocity[k], x[-1])
                return _pixel(rec, j, seen, x[3:-1])
            out.append((k, np.r_[3 * k + np.arange(3), cam0 + d * j + np.arange(d), offset0 + j],
                        _numeric_jacobian(pixel, np.r_[robot[k], cams[j], offsets[j]]),
                        rig.pixel_cov[j]))
    return out


def _dense_information(rec: Recording, frames: int, factors: list) -> np.ndarray:
    """Information ``(3 frames + s, 3 frames + s)`` of the first ``frames`` frames."""
    t = rec.n_frames
    static = max(int(idx.max()) for _, idx, _, _ in factors) + 1 - 3 * t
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


def _camera_map(rec: Recording) -> np.ndarray:
    """The camera alignment map: the planar map on (x, y, yaw), identity on z, roll, pitch."""
    d, n = rec.camera_dim, rec.n_cameras
    planar = bd.gauge_alignment_map(rec.ground_truth.cameras[:, :2], with_yaw=True)
    rows = (d * np.arange(n)[:, None] + np.array([0, 1, d - 1])).ravel()
    out = np.eye(d * n)
    out[np.ix_(rows, rows)] = planar
    return out


@pytest.mark.parametrize("recording", [_planar, _six], ids=["planar", "6-DOF"])
def test_bound_with_scale_and_offsets_equals_dense_inverse_of_every_prefix(recording) -> None:
    rec = recording()
    gt = rec.ground_truth
    assert gt.odometry_scale[0] == pytest.approx(1.02) and np.all(gt.camera_time_offset == 0.1)
    b = bd.compute_bound(rec, BOTH)
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    assert b.states == BOTH
    cam_map = _camera_map(rec)
    factors = _factors(rec)
    for k in (0, 13, t - 1):
        cov = np.linalg.inv(_dense_information(rec, k + 1, factors))
        c0 = 3 * (k + 1)
        cams = cov[c0:c0 + d * n, c0:c0 + d * n]
        _assert_cov_close(b.camera_cov_per_update[k], _blocks(cams, 0, n, d))
        _assert_cov_close(b.camera_cov_aligned_per_update[k],
                          _blocks(cam_map @ cams @ cam_map.T, 0, n, d))
        _assert_cov_close(b.robot_filter_cov[k], cov[3 * k:3 * k + 3, 3 * k:3 * k + 3])
    s0 = c0 + d * n
    _assert_cov_close(b.camera_cov, _blocks(cams, 0, n, d))
    _assert_cov_close(b.camera_cov_aligned, _blocks(cam_map @ cams @ cam_map.T, 0, n, d))
    _assert_cov_close(b.robot_cov, _blocks(cov, 0, t, 3))
    _assert_cov_close(b.odometry_scale_cov, cov[s0:s0 + 2, s0:s0 + 2])
    _assert_cov_close(b.camera_time_offset_cov, cov[s0 + 2:, s0 + 2:])
    np.testing.assert_allclose(b.odometry_scale_std, np.sqrt(np.diag(cov)[s0:s0 + 2]), rtol=1e-6)
    np.testing.assert_allclose(b.camera_time_offset_std, np.sqrt(np.diag(cov)[s0 + 2:]),
                               rtol=1e-6)
    pos = np.concatenate([[3 * k, 3 * k + 1] for k in range(t)])
    q_map = bd.gauge_alignment_map(gt.robot[:, :2], with_yaw=False)
    s_qq = cov[np.ix_(pos, pos)]
    assert b.robot_ate_aligned_m == pytest.approx(np.sqrt(np.trace(q_map @ s_qq @ q_map.T) / t),
                                                  rel=1e-6)


@pytest.mark.parametrize("states", [bd.BoundStates(odometry_scale=True),
                                    bd.BoundStates(time_offsets=True)], ids=lambda s: s.names[0])
def test_each_state_alone_equals_the_dense_inverse(states: bd.BoundStates) -> None:
    """One state at a time: the dense information with the other state's rows and columns
    left out (that state known). Without offsets the cameras see the robot at frame k's pose,
    so the scale alone is checked on the truth without a clock offset."""
    rec = _planar()
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    if states.odometry_scale:
        rec = replace(rec, ground_truth=replace(rec.ground_truth, camera_time_offset=np.zeros(n)))
    info = _dense_information(rec, t, _factors(rec))
    s0 = 3 * t + d * n
    drop = np.arange(s0 + 2, s0 + 2 + n) if states.odometry_scale else np.arange(s0, s0 + 2)
    keep = np.setdiff1d(np.arange(info.shape[0]), drop)
    cov = np.linalg.inv(info[np.ix_(keep, keep)])
    b = bd.compute_bound(rec, states)
    assert b.states == states
    _assert_cov_close(b.camera_cov, _blocks(cov, 3 * t, n, d))
    _assert_cov_close(b.robot_cov, _blocks(cov, 0, t, 3))
    if states.odometry_scale:
        _assert_cov_close(b.odometry_scale_cov, cov[s0:s0 + 2, s0:s0 + 2])
        assert b.camera_time_offset_cov.shape == (0, 0)
        assert np.all(np.isnan(b.camera_time_offset_std))
    else:
        _assert_cov_close(b.camera_time_offset_cov, cov[s0:, s0:])
        assert b.odometry_scale_cov.shape == (0, 0)
        assert np.all(np.isnan(b.odometry_scale_std))


def _gauge(rec: Recording) -> np.ndarray:
    """``(3, state)``: a small SE(2) motion of robot and cameras together (zero on the scale
    and the offsets, which it does not move)."""
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    gauge = np.zeros((3, 3 * t + d * n + 2 + n))
    robot, cams = rec.ground_truth.robot, rec.ground_truth.cameras
    for rows, points, yaw in ((3 * np.arange(t), robot[:, :2], 2),
                              (3 * t + d * np.arange(n), cams[:, :2], d - 1)):
        gauge[0, rows] = 1.0
        gauge[1, rows + 1] = 1.0
        gauge[2, rows] = -points[:, 1]
        gauge[2, rows + 1] = points[:, 0]
        gauge[2, rows + yaw] = 1.0
    return gauge


def _data_information(rec: Recording) -> np.ndarray:
    """The information of odometry and pixels alone (no prior at all), unit-diagonal scaled."""
    t = rec.n_frames
    info = _dense_information(rec, t, _factors(rec, priors=False))
    info[:3, :3] -= np.linalg.inv(rec.prior.robot_cov)
    return info


def test_planar_gauge_stays_the_only_unobservable_direction() -> None:
    """Planar cameras at known heights fix the metric scale and a moving robot the clock
    offsets: without priors the information of odometry and pixels with both states has
    exactly the three null directions of the SE(2) gauge."""
    rec = _planar()
    data = _data_information(rec)
    scale = 1.0 / np.sqrt(np.diagonal(data))
    eig = np.linalg.eigvalsh(data * scale[:, None] * scale[None, :])
    assert np.all(eig[:3] < 1e-9 * eig[-1]) and eig[3] > 1e-7 * eig[-1], eig[:5]
    gauge = _gauge(rec)
    residual = np.linalg.norm(data @ gauge.T, axis=0) / np.linalg.norm(data, 2)
    assert np.all(residual < 1e-9 * np.linalg.norm(gauge, axis=1))


def test_6dof_scale_is_a_fourth_gauge_direction() -> None:
    """6-DOF cameras estimate their height: scaling the robot's path, the cameras' x, y and
    their height above the detected point's plane by the same factor, with the wheels'
    translation scale divided by it, leaves every pixel and odometry residual unchanged. So
    with the odometry scale estimated (and no clock offsets) only the priors fix the scale:
    a fourth null direction of the data's information. (A clock offset breaks it slightly:
    the robot's velocity comes from the measured odometry and does not scale, so the truth
    here has none.)"""
    rec = _six()
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    rec = replace(rec, ground_truth=replace(rec.ground_truth, camera_time_offset=np.zeros(n)))
    gt = rec.ground_truth
    # Robot, cameras and the translation scale (the window drives straight: no turn to tell
    # the rotation scale); the offsets left out.
    keep = np.arange(3 * t + d * n + 1)
    data = _data_information(rec)[np.ix_(keep, keep)]
    similarity = np.zeros(keep.size)
    similarity[0:3 * t:3] = gt.robot[:, 0]
    similarity[1:3 * t:3] = gt.robot[:, 1]
    cam = 3 * t + d * np.arange(n)
    similarity[cam] = gt.cameras[:, 0]
    similarity[cam + 1] = gt.cameras[:, 1]
    similarity[cam + 2] = gt.cameras[:, 2] - rec.cameras.point_height
    similarity[3 * t + d * n] = -gt.odometry_scale[0]
    directions = np.vstack([_gauge(rec)[:, keep], similarity])
    residual = np.linalg.norm(data @ directions.T, axis=0) / np.linalg.norm(data, 2)
    assert np.all(residual < 1e-8 * np.linalg.norm(directions, axis=1)), residual


def _pinned(rec: Recording) -> Recording:
    """The recording with its scale and clock offsets known to 1e-9 (fraction, s)."""
    return replace(rec, prior=replace(rec.prior, odometry_scale_std=np.full(2, 1e-9),
                                      camera_time_offset_std=1e-9))


def test_tight_priors_give_the_bound_without_the_states() -> None:
    """A scale and offsets known to 1e-9 leave the bound of the recording without them (at a
    truth without clock offsets: with one, the cameras see the robot elsewhere than at its
    frame's pose, which the bound without offsets does not model)."""
    for rec in (_planar(), _six()):
        rec = replace(rec, ground_truth=replace(rec.ground_truth,
                                                camera_time_offset=np.zeros(rec.n_cameras)))
        pinned = _pinned(rec)
        with_states, without = bd.compute_bound(pinned, BOTH), bd.compute_bound(rec)
        _assert_cov_close(with_states.camera_cov, without.camera_cov, rtol=1e-5)
        _assert_cov_close(with_states.robot_cov, without.robot_cov, rtol=1e-5)
        _assert_cov_close(with_states.camera_cov_aligned_per_update,
                          without.camera_cov_aligned_per_update, rtol=1e-5)
        np.testing.assert_allclose(with_states.odometry_scale_std, 1e-9, rtol=1e-3)


def test_estimated_states_only_widen_the_bound() -> None:
    """Against the same states known (pinned by their priors): estimating them only widens."""
    rec = _planar()
    base = bd.compute_bound(_pinned(rec), BOTH)
    both = bd.compute_bound(rec, BOTH)
    for got, known in ((both.camera_cov, base.camera_cov),
                       (both.camera_cov_aligned, base.camera_cov_aligned),
                       (both.robot_cov, base.robot_cov)):
        assert np.all(np.linalg.eigvalsh(got - known) > -1e-12)
    assert both.robot_ate_aligned_m >= base.robot_ate_aligned_m
    # The data tell more than the priors: the scale below 5 %, the offsets below 100 ms.
    assert np.all(both.odometry_scale_std < rec.prior.odometry_scale_std)
    assert np.all(both.camera_time_offset_std < rec.prior.camera_time_offset_std)


def test_without_states_the_bound_is_the_one_without_calibration() -> None:
    """The default is no states; the fields of the states are empty and the digest is the
    one it always was (the states change it)."""
    rec = _planar()
    b = bd.compute_bound(rec)
    assert b.states == bd.BoundStates() and not b.states.names
    assert b.odometry_scale_cov.shape == (0, 0) and b.camera_time_offset_cov.shape == (0, 0)
    fp = bd.bound_fingerprint(rec)
    assert bd.bound_fingerprint(rec, bd.BoundStates()) == fp
    prints = {bd.bound_fingerprint(rec, s) for s in
              (bd.BoundStates(odometry_scale=True), bd.BoundStates(time_offsets=True), BOTH)}
    assert len(prints) == 3 and fp not in prints
    later = replace(rec, timestamps=rec.timestamps * 1.5)  # a slower robot
    assert bd.bound_fingerprint(later, BOTH) != bd.bound_fingerprint(rec, BOTH)


def test_save_load_keeps_the_states(tmp_path) -> None:
    b = bd.compute_bound(_six(), BOTH)
    path = str(tmp_path / "bound.npz")
    bd.save_bound(b, path)
    back = bd.load_bound(path)
    assert back.states == BOTH
    np.testing.assert_array_equal(back.odometry_scale_cov, b.odometry_scale_cov)
    np.testing.assert_array_equal(back.camera_time_offset_cov, b.camera_time_offset_cov)


def test_states_are_booleans_and_follow_the_estimate() -> None:
    with pytest.raises(bd.BoundError, match="odometry_scale"):
        bd.BoundStates(odometry_scale=1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="odometry_scale_cov"):
        replace(bd.compute_bound(_planar()), odometry_scale_cov=np.eye(3))
