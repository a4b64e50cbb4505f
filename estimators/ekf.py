"""Extended Kalman filter over the joint SLAC state (robot, cameras, beacons, range calibration).

The filter is filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter` with the prediction
replaced (filterpy's own is linear) by the shared odometry model of :mod:`slacbench.core.models`,
and with an update that stacks, per frame, every camera that detected the robot (the shared
planar projection and its analytic Jacobians) and every range to a beacon (the shared range
model). Cameras that saw nothing, or whose current estimate puts the robot behind them,
contribute nothing. Yaw states are wrapped to [-pi, pi) after every update.

The state is the one of :class:`slacbench.core.models.StateLayout`:
``[robot x, y, yaw | camera_1 x, y, yaw | ... | beacon_1 x, y | ... | scale, offset | ...]``.

6-DOF cameras (``[x, y, z, roll, pitch, yaw]``, :func:`slacbench.core.models.project6`) make
it an error-state filter: the mean keeps each camera's parameter vector, but the covariance
rows of a camera are over its ``Pose3`` tangent ``[w, v]`` (a right perturbation), the
Jacobian is :func:`~slacbench.core.models.project6_jacobians`' one with respect to that tangent,
and an update moves a camera by :func:`~slacbench.core.models.camera6_retract` of its tangent
correction. Euler angles would be the other chart; the tangent is chosen because it is the
same at every orientation, while the Euler chart degenerates towards pitch +-90 deg (a camera
on the ceiling looking down: roll and yaw turn the image about nearly the same axis, the map
from the tangent to the angles has a 1/cos(pitch) in it), where an additive Gaussian over the
angles is neither a good prior nor a good posterior. The prior covariance over the parameter
vector is carried into the tangent at the prior mean
(:func:`~slacbench.core.models.camera6_params_to_tangent`), the reported one back into the
parameter vector at the estimate (:func:`~slacbench.core.models.camera6_tangent_to_params`).
The iterated update is Gauss-Newton in the tangent at the frame's prior mean ``x_0``: the
iterate ``x_0 (+) e`` is relinearized through SE(3)'s right Jacobian
(:func:`~slacbench.core.models.camera6_retract_jacobian`), which the first update's corrections
(tenths of a metre and several degrees along the directions one frame leaves open) need: taking
the tangents at ``x_0`` and at the iterate as one leaves a measurably worse fixed point. The
update's Jacobians have the planar gauge at ``x_0`` projected out
(:meth:`SLACKalmanFilter.gauge_projection`), so that relinearizing elsewhere does not let a frame
inform the gauge; at one iteration the Jacobian already annihilates it.

Faults (issue 14's settings, every one off or without effect on a clean recording): with a
blob table (people in view) each camera's blob nearest its predicted pixel, in the metric of its
innovation covariance and within ``gate_chi2``, is taken as the robot
(:func:`~slacbench.core.models.associate_blobs`); change detection re-opens a camera whose
recent detections are mostly outliers (:meth:`SLACKalmanFilter.reopen_camera`); the wheels'
scale ``[s_t, s_r]`` and one clock offset per camera can join the state after the layout's
entries (their priors from :class:`~slacbench.core.recording.Prior`), through
:func:`~slacbench.core.models.calibrate_increments` in the prediction and
:func:`~slacbench.core.models.shift_pose` in the measurement. Neither moves with the planar
gauge. Known limits: gating cannot tell a person from the robot while a camera still has its
hand-measured prior (a person alone in its view in the first frames is taken for the robot);
a clock offset common to every camera is nearly a shift of the robot along its path, seen only
where the odometry turns or changes speed, and the filter shrinks it toward zero; with 6-DOF
cameras the wheels' translation scale trades off against the cameras' heights, so
``calibrate_odometry`` is refused for them (:meth:`SLACExtendedKalmanFilter.supports`).

Known weakness: with a poor camera prior the pixel column u is far from linear in the camera
yaw (it goes through a tangent), and one linearization per frame can lock the filter onto a
wrong yaw. ``iterations > 1`` turns the update into an iterated EKF (Gauss-Newton on the
frame's measurements, relinearizing at each iterate), which is the option to compare with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from numpy.typing import NDArray

from slacbench.core.models import (
    MIN_DEPTH,
    StateLayout,
    associate_blobs,
    body_velocity,
    calibrate_increments,
    calibrate_increments_jacobian,
    camera6_local,
    camera6_params_to_tangent,
    camera6_retract,
    camera6_retract_jacobian,
    camera6_tangent_to_params,
    motion_jacobians,
    motion_predict,
    odometry_covariance,
    predict_range,
    project,
    project6,
    project6_jacobians,
    project_jacobians,
    range_jacobians,
    shift_pose,
    shift_pose_jacobians,
    wrap_angle,
)
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import OnlineEstimator, Snapshot
from slacbench.estimators.fault_settings import FaultSettings
from slacbench.estimators.range_init import range_initial_guess

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class EKFConfig(FaultSettings):
    """Settings of :class:`SLACExtendedKalmanFilter`, each field declared with its unit,
    bounds and doc. The fault settings' priors are the recording's
    (``Prior.odometry_scale_std``, ``Prior.camera_time_offset_std``).

    The fault settings are :class:`~slacbench.estimators.fault_settings.FaultSettings`.
    associate takes as the robot each camera's blob nearest its predicted pixel (Mahalanobis),
    within gate_chi2 when there is a gate; change_detection re-opens a moved camera: its
    covariance goes back to its prior's around its current mean, its cross-covariances to zero,
    and its window restarts (a detection the gate rejected counts as an outlier);
    calibrate_odometry works with planar cameras only.
    """

    # The iterated, gated update: best or tied on every built-in scenario over seeds 0-4 and
    # the only setting that never diverged on a clean one (the plain EKF diverged on 1-2 of 5
    # on paper-3cam, hall-5cam, mixed-6cam and sparse-overlap; README, EKF and GTSAM smoothers).
    iterations: int = setting(
        5, low=1, high=50,
        doc="Gauss-Newton iterations of the update (1: the plain EKF, more: iterated EKF)")
    gate_chi2: float = setting(
        13.8, unit="1", low=0,
        doc="reject a camera's (2 dof) or a range's (1 dof) measurement whose normalized "
        "innovation squared exceeds this (0: no gate; 13.8 is the 99.9 % point for 2 dof)")
    camera_process_std: float = setting(
        0.0, unit="m, rad", low=0,
        doc="random-walk std per frame on every camera state, m for positions and rad for "
        "angles (0: static, as they are)")
    beacon_process_std: float = setting(
        0.0, unit="m", low=0,
        doc="random-walk std per frame on the beacon positions (0: static)")
    use_range_initializer: bool = setting(
        True, doc="with range data, start the beacons from the range-only initializer "
        "instead of the broad prior")


@dataclass(frozen=True)
class _Measurements:
    """One frame's stacked measurements: values ``(M,)``, covariance ``(M, M)``, and the
    per-block description used to predict them."""

    z: FloatArray
    R: FloatArray
    cameras: tuple[int, ...]  # camera index of each 2-row block, in order
    ranges: tuple[tuple[int, float], ...] = field(default=())  # (beacon, value) per range row
    #: The robot's body velocity ``(3,)`` (m/s, m/s, rad/s) at the frame, where clock offsets
    #: are estimated (a camera then sees the robot shifted back by its offset).
    velocity: FloatArray | None = None


@dataclass(frozen=True)
class _CameraLook:
    """What camera ``camera`` saw at one frame: the pixel ``(2,)`` px taken as the robot (None
    when the gate rejected it) and its normalized innovation squared at the predicted state
    (NaN when neither a gate nor change detection needs it)."""

    camera: int
    pixel: FloatArray | None
    nis: float


class SLACKalmanFilter(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with the shared motion model and the SLAC measurement models.

    ``x`` is a 1-D ``(dim,)`` state, ``P`` its ``(dim, dim)`` covariance; ``predict(u)`` takes
    one odometry increment ``(3,)`` (m, m, rad) in the robot frame.
    """

    x: FloatArray
    P: FloatArray

    def __init__(self, recording: Recording, config: EKFConfig) -> None:
        #: The joint state, with the wheels' scale and the cameras' clock offsets after the
        #: sensors where they are estimated.
        self.layout: StateLayout = recording.layout.with_calibration(
            wheel_scale=config.calibrate_odometry, clock_offsets=config.estimate_time_offset)
        self.dim = self.layout.dim
        super().__init__(dim_x=self.dim, dim_z=2)
        self.recording = recording
        self.config = config
        self.x = np.zeros(self.dim)
        #: ``(T, 3)`` body velocity at each frame (m/s, m/s, rad/s), where offsets are estimated.
        self.velocity = (body_velocity(recording.odometry, recording.timestamps)
                         if config.estimate_time_offset else None)
        self._angle_idx = np.array(self.layout.angle_indices, dtype=int)
        self._static_q = self._static_process_noise()
        #: 6-DOF cameras: the covariance is over their tangent, the mean moves by retraction.
        self.six_dof = self.layout.camera_dim == 6 and self.layout.n_cameras > 0
        #: Change detection: per camera, whether each of its last detections was an outlier.
        self.outlier_history: tuple[tuple[bool, ...], ...] = ((),) * self.layout.n_cameras
        #: How many times a camera was found moved and re-opened so far.
        self.camera_changes = 0

    @property
    def scale_slice(self) -> slice | None:
        """The wheels' scale ``[s_t, s_r]`` in the state (:attr:`StateLayout.scale_slice`)."""
        return self.layout.scale_slice

    @property
    def offset_slice(self) -> slice | None:
        """The clock offsets ``(n,)`` s in the state (:attr:`StateLayout.offset_slice`)."""
        return self.layout.offset_slice

    def _static_process_noise(self) -> FloatArray:
        q = np.zeros(self.dim)
        lay = self.layout
        if lay.n_cameras:
            q[lay.cameras] = self.config.camera_process_std**2
        if lay.n_beacons:
            q[lay.beacons] = self.config.beacon_process_std**2
        return q

    # -- prediction -------------------------------------------------------------------------

    def predict(self, u: FloatArray | None = None) -> None:
        """Propagate the robot through one odometry increment ``u (3,)``; sensors stay put."""
        if u is None:
            raise ValueError("the SLAC EKF prediction needs an odometry increment")
        x, F, Q = self.motion(self.x, np.asarray(u, dtype=float))
        P = F @ self.P @ F.T + Q
        self.x = x
        self.P = 0.5 * (P + P.T)
        self.x_prior = self.x.copy()
        self.P_prior = self.P.copy()

    def motion(self, x: FloatArray, inc: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The state ``(dim,)`` after the odometry increment ``inc (3,)`` from ``x``, the
        transition's Jacobian ``F (dim, dim)`` and its process noise ``Q (dim, dim)``. With
        the wheels' scale in the state the robot moves by the calibrated increment, and the
        measured increment's noise is carried through the calibration."""
        robot = x[:3]
        q = odometry_covariance(inc, self.recording.odometry_noise)
        moved = inc
        if self.scale_slice is not None:
            scale = x[self.scale_slice]
            moved = calibrate_increments(inc, scale)
            # The calibration is linear in the increment: D q D^T, D = diag(1/s_t, 1/s_t, 1/s_r).
            q = calibrate_increments(calibrate_increments(q, scale).T, scale)
        j_x, j_u = motion_jacobians(robot[None], moved[None])
        out = x.copy()
        out[:3] = motion_predict(robot[None], moved)[0]
        F = np.eye(self.dim)
        F[:3, :3] = j_x[0]
        if self.scale_slice is not None:
            F[:3, self.scale_slice] = j_u[0] @ calibrate_increments_jacobian(inc, scale)
        Q = np.diag(self._static_q)
        Q[:3, :3] += j_u[0] @ q @ j_u[0].T
        return out, F, Q

    # -- measurement model ------------------------------------------------------------------

    def _calibration(self, x: FloatArray, beacon: int) -> FloatArray:
        if self.layout.range_calibration_groups == 0:
            return np.array([1.0, 0.0])
        return x[self.layout.range_calibration(beacon)]

    def measurement_function(self, x: FloatArray, meas: _Measurements) -> FloatArray:
        """Predicted measurements ``(M,)`` (px, m) at state ``x`` for the frame's blocks."""
        out = np.empty(meas.z.shape[0])
        row = 2 * len(meas.cameras)
        out[:row] = self.camera_predictions(x, meas.cameras, meas.velocity)[0].ravel()
        for j, _ in meas.ranges:
            out[row] = self._range_prediction(x, j)
            row += 1
        return out

    def seen_poses(self, x: FloatArray, cameras: tuple[int, ...],
                   velocity: FloatArray | None) -> FloatArray:
        """``(C, 3)``: the robot pose each camera saw at state ``x`` -- the robot's, or with
        clock offsets in the state the pose at the camera's time (:func:`shift_pose`)."""
        robot = np.broadcast_to(x[:3], (len(cameras), 3))
        if self.offset_slice is None:
            return robot
        assert velocity is not None
        offsets = x[self.offset_slice][list(cameras)]
        return shift_pose(robot, velocity, offsets)

    def camera_predictions(self, x: FloatArray, cameras: tuple[int, ...],
                           velocity: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """The robot's predicted pixels ``(C, 2)`` in the given cameras at state ``x``, and
        its depths ``(C,)`` (m) along their optical axes; velocity ``(3,)``: the robot's body
        velocity at the frame (needed with clock offsets in the state)."""
        rig = self.recording.cameras
        if not cameras:
            return np.zeros((0, 2)), np.zeros(0)
        assert rig is not None
        poses = self.seen_poses(x, cameras, velocity)
        if self.six_dof:
            # One call for the frame's cameras: a 6-DOF projection's setup costs more than it.
            assert rig.point_height is not None
            cams = np.stack([x[self.layout.camera(k)] for k in cameras])
            lenses = tuple(rig.lenses[k] for k in cameras)
            if self.offset_slice is None:
                px6, depth6, _ = project6(poses[:1], cams, lenses, rig.point_height)
                return px6[0], depth6[0]
            # A pose per camera: each camera's own pose projected through it (the diagonal).
            px6, depth6, _ = project6(poses, cams, lenses, rig.point_height)
            idx = np.arange(len(cameras))
            return px6[idx, idx], depth6[idx, idx]
        pixels, depths = np.empty((len(cameras), 2)), np.empty(len(cameras))
        for i, k in enumerate(cameras):
            px, depth, _ = project(poses[i][None], x[None, self.layout.camera(k)],
                                   rig.intrinsics[k], rig.heights[k])
            pixels[i], depths[i] = px[0], depth[0]
        return pixels, depths

    def _range_prediction(self, x: FloatArray, j: int) -> float:
        r = self.recording.ranges
        assert r is not None
        return float(predict_range(x[None, :3], x[self.layout.beacon(j)], self._calibration(x, j),
                                   r.antenna)[0])

    def measurement_jacobian(self, x: FloatArray, meas: _Measurements) -> FloatArray:
        """Jacobian ``(M, dim)`` of :meth:`measurement_function` at ``x`` (a 6-DOF camera's
        columns with respect to its tangent ``[w, v]``)."""
        rig = self.recording.cameras
        H = np.zeros((meas.z.shape[0], self.dim))
        row = 0
        if meas.cameras:
            assert rig is not None
            j_robot, j_camera = self._camera_jacobians(x, meas.cameras, meas.velocity)
            for i, k in enumerate(meas.cameras):
                H[row:row + 2, :3] = j_robot[i]
                H[row:row + 2, self.layout.camera(k)] = j_camera[i]
                row += 2
            if self.offset_slice is not None:
                # Through the seen pose: d pixel / d pose (+) d pose / d (robot, offset).
                assert meas.velocity is not None
                cams = list(meas.cameras)
                offsets = x[self.offset_slice][cams]
                j_pose, j_offset = shift_pose_jacobians(np.broadcast_to(x[:3], (len(cams), 3)),
                                                        meas.velocity, offsets)
                for i, k in enumerate(meas.cameras):
                    rows = slice(2 * i, 2 * i + 2)
                    H[rows, self.layout.clock_offset(k)] = j_robot[i] @ j_offset[i]
                    H[rows, :3] = j_robot[i] @ j_pose[i]
        ranges = self.recording.ranges
        for j, _ in meas.ranges:
            assert ranges is not None
            j_r, j_b, j_cal = range_jacobians(x[None, :3], x[self.layout.beacon(j)],
                                              self._calibration(x, j), ranges.antenna)
            H[row, :3] = j_r[0]
            H[row, self.layout.beacon(j)] = j_b[0]
            if self.layout.range_calibration_groups:
                H[row, self.layout.range_calibration(j)] = j_cal[0]
            row += 1
        return H

    def _camera_jacobians(self, x: FloatArray, cameras: tuple[int, ...],
                          velocity: FloatArray | None) -> tuple[FloatArray, FloatArray]:
        """Jacobians of :meth:`camera_predictions` w.r.t. the pose each camera saw ``(C, 2, 3)``
        and w.r.t. the camera ``(C, 2, d)`` (a 6-DOF camera's tangent ``[w, v]``)."""
        rig = self.recording.cameras
        assert rig is not None
        poses = self.seen_poses(x, cameras, velocity)
        if self.six_dof:
            assert rig.point_height is not None
            cams = np.stack([x[self.layout.camera(k)] for k in cameras])
            lenses = tuple(rig.lenses[k] for k in cameras)
            if self.offset_slice is None:
                j_r6, j_c6 = project6_jacobians(poses[:1], cams, lenses, rig.point_height)
                return j_r6[0], j_c6[0]
            j_r6, j_c6 = project6_jacobians(poses, cams, lenses, rig.point_height)
            idx = np.arange(len(cameras))
            return j_r6[idx, idx], j_c6[idx, idx]
        j_robot = np.empty((len(cameras), 2, 3))
        j_camera = np.empty((len(cameras), 2, 3))
        for i, k in enumerate(cameras):
            j_r, j_c = project_jacobians(poses[i][None], x[None, self.layout.camera(k)],
                                         rig.intrinsics[k], rig.heights[k])
            j_robot[i], j_camera[i] = j_r[0], j_c[0]
        return j_robot, j_camera

    def state_difference(self, a: FloatArray, b: FloatArray) -> FloatArray:
        """``a (-) b`` ``(dim,)`` in the error state at ``b``: ``a - b`` with the angle entries
        wrapped to [-pi, pi), and for 6-DOF cameras the tangent ``[w, v]`` at b's camera that
        retracts to a's (:func:`camera6_local`)."""
        d = a - b
        d[self._angle_idx] = wrap_angle(d[self._angle_idx])
        if self.six_dof:
            cams = self.layout.cameras
            n = self.layout.n_cameras
            d[cams] = camera6_local(b[cams].reshape(n, 6), a[cams].reshape(n, 6)).ravel()
        return d

    def retract(self, x: FloatArray, delta: FloatArray) -> FloatArray:
        """The state ``x (+) delta`` ``(dim,)``: ``x + delta`` with the angles wrapped, and for
        6-DOF cameras their pose moved by the tangent correction (:func:`camera6_retract`)."""
        out = x + delta
        out[self._angle_idx] = wrap_angle(out[self._angle_idx])
        if self.six_dof:
            cams = self.layout.cameras
            n = self.layout.n_cameras
            out[cams] = camera6_retract(x[cams].reshape(n, 6), delta[cams].reshape(n, 6)).ravel()
        return out

    # -- measurement selection --------------------------------------------------------------

    def innovation_covariances(self, cameras: tuple[int, ...],
                               velocity: FloatArray | None = None) -> FloatArray:
        """``(C, 2, 2)`` px^2: each camera's innovation covariance ``H P H^T + R`` alone at
        the current state (the 2x2 diagonal blocks of the stacked one)."""
        rig = self.recording.cameras
        assert rig is not None
        c = len(cameras)
        stacked = _Measurements(z=np.zeros(2 * c), R=np.zeros((2 * c, 2 * c)), cameras=cameras,
                                velocity=velocity)
        H = self.measurement_jacobian(self.x, stacked).reshape(c, 2, -1)
        return np.einsum("cid,de,cje->cij", H, self.P, H) + rig.pixel_cov[list(cameras)]

    def camera_looks(self, k: int) -> list[_CameraLook]:
        """What each camera that saw something at frame k, with the robot in front of it at
        the current estimate, contributes: the pixel taken as the robot and its normalized
        innovation squared. The detection, or with ``associate`` and a blob table the blob
        nearest the prediction; a gate (``gate_chi2``) rejects a pixel above it."""
        rig = self.recording.cameras
        if rig is None:
            return []
        cfg = self.config
        velocity = self.frame_velocity(k)
        blobs = rig.frame_blobs(k) if cfg.associate and rig.blobs is not None else None
        seen = tuple(int(i) for i in (np.flatnonzero(rig.detected[k]) if blobs is None else
                                      [c for c, b in enumerate(blobs) if b.shape[0]]))
        predicted, depths = self.camera_predictions(self.x, seen, velocity)
        front = tuple(c for c, d in zip(seen, depths, strict=True) if d > MIN_DEPTH)
        predicted = predicted[[i for i, d in enumerate(depths) if d > MIN_DEPTH]]
        if blobs is None and not (cfg.gate_chi2 > 0 or cfg.change_detection):
            # No gate and no change detection: the NIS is not needed.
            return [_CameraLook(c, rig.detections[k, c], np.nan) for c in front]
        S = self.innovation_covariances(front, velocity) if front else np.zeros((0, 2, 2))
        if blobs is not None:
            return self._associate(front, predicted, S, [blobs[c] for c in front])
        looks = []
        for i, c in enumerate(front):
            innovation = rig.detections[k, c] - predicted[i]
            nis = float(innovation @ np.linalg.solve(S[i], innovation))
            rejected = cfg.gate_chi2 > 0 and nis > cfg.gate_chi2
            looks.append(_CameraLook(c, None if rejected else rig.detections[k, c], nis))
        return looks

    def _associate(self, cameras: tuple[int, ...], predicted: FloatArray, S: FloatArray,
                   blobs: list[FloatArray]) -> list[_CameraLook]:
        """Each camera's blob ``blobs[i]`` ``(B_i, 2)`` px nearest its predicted pixel
        ``predicted[i]`` in the metric of its innovation covariance ``S[i]``, within the gate
        (:func:`associate_blobs`; without a gate, the nearest)."""
        if not cameras:
            return []
        pixels = np.concatenate(blobs)
        owner = np.repeat(np.arange(len(cameras)), [b.shape[0] for b in blobs])
        chosen = associate_blobs(predicted, S, pixels, owner, self.config.gate_chi2)
        looks = []
        for i, c in enumerate(cameras):
            if chosen[i] < 0:
                looks.append(_CameraLook(c, None, np.inf))
                continue
            innovation = pixels[chosen[i]] - predicted[i]
            nis = float(innovation @ np.linalg.solve(S[i], innovation))
            looks.append(_CameraLook(c, pixels[chosen[i]], nis))
        return looks

    def frame_velocity(self, k: int) -> FloatArray | None:
        """The robot's body velocity ``(3,)`` at frame k where clock offsets are estimated."""
        return None if self.velocity is None else self.velocity[k]

    def frame_measurements(self, k: int, looks: list[_CameraLook] | None = None
                           ) -> _Measurements | None:
        """The frame's usable measurements at the current state, or None if there are none:
        the pixels the gate kept of ``looks`` (by default :meth:`camera_looks` of frame k)
        and the frame's ranges (with a gate only those whose innovation passes it)."""
        rig = self.recording.cameras
        if looks is None:
            looks = self.camera_looks(k)
        z_parts: list[FloatArray] = []
        r_blocks: list[FloatArray] = []
        cams: list[int] = []
        for look in looks:
            if look.pixel is None:
                continue
            assert rig is not None
            z_parts.append(np.array(look.pixel))
            r_blocks.append(np.array(rig.pixel_cov[look.camera]))
            cams.append(look.camera)
        ranges: list[tuple[int, float]] = []
        rm = self.recording.ranges
        if rm is not None:
            sl = rm.at_frame(k)
            for j, value in zip(rm.beacon[sl].tolist(), rm.value[sl].tolist(), strict=True):
                if self.config.gate_chi2 > 0:
                    single = _Measurements(z=np.array([value]), R=np.array([[rm.sigma**2]]),
                                           cameras=(), ranges=((j, value),))
                    innov = np.array([value - self._range_prediction(self.x, j)])
                    if self._nis(single, innov) > self.config.gate_chi2:
                        continue
                z_parts.append(np.array([value]))
                r_blocks.append(np.array([[rm.sigma**2]]))
                ranges.append((j, value))
        if not z_parts:
            return None
        m = sum(b.shape[0] for b in r_blocks)
        R = np.zeros((m, m))
        i = 0
        for b in r_blocks:
            R[i:i + b.shape[0], i:i + b.shape[0]] = b
            i += b.shape[0]
        return _Measurements(z=np.concatenate(z_parts), R=R, cameras=tuple(cams),
                             ranges=tuple(ranges), velocity=self.frame_velocity(k))

    def _nis(self, meas: _Measurements, innovation: FloatArray) -> float:
        H = self.measurement_jacobian(self.x, meas)
        S = H @ self.P @ H.T + meas.R
        return float(innovation @ np.linalg.solve(S, innovation))

    # -- change detection -------------------------------------------------------------------

    def detect_changes(self, looks: list[_CameraLook]) -> tuple[int, ...]:
        """Record each look in its camera's outlier window (``outlier_history``) and return
        the cameras whose window now holds ``change_count`` outliers (NIS above
        ``change_chi2``, or rejected by the gate); their windows restart."""
        cfg = self.config
        history = list(self.outlier_history)
        moved = []
        for look in looks:
            outlier = look.pixel is None or look.nis > cfg.change_chi2
            window = (*history[look.camera], outlier)[-cfg.change_window:]
            if sum(window) >= cfg.change_count:
                moved.append(look.camera)
                window = ()
            history[look.camera] = window
        self.outlier_history = tuple(history)
        return tuple(moved)

    def reopen_camera(self, c: int) -> None:
        """Camera c has moved: its covariance block back to its prior's, around its current
        mean (a 6-DOF camera's carried into the tangent there), its cross-covariances zero."""
        sl = self.layout.camera(c)
        cov = np.asarray(self.recording.prior.camera_cov[c], dtype=float)
        if self.six_dof:
            to_tangent = camera6_params_to_tangent(self.x[sl])
            cov = to_tangent @ cov @ to_tangent.T
        P = self.P.copy()
        P[sl, :] = 0.0
        P[:, sl] = 0.0
        P[sl, sl] = cov
        self.P = P
        self.camera_changes += 1

    # -- update -----------------------------------------------------------------------------

    def update_frame(self, k: int) -> int:
        """Apply frame k's measurements (plain or iterated update); returns how many were used
        (cameras + ranges). With ``change_detection`` a camera found moved is re-opened first
        (:meth:`reopen_camera`) and its detection of this frame looked at again."""
        looks = self.camera_looks(k)
        if self.config.change_detection:
            moved = self.detect_changes(looks)
            for c in moved:
                self.reopen_camera(c)
            if moved:
                looks = self.camera_looks(k)
        meas = self.frame_measurements(k, looks)
        if meas is None:
            self.x_post = self.x.copy()
            self.P_post = self.P.copy()
            return 0
        if self.config.iterations == 1 and not self.six_dof:
            self.update(meas.z, self.measurement_jacobian, self.measurement_function, R=meas.R,
                        args=(meas,), hx_args=(meas,))
        else:
            self._iterated_update(meas)
        self.x = self.x.copy()
        self.x[self._angle_idx] = wrap_angle(self.x[self._angle_idx])
        self.P = 0.5 * (self.P + self.P.T)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()
        return len(meas.cameras) + len(meas.ranges)

    def _iterated_update(self, meas: _Measurements) -> None:
        """Iterated EKF: Gauss-Newton on the frame's measurements and the prior ``N(x_0, P_0)``,
        relinearized at each iterate ``x_i = x_0 (+) e_i``, until the step is tiny:
        ``e_{i+1} = K_i (z - h(x_i) - H_i (x_0 (-) x_i))`` with ``K_i`` from ``H_i``, the
        Jacobian of ``h(x_0 (+) e)`` at ``e_i``. For planar cameras ``(+)`` is a sum and
        ``H_i`` the measurement Jacobian at ``x_i``; for 6-DOF ones (the error state at
        ``x_0``) ``H_i`` is the measurement Jacobian at ``x_i`` times the chart's
        (:meth:`chart_jacobian`) with the gauge at ``x_0`` projected out
        (:meth:`gauge_projection`), ``x_0 (-) x_i = -e_i``, and the posterior covariance, over
        the tangent at ``x_0``, is carried to the tangent at the new mean by the chart's
        Jacobian."""
        x0 = self.x.copy()
        P0 = self.P
        xi = x0.copy()
        e = np.zeros(self.dim)  # x_i (-) x_0, in the tangent at x_0
        H: FloatArray = np.zeros((0, 0))
        K: FloatArray = H
        S: FloatArray = H
        unseen = self.gauge_projection(x0) if self.six_dof else None
        for _ in range(self.config.iterations):
            H = self.measurement_jacobian(xi, meas)
            if unseen is not None:
                H = H @ self.chart_jacobian(e) @ unseen
                offset = -e
            else:
                offset = self.state_difference(x0, xi)
            S = H @ P0 @ H.T + meas.R
            K = np.asarray(np.linalg.solve(S, H @ P0).T, dtype=float)
            innovation = meas.z - self.measurement_function(xi, meas) - H @ offset
            correction = K @ innovation
            x_next = self.retract(x0, correction)
            step = correction - e if self.six_dof else self.state_difference(x_next, xi)
            xi, e = x_next, correction
            if np.max(np.abs(step)) < 1e-9:
                break
        # The covariance uses the last linearization, so one iteration is exactly the EKF.
        I_KH = np.eye(self.dim) - K @ H
        P = I_KH @ P0 @ I_KH.T + K @ meas.R @ K.T
        if self.six_dof:
            D = self.chart_jacobian(e)
            P = D @ P @ D.T
        self.x = xi
        self.P = P
        self.S, self.K = S, K
        self.y = meas.z - self.measurement_function(xi, meas)
        self.z = meas.z.copy()

    def with_calibration_prior(self, x: FloatArray, P: FloatArray
                               ) -> tuple[FloatArray, FloatArray]:
        """The layout's mean ``x`` and covariance ``P`` (:func:`initial_state`) with the
        wheels' scale N(1, ``Prior.odometry_scale_std``^2) and the clock offsets
        N(0, ``Prior.camera_time_offset_std``^2) at their blocks where they are estimated."""
        lay = self.layout
        if lay.dim == P.shape[0]:
            return x, P
        prior = self.recording.prior
        joint = slice(0, lay.slac_dim)
        mean, cov = np.zeros(lay.dim), np.zeros((lay.dim, lay.dim))
        mean[joint], cov[joint, joint] = x, P
        if lay.scale_slice is not None:
            mean[lay.scale_slice] = 1.0
            cov[lay.scale_slice, lay.scale_slice] = np.diag(
                np.asarray(prior.odometry_scale_std, dtype=float) ** 2)
        if lay.offset_slice is not None:
            cov[lay.offset_slice, lay.offset_slice] = np.diag(
                np.full(lay.n_cameras, prior.camera_time_offset_std**2))
        return mean, cov

    def gauge_basis(self, x: FloatArray) -> FloatArray:
        """``(dim, 3)``: how the planar gauge -- a world translation ``[tx, ty]`` (m) and a turn
        ``theta`` (rad) about the vertical through the origin, which no measurement sees --
        moves the error state at ``x``: robot and beacons as planar points and poses, a 6-DOF
        camera's x, y and yaw carried into its tangent (:func:`camera6_params_to_tangent`)."""
        lay = self.layout
        G = np.zeros((self.dim, 3))  # wheel scale and clock offsets: gauge-free
        G[0, 0] = G[1, 1] = G[2, 2] = 1.0
        G[0, 2], G[1, 2] = -x[1], x[0]
        for k in range(lay.n_cameras):
            sl = lay.camera(k)
            c = x[sl]
            params = np.zeros((6, 3))
            params[0, 0] = params[1, 1] = params[5, 2] = 1.0
            params[0, 2], params[1, 2] = -c[1], c[0]
            G[sl] = camera6_params_to_tangent(c) @ params
        for j in range(lay.n_beacons):
            sl = lay.beacon(j)
            G[sl, :2] = np.eye(2)
            G[sl.start, 2], G[sl.start + 1, 2] = -x[sl.start + 1], x[sl.start]
        return G

    def gauge_projection(self, x: FloatArray) -> FloatArray:
        """``(dim, dim)`` projection onto the error states at ``x`` orthogonal to the gauge
        (:meth:`gauge_basis`). The iterated update multiplies its Jacobians by it, so that no
        frame informs the gauge at the prior mean (the observability constraint of Huang et
        al.'s OC-EKF): relinearized at another point the Jacobian's null space is that point's
        gauge, and the difference, fed back frame after frame, made the iterated EKF drift
        (ceiling-4cam with priors at the truth: the cameras' yaw 1.5 deg off on average over 8
        seeds, all the same way, against -0.2 deg with the constraint)."""
        G = self.gauge_basis(x)
        return np.asarray(np.eye(self.dim) - G @ np.linalg.solve(G.T @ G, G.T),
                          dtype=float)

    def chart_jacobian(self, e: FloatArray) -> FloatArray:
        """``(dim, dim)`` derivative of ``(x (+) e) (-)``-coordinates: the tangent at
        ``x (+) e`` that ``x (+) (e + d)`` is, to first order in ``d`` -- the identity but for
        the 6-DOF cameras' blocks, SE(3)'s right Jacobian at their part of ``e (dim,)``
        (:func:`camera6_retract_jacobian`)."""
        D = np.eye(self.dim)
        if self.six_dof:
            n = self.layout.n_cameras
            blocks = camera6_retract_jacobian(e[self.layout.cameras].reshape(n, 6))
            for k in range(n):
                sl = self.layout.camera(k)
                D[sl, sl] = blocks[k]
        return D


@dataclass(frozen=True)
class _EKFState:
    filter: SLACKalmanFilter
    used: int


class SLACExtendedKalmanFilter(OnlineEstimator[EKFConfig, _EKFState]):
    """Joint robot + sensor EKF on the shared models (registered as ``ekf``)."""

    name = "ekf"
    config_type = EKFConfig
    uses = ("odometry", "cameras", "ranges")
    camera_dof = (3, 6)

    def supports(self, recording: Recording) -> str | None:
        reason = super().supports(recording)
        if (reason is None and self.config.calibrate_odometry and recording.n_cameras
                and recording.camera_dim == 6):
            # Measured on ceiling-4cam (seeds 0-2): the scale went 4-5 % off and the cameras'
            # aligned errors grew 2.5x on clean recordings.
            return ("ekf's calibrate_odometry needs planar cameras: with 6-DOF cameras the "
                    "wheels' translation scale trades off against the cameras' unknown heights "
                    "(a gauge the data leave open), and the filter drifts along it")
        return reason

    def initialize(self, recording: Recording, rng: np.random.Generator) -> _EKFState:
        kf = SLACKalmanFilter(recording, self.config)
        kf.x, kf.P = kf.with_calibration_prior(
            *initial_state(recording, self.config.use_range_initializer))
        used = kf.update_frame(0)
        return _EKFState(kf, used)

    def step(self, state: _EKFState, k: int, recording: Recording,
             rng: np.random.Generator) -> _EKFState:
        kf = _copy_filter(state.filter)
        kf.predict(recording.odometry[k])
        used = kf.update_frame(k)
        return _EKFState(kf, used)

    def snapshot(self, state: _EKFState) -> Snapshot:
        kf = state.filter
        lay = kf.layout
        x, P = kf.x, kf.P
        cams = cams_cov = beacons = beacons_cov = cal = None
        if lay.n_cameras:
            cams = x[lay.cameras].reshape(lay.n_cameras, lay.camera_dim).copy()
            cams_cov = np.stack([P[lay.camera(k), lay.camera(k)] for k in range(lay.n_cameras)])
            if kf.six_dof:
                # From the tangent to the parameter vector the estimate reports.
                to_params = camera6_tangent_to_params(cams)
                cams_cov = to_params @ cams_cov @ np.swapaxes(to_params, 1, 2)
        if lay.n_beacons:
            beacons = x[lay.beacons].reshape(lay.n_beacons, 2).copy()
            beacons_cov = np.stack([P[lay.beacon(j), lay.beacon(j)] for j in range(lay.n_beacons)])
        if lay.range_calibration_groups:
            # Group g is the one beacon g uses (beacon 0 for a single shared group).
            cal = np.stack([x[lay.range_calibration(g)]
                            for g in range(lay.range_calibration_groups)])
        scale = None if kf.scale_slice is None else x[kf.scale_slice].copy()
        offsets = None if kf.offset_slice is None else x[kf.offset_slice].copy()
        diagnostics = {"measurements_used": float(state.used)}
        if kf.config.change_detection:
            diagnostics["camera_changes"] = float(kf.camera_changes)
        return Snapshot(robot=x[:3].copy(), robot_cov=P[:3, :3].copy(), cameras=cams,
                        cameras_cov=cams_cov, beacons=beacons, beacons_cov=beacons_cov,
                        range_calibration=cal, odometry_scale=scale,
                        camera_time_offset=offsets, diagnostics=diagnostics)


def _copy_filter(kf: SLACKalmanFilter) -> SLACKalmanFilter:
    """A new filter sharing the recording with ``kf`` but owning copies of x and P."""
    new = SLACKalmanFilter.__new__(SLACKalmanFilter)
    new.__dict__.update(kf.__dict__)
    new.x = kf.x.copy()
    new.P = kf.P.copy()
    return new


def initial_state(recording: Recording, use_range_initializer: bool = True
                  ) -> tuple[FloatArray, FloatArray]:
    """Joint mean ``(dim,)`` and block-diagonal covariance ``(dim, dim)`` from the prior.

    With range data and ``use_range_initializer`` the beacon means and covariances come from
    the range-only initializer (:func:`slacbench.estimators.range_init.initialize_beacons`).
    A 6-DOF camera's block is over its tangent at the prior mean (the error state of
    :class:`SLACKalmanFilter`), carried there from the prior over the parameter vector.
    """
    lay = recording.layout
    p = recording.prior
    x = np.zeros(lay.dim)
    P = np.zeros((lay.dim, lay.dim))
    x[:3] = p.robot_mean
    P[:3, :3] = p.robot_cov
    for k in range(lay.n_cameras):
        x[lay.camera(k)] = p.camera_mean[k]
        cov = np.asarray(p.camera_cov[k], dtype=float)
        if lay.camera_dim == 6:
            to_tangent = camera6_params_to_tangent(p.camera_mean[k])
            cov = to_tangent @ cov @ to_tangent.T
        P[lay.camera(k), lay.camera(k)] = cov
    beacon_mean = np.array(p.beacon_mean)
    beacon_cov = np.array(p.beacon_cov)
    if lay.n_beacons and use_range_initializer:
        guess = range_initial_guess(recording)
        if guess is not None:
            beacon_mean, beacon_cov = guess
    for j in range(lay.n_beacons):
        x[lay.beacon(j)] = beacon_mean[j]
        P[lay.beacon(j), lay.beacon(j)] = beacon_cov[j]
    for g in range(lay.range_calibration_groups):
        sl = lay.range_calibration(g)
        x[sl] = p.range_calibration_mean[g]
        P[sl, sl] = p.range_calibration_cov[g]
    return x, P
