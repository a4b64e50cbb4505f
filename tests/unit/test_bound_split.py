"""Cramér-Rao bound of a bumped camera: its pose before the bump and after it are two parameter
blocks with the camera's prior each and no tie between them. Checked against the dense inverse
of an information built independently, from finite differences of the whole whitened residual
vector of the split problem (planar and 6-DOF cameras, with and without the calibration
states); the block after the bump is wider than the static bound; with the robot's path known
it is the bound of the recording cut to the frames from the bump on; a still world's bound and
digest are what they always were."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from test_bound_faults import _assert_cov_close, _blocks, _camera_map

from slacbench.core import models
from slacbench.core.layout import StateLayout
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.eval import bound as bd
from slacbench.eval.score import bump_frames

FD_STEP = 1e-6
#: Camera 1 moves 10 cm and 5 deg at 3 s (frame 15 of the 40-frame window).
BUMP = (("bump.camera", 1), ("bump.time_s", 3.0), ("bump.translation_m", 0.1),
        ("bump.rotation_deg", 5.0))
#: Wheels 2 % long with a 1 % wheelbase error, clocks 100 ms ahead.
FAULTS = (("wheels.scale_error", 0.02), ("wheels.wheelbase_error", 0.01),
          ("clocks.offset_s", 0.1))
BOTH = bd.BoundStates(odometry_scale=True, time_offsets=True)
SOURCES = ("tiny-2cam", "ceiling-4cam")


@cache
def _bumped(source: str, faults: bool = False) -> Recording:
    spec = SourceSpec(source=source, scenario_set=BUMP + (FAULTS if faults else ()))
    return spec.load(0).window(0, 40)


def _still(rec: Recording) -> Recording:
    """The same recording without its camera track: every camera static at its final pose."""
    return replace(rec, ground_truth=replace(rec.ground_truth, camera_track=None))


def _pixels(rec: Recording, j: int, robot: np.ndarray, camera: np.ndarray) -> np.ndarray:
    """``(N, 2)`` px of camera j at ``camera (d,)`` for robot poses ``(N, 3)``."""
    rig = rec.cameras
    if rig.camera_dim == 3:
        return models.project(robot, camera, rig.intrinsics[j], rig.heights[j])[0]
    return models.project6(robot, camera, rig.lenses[j], rig.point_height)[0][:, 0]


def _whiten(cov: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Residuals ``e (N, r)`` whitened by ``cov (r, r)``, flattened."""
    return np.linalg.solve(np.linalg.cholesky(cov), e.T).T.ravel()


def _split_information(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """The split problem's whitened Jacobian ``J (R, N)`` at the truth, by central differences
    of every whitened residual (priors, odometry, pixels; its information is ``J^T J``), and
    the frame of each residual's last robot pose ``(R,)`` (0 for the priors).

    State: robot ``(3 T)``, cameras after their bump ``(d n)``, the odometry scale ``[s_t,
    s_r]``, one clock offset per camera, then the pose of each bumped camera before its bump
    ``(d)``."""
    gt, p, rig = rec.ground_truth, rec.prior, rec.cameras
    robot, cams = np.asarray(gt.robot), np.asarray(gt.cameras)
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    bumps = bump_frames(gt.camera_track)
    moved = np.flatnonzero(bumps >= 0)
    scale = np.ones(2) if gt.odometry_scale is None else np.asarray(gt.odometry_scale)
    offsets = (np.zeros(n) if gt.camera_time_offset is None
               else np.asarray(gt.camera_time_offset))
    true_u = models.relative_increments(robot)
    measured = true_u * scale[[0, 0, 1]]
    velocity = models.body_velocity(true_u, rec.timestamps)
    seen = rig.detected if gt.robot_seen is None else gt.robot_seen
    cam0, scale0 = 3 * t, 3 * t + d * n
    offset0, before0 = scale0 + 2, scale0 + 2 + n
    truth = np.r_[robot.ravel(), cams.ravel(), scale, offsets,
                  np.asarray(gt.camera_track)[0, moved].ravel()]

    def residuals(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xr = x[:cam0].reshape(t, 3)
        xc = x[cam0:scale0].reshape(n, d)
        xs, xo = x[scale0:offset0], x[offset0:before0]
        xb = x[before0:].reshape(-1, d)
        out = [_whiten(p.robot_cov, (xr[0] - robot[0])[None])]
        frame = [np.zeros(3, dtype=int)]
        for j in range(n):
            out.append(_whiten(p.camera_cov[j], (xc[j] - cams[j])[None]))
        for i, j in enumerate(moved):
            out.append(_whiten(p.camera_cov[j], (xb[i] - gt.camera_track[0, j])[None]))
        out += [_whiten(np.diag(p.odometry_scale_std**2), (xs - scale)[None]),
                _whiten(np.array([[p.camera_time_offset_std**2]]), (xo - offsets)[:, None])]
        frame.append(np.zeros(sum(len(o) for o in out[1:]), dtype=int))
        e = models.se2_between(xr[:-1], xr[1:]) - models.calibrate_increments(measured[1:], xs)
        e[:, 2] = models.wrap_angle(e[:, 2])
        q = models.odometry_covariance(true_u[1:], rec.odometry_noise)
        out.append(np.concatenate([_whiten(q[k], e[k:k + 1]) for k in range(t - 1)]))
        frame.append(np.repeat(np.arange(1, t), 3))
        for j in range(n):
            frames = np.flatnonzero(seen[:, j])
            shifted = models.shift_pose(xr[frames], velocity[frames], np.full(frames.size, xo[j]))
            pix = _pixels(rec, j, shifted, xc[j])
            if j in moved:
                early = frames < bumps[j]
                pix[early] = _pixels(rec, j, shifted[early], xb[list(moved).index(j)])
            out.append(_whiten(rig.pixel_cov[j], pix))
            frame.append(np.repeat(frames, 2))
        return np.concatenate(out), np.concatenate(frame)

    base, frame = residuals(truth)
    jac = np.empty((base.size, truth.size))
    for i in range(truth.size):
        step = np.zeros_like(truth)
        step[i] = FD_STEP
        jac[:, i] = (residuals(truth + step)[0] - residuals(truth - step)[0]) / (2 * FD_STEP)
    return jac, frame


def _prefix_covariance(jac: np.ndarray, frame: np.ndarray, k: int, t: int,
                       keep: np.ndarray) -> np.ndarray:
    """Covariance of ``[robot 0..k, static]`` from the rows of frames 0..k, over the static
    columns ``keep`` (the others known)."""
    rows = jac[frame <= k]
    cols = np.r_[np.arange(3 * (k + 1)), keep]
    a = rows[:, cols]
    return np.linalg.inv(a.T @ a)


@pytest.mark.parametrize("states", [bd.BoundStates(), BOTH], ids=["plain", "scale+offsets"])
@pytest.mark.parametrize("source", SOURCES, ids=["planar", "6-DOF"])
def test_split_bound_equals_the_dense_inverse(source: str, states: bd.BoundStates) -> None:
    """Every camera field is the block after the bump, smoothing and after each update (before
    the bump the block after it is its prior), and the robot's fields follow the split
    problem; the calibration states' bounds too. Without the states the truth has no clock
    offset (the bound then models none) and the scale and offsets are left out (known)."""
    rec = _bumped(source, faults=bool(states.names))
    gt = rec.ground_truth
    t, n, d = rec.n_frames, rec.n_cameras, rec.camera_dim
    b_frame = int(bump_frames(gt.camera_track)[1])
    assert b_frame == 15 and np.any(gt.camera_track[0, 1] != gt.cameras[1])
    b = bd.compute_bound(rec, states)
    jac, frame = _split_information(rec)
    static = np.arange(3 * t, jac.shape[1])
    s0 = d * n  # the scale, offsets and before blocks follow the cameras
    if not states.names:
        static = np.r_[static[:s0], static[s0 + 2 + n:]]
    cam_map = _camera_map(rec)
    for k in (0, b_frame - 1, b_frame, t - 1):
        cov = _prefix_covariance(jac, frame, k, t, static)
        c0 = 3 * (k + 1)
        cams = cov[c0:c0 + d * n, c0:c0 + d * n]
        _assert_cov_close(b.camera_cov_per_update[k], _blocks(cams, 0, n, d))
        _assert_cov_close(b.camera_cov_aligned_per_update[k],
                          _blocks(cam_map @ cams @ cam_map.T, 0, n, d))
        _assert_cov_close(b.robot_filter_cov[k], cov[3 * k:3 * k + 3, 3 * k:3 * k + 3])
    np.testing.assert_allclose(b.camera_cov_per_update[b_frame - 1, 1], rec.prior.camera_cov[1],
                               rtol=1e-9)
    _assert_cov_close(b.camera_cov, _blocks(cams, 0, n, d))
    _assert_cov_close(b.camera_cov_aligned, _blocks(cam_map @ cams @ cam_map.T, 0, n, d))
    _assert_cov_close(b.robot_cov, _blocks(cov, 0, t, 3))
    if states.names:
        c = c0 + s0
        _assert_cov_close(b.odometry_scale_cov, cov[c:c + 2, c:c + 2])
        _assert_cov_close(b.camera_time_offset_cov, cov[c + 2:c + 2 + n, c + 2:c + 2 + n])
    pos = np.concatenate([[3 * k, 3 * k + 1] for k in range(t)])
    q_map = bd.gauge_alignment_map(gt.robot[:, :2], with_yaw=False)
    s_qq = cov[np.ix_(pos, pos)]
    assert b.robot_ate_aligned_m == pytest.approx(np.sqrt(np.trace(q_map @ s_qq @ q_map.T) / t),
                                                  rel=1e-6)


@pytest.mark.parametrize("source", SOURCES, ids=["planar", "6-DOF"])
def test_the_block_after_the_bump_is_wider_than_the_static_bound(source: str) -> None:
    """The static bound counts the frames before the bump as information on the final pose:
    the gauge-free (aligned) bound of the bumped camera widens. (The unaligned one, mostly the
    priors' gauge, may narrow: the block before the bump brings a prior of its own.)"""
    rec = _bumped(source)
    split, still = bd.compute_bound(rec), bd.compute_bound(_still(rec))
    for got, static in ((split.camera_trans_aligned_m, still.camera_trans_aligned_m),
                        (split.camera_rot_aligned_deg, still.camera_rot_aligned_deg)):
        assert got[1] > 1.02 * static[1], (got, static)


def _robot_known(rec: Recording) -> Recording:
    """The recording with its start known to 1e-6 and odometry to 1e-6 (m, rad) a step."""
    return replace(rec, prior=replace(rec.prior, robot_cov=np.eye(3) * 1e-12),
                   odometry_noise=models.OdometryNoise(
                       kind="increment", trans_floor=1e-6, trans_per_m=0.0, rot_floor=1e-6,
                       rot_per_rad=0.0, rot_per_m=0.0))


@pytest.mark.parametrize("source", SOURCES, ids=["planar", "6-DOF"])
def test_with_the_path_known_the_block_after_is_the_bound_of_the_frames_after(source: str
                                                                            ) -> None:
    """With the robot's path known the cameras decouple, so the only information on the pose
    after the bump is the camera's prior and its frames from the bump on: exactly the bound of
    the recording cut there (its camera then still, with the same prior), while the static
    bound adds the frames before."""
    rec = _robot_known(_bumped(source))
    b_frame = int(bump_frames(rec.ground_truth.camera_track)[1])
    split = bd.compute_bound(rec)
    cut = bd.compute_bound(rec.window(b_frame, rec.n_frames))
    _assert_cov_close(split.camera_cov[1], cut.camera_cov[1], rtol=1e-5)
    still = bd.compute_bound(_still(rec))
    assert still.camera_trans_m[1] < 0.98 * split.camera_trans_m[1]
    # The still camera's bound is the same in all three: it has all its frames.
    _assert_cov_close(split.camera_cov[0], still.camera_cov[0], rtol=1e-5)


@pytest.mark.parametrize("source", ["tiny-2cam", "paper-3cam"])
def test_a_still_world_keeps_its_bound_and_digest(source: str) -> None:
    """No camera track, or one where no camera moves: the bound is bit-identical to the one
    without a track and the digest unchanged; a bump changes the digest."""
    rec = SourceSpec(source).load(0).window(0, 40)
    gt = rec.ground_truth
    n, d = rec.n_cameras, rec.camera_dim
    track = np.broadcast_to(np.asarray(gt.cameras), (rec.n_frames, n, d)).copy()
    tracked = replace(rec, ground_truth=replace(gt, camera_track=track))
    for states in (bd.BoundStates(), BOTH):
        plain, still = bd.compute_bound(rec, states), bd.compute_bound(tracked, states)
        for name in bd._ARRAY_FIELDS:
            np.testing.assert_array_equal(getattr(still, name), getattr(plain, name))
        assert bd.bound_fingerprint(tracked, states) == bd.bound_fingerprint(rec, states)
    bumped = track.copy()
    bumped[:20, 1, 0] -= 0.1  # camera 1 was 10 cm off until frame 20
    moved = replace(rec, ground_truth=replace(gt, camera_track=bumped))
    assert bd.bound_fingerprint(moved) != bd.bound_fingerprint(rec)
    later = bumped.copy()
    later[:25, 1, 0] -= 0.1  # the same move, later
    assert (bd.bound_fingerprint(replace(rec, ground_truth=replace(gt, camera_track=later)))
            != bd.bound_fingerprint(moved))
    assert (bd.compute_bound(moved).camera_trans_aligned_m[1]
            > bd.compute_bound(rec).camera_trans_aligned_m[1])


def test_split_layout_is_validated() -> None:
    with pytest.raises(ValueError, match="split cameras"):
        StateLayout(2, 0, 0, split_cameras=(2,), split_frames=(5,))
    with pytest.raises(ValueError, match="split cameras"):
        StateLayout(2, 0, 0, split_cameras=(1,), split_frames=(0,))
