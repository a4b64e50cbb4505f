"""GTSAM factors of the SLAC problem, built from the shared system model.

Variables and their GTSAM types:

- robot pose at frame k: ``gtsam.Pose2`` under :func:`robot_key` ``(k)`` (symbol ``x``);
- camera j's planar extrinsics: ``gtsam.Pose2`` under :func:`camera_key` ``(j)`` (symbol ``c``),
  or, for a 6-DOF camera, its world-from-body pose as a ``gtsam.Pose3`` under the same key;
- beacon j's position: ``Point2`` (a ``(2,)`` array) under :func:`beacon_key` ``(j)`` (``b``);
- range calibration group g, (scale, offset m): ``Point2`` under :func:`calibration_key` (``s``);
- the wheels' scale ``[s_t, s_r]`` (measured over true odometry translation and rotation):
  a ``(2,)`` vector under :func:`odometry_scale_key` (``w``);
- camera j's clock offset (s, camera clock minus odometry clock): a ``(1,)`` vector under
  :func:`time_offset_key` ``(j)`` (``t``);
- camera j after its s-th detected move (change detection): :func:`camera_key` ``(j, s)``.

Pixel and range factors are ``gtsam.CustomFactor`` objects whose error and Jacobians come from
:func:`slacbench.core.models.project` / :func:`~slacbench.core.models.project_jacobians` (6-DOF:
:func:`~slacbench.core.models.project6` / :func:`~slacbench.core.models.project6_jacobians`) and
:func:`~slacbench.core.models.predict_range` / :func:`~slacbench.core.models.range_jacobians`.

Tangent spaces. The model's Jacobians are taken with respect to additive perturbations of
``[x, y, yaw]`` in the world frame. GTSAM perturbs a ``Pose2`` in its body frame:
``p.retract(xi)`` moves the translation by ``R(yaw) xi[:2]`` and the yaw by ``xi[2]`` (to first
order), so a world-frame Jacobian ``J`` becomes ``J @ blkdiag(R(yaw), 1)`` in GTSAM's tangent,
and a world-frame covariance ``S`` becomes ``T S T^T`` with ``T = blkdiag(R(yaw)^T, 1)``.
:func:`slacbench.core.models.pose_tangent_to_world` gives that matrix; a ``Point2`` needs no conversion.
A 6-DOF camera's tangent in the shared model is already ``Pose3``'s right perturbation ``[w, v]``,
so its Jacobians need none either; its prior, a covariance over ``[x, y, z, roll, pitch, yaw]``,
becomes ``P S P^T`` in the tangent with ``P =``
:func:`~slacbench.core.models.camera6_params_to_tangent` at the prior mean.

Error sign: every factor's error is ``prediction - measurement``, whitened by its noise model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import (
    CameraIntrinsics,
    LensIntrinsics,
    calibrate_increments,
    calibrate_increments_jacobian,
    camera6_params_to_tangent,
    camera6_rotations,
    euler_from_rotation,
    integrate_odometry,
    odometry_covariance,
    pose_tangent_to_world,
    predict_range,
    project,
    project6,
    project6_jacobians,
    project_jacobians,
    range_jacobians,
    shift_pose,
    shift_pose_jacobians,
    world_cov_to_tangent,
)

if TYPE_CHECKING:
    from slacbench.core.recording import Recording

FloatArray = NDArray[np.float64]

#: Default tuning constants of the robust kernels, in units of the whitened residual (these
#: give 95 % efficiency on Gaussian data).
ROBUST_DEFAULT_K = {"huber": 1.345, "cauchy": 2.3849, "tukey": 4.6851}


class FactorGraphError(InputError):
    """A factor or graph cannot be built from the given inputs."""


# ----------------------------------------------------------------------------------------------
# Keys
# ----------------------------------------------------------------------------------------------


def robot_key(k: int) -> int:
    """GTSAM key of the robot pose at frame k (``Pose2``)."""
    return int(gtsam.symbol("x", int(k)))


#: Key-index stride between a camera's successive variables (change detection splits them).
CAMERA_SEGMENT_STRIDE = 1 << 20


def camera_key(j: int, segment: int = 0) -> int:
    """GTSAM key of camera j's extrinsics (``Pose2`` planar, ``Pose3`` 6-DOF); segment s > 0:
    its variable after its s-th detected move."""
    return int(gtsam.symbol("c", int(j) + CAMERA_SEGMENT_STRIDE * int(segment)))


def odometry_scale_key() -> int:
    """GTSAM key of the wheels' scale ``[s_t, s_r]`` (a ``(2,)`` vector)."""
    return int(gtsam.symbol("w", 0))


def time_offset_key(j: int) -> int:
    """GTSAM key of camera j's clock offset (s; a ``(1,)`` vector)."""
    return int(gtsam.symbol("t", int(j)))


def beacon_key(j: int) -> int:
    """GTSAM key of beacon j's position (``Point2``, m)."""
    return int(gtsam.symbol("b", int(j)))


def calibration_key(g: int) -> int:
    """GTSAM key of range calibration group g, (scale, offset m) as a ``Point2``."""
    return int(gtsam.symbol("s", int(g)))


def pose2(p: ArrayLike) -> gtsam.Pose2:
    """``gtsam.Pose2`` from ``[x, y, yaw]`` (m, m, rad)."""
    a = np.asarray(p, dtype=float)
    return gtsam.Pose2(float(a[0]), float(a[1]), float(a[2]))


def pose_array(p: gtsam.Pose2) -> FloatArray:
    """``[x, y, yaw]`` ``(3,)`` of a ``gtsam.Pose2``."""
    return np.array([p.x(), p.y(), p.theta()])


def pose3(c: ArrayLike) -> gtsam.Pose3:
    """World-from-body ``gtsam.Pose3`` of a 6-DOF camera ``[x, y, z, roll, pitch, yaw]`` (m, rad)."""
    a = np.asarray(c, dtype=float)
    return gtsam.Pose3(gtsam.Rot3(camera6_rotations(a)), a[:3].copy())


def pose3_array(p: gtsam.Pose3) -> FloatArray:
    """``[x, y, z, roll, pitch, yaw]`` ``(6,)`` of a camera's world-from-body ``gtsam.Pose3``."""
    return np.concatenate([np.asarray(p.translation(), dtype=float),
                           euler_from_rotation(p.rotation().matrix())])


def camera_value(c: ArrayLike) -> gtsam.Pose2 | gtsam.Pose3:
    """The GTSAM value of a camera: ``Pose2`` of ``[x, y, yaw]``, ``Pose3`` of a 6-vector."""
    a = np.asarray(c, dtype=float)
    return pose3(a) if a.shape[-1] == 6 else pose2(a)


def camera_tangent_cov(c: ArrayLike, cov: ArrayLike) -> FloatArray:
    """A camera's covariance ``(d, d)`` over its parameter vector ``c`` ``(d,)`` in GTSAM's
    tangent at ``c`` (planar: body-frame ``Pose2``; 6-DOF: ``Pose3``'s ``[w, v]``)."""
    a = np.asarray(c, dtype=float)
    s = np.asarray(cov, dtype=float)
    if a.shape[-1] == 6:
        p = camera6_params_to_tangent(a)
        return np.asarray(p @ s @ p.T)
    return world_cov_to_tangent(a, s)


# ----------------------------------------------------------------------------------------------
# Noise models
# ----------------------------------------------------------------------------------------------


def noise_model(cov: ArrayLike, robust: str | None = None,
                robust_k: float | None = None) -> gtsam.noiseModel.Base:
    """Gaussian noise model of covariance ``cov`` ``(d, d)``, optionally wrapped in a robust kernel.

    robust: None, "huber", "cauchy" or "tukey"; robust_k: the kernel's threshold in whitened
    units (default :data:`ROBUST_DEFAULT_K`).
    """
    c = np.atleast_2d(np.asarray(cov, dtype=float))
    if c.shape[0] != c.shape[1] or not np.all(np.isfinite(c)):
        raise FactorGraphError(f"noise covariance must be a finite square matrix, got {c.shape}")
    if np.any(np.linalg.eigvalsh(0.5 * (c + c.T)) <= 0):
        raise FactorGraphError("noise covariance must be positive definite")
    base = gtsam.noiseModel.Gaussian.Covariance(0.5 * (c + c.T))
    if robust is None:
        return base
    kind = robust.lower()
    if kind not in ROBUST_DEFAULT_K:
        raise FactorGraphError(
            f"unknown robust kernel {robust!r}; choose from {', '.join(ROBUST_DEFAULT_K)} or None")
    k = ROBUST_DEFAULT_K[kind] if robust_k is None else float(robust_k)
    if not (np.isfinite(k) and k > 0):
        raise FactorGraphError("robust kernel threshold must be positive")
    m_est = gtsam.noiseModel.mEstimator
    estimator: gtsam.noiseModel.mEstimator.Base
    if kind == "huber":
        estimator = m_est.Huber.Create(k)
    elif kind == "cauchy":
        estimator = m_est.Cauchy.Create(k)
    else:
        estimator = m_est.Tukey.Create(k)
    return gtsam.noiseModel.Robust.Create(estimator, base)


# ----------------------------------------------------------------------------------------------
# Factors
# ----------------------------------------------------------------------------------------------


def measured_pixel(measured: ArrayLike) -> FloatArray:
    """A detection ``(2,)`` px as floats; a non-finite one is refused."""
    z = np.asarray(measured, dtype=float).reshape(2)
    if not np.all(np.isfinite(z)):
        raise FactorGraphError("pixel measurement must be finite")
    return z


def _seen_pose(robot: FloatArray, values: gtsam.Values, keys: Sequence[int],
               velocity: FloatArray | None) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """The robot pose ``(3,)`` a camera sees, ``d seen / d robot`` ``(3, 3)`` (world frame) and
    ``d seen / d offset`` ``(3,)``: the pose itself without a clock offset (``keys`` of length
    2); with one (the third key), :func:`~slacbench.core.models.shift_pose` by the offset at
    the frame's body ``velocity`` ``(3,)``."""
    if len(keys) < 3 or velocity is None:
        return robot, np.eye(3), None
    delta = np.asarray(values.atVector(keys[2]), dtype=float)[0]
    seen = shift_pose(robot, velocity, np.float64(delta))
    j_pose, j_offset = shift_pose_jacobians(robot, velocity, np.float64(delta))
    return np.asarray(seen), np.asarray(j_pose), np.asarray(j_offset)


def _pixel_keys(robot: int, camera: int, offset_key: int | None) -> list[int]:
    return [int(robot), int(camera)] + ([] if offset_key is None else [int(offset_key)])


def _frame_velocity(velocity: ArrayLike | None, offset_key: int | None) -> FloatArray | None:
    if offset_key is None:
        return None
    if velocity is None:
        raise FactorGraphError("a pixel factor with a clock offset needs the robot's velocity")
    v = np.asarray(velocity, dtype=float).reshape(3)
    if not np.all(np.isfinite(v)):
        raise FactorGraphError("robot velocity must be finite")
    return v


def pixel_factor(
    robot: int,
    camera: int,
    measured: ArrayLike,
    cov: ArrayLike,
    intrinsics: CameraIntrinsics,
    height: float,
    robust: str | None = None,
    robust_k: float | None = None,
    offset_key: int | None = None,
    velocity: ArrayLike | None = None,
) -> gtsam.CustomFactor:
    """Factor on (robot ``Pose2``, camera ``Pose2`` [, clock offset]) for one detection
    (eq. 4-6, 16).

    measured: ``(2,)`` px; cov: ``(2, 2)`` px^2; height: camera above the detected point (m).
    Error ``(2,)`` px = ``project(robot, camera) - measured``. offset_key: the camera's clock
    offset (s, a ``(1,)`` vector), with velocity ``(3,)`` the robot's body velocity at the frame
    (m/s, m/s, rad/s): the camera then sees the robot at
    :func:`~slacbench.core.models.shift_pose` ``(robot, velocity, offset)``.
    """
    z = measured_pixel(measured)
    h = float(height)
    v = _frame_velocity(velocity, offset_key)

    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[FloatArray] | None) -> FloatArray:
        keys = this.keys()
        rp = pose_array(values.atPose2(keys[0]))
        cp = pose_array(values.atPose2(keys[1]))
        seen, j_seen, j_offset = _seen_pose(rp, values, keys, v)
        px, _, _ = project(seen[None], cp[None], intrinsics, h)
        if jacobians is not None:
            j_r, j_c = project_jacobians(seen[None], cp[None], intrinsics, h)
            jacobians[0] = j_r[0] @ j_seen @ pose_tangent_to_world(rp[2])
            jacobians[1] = j_c[0] @ pose_tangent_to_world(cp[2])
            if j_offset is not None:
                jacobians[2] = (j_r[0] @ j_offset)[:, None]
        return np.asarray(px[0] - z)

    return gtsam.CustomFactor(noise_model(cov, robust, robust_k),
                              _pixel_keys(robot, camera, offset_key), error)


def pixel6_factor(
    robot: int,
    camera: int,
    measured: ArrayLike,
    cov: ArrayLike,
    lens: LensIntrinsics,
    point_height: float,
    robust: str | None = None,
    robust_k: float | None = None,
    offset_key: int | None = None,
    velocity: ArrayLike | None = None,
) -> gtsam.CustomFactor:
    """Factor on (robot ``Pose2``, camera ``Pose3`` [, clock offset]) for one detection by a
    6-DOF camera.

    measured: ``(2,)`` px; cov: ``(2, 2)`` px^2; lens: the camera's intrinsics and distortion;
    point_height: the robot's detected point above the floor (m). Error ``(2,)`` px =
    ``project6(robot, camera) - measured``; the camera Jacobian of
    :func:`~slacbench.core.models.project6_jacobians` is taken in ``Pose3``'s own tangent.
    offset_key, velocity: as in :func:`pixel_factor`.
    """
    z = measured_pixel(measured)
    h = float(point_height)
    v = _frame_velocity(velocity, offset_key)

    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[FloatArray] | None) -> FloatArray:
        keys = this.keys()
        rp = pose_array(values.atPose2(keys[0]))
        cp = pose3_array(values.atPose3(keys[1]))
        seen, j_seen, j_offset = _seen_pose(rp, values, keys, v)
        px, _, _ = project6(seen, cp, lens, h)
        if jacobians is not None:
            j_r, j_c = project6_jacobians(seen, cp, lens, h)
            jacobians[0] = j_r[0, 0] @ j_seen @ pose_tangent_to_world(rp[2])
            jacobians[1] = j_c[0, 0]
            if j_offset is not None:
                jacobians[2] = (j_r[0, 0] @ j_offset)[:, None]
        return np.asarray(px[0, 0] - z)

    return gtsam.CustomFactor(noise_model(cov, robust, robust_k),
                              _pixel_keys(robot, camera, offset_key), error)


def range_factor(
    robot: int,
    beacon: int,
    measured: float,
    sigma: float,
    calibration: int | None = None,
    antenna: ArrayLike = (0.0, 0.0),
    robust: str | None = None,
    robust_k: float | None = None,
) -> gtsam.CustomFactor:
    """Factor on (robot ``Pose2``, beacon ``Point2`` [, calibration ``Point2``]) for one range.

    measured: range (m); sigma: its std (m); calibration: key of the (scale, offset) variable,
    or None for an exact sensor (scale 1, offset 0); antenna ``(2,)`` offset in the robot frame
    (m). Error ``(1,)`` m = ``predict_range(...) - measured``.
    """
    z = float(measured)
    if not np.isfinite(z):
        raise FactorGraphError("range measurement must be finite")
    if not (np.isfinite(sigma) and sigma > 0):
        raise FactorGraphError("range sigma must be positive")
    ant = np.asarray(antenna, dtype=float).reshape(2)
    keys = [int(robot), int(beacon)] + ([] if calibration is None else [int(calibration)])

    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[FloatArray] | None) -> FloatArray:
        ks = this.keys()
        rp = pose_array(values.atPose2(ks[0]))
        b = np.asarray(values.atPoint2(ks[1]), dtype=float)
        cal = (np.asarray(values.atPoint2(ks[2]), dtype=float) if len(ks) == 3
               else np.array([1.0, 0.0]))
        pred = predict_range(rp[None], b, cal, ant)
        if jacobians is not None:
            j_r, j_b, j_cal = range_jacobians(rp[None], b, cal, ant)
            jacobians[0] = (j_r[0] @ pose_tangent_to_world(rp[2]))[None, :]
            jacobians[1] = j_b[0][None, :]
            if len(ks) == 3:
                jacobians[2] = j_cal[0][None, :]
        return np.array([pred[0] - z])

    return gtsam.CustomFactor(noise_model([[float(sigma) ** 2]], robust, robust_k), keys, error)


def _odometry_increment(recording: Recording, k: int) -> tuple[FloatArray, gtsam.noiseModel.Base]:
    """Frame k's measured increment ``(3,)`` and its noise model in the between error's tangent.

    :func:`slacbench.core.models.odometry_covariance` is a covariance of additive noise on the
    increment ``[dx, dy, dphi]``; GTSAM's between error lives in the tangent at the measured
    increment, which rotates the translation part by ``-dphi``.
    """
    if not 1 <= k < recording.n_frames:
        raise FactorGraphError(f"odometry factor needs 1 <= k < {recording.n_frames}, got {k}")
    u = np.asarray(recording.odometry[k], dtype=float)
    cov = odometry_covariance(u, recording.odometry_noise)
    return u, noise_model(world_cov_to_tangent(u, cov))


def odometry_factor(recording: Recording, k: int) -> gtsam.BetweenFactorPose2:
    """Between factor from frame k-1 to frame k (k >= 1) with the increment's covariance."""
    u, noise = _odometry_increment(recording, k)
    return gtsam.BetweenFactorPose2(robot_key(k - 1), robot_key(k), pose2(u), noise)


def _jacobian_buffers(n: int) -> list[FloatArray]:
    return [np.zeros((3, 3), order="F") for _ in range(n)]


def calibrated_odometry_factor(recording: Recording, k: int,
                               scale: int | None = None) -> gtsam.CustomFactor:
    """Factor on (pose k-1, pose k, wheel scale ``[s_t, s_r]``) for frame k's odometry (k >= 1).

    Its error ``(3,)`` is :func:`odometry_factor`'s between error with the measured increment
    replaced by the true one of the current scale,
    :func:`~slacbench.core.models.calibrate_increments` ``(u, s)``, under the same noise model.
    scale: the scale variable's key (default :func:`odometry_scale_key`).
    """
    u, noise = _odometry_increment(recording, k)
    scale_key = odometry_scale_key() if scale is None else int(scale)

    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[FloatArray] | None) -> FloatArray:
        keys = this.keys()
        s = np.asarray(values.atVector(keys[2]), dtype=float)
        increment = np.asarray(calibrate_increments(u, s), dtype=float)
        h1, h2, h_measured, h_between, h_log = _jacobian_buffers(5)
        between = values.atPose2(keys[0]).between(values.atPose2(keys[1]), h1, h2)
        mismatch = pose2(increment).between(between, h_measured, h_between)
        e = np.asarray(gtsam.Pose2.Logmap(mismatch, h_log), dtype=float)
        if jacobians is not None:
            jacobians[0] = h_log @ h_between @ h1
            jacobians[1] = h_log @ h_between @ h2
            # An additive change of the increment [dx, dy, dphi] is the right perturbation
            # blkdiag(R(dphi)^T, 1) of its Pose2.
            to_tangent = pose_tangent_to_world(increment[2]).T
            jacobians[2] = (h_log @ h_measured @ to_tangent
                            @ np.asarray(calibrate_increments_jacobian(u, s), dtype=float))
        return e

    return gtsam.CustomFactor(noise, [robot_key(k - 1), robot_key(k), scale_key], error)


def odometry_scale_prior(recording: Recording) -> gtsam.PriorFactorVector:
    """The wheel scale's prior N(1, ``recording.prior.odometry_scale_std``^2) per component."""
    std = np.asarray(recording.prior.odometry_scale_std, dtype=float).reshape(2)
    return gtsam.PriorFactorVector(odometry_scale_key(), np.ones(2),
                                   gtsam.noiseModel.Diagonal.Sigmas(std))


def time_offset_priors(recording: Recording) -> list[gtsam.PriorFactorVector]:
    """Each camera's clock offset prior N(0, ``recording.prior.camera_time_offset_std``^2) (s)."""
    std = float(recording.prior.camera_time_offset_std)
    noise = gtsam.noiseModel.Isotropic.Sigma(1, std)
    return [gtsam.PriorFactorVector(time_offset_key(j), np.zeros(1), noise)
            for j in range(recording.n_cameras)]


def camera_prior_factor(recording: Recording, j: int, mean: ArrayLike,
                        segment: int = 0) -> gtsam.NonlinearFactor:
    """Camera j's prior: the recording's covariance for it around ``mean`` ``(d,)``, on the
    variable of ``segment`` (a moved camera's new variable is as loose as the original)."""
    m = np.asarray(mean, dtype=float)
    noise = noise_model(camera_tangent_cov(m, recording.prior.camera_cov[j]))
    if m.shape[-1] == 6:
        return gtsam.PriorFactorPose3(camera_key(j, segment), pose3(m), noise)
    return gtsam.PriorFactorPose2(camera_key(j, segment), pose2(m), noise)


def prior_factors(recording: Recording) -> list[gtsam.NonlinearFactor]:
    """Priors of ``recording.prior``: robot start pose, cameras, beacons, range calibration."""
    p = recording.prior
    out: list[gtsam.NonlinearFactor] = [gtsam.PriorFactorPose2(
        robot_key(0), pose2(p.robot_mean), noise_model(world_cov_to_tangent(p.robot_mean,
                                                                            p.robot_cov)))]
    for j in range(p.camera_mean.shape[0]):
        out.append(camera_prior_factor(recording, j, p.camera_mean[j]))
    for j in range(p.beacon_mean.shape[0]):
        out.append(gtsam.PriorFactorPoint2(beacon_key(j), np.array(p.beacon_mean[j]),
                                           noise_model(p.beacon_cov[j])))
    for g in range(p.range_calibration_mean.shape[0]):
        out.append(gtsam.PriorFactorPoint2(calibration_key(g),
                                           np.array(p.range_calibration_mean[g]),
                                           noise_model(p.range_calibration_cov[g])))
    return out


def _calibration_of(recording: Recording, beacon: int) -> int | None:
    r = recording.ranges
    if r is None or r.calibration_groups == 0:
        return None
    return calibration_key(0 if r.calibration_groups == 1 else beacon)


@dataclass(frozen=True)
class CameraObservation:
    """One camera's pixel at one frame as a factor uses it.

    camera: the camera's index; pixel: ``(2,)`` px (its detection, or the blob association
    chose); key: the camera variable it constrains (:func:`camera_key`, by segment);
    offset_key: the camera's clock offset variable (:func:`time_offset_key`) or None;
    velocity: ``(3,)`` the robot's body velocity at the frame (m/s, m/s, rad/s), with an
    offset.
    """

    camera: int
    pixel: FloatArray
    key: int
    offset_key: int | None = None
    velocity: FloatArray | None = None


def detections_of(recording: Recording, k: int) -> list[CameraObservation]:
    """Frame k's detections as observations of each camera's first variable, no clock offset."""
    rig = recording.cameras
    if rig is None:
        return []
    return [CameraObservation(j, np.asarray(rig.detections[k, j], dtype=float), camera_key(j))
            for j in np.flatnonzero(rig.detected[k]).tolist()]


def camera_factor(recording: Recording, k: int, obs: CameraObservation,
                  robust: str | None = None,
                  robust_k: float | None = None) -> gtsam.CustomFactor:
    """The pixel factor (planar or 6-DOF, as the rig) of one observation at frame k."""
    rig = recording.cameras
    if rig is None:
        raise FactorGraphError("a camera observation needs a recording with cameras")
    j = obs.camera
    if rig.camera_dim == 6:
        assert rig.point_height is not None  # a validated 6-DOF rig has it
        return pixel6_factor(robot_key(k), obs.key, obs.pixel, rig.pixel_cov[j], rig.lenses[j],
                             rig.point_height, robust, robust_k, obs.offset_key, obs.velocity)
    return pixel_factor(robot_key(k), obs.key, obs.pixel, rig.pixel_cov[j], rig.intrinsics[j],
                        float(rig.heights[j]), robust, robust_k, obs.offset_key, obs.velocity)


def camera_factors(recording: Recording, k: int, observations: Sequence[CameraObservation],
                   robust: str | None = None,
                   robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
    """The pixel factors of ``observations`` (frame k's), one per observation."""
    return [camera_factor(recording, k, obs, robust, robust_k) for obs in observations]


def measurement_factors(recording: Recording, k: int, robust: str | None = None,
                        robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
    """Pixel factors for every detection and range factors for every range taken at frame k."""
    return (camera_factors(recording, k, detections_of(recording, k), robust, robust_k)
            + range_factors(recording, k, robust, robust_k))


def range_factors(recording: Recording, k: int, robust: str | None = None,
                  robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
    """Range factors for every range taken at frame k (none without range data)."""
    r = recording.ranges
    if r is None:
        return []
    sl = r.at_frame(k)
    return [range_factor(robot_key(k), beacon_key(b), value, r.sigma,
                         _calibration_of(recording, b), r.antenna, robust, robust_k)
            for b, value in zip(r.beacon[sl].tolist(), r.value[sl].tolist(), strict=True)]


#: Builds frame k's measurement factors: ``(recording, k, robust, robust_k) -> factors``.
MeasurementFactors = Callable[["Recording", int, str | None, float | None],
                              list[gtsam.NonlinearFactor]]

#: Builds the pixel factors of frame k's chosen observations, one per observation (or none
#: where the formulation cannot use it): ``(recording, k, observations, robust, robust_k)``.
CameraFactors = Callable[["Recording", int, Sequence[CameraObservation], str | None,
                          float | None], list[gtsam.NonlinearFactor]]


def frame_factors(recording: Recording, k: int, robust: str | None = None,
                  robust_k: float | None = None,
                  measurements: MeasurementFactors | None = None) -> list[gtsam.NonlinearFactor]:
    """Everything frame k adds: the odometry factor into k (for k >= 1) and its measurements.

    measurements: the measurement-factor builder (default :func:`measurement_factors`; the
    built-in formulation passes its own). Incremental smoothers add ``prior_factors`` once
    and then ``frame_factors`` per frame.
    """
    build = measurement_factors if measurements is None else measurements
    out: list[gtsam.NonlinearFactor] = [odometry_factor(recording, k)] if k >= 1 else []
    out.extend(build(recording, k, robust, robust_k))
    return out


def _frame_stop(recording: Recording, frames: int | None) -> int:
    if frames is None:
        return recording.n_frames
    if not 1 <= int(frames) <= recording.n_frames:
        raise FactorGraphError(f"frames must be in 1..{recording.n_frames}, got {frames}")
    return int(frames)


def build_graph(recording: Recording, robust: str | None = None, frames: int | None = None,
                robust_k: float | None = None,
                measurements: MeasurementFactors | None = None) -> gtsam.NonlinearFactorGraph:
    """The whole problem as a factor graph: priors, odometry, pixel and range factors.

    frames: use only frames ``0 .. frames-1`` (None: all). robust: kernel for the measurement
    factors (priors and odometry stay Gaussian). measurements: as in :func:`frame_factors`.
    """
    if robust is not None and robust.lower() not in ROBUST_DEFAULT_K:
        raise FactorGraphError(
            f"unknown robust kernel {robust!r}; choose from {', '.join(ROBUST_DEFAULT_K)} or None")
    graph = gtsam.NonlinearFactorGraph()
    for f in prior_factors(recording):
        graph.add(f)
    for k in range(_frame_stop(recording, frames)):
        for f in frame_factors(recording, k, robust, robust_k, measurements):
            graph.add(f)
    return graph


def initial_values(recording: Recording, source: str = "prior",
                   frames: int | None = None) -> gtsam.Values:
    """Values for every variable of :func:`build_graph` (same ``frames``).

    source: "truth" (ground truth; an error if any needed part is missing) or "prior" (dead
    reckoning from the prior start pose, sensors at their prior means).
    """
    stop = _frame_stop(recording, frames)
    p = recording.prior
    if source == "truth":
        gt = recording.ground_truth
        if gt is None or gt.robot is None:
            raise FactorGraphError("initial values from truth need a ground-truth trajectory")
        robot = np.asarray(gt.robot)
        cams = _truth_part(gt.cameras, recording.n_cameras, "cameras", recording.camera_dim)
        beacons = _truth_part(gt.beacons, recording.n_beacons, "beacons")
        cal = _truth_part(gt.range_calibration, p.range_calibration_mean.shape[0],
                          "range calibration")
    elif source == "prior":
        robot = integrate_odometry(p.robot_mean, recording.odometry)
        cams, beacons, cal = p.camera_mean, p.beacon_mean, p.range_calibration_mean
    else:
        raise FactorGraphError(f"initial values source must be 'truth' or 'prior', not {source!r}")
    values = gtsam.Values()
    for k in range(stop):
        values.insert(robot_key(k), pose2(robot[k]))
    for j in range(recording.n_cameras):
        values.insert(camera_key(j), camera_value(cams[j]))
    for j in range(recording.n_beacons):
        values.insert(beacon_key(j), np.array(beacons[j], dtype=float))
    for g in range(p.range_calibration_mean.shape[0]):
        values.insert(calibration_key(g), np.array(cal[g], dtype=float))
    return values


def _truth_part(arr: FloatArray | None, count: int, label: str, dim: int = 3) -> FloatArray:
    if count == 0:
        return np.zeros((0, dim))
    if arr is None:
        raise FactorGraphError(f"initial values from truth need ground-truth {label}")
    return np.asarray(arr, dtype=float)


def camera_arrays(recording: Recording, pose2_of: Callable[[int], gtsam.Pose2],
                  pose3_of: Callable[[int], gtsam.Pose3],
                  segments: Sequence[int] | None = None) -> FloatArray:
    """Cameras ``(n, d)`` (d = ``recording.camera_dim``) read through ``pose2_of(key)`` (planar)
    or ``pose3_of(key)`` (6-DOF), e.g. ``values.atPose2`` / ``values.atPose3``; segments
    ``(n,)``: each camera's variable to read (:func:`camera_key`; default the first)."""
    segs = [0] * recording.n_cameras if segments is None else list(segments)
    keys = [camera_key(j, segs[j]) for j in range(recording.n_cameras)]
    if recording.camera_dim == 6:
        return np.array([pose3_array(pose3_of(key)) for key in keys]).reshape(-1, 6)
    return np.array([pose_array(pose2_of(key)) for key in keys]).reshape(-1, 3)


def values_to_arrays(recording: Recording, values: gtsam.Values,
                     frames: int | None = None) -> dict[str, FloatArray]:
    """Read a solution back: robot ``(T', 3)``, cameras ``(n, d)`` (d = 3 planar, 6 6-DOF),
    beacons ``(m, 2)``, range_calibration ``(g, 2)`` (T' = frames or all)."""
    stop = _frame_stop(recording, frames)
    g = recording.prior.range_calibration_mean.shape[0]
    return {
        "robot": np.array([pose_array(values.atPose2(robot_key(k))) for k in range(stop)]),
        "cameras": camera_arrays(recording, values.atPose2, values.atPose3),
        "beacons": np.array([values.atPoint2(beacon_key(j))
                             for j in range(recording.n_beacons)], dtype=float).reshape(-1, 2),
        "range_calibration": np.array([values.atPoint2(calibration_key(i)) for i in range(g)],
                                      dtype=float).reshape(-1, 2),
    }


def keys_of(recording: Recording, frames: int | None = None) -> Sequence[int]:
    """All variable keys of :func:`build_graph` in a fixed order: robot poses, cameras,
    beacons, range calibration groups."""
    stop = _frame_stop(recording, frames)
    g = recording.prior.range_calibration_mean.shape[0]
    return ([robot_key(k) for k in range(stop)]
            + [camera_key(j) for j in range(recording.n_cameras)]
            + [beacon_key(j) for j in range(recording.n_beacons)]
            + [calibration_key(i) for i in range(g)])
