"""The planar camera as GTSAM's built-in bearing-range factor, equivalent to the pixel factor.

For a planar camera of known height (eq. 4-6) the pixel row v fixes the depth along the optical
axis and the column u the lateral offset, so a detection ``(u, v)`` maps one-to-one to the
robot's position in the camera's frame and hence to a bearing and a range from the camera to
the robot. ``gtsam.BearingRangeFactorPose2`` on (camera ``Pose2``, robot ``Pose2``) then replaces
the Python ``CustomFactor`` of :func:`slacbench.estimators.gtsam_factors.pixel_factor`, with the pixel
covariance propagated to bearing/range through the Jacobian of that map at the measured pixel.
The two factors have the same minimum and agree to first order in the residual; the built-in
one is evaluated in C++ and so avoids a Python callback per factor per linearization.

Bearing is measured counter-clockwise from the camera's optical axis (rad), range in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core.models import CameraIntrinsics, backproject, project_jacobians
from slacbench.core.recording import Recording
from slacbench.estimators.gtsam_factors import (
    FactorGraphError,
    camera_key,
    noise_model,
    range_factors,
    robot_key,
)

FloatArray = NDArray[np.float64]


def pixel_to_bearing_range(pixels: ArrayLike, intrinsics: CameraIntrinsics, height: float
                           ) -> tuple[FloatArray, FloatArray]:
    """Map detections ``(N, 2)`` px to ``(N, 2)`` [bearing rad, range m] in the camera frame.

    Also returns the Jacobian ``(N, 2, 2)`` of [bearing, range] w.r.t. [u, v] (rad/px, m/px).
    Pixels at or above the principal row (no finite depth) give NaN.
    """
    px = np.atleast_2d(np.asarray(pixels, dtype=float))
    # Backprojecting through a camera at the origin gives the point in the camera's own frame:
    # x forward along the optical axis, y to the left.
    local, _ = backproject(px, np.zeros(3), intrinsics, height)
    fwd, left = local[:, 0], local[:, 1]
    rng = np.hypot(fwd, left)
    bearing = np.arctan2(left, fwd)
    # The pixel -> point map inverts the projection, so its Jacobian is the inverse of the
    # model's projection Jacobian at the backprojected point (camera at the origin).
    j_project, _ = project_jacobians(local, np.zeros(3), intrinsics, height)
    j_point = np.linalg.inv(j_project[:, :, :2])  # rows [fwd, left], columns [u, v]
    r2 = rng**2
    j_br = np.zeros((px.shape[0], 2, 2))  # rows [bearing, range], columns [fwd, left]
    j_br[:, 0, 0] = -left / r2
    j_br[:, 0, 1] = fwd / r2
    j_br[:, 1, 0] = fwd / rng
    j_br[:, 1, 1] = left / rng
    return np.column_stack([bearing, rng]), j_br @ j_point


def bearing_range_factor(
    robot: int,
    camera: int,
    measured: ArrayLike,
    cov: ArrayLike,
    intrinsics: CameraIntrinsics,
    height: float,
    robust: str | None = None,
    robust_k: float | None = None,
) -> gtsam.BearingRangeFactorPose2:
    """Built-in factor on (camera ``Pose2``, robot ``Pose2``) equivalent to one pixel detection.

    measured: ``(2,)`` px; cov: ``(2, 2)`` px^2, propagated to ``(2, 2)`` [rad, m] covariance.
    Raises :class:`FactorGraphError` for a pixel at or above the principal row (no depth).
    """
    z = np.asarray(measured, dtype=float).reshape(1, 2)
    if not np.all(np.isfinite(z)):
        raise FactorGraphError("pixel measurement must be finite")
    if z[0, 1] <= intrinsics.cy:
        raise FactorGraphError(
            f"pixel row {z[0, 1]:.1f} is not below the principal row {intrinsics.cy}: no depth")
    br, jac = pixel_to_bearing_range(z, intrinsics, height)
    c = jac[0] @ np.asarray(cov, dtype=float) @ jac[0].T
    return _factor(robot, camera, br[0], c, robust, robust_k)


def _factor(robot: int, camera: int, bearing_range: FloatArray, cov: FloatArray,
            robust: str | None, robust_k: float | None) -> gtsam.BearingRangeFactorPose2:
    return gtsam.BearingRangeFactorPose2(int(camera), int(robot),
                                         gtsam.Rot2(float(bearing_range[0])),
                                         float(bearing_range[1]), noise_model(cov, robust, robust_k))


@dataclass(frozen=True)
class BuiltinCameraFactors:
    """Every detection of one recording as a bearing and a range, converted once.

    bearing_range: ``(T, n, 2)`` [rad, m]; covariance: ``(T, n, 2, 2)`` [rad, m]^2, the pixel
    covariance propagated; usable: ``(T, n)`` detected and below the principal row (elsewhere
    the two arrays hold NaN). Converting a camera's detections in one vectorized call instead of
    one call per factor keeps building a frame's factors cheap (incremental smoothers build
    them inside every update).
    """

    bearing_range: FloatArray
    covariance: FloatArray
    usable: NDArray[np.bool_]

    @classmethod
    def of(cls, recording: Recording) -> BuiltinCameraFactors:
        """The conversion of ``recording``'s detections (empty arrays without cameras)."""
        rig = recording.cameras
        n_frames = recording.n_frames
        if rig is None:
            return cls(np.zeros((n_frames, 0, 2)), np.zeros((n_frames, 0, 2, 2)),
                       np.zeros((n_frames, 0), dtype=bool))
        n = rig.detections.shape[1]
        br = np.full((n_frames, n, 2), np.nan)
        cov = np.full((n_frames, n, 2, 2), np.nan)
        usable = np.zeros((n_frames, n), dtype=bool)
        for j in range(n):
            # Pixels at or above the principal row carry no depth: skipped, as no factor
            # can be built from them.
            rows = np.flatnonzero(np.asarray(rig.detected[:, j])
                                  & (np.asarray(rig.detections[:, j, 1]) > rig.intrinsics[j].cy))
            if rows.size == 0:
                continue
            values, jac = pixel_to_bearing_range(rig.detections[rows, j], rig.intrinsics[j],
                                                 float(rig.heights[j]))
            br[rows, j] = values
            cov[rows, j] = jac @ np.asarray(rig.pixel_cov[j], dtype=float) @ jac.transpose(0, 2, 1)
            usable[rows, j] = True
        return cls(br, cov, usable)

    def measurement_factors(self, recording: Recording, k: int, robust: str | None = None,
                            robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
        """Frame k's measurements as in
        :func:`slacbench.estimators.gtsam_factors.measurement_factors`, with every usable
        detection as a built-in bearing-range factor (ranges stay the shared range factor:
        GTSAM has no built-in range factor with an unknown scale and offset). ``recording``
        must be the one this conversion was made of."""
        out: list[gtsam.NonlinearFactor] = [
            _factor(robot_key(k), camera_key(j), self.bearing_range[k, j], self.covariance[k, j],
                    robust, robust_k)
            for j in np.flatnonzero(self.usable[k]).tolist()]
        out.extend(range_factors(recording, k, robust, robust_k))
        return out
