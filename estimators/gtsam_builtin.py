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

6-DOF cameras (:class:`BuiltinCamera6Factors`): a detection is GTSAM's
``GenericProjectionFactorCal3DS2`` between the camera's world-from-body ``Pose3`` (its sensor
offset the body-from-optical rotation, so the variable and its tangent are the shared model's) and
a ``Point3`` of the robot's detected point at that frame under :func:`point_key` ``(k)``. GTSAM's
``Cal3DS2`` is OpenCV's lens model without k3, so a lens with k3 != 0 is refused. No built-in
factor ties a ``Point3`` to a ``Pose2``; :func:`point_factor` (a ``CustomFactor``, one per frame
with a detection) holds the point at ``[x, y, point_height]`` of the robot pose to within
:data:`POINT_TIE_SIGMA`. The graph then has the custom formulation's minimum (to 1e-5 m); what it saves is
the Python projection per detection per linearization (one trivial callback per frame instead).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core.models import (
    OPTICAL_FROM_BODY,
    CameraIntrinsics,
    LensIntrinsics,
    backproject,
    project_jacobians,
)
from slacbench.core.recording import Recording
from slacbench.estimators.gtsam_factors import (
    CameraObservation,
    FactorGraphError,
    camera_key,
    detections_of,
    measured_pixel,
    noise_model,
    pose_array,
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
    z = measured_pixel(measured)[None]
    if z[0, 1] <= intrinsics.cy:
        raise FactorGraphError(
            f"pixel row {z[0, 1]:.1f} is not below the principal row {intrinsics.cy}: no depth")
    br, jac = pixel_to_bearing_range(z, intrinsics, height)
    c = jac[0] @ np.asarray(cov, dtype=float) @ jac[0].T
    return _factor(robot, camera, br[0], c, robust, robust_k)


def _no_offsets(observations: Sequence[CameraObservation]) -> None:
    if any(obs.offset_key is not None for obs in observations):
        raise FactorGraphError("formulation=builtin has no clock offset; use formulation=custom")


def camera_factors(recording: Recording, k: int, observations: Sequence[CameraObservation],
                   robust: str | None = None,
                   robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
    """Frame k's chosen pixels (planar cameras) as built-in bearing-range factors on each
    observation's camera variable, as :func:`slacbench.estimators.gtsam_factors.camera_factors`
    (a pixel at or above the principal row, which has no depth, gives no factor)."""
    _no_offsets(observations)
    rig = recording.cameras
    out: list[gtsam.NonlinearFactor] = []
    for obs in observations:
        assert rig is not None  # an observation comes from a camera
        j = obs.camera
        if obs.pixel[1] > rig.intrinsics[j].cy:
            out.append(bearing_range_factor(robot_key(k), obs.key, obs.pixel, rig.pixel_cov[j],
                                            rig.intrinsics[j], float(rig.heights[j]), robust,
                                            robust_k))
    return out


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


# ----------------------------------------------------------------------------------------------
# 6-DOF cameras
# ----------------------------------------------------------------------------------------------

#: Standard deviation (m) that ties the detected point's ``Point3`` to the robot pose: a hundredth
#: of what one pixel covers on the floor (about 1 cm at 3 m through f = 300 px), so the minimum
#: and the marginals are the custom formulation's to 1e-5 relative; much tighter ties lose the
#: pixels' information to rounding when iSAM2's Cholesky eliminates the point (at 1e-6 m it
#: stops with an indeterminate system).
POINT_TIE_SIGMA = 1e-4


def point_key(k: int) -> int:
    """GTSAM key of the robot's detected point at frame k (``Point3``, m), 6-DOF built-in only."""
    return int(gtsam.symbol("p", int(k)))


def body_from_optical() -> gtsam.Pose3:
    """The camera's optical frame in its body frame: the projection factor's sensor offset."""
    return gtsam.Pose3(gtsam.Rot3(OPTICAL_FROM_BODY.T), np.zeros(3))


def lens_refusal(recording: Recording) -> str | None:
    """Why the 6-DOF built-in formulation cannot model ``recording``'s lenses, or None."""
    rig = recording.cameras
    if rig is None or rig.camera_dim != 6:
        return None
    with_k3 = [j for j, lens in enumerate(rig.lenses) if lens.k3 != 0.0]
    if with_k3:
        return (f"formulation=builtin models lenses with GTSAM's Cal3DS2, which has no k3; camera "
                f"{with_k3[0]} has k3 = {rig.lenses[with_k3[0]].k3:g} (use formulation=custom)")
    return None


def cal3ds2(lens: LensIntrinsics) -> gtsam.Cal3DS2:
    """GTSAM's ``Cal3DS2`` of a lens (K, k1, k2, p1, p2); a lens with k3 != 0 is refused."""
    if lens.k3 != 0.0:
        raise FactorGraphError(f"GTSAM's Cal3DS2 has no k3; this lens has k3 = {lens.k3:g}")
    return gtsam.Cal3DS2(lens.fx, lens.fy, lens.skew, lens.cx, lens.cy, lens.k1, lens.k2,
                         lens.p1, lens.p2)


def projection6_factor(point: int, camera: int, measured: ArrayLike, cov: ArrayLike,
                       calibration: gtsam.Cal3DS2, robust: str | None = None,
                       robust_k: float | None = None) -> gtsam.GenericProjectionFactorCal3DS2:
    """Built-in factor on (camera ``Pose3``, detected point ``Point3``) for one detection.

    measured: ``(2,)`` px; cov: ``(2, 2)`` px^2. Error ``(2,)`` px = projection - measured, as
    :func:`slacbench.estimators.gtsam_factors.pixel6_factor`'s.
    """
    z = measured_pixel(measured)
    # No cheirality exception: a point behind the camera mid-solve is a large error, not a crash.
    return gtsam.GenericProjectionFactorCal3DS2(z, noise_model(cov, robust, robust_k), int(camera),
                                                int(point), calibration, False, False,
                                                body_from_optical())


def point_factor(robot: int, point: int, point_height: float) -> gtsam.CustomFactor:
    """Factor on (robot ``Pose2``, detected point ``Point3``): error ``(3,)`` m =
    ``point - [x, y, point_height]`` with standard deviation :data:`POINT_TIE_SIGMA`."""
    h = float(point_height)

    def error(this: gtsam.CustomFactor, values: gtsam.Values,
              jacobians: list[NDArray[np.float64]] | None) -> NDArray[np.float64]:
        pose = values.atPose2(this.keys()[0])
        p = np.asarray(values.atPoint3(this.keys()[1]), dtype=float)
        if jacobians is not None:
            # Pose2.retract moves the translation by R(yaw) xi[:2]; the yaw does not move it.
            c, s = np.cos(pose.theta()), np.sin(pose.theta())
            jacobians[0] = np.array([[-c, s, 0.0], [-s, -c, 0.0], [0.0, 0.0, 0.0]])
            jacobians[1] = np.eye(3)
        return np.array([p[0] - pose.x(), p[1] - pose.y(), p[2] - h])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, POINT_TIE_SIGMA),
                              [int(robot), int(point)], error)


@dataclass(frozen=True)
class BuiltinCamera6Factors:
    """6-DOF detections as GTSAM's built-in projection factors (see the module doc).

    calibrations: one ``Cal3DS2`` per camera; point_height: the detected point above the floor
    (m); frames: ``(T,)`` whether frame k has a detection (and so a point variable).
    """

    calibrations: tuple[gtsam.Cal3DS2, ...]
    point_height: float
    frames: NDArray[np.bool_]

    @classmethod
    def of(cls, recording: Recording) -> BuiltinCamera6Factors:
        """The factors of ``recording``'s 6-DOF rig; a lens with k3 != 0 is refused."""
        rig = recording.cameras
        if rig is None or rig.camera_dim != 6 or rig.point_height is None:
            raise FactorGraphError("the 6-DOF built-in formulation needs a 6-DOF camera rig")
        reason = lens_refusal(recording)
        if reason is not None:
            raise FactorGraphError(reason)
        return cls(tuple(cal3ds2(lens) for lens in rig.lenses), float(rig.point_height),
                   np.asarray(np.asarray(rig.detected).any(axis=1), dtype=bool))

    def point_keys(self) -> list[int]:
        """Keys of every point variable (frames with a detection)."""
        return [point_key(k) for k in np.flatnonzero(self.frames).tolist()]

    def point_values(self, k: int, robot: ArrayLike) -> gtsam.Values:
        """Frame k's point variable at ``[x, y, point_height]`` of robot pose ``(3,)`` (empty
        Values for a frame without detections)."""
        values = gtsam.Values()
        if self.frames[k]:
            r = np.asarray(robot, dtype=float)
            values.insert(point_key(k), np.array([r[0], r[1], self.point_height]))
        return values

    def add_points(self, values: gtsam.Values) -> gtsam.Values:
        """A copy of ``values`` (robot poses included) with every point variable added at its
        robot pose."""
        out = gtsam.Values(values)
        for k in np.flatnonzero(self.frames).tolist():
            out.insert(self.point_values(k, pose_array(values.atPose2(robot_key(k)))))
        return out

    def measurement_factors(self, recording: Recording, k: int, robust: str | None = None,
                            robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
        """Frame k's measurements as in
        :func:`slacbench.estimators.gtsam_factors.measurement_factors`: the point's tie to the
        robot pose and one built-in projection factor per detection (ranges stay the shared
        range factor). ``recording`` must be the one these factors were made of."""
        return (self.tie_factors(k)
                + self.camera_factors(recording, k, detections_of(recording, k), robust,
                                      robust_k)
                + range_factors(recording, k, robust, robust_k))

    def tie_factors(self, k: int) -> list[gtsam.NonlinearFactor]:
        """Frame k's point tie to the robot pose (none for a frame without a point)."""
        if not self.frames[k]:
            return []
        return [point_factor(robot_key(k), point_key(k), self.point_height)]

    def camera_factors(self, recording: Recording, k: int,
                       observations: Sequence[CameraObservation], robust: str | None = None,
                       robust_k: float | None = None) -> list[gtsam.NonlinearFactor]:
        """Built-in projection factors of frame k's observations on their camera variables,
        as :func:`slacbench.estimators.gtsam_factors.camera_factors`; none at a frame without a
        point variable (without detections)."""
        _no_offsets(observations)
        rig = recording.cameras
        if rig is None or not self.frames[k]:
            return []
        return [projection6_factor(point_key(k), obs.key, obs.pixel, rig.pixel_cov[obs.camera],
                                   self.calibrations[obs.camera], robust, robust_k)
                for obs in observations]
