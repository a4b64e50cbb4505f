"""Sensor calibration errors: cameras (planar or 6-DOF pose) and beacons (position), absolute and
aligned.

Definitions (n cameras, m beacons, T updates):

- Absolute error of planar camera j ``[x, y, yaw]``: translation ``|p_j - p*_j|`` (m) and yaw
  ``|wrap(phi_j - phi*_j)|`` (deg), in the world frame the priors define.
- Absolute error of 6-DOF camera j ``[x, y, z, roll, pitch, yaw]``: the 3-D position error
  ``|p_j - p*_j|`` (m), the rotation error as the geodesic angle ``|log(R_j^T R*_j)|`` (deg) and
  the wrapped per-axis errors ``|wrap(roll_j - roll*_j)|`` etc. (deg) of the parameter vector
  (the one estimators' covariances and the bound are over).
- Gauge-aligned error: odometry and detections fix cameras and robot only relative to each
  other, so the world frame is known only as well as the priors pin it. The aligned error
  removes that: the best-fit SE(2) transform of the estimated camera positions onto the true
  ones (:func:`slacbench.eval.trajectory.align_se2`) is applied to the estimated poses (position and
  yaw) before measuring. A 6-DOF camera's gauge is the same SE(2) (:func:`apply_gauge`): it
  rotates (x, y) and adds to yaw (``Rz(a) Rz(yaw) Ry(pitch) Rx(roll) = Rz(yaw + a) ...``),
  leaving z, roll and pitch, which the images fix, untouched. With a single camera (or a single
  beacon) there is no relative geometry to compare -- one position can always be matched
  exactly and the rotation is not determined -- so aligned errors are NaN.
- Overall errors are RMS over the sensors: ``sqrt(mean_j err_j^2)``.
- Convergence update: the first update k such that every error in the given set stays at or
  below its threshold at every update from k on (None when the last update is above).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core.models import camera6_rotations, so3_log, wrap_angle
from slacbench.eval.trajectory import TrajectoryError, align_se2, apply_se2

FloatArray = NDArray[np.float64]


class CalibrationErrorInputError(TrajectoryError):
    """Sensor estimates that cannot be compared with the reference (shape, non-finite)."""


@dataclass(frozen=True)
class CameraErrors:
    """Final camera errors. Arrays are ``(n,)``; aligned ones are NaN for n < 2."""

    trans_m: FloatArray
    yaw_deg: FloatArray
    trans_aligned_m: FloatArray
    yaw_aligned_deg: FloatArray
    alignment: FloatArray  # (3,) [tx m, ty m, angle rad] estimated -> true; NaN for n < 2

    @property
    def trans_rms_m(self) -> float:
        return _rms(self.trans_m)

    @property
    def yaw_rms_deg(self) -> float:
        return _rms(self.yaw_deg)

    @property
    def trans_aligned_rms_m(self) -> float:
        return _rms(self.trans_aligned_m)

    @property
    def yaw_aligned_rms_deg(self) -> float:
        return _rms(self.yaw_aligned_deg)


@dataclass(frozen=True)
class Camera6Errors:
    """Final 6-DOF camera errors, arrays ``(n,)``: position (m, 3-D), rotation (deg, geodesic
    angle) and the roll, pitch and yaw errors (deg, wrapped); aligned ones are NaN for n < 2."""

    trans_m: FloatArray
    rot_deg: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    yaw_deg: FloatArray
    trans_aligned_m: FloatArray
    rot_aligned_deg: FloatArray
    roll_aligned_deg: FloatArray
    pitch_aligned_deg: FloatArray
    yaw_aligned_deg: FloatArray
    alignment: FloatArray  # (3,) [tx m, ty m, angle rad] estimated -> true; NaN for n < 2


@dataclass(frozen=True)
class BeaconErrors:
    """Final beacon position errors ``(m,)`` (m); aligned ones NaN for m < 2."""

    trans_m: FloatArray
    trans_aligned_m: FloatArray
    alignment: FloatArray

    @property
    def trans_rms_m(self) -> float:
        return _rms(self.trans_m)

    @property
    def trans_aligned_rms_m(self) -> float:
        return _rms(self.trans_aligned_m)


def _rms(a: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else float("nan")


def _check(name: str, est: ArrayLike, ref: ArrayLike, cols: int) -> tuple[FloatArray, FloatArray]:
    e = np.asarray(est, dtype=float)
    r = np.asarray(ref, dtype=float)
    if e.ndim != 2 or e.shape[1] != cols or e.shape != r.shape:
        raise CalibrationErrorInputError(
            f"{name} estimate {e.shape} and reference {r.shape} must both be (k, {cols})")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(r))):
        raise CalibrationErrorInputError(f"{name} estimate or reference contains NaN or inf")
    return e, r


def sensor_alignment(est_xy: ArrayLike, ref_xy: ArrayLike) -> FloatArray:
    """Gauge transform ``(3,)`` of estimated sensor positions onto the true ones; NaN if < 2."""
    e = np.asarray(est_xy, dtype=float)
    if e.shape[0] < 2:
        return np.full(3, np.nan)
    return align_se2(e[:, :2], np.asarray(ref_xy, dtype=float)[:, :2])


#: Columns of the 6-DOF parameter vector ``[x, y, z, roll, pitch, yaw]`` the SE(2) gauge moves.
GAUGE_COLUMNS_6DOF = (0, 1, 5)


def apply_gauge(transform: ArrayLike, cameras: ArrayLike) -> FloatArray:
    """The SE(2) gauge transform ``[tx m, ty m, angle rad]`` applied to cameras: planar ``(k, 3)``
    as poses (:func:`slacbench.eval.trajectory.apply_se2`), 6-DOF ``(k, 6)`` on their x, y and
    yaw (the rotation ``R -> Rz(angle) R``), z, roll and pitch unchanged. Returns a new array."""
    c = np.asarray(cameras, dtype=float)
    if c.ndim != 2 or c.shape[1] not in (3, 6):
        raise CalibrationErrorInputError(f"cameras must be (k, 3) or (k, 6), got {c.shape}")
    if c.shape[1] == 3:
        return apply_se2(transform, c)
    out = c.copy()
    cols = list(GAUGE_COLUMNS_6DOF)
    out[:, cols] = apply_se2(transform, c[:, cols])
    return out


def pose6_errors(est: FloatArray, ref: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Errors of 6-DOF camera poses ``(..., 6)`` against the truth (broadcast): 3-D position
    ``(...)`` (m), geodesic rotation angle ``(...)`` (deg) and per-axis roll, pitch, yaw errors
    ``(..., 3)`` (deg, wrapped)."""
    trans = np.linalg.norm(est[..., :3] - ref[..., :3], axis=-1)
    relative = np.swapaxes(camera6_rotations(est), -1, -2) @ camera6_rotations(ref)
    rot = np.degrees(np.linalg.norm(so3_log(relative), axis=-1))
    axes = np.degrees(np.abs(wrap_angle(est[..., 3:6] - ref[..., 3:6])))
    return trans, rot, axes


def camera6_errors(est: ArrayLike, ref: ArrayLike) -> Camera6Errors:
    """Errors of final 6-DOF camera poses ``(n, 6)`` against the truth ``(n, 6)``
    ``[x, y, z, roll, pitch, yaw]`` (m, rad); aligned after the SE(2) fit of the positions."""
    e, r = _check("camera", est, ref, 6)
    trans, rot, axes = pose6_errors(e, r)
    g = sensor_alignment(e, r)
    if np.all(np.isfinite(g)):
        trans_a, rot_a, axes_a = pose6_errors(apply_gauge(g, e), r)
    else:
        trans_a = rot_a = np.full(e.shape[0], np.nan)
        axes_a = np.full((e.shape[0], 3), np.nan)
    return Camera6Errors(trans, rot, axes[:, 0], axes[:, 1], axes[:, 2], trans_a, rot_a,
                         axes_a[:, 0], axes_a[:, 1], axes_a[:, 2], g)


def camera_errors(est: ArrayLike, ref: ArrayLike) -> CameraErrors:
    """Errors of final camera poses ``(n, 3)`` against the truth ``(n, 3)`` (m, rad)."""
    e, r = _check("camera", est, ref, 3)
    trans = np.hypot(e[:, 0] - r[:, 0], e[:, 1] - r[:, 1])
    yaw = np.degrees(np.abs(wrap_angle(e[:, 2] - r[:, 2])))
    g = sensor_alignment(e, r)
    if np.all(np.isfinite(g)):
        a = apply_se2(g, e)
        trans_a = np.hypot(a[:, 0] - r[:, 0], a[:, 1] - r[:, 1])
        yaw_a = np.degrees(np.abs(wrap_angle(a[:, 2] - r[:, 2])))
    else:
        trans_a = np.full(e.shape[0], np.nan)
        yaw_a = np.full(e.shape[0], np.nan)
    return CameraErrors(trans, yaw, trans_a, yaw_a, g)


def beacon_errors(est: ArrayLike, ref: ArrayLike) -> BeaconErrors:
    """Errors of final beacon positions ``(m, 2)`` against the truth ``(m, 2)`` (m)."""
    e, r = _check("beacon", est, ref, 2)
    trans = np.hypot(e[:, 0] - r[:, 0], e[:, 1] - r[:, 1])
    g = sensor_alignment(e, r)
    if np.all(np.isfinite(g)):
        a = apply_se2(g, e)
        trans_a = np.hypot(a[:, 0] - r[:, 0], a[:, 1] - r[:, 1])
    else:
        trans_a = np.full(e.shape[0], np.nan)
    return BeaconErrors(trans, trans_a, g)


def errors_over_time(est: ArrayLike, ref: ArrayLike,
                     aligned: bool = False) -> tuple[FloatArray, FloatArray | None]:
    """Sensor errors after every update.

    est: ``(T, k, 3)`` planar camera poses, ``(T, k, 6)`` 6-DOF ones or ``(T, k, 2)`` beacon
    positions; ref: ``(k, 3|6|2)``, the same truth at every update, or ``(T, k, 3|6|2)``, the
    truth at each update (a camera that moved: ``GroundTruth.camera_track``). Returns position
    errors ``(T, k)`` (m; 3-D for 6-DOF) and, for cameras, rotation errors ``(T, k)`` (deg: the
    yaw error for planar cameras, the geodesic angle for 6-DOF ones), else None. With
    ``aligned`` each update is aligned on its own truth (NaN for k < 2).
    """
    e = np.asarray(est, dtype=float)
    r = np.asarray(ref, dtype=float)
    if r.ndim == 2 and e.ndim == 3:
        r = np.broadcast_to(r, e.shape)
    if e.ndim != 3 or e.shape != r.shape or r.shape[2] not in (2, 3, 6):
        raise CalibrationErrorInputError(
            f"estimates over time {e.shape} must be (T, k, d) for a reference (k, d) or "
            f"(T, k, d), d = 2|3|6; got a reference {np.shape(ref)}")
    if not np.all(np.isfinite(e)):
        raise CalibrationErrorInputError("sensor estimates over time contain NaN or inf")
    is_camera = r.shape[2] != 2
    if aligned:
        if r.shape[1] < 2:
            nan = np.full(e.shape[:2], np.nan)
            return nan, (nan.copy() if is_camera else None)
        move = apply_gauge if is_camera else apply_se2
        e = np.stack([move(align_se2(ek[:, :2], rk[:, :2]), ek) for ek, rk in zip(e, r, strict=True)])
    if r.shape[2] == 6:
        trans, rot, _ = pose6_errors(e, r)
        return trans, rot
    trans = np.hypot(e[..., 0] - r[..., 0], e[..., 1] - r[..., 1])
    yaw = np.degrees(np.abs(wrap_angle(e[..., 2] - r[..., 2]))) if is_camera else None
    return trans, yaw


def convergence_update(errors: ArrayLike, thresholds: ArrayLike) -> int | None:
    """First update after which every error stays at or below its threshold.

    errors: ``(T, k)`` (any unit); thresholds: ``(k,)`` or scalar, same unit. NaN errors count
    as above. Returns the update index in 0..T-1, or None if the last update is above.
    """
    err = np.asarray(errors, dtype=float)
    if err.ndim != 2:
        raise CalibrationErrorInputError(f"errors must be (T, k), got {err.shape}")
    thr = np.broadcast_to(np.asarray(thresholds, dtype=float), err.shape[1:])
    below = np.all(err <= thr, axis=1)  # NaN compares False, i.e. not converged
    if below.size == 0 or not below[-1]:
        return None
    above = np.flatnonzero(~below)
    return 0 if above.size == 0 else int(above[-1] + 1)
