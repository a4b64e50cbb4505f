"""Calibrations out: a run's camera estimates and robot path in the files other tools read.

:func:`write_exports` writes, into a run's output folder (each file under a temporary name, then
renamed):

- ``cameras_opencv.yaml``: an OpenCV FileStorage YAML of the whole rig, one map per camera with
  ``K`` (3x3), ``D`` (1x5, k1 k2 p1 p2 k3: all zero for the planar model, which has no
  distortion; the lens's coefficients for a 6-DOF camera), ``R`` (3x3) and ``t`` (3x1) with
  ``x_cam = R x_world + t``, ``rvec`` (R as a rotation vector, see below), ``image_size``
  ``[width, height]`` px, and the pose and covariance it came from (planar ``[x, y, yaw]`` or
  6-DOF ``[x, y, z, roll, pitch, yaw]``).
- ``cameras_tf.yaml``: ROS 2 static transforms (parent, child, translation m, quaternion
  ``x y z w``, URDF ``rpy`` rad, the ``static_transform_publisher`` arguments) and each
  camera's 6x6 pose covariance; ``cameras.urdf``: the same transforms as fixed joints.
- ``estimate_kitti.txt`` (and ``groundtruth_kitti.txt`` where the recording has the truth):
  the robot path as KITTI rows, the 12 entries of each 3x4 pose ``[R | t]`` row-major;
  ``times_kitti.txt``: one timestamp (s) per row.
- ``estimate_bag/``: a ROS 2 bag of the robot path, its per-frame transforms and odometry, and
  the cameras' static transforms (:mod:`slacbench.eval.bag_export`).

Frames, fixed once for every file:

- **world**: x, y are the recording's planar world frame (the frame the priors define, m), z is
  up. Planar cameras: the recording's camera heights are the drop from each camera to the
  robot's detected point. When the height of that point above the floor is known (the
  ``point_height`` argument, else the recording's metadata key ``detected_point_height``), z = 0
  is the floor and the camera sits at z = point height + drop; otherwise z = 0 is the plane of
  the detected point and the camera sits at z = drop. A 6-DOF camera's pose has its z above
  the floor (and the recording its detected point's height), so z = 0 is the floor. Every file
  states which (``z_reference``: ``floor`` or ``detected_point_plane``).
- **camera optical** (OpenCV; REP-103 ``camera{k}_optical``): x right, y down, z forward along the
  optical axis (horizontal for a planar camera). For a planar camera ``(x_c, y_c, phi)`` these
  are exactly the model's ``X = sin(phi)(x - x_c) - cos(phi)(y - y_c)``, ``Y = z_c - z``,
  ``Z = cos(phi)(x - x_c) + sin(phi)(y - y_c)`` (:func:`slacbench.core.models.camera_frame`),
  so ``R = [[sin phi, -cos phi, 0], [0, 0, -1], [cos phi, sin phi, 0]]`` and ``t = -R c`` with
  the camera centre ``c = (x_c, y_c, z_c)``.
  A 6-DOF camera's optical frame is :func:`slacbench.core.models.camera6_world_from_optical`,
  ``R`` its rotation transposed and ``t = -R c``.
- **camera link** (REP-103 ``camera{k}_link``): x forward, y left, z up; at the camera centre,
  rotated by phi about world z (planar); a 6-DOF camera's link is its body frame, rotated by
  ``Rz(yaw) Ry(pitch) Rx(roll)``, so its URDF ``rpy`` is the pose's ``(roll, pitch, yaw)``.
  Link to optical is the usual ``rpy = (-pi/2, 0, -pi/2)``.
- **robot** (KITTI rows): the planar pose as a 3-D pose with z = 0 and a rotation by the yaw about
  z, in the world frame (not re-anchored at the first pose), as in the TUM files.

Pose covariances: geometry_msgs/PoseWithCovariance's order ``[x, y, z, rx, ry, rz]``
(position in the parent frame, then small rotations about the parent frame's fixed axes,
``R' = Exp([rx, ry, rz]) R``). A rotation about the parent's axes is the same rotation for the
link and the optical frame, so both share one 6x6. Planar cameras: the estimate's ``(3, 3)``
covariance of additive ``[x m, y m, yaw rad]``, expanded; the planar model takes the camera's
height and its level optical axis as known: ``z``, ``rx``, ``ry`` have zero variance (fixed by
the model, not estimated). 6-DOF cameras: the estimate's ``(6, 6)`` covariance of additive
``[x, y, z, roll, pitch, yaw]`` carried through the linear map of parameter steps to
``[dp, dtheta]`` (:func:`pose_covariance_ros`: ``dp`` the parameters' position step,
``dtheta = R W d[roll, pitch, yaw]`` with the Euler-rate matrix ``W`` of
:func:`slacbench.core.models.camera6_params_to_tangent`).

``rvec`` comes from the exact quaternion, not from ``cv2.Rodrigues(R)``: for a camera yawed near
-90 deg (looking along -y) R is a rotation by nearly pi, where OpenCV's matrix-to-vector
conversion loses up to 1e-11 in R, i.e. up to 3e-7 px on floor points 0.5-12 m away. A 6-DOF
camera's quaternion is the product of its roll, pitch and yaw quaternions, exact from the
angles in the same way.

``K`` keeps the model's skew in ``K[0, 1]``; ``cv2.projectPoints`` reads only fx, fy, cx, cy from
K and so ignores a non-zero skew (every built-in scenario has skew 0). ``K @ (R x + t)`` is exact
for any skew.
"""

from __future__ import annotations

import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core import models
from slacbench.core.errors import InputError
from slacbench.core.models import CameraIntrinsics, LensIntrinsics, wrap_angle
from slacbench.core.output import naming, write_text
from slacbench.core.recording import CameraRig, Recording
from slacbench.estimators.base import Estimate

FloatArray = NDArray[np.float64]

#: Recording metadata key holding the detected point's height above the floor (m).
POINT_HEIGHT_KEY = "detected_point_height"

#: File names :func:`write_exports` writes, by kind.
FILE_NAMES = {
    "opencv": "cameras_opencv.yaml",
    "tf": "cameras_tf.yaml",
    "urdf": "cameras.urdf",
    "kitti_estimate": "estimate_kitti.txt",
    "kitti_groundtruth": "groundtruth_kitti.txt",
    "kitti_times": "times_kitti.txt",
    "bag": "estimate_bag",
}

#: REP-103 link (x forward, y left, z up) to optical (x right, y down, z forward).
LINK_TO_OPTICAL_RPY = (-0.5 * math.pi, 0.0, -0.5 * math.pi)
LINK_TO_OPTICAL_QUATERNION = (-0.5, 0.5, -0.5, 0.5)  # x, y, z, w

#: Order of the 6-D pose covariance (geometry_msgs/PoseWithCovariance).
POSE_COVARIANCE_AXES = ("x", "y", "z", "rx", "ry", "rz")
#: Axes the planar model fixes (zero variance in the 6-D covariance).
FIXED_BY_MODEL = ("z", "rx", "ry")
#: A 6-DOF camera's parameters, the order of its estimate's covariance.
CAMERA6_PARAMETERS = ("x", "y", "z", "roll", "pitch", "yaw")
#: Where the planar ``[x, y, yaw]`` sits in the 6-D order.
_PLANAR_AXES = (0, 1, 5)

_FRAME_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_./-]*")

# Texts without apostrophes: OpenCV escapes them as \' inside double quotes, which other YAML
# readers reject.
WORLD_FRAME_TEXT = ("x, y: the planar world frame of the recording (m); z up (m); "
                    "z = 0 is the floor (z_reference floor) or the plane of the detected point "
                    "of the robot (z_reference detected_point_plane)")
CAMERA_FRAME_TEXT = "OpenCV optical: x right, y down, z forward; x_cam = R x_world + t (m)"


class ExportError(InputError):
    """An estimate or recording that cannot be exported (missing, wrong shape, NaN)."""


@dataclass(frozen=True)
class CameraExport:
    """One camera's calibration in 3-D, derived from its planar or 6-DOF estimate.

    pose: ``(3,)`` planar ``[x m, y m, yaw rad]`` (yaw wrapped) with a
    :class:`~slacbench.core.models.CameraIntrinsics`, or ``(6,)`` 6-DOF ``[x, y, z m, roll,
    pitch, yaw rad]`` (roll and yaw wrapped) with a :class:`~slacbench.core.models.LensIntrinsics`;
    pose_cov: ``(d, d)`` covariance of the additive pose (m^2, m rad, rad^2) or None; drop:
    height of the camera above the robot's detected point (m); center: ``(3,)`` camera centre in
    the world (m); rotation: ``(3, 3)`` world to optical; translation: ``(3,)`` m,
    ``x_cam = R x + t``.
    """

    name: str
    intrinsics: CameraIntrinsics | LensIntrinsics
    pose: FloatArray
    pose_cov: FloatArray | None
    drop: float
    center: FloatArray
    rotation: FloatArray
    translation: FloatArray

    @property
    def link_frame(self) -> str:
        return f"{self.name}_link"

    @property
    def optical_frame(self) -> str:
        return f"{self.name}_optical"

    @property
    def six_dof(self) -> bool:
        return self.pose.shape == (6,)

    @property
    def link_quaternion(self) -> FloatArray:
        """``(4,)`` ``[x, y, z, w]`` of the REP-103 link frame in the world."""
        if self.six_dof:
            return rpy_quaternion(self.pose[3:6])
        return _yaw_quaternion(float(self.pose[2]))

    @property
    def link_rpy(self) -> FloatArray:
        """``(3,)`` URDF rpy (rad) of the link frame in the world."""
        if self.six_dof:
            return np.array(self.pose[3:6])
        return np.array([0.0, 0.0, float(self.pose[2])])

    @property
    def optical_quaternion(self) -> FloatArray:
        """``(4,)`` ``[x, y, z, w]`` of the optical frame in the world (``R.T``)."""
        if self.six_dof:
            return _quaternion_product(self.link_quaternion, LINK_TO_OPTICAL_QUATERNION)
        return optical_quaternion(float(self.pose[2]))

    @property
    def optical_rpy(self) -> FloatArray:
        """``(3,)`` URDF rpy (rad) of the optical frame in the world."""
        if self.six_dof:
            return models.euler_from_rotation(self.rotation.T)
        return _optical_rpy(float(self.pose[2]))

    @property
    def rotation_vector(self) -> FloatArray:
        """``(3,)`` rotation vector (rad) of the world-to-optical ``R``, from the quaternion."""
        if self.six_dof:
            return _inverse_rotation_vector(self.optical_quaternion)
        return opencv_rotation_vector(float(self.pose[2]))


@dataclass(frozen=True)
class RigExport:
    """Every camera of a run, ready to write.

    point_height: height of the robot's detected point above the floor (m), or None when the
    recording does not know it (then world z = 0 is the detected point's plane).
    """

    cameras: tuple[CameraExport, ...]
    point_height: float | None

    @property
    def z_reference(self) -> str:
        return "detected_point_plane" if self.point_height is None else "floor"

    @property
    def six_dof(self) -> bool:
        """Whether the cameras are 6-DOF ones (a rig's cameras are all of one model)."""
        return bool(self.cameras) and self.cameras[0].six_dof


@dataclass(frozen=True)
class StaticTransform:
    """One static transform: the child frame's pose in the parent frame.

    translation: ``(3,)`` m; quaternion: ``(4,)`` ``[x, y, z, w]``; rpy: ``(3,)`` rad, URDF's
    fixed-axis roll, pitch, yaw (``R = Rz(yaw) Ry(pitch) Rx(roll)``).
    """

    parent: str
    child: str
    translation: FloatArray
    quaternion: FloatArray
    rpy: FloatArray

    def publisher_arguments(self) -> tuple[str, ...]:
        """Arguments of ``ros2 run tf2_ros static_transform_publisher`` (named form)."""
        values = (*self.translation, *self.quaternion)
        names = ("--x", "--y", "--z", "--qx", "--qy", "--qz", "--qw")
        args = [item for name, v in zip(names, values, strict=True) for item in (name, _num(v))]
        return (*args, "--frame-id", self.parent, "--child-frame-id", self.child)


# ----------------------------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------------------------


def opencv_extrinsics(camera_pose: ArrayLike, camera_z: float) -> tuple[FloatArray, FloatArray]:
    """World-to-optical ``R (3, 3)`` and ``t (3,)`` (m) of a planar camera at height camera_z.

    camera_pose: ``(3,)`` ``[x_c m, y_c m, phi rad]``; camera_z: the camera centre's world z (m).
    For a point at world height ``camera_z - h``, ``R x + t`` is exactly the model's
    :func:`slacbench.core.models.camera_frame` with the drop h.
    """
    x_c, y_c, phi = (float(v) for v in np.asarray(camera_pose, dtype=float))
    c, s = math.cos(phi), math.sin(phi)
    rotation = np.array([[s, -c, 0.0], [0.0, 0.0, -1.0], [c, s, 0.0]])
    center = np.array([x_c, y_c, float(camera_z)])
    return rotation, -rotation @ center


def optical_quaternion(yaw: float) -> FloatArray:
    """``(4,)`` ``[x, y, z, w]`` of the optical frame in the world for a camera at yaw (rad).

    The rotation ``R.T`` of :func:`opencv_extrinsics`: the REP-103 link's yaw about z, then the
    link-to-optical rotation.
    """
    return _quaternion_product(_yaw_quaternion(yaw), LINK_TO_OPTICAL_QUATERNION)


def opencv_rotation_vector(yaw: float) -> FloatArray:
    """``(3,)`` rotation vector (rad) of the world-to-optical ``R`` for a camera at yaw (rad).

    Taken from the quaternion, not from ``cv2.Rodrigues(R)``: at yaws near -pi/2 ``R`` is a
    rotation by nearly pi, where OpenCV's matrix-to-vector conversion loses up to 1e-11 in R.
    """
    return _inverse_rotation_vector(optical_quaternion(yaw))


def _inverse_rotation_vector(q: FloatArray) -> FloatArray:
    """``(3,)`` rotation vector (rad) of the inverse of the rotation of quaternion ``q``
    ``[x, y, z, w]``: the world-to-optical ``R`` of an optical frame's quaternion."""
    # R is the inverse rotation: the conjugate quaternion, taken with w >= 0 (angle <= pi).
    axis, w = -q[:3], q[3]
    if w < 0.0:
        axis, w = -axis, -w
    norm = float(np.linalg.norm(axis))
    if norm < 1e-300:
        return np.zeros(3)
    return (2.0 * math.atan2(norm, w) / norm) * axis


def pose_covariance_6d(planar_cov: ArrayLike) -> FloatArray:
    """Planar ``(3, 3)`` covariance of ``[x, y, yaw]`` -> ``(6, 6)`` over ``[x, y, z, rx, ry, rz]``.

    The z, rx, ry rows and columns are zero: the planar model fixes them.
    """
    cov = np.asarray(planar_cov, dtype=float)
    out = np.zeros((6, 6))
    out[np.ix_(_PLANAR_AXES, _PLANAR_AXES)] = 0.5 * (cov + cov.T)
    return out


def pose_covariance_ros(camera6: ArrayLike, cov6: ArrayLike) -> FloatArray:
    """6-DOF camera ``(6,)`` and ``(6, 6)`` covariance of additive ``[x, y, z, roll, pitch,
    yaw]`` (m, rad) -> ``(6, 6)`` over ROS's ``[x, y, z, rx, ry, rz]``.

    To first order a parameter step moves the centre by its ``[dx, dy, dz]`` and turns the body
    by ``w = W d[roll, pitch, yaw]`` in the body frame (``R' = R Exp(w)``, GTSAM's tangent), i.e.
    by ``R w`` about the parent's fixed axes (``R' = Exp(R w) R``), ROS's convention.
    """
    c = np.asarray(camera6, dtype=float)
    cov = np.asarray(cov6, dtype=float)
    rot = models.camera6_rotations(c)
    # [dp; dtheta] = [[0, R], [R, 0]] [w; v] with the tangent [w; v] of the parameter step.
    to_ros = np.zeros((6, 6))
    to_ros[:3, 3:] = rot
    to_ros[3:, :3] = rot
    jac = to_ros @ models.camera6_params_to_tangent(c)
    out = jac @ (0.5 * (cov + cov.T)) @ jac.T
    return 0.5 * (out + out.T)


def _yaw_quaternion(yaw: float) -> FloatArray:
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])


def rpy_quaternion(rpy: ArrayLike) -> FloatArray:
    """``(4,)`` ``[x, y, z, w]`` of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF's rpy, rad): the
    product of the three axis quaternions, exact from the angles."""
    roll, pitch, yaw = (float(v) for v in np.asarray(rpy, dtype=float))
    about_x = np.array([math.sin(0.5 * roll), 0.0, 0.0, math.cos(0.5 * roll)])
    about_y = np.array([0.0, math.sin(0.5 * pitch), 0.0, math.cos(0.5 * pitch)])
    return _quaternion_product(_yaw_quaternion(yaw), _quaternion_product(about_y, about_x))


def _quaternion_product(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Hamilton product ``a b`` of ``[x, y, z, w]`` quaternions (rotation a after b)."""
    ax, ay, az, aw = np.asarray(a, dtype=float)
    bx, by, bz, bw = np.asarray(b, dtype=float)
    return np.array([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz])


def static_transforms(rig: RigExport, *, parent_frame: str = "world",
                      with_link: bool = True) -> tuple[StaticTransform, ...]:
    """The cameras' static transforms.

    With ``with_link``: per camera ``parent -> camera{k}_link`` (REP-103: the yaw about z of a
    planar camera, the full rotation of a 6-DOF one) and ``camera{k}_link -> camera{k}_optical``;
    without: ``parent -> camera{k}_optical`` directly.
    """
    check_frame_name(parent_frame)
    out: list[StaticTransform] = []
    zero = np.zeros(3)
    for cam in rig.cameras:
        if with_link:
            out.append(StaticTransform(parent_frame, cam.link_frame, cam.center.copy(),
                                       cam.link_quaternion, cam.link_rpy))
            out.append(StaticTransform(cam.link_frame, cam.optical_frame, zero.copy(),
                                       np.array(LINK_TO_OPTICAL_QUATERNION),
                                       np.array(LINK_TO_OPTICAL_RPY)))
        else:
            out.append(StaticTransform(parent_frame, cam.optical_frame, cam.center.copy(),
                                       cam.optical_quaternion, cam.optical_rpy))
    return tuple(out)


def _optical_rpy(yaw: float) -> FloatArray:
    """URDF rpy of the optical frame in the world: ``Rz(yaw) Rz(-pi/2) Rx(-pi/2)``."""
    return np.array([-0.5 * math.pi, 0.0, float(wrap_angle(yaw - 0.5 * math.pi))])


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------


def rig_export(recording: Recording, estimate: Estimate, *,
               point_height: float | None = None) -> RigExport:
    """The cameras' final estimates (after the last update) in 3-D.

    point_height: the detected point's height above the floor (m); None takes the recording's
    metadata ``detected_point_height`` if present, else leaves it unknown (world z = 0 at the
    detected point's plane). A recording of 6-DOF cameras knows it (``cameras.point_height``):
    a point_height or metadata value that differs from it is refused. Raises
    :class:`ExportError` naming the field at fault.
    """
    rig = recording.cameras
    if rig is None or rig.n == 0:
        raise ExportError(f"recording {recording.name!r} has no cameras to export")
    final, covs = _final_cameras(estimate, rig.n, rig.camera_dim)
    height = _point_height(recording, point_height)
    if rig.camera_dim == 6:
        return _rig_export6(rig, final, covs, height)
    base_z = 0.0 if height is None else height
    out = []
    for k in range(rig.n):
        drop = float(rig.heights[k])
        pose = np.array([final[k, 0], final[k, 1], float(wrap_angle(final[k, 2]))])
        rotation, translation = opencv_extrinsics(pose, base_z + drop)
        out.append(CameraExport(
            name=f"camera{k}", intrinsics=rig.intrinsics[k], pose=pose,
            pose_cov=None if covs is None else 0.5 * (covs[k] + covs[k].T), drop=drop,
            center=np.array([pose[0], pose[1], base_z + drop]), rotation=rotation,
            translation=translation))
    return RigExport(cameras=tuple(out), point_height=height)


def _final_cameras(estimate: Estimate, n: int,
                   d: int) -> tuple[FloatArray, FloatArray | None]:
    """The checked final camera poses ``(n, d)`` and covariances ``(n, d, d)`` or None."""
    if estimate.cameras is None:
        raise ExportError("estimate.cameras is missing: the estimator reports no camera poses")
    cams = np.asarray(estimate.cameras, dtype=float)
    if cams.ndim != 3 or cams.shape[1:] != (n, d) or cams.shape[0] == 0:
        raise ExportError(f"estimate.cameras must have shape Tx{n}x{d}, got {_shape(cams)}")
    final = cams[-1]
    for k in range(n):
        if not np.all(np.isfinite(final[k])):
            raise ExportError(f"estimate.cameras: camera {k} has a NaN or infinite final pose")
    covs: FloatArray | None = None
    if estimate.cameras_cov is not None:
        cov_all = np.asarray(estimate.cameras_cov, dtype=float)
        if cov_all.shape != cams.shape[:2] + (d, d):
            raise ExportError(f"estimate.cameras_cov must have shape {cams.shape[0]}x{n}x{d}x{d}, "
                              f"got {_shape(cov_all)}")
        covs = cov_all[-1]
        for k in range(n):
            check_covariance(f"estimate.cameras_cov: camera {k}", covs[k])
    return final, covs


def _rig_export6(rig: CameraRig, final: FloatArray, covs: FloatArray | None,
                 given_height: float | None) -> RigExport:
    """:func:`rig_export` of 6-DOF cameras: final poses ``(n, 6)``, covariances ``(n, 6, 6)``."""
    assert rig.point_height is not None  # a validated 6-DOF rig has it
    height = rig.point_height
    if given_height is not None and abs(given_height - height) > 1e-12:
        raise ExportError(f"point_height {given_height!r} m differs from the recording's 6-DOF "
                          f"cameras.point_height {height!r} m, above which their poses place them")
    out = []
    for k in range(rig.n):
        pose = np.array(final[k])
        pose[[3, 5]] = wrap_angle(pose[[3, 5]])
        rotation = models.camera6_world_from_optical(pose)[:3, :3].T
        center = pose[:3].copy()
        out.append(CameraExport(
            name=f"camera{k}", intrinsics=rig.lenses[k], pose=pose,
            pose_cov=None if covs is None else 0.5 * (covs[k] + covs[k].T),
            drop=float(pose[2] - height), center=center, rotation=rotation,
            translation=-rotation @ center))
    return RigExport(cameras=tuple(out), point_height=height)


def _point_height(recording: Recording, given: float | None) -> float | None:
    if given is not None:
        if not math.isfinite(given):
            raise ExportError(f"point_height must be finite (m), got {given!r}")
        return float(given)
    raw = dict(recording.metadata).get(POINT_HEIGHT_KEY)
    if raw is None:
        return None
    try:
        value = float(raw)
    except ValueError:
        raise ExportError(f"recording metadata {POINT_HEIGHT_KEY} must be a number (m), "
                          f"got {raw!r}") from None
    if not math.isfinite(value):
        raise ExportError(f"recording metadata {POINT_HEIGHT_KEY} must be finite (m), got {raw!r}")
    return value


def check_covariance(field: str, cov: FloatArray) -> None:
    """Raise :class:`ExportError` naming ``field`` unless ``cov`` is finite and symmetric."""
    if not np.all(np.isfinite(cov)):
        raise ExportError(f"{field} covariance contains NaN or infinite values")
    scale = max(float(np.max(np.abs(cov))), 1e-300)
    if np.max(np.abs(cov - cov.T)) > 1e-9 * scale:
        raise ExportError(f"{field} covariance is not symmetric")


def check_frame_name(name: str) -> None:
    """Raise :class:`ExportError` unless ``name`` is a usable ROS frame name (for parent_frame)."""
    if not _FRAME_NAME.fullmatch(name):
        raise ExportError(f"parent_frame must be a frame name (letters, digits, _ . / -), "
                          f"got {name!r}")


def _checked_poses(field: str, poses: ArrayLike) -> FloatArray:
    p = np.asarray(poses, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise ExportError(f"{field} must have shape Tx3, got {_shape(p)}")
    bad = np.flatnonzero(~np.all(np.isfinite(p), axis=1))
    if bad.size:
        raise ExportError(f"{field} has NaN or infinite poses (first at row {int(bad[0])})")
    return p


def _checked_times(field: str, timestamps: ArrayLike, rows: int) -> FloatArray:
    t = np.asarray(timestamps, dtype=float)
    if t.shape != (rows,):
        raise ExportError(f"{field} must have shape {rows}, got {_shape(t)}")
    if not np.all(np.isfinite(t)):
        raise ExportError(f"{field} contains NaN or infinite values")
    return t


def _shape(a: NDArray[Any]) -> str:
    return "x".join(str(d) for d in a.shape) or "scalar"


# ----------------------------------------------------------------------------------------------
# OpenCV FileStorage YAML
# ----------------------------------------------------------------------------------------------


def opencv_yaml(rig: RigExport) -> str:
    """The rig as OpenCV FileStorage YAML text (``cv2.FileStorage(path, READ)`` reads it back).

    Top level: ``format`` (``slacbench-opencv-rig-1`` for planar cameras, ``-2`` for 6-DOF
    ones), ``camera_count``, ``camera_names``, the frame descriptions, ``z_reference`` and
    ``point_height_m`` (when known); then one map per camera name (see the module docstring).
    """
    six_dof = rig.six_dof
    fs = cv2.FileStorage("", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY
                         | cv2.FILE_STORAGE_FORMAT_YAML)
    fs.writeComment("Camera rig calibration written by slacbench "
                    f"({'6-DOF' if six_dof else 'planar'} camera model).")
    fs.write("format", "slacbench-opencv-rig-2" if six_dof else "slacbench-opencv-rig-1")
    fs.write("world_frame", WORLD_FRAME_TEXT)
    fs.write("camera_frame", CAMERA_FRAME_TEXT)
    fs.write("z_reference", rig.z_reference)
    if rig.point_height is not None:
        fs.write("point_height_m", rig.point_height)
    fs.write("distortion_model", "k1 k2 p1 p2 k3 (OpenCV; the calibrated lens of each camera)"
             if six_dof else "k1 k2 p1 p2 k3 (zero: the planar model has no distortion)")
    if six_dof:
        fs.write("pose_6dof_parameters",
                 "x y z (m, z above the floor), roll pitch yaw (rad, R = Rz(yaw) Ry(pitch) "
                 "Rx(roll) of the body frame: x forward, y left, z up)")
    fs.write("skew_note", "K[0,1] is the skew of the model; cv2.projectPoints ignores it")
    fs.write("camera_count", len(rig.cameras))
    fs.startWriteStruct("camera_names", cv2.FileNode_SEQ)
    for cam in rig.cameras:
        fs.write("", cam.name)
    fs.endWriteStruct()
    for cam in rig.cameras:
        intr = cam.intrinsics
        fs.startWriteStruct(cam.name, cv2.FileNode_MAP)
        fs.write("K", intr.matrix())
        fs.write("D", intr.distortion().reshape(1, 5) if isinstance(intr, LensIntrinsics)
                 else np.zeros((1, 5)))
        fs.write("R", cam.rotation)
        fs.write("t", cam.translation.reshape(3, 1))
        fs.write("rvec", cam.rotation_vector.reshape(3, 1))
        fs.startWriteStruct("image_size", cv2.FileNode_SEQ | cv2.FileNode_FLOW)
        fs.write("", int(intr.width))
        fs.write("", int(intr.height))
        fs.endWriteStruct()
        fs.write("image_width", int(intr.width))
        fs.write("image_height", int(intr.height))
        fs.write("center_world", cam.center.reshape(3, 1))
        fs.write("height_above_point_m", cam.drop)
        kind = "pose_6dof" if six_dof else "pose_planar"
        fs.write(kind, cam.pose.reshape(1, -1))
        if cam.pose_cov is not None:
            fs.write(f"{kind}_cov", cam.pose_cov)
        fs.endWriteStruct()
    return str(fs.releaseAndGetString())


# ----------------------------------------------------------------------------------------------
# ROS 2: static transforms YAML and URDF
# ----------------------------------------------------------------------------------------------


def _num(value: Any) -> str:
    """A float as text that round-trips and that YAML 1.1 readers (PyYAML) read as a float."""
    text = repr(float(value))
    mantissa, sep, exponent = text.partition("e")
    if sep and "." not in mantissa:
        text = f"{mantissa}.0e{exponent}"
    return text


def _yaml(value: Any) -> str:
    """A flow-style YAML value: None, str, int, float, or (nested) sequences of them."""
    if value is None:
        return "null"
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string is a valid double-quoted YAML scalar
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return _num(value)
    return "[" + ", ".join(_yaml(v) for v in value) + "]"


def ros_tf_yaml(rig: RigExport, *, parent_frame: str = "world", with_link: bool = True) -> str:
    """ROS 2 static transforms and camera pose covariances as YAML text.

    ``transforms``: the :func:`static_transforms` (parent, child, translation, rotation_xyzw,
    rpy, static_transform_publisher arguments); ``cameras``: per camera its frames, planar pose,
    planar ``(3, 3)`` and ``(6, 6)`` covariance (null when the estimator gives none) and the
    optical frame's pose in the parent frame. 6-DOF cameras (``format`` ``slacbench-ros-tf-2``)
    have ``pose_6dof`` and ``covariance_6dof`` (over ``[x, y, z, roll, pitch, yaw]``) in place
    of the planar pose and covariance, the ``(6, 6)`` ROS covariance of
    :func:`pose_covariance_ros` and no axis fixed by the model.
    """
    if rig.six_dof:
        return _ros_tf_yaml6(rig, parent_frame, with_link)
    transforms = static_transforms(rig, parent_frame=parent_frame, with_link=with_link)
    lines = [
        "# Static transforms of the cameras, written by slacbench (planar camera model).",
        "# Publish a transform with: ros2 run tf2_ros static_transform_publisher, followed by the",
        "# items of its static_transform_publisher list.",
        f"format: {_yaml('slacbench-ros-tf-1')}",
        f"parent_frame: {_yaml(parent_frame)}",
        f"world_frame: {_yaml(WORLD_FRAME_TEXT)}",
        f"z_reference: {_yaml(rig.z_reference)}",
        f"point_height_m: {_yaml(rig.point_height)}",
        f"covariance_axes: {_yaml(list(POSE_COVARIANCE_AXES))}",
        "covariance_convention: " + _yaml(
            "position in the parent frame (m), then small rotations about the fixed axes of the "
            "parent frame (rad); the same for the link and the optical frame"),
        f"fixed_by_model: {_yaml(list(FIXED_BY_MODEL))}",
        "transforms:",
    ]
    lines += _transform_lines(transforms)
    lines.append("cameras:")
    for cam in rig.cameras:
        optical_q = optical_quaternion(float(cam.pose[2]))
        cov6 = None if cam.pose_cov is None else pose_covariance_6d(cam.pose_cov)
        lines += [
            f"  - name: {_yaml(cam.name)}",
            f"    link_frame: {_yaml(cam.link_frame if with_link else None)}",
            f"    optical_frame: {_yaml(cam.optical_frame)}",
            f"    pose_planar: {_yaml(cam.pose)}",
            f"    height_above_point_m: {_yaml(cam.drop)}",
            f"    covariance_planar: {_yaml(cam.pose_cov)}",
            f"    covariance: {_yaml(cov6)}",
            f"    optical_translation: {_yaml(cam.center)}",
            f"    optical_rotation_xyzw: {_yaml(optical_q)}",
        ]
    return "\n".join(lines) + "\n"


def _ros_tf_yaml6(rig: RigExport, parent_frame: str, with_link: bool) -> str:
    """:func:`ros_tf_yaml` of 6-DOF cameras."""
    lines = [
        "# Static transforms of the cameras, written by slacbench (6-DOF camera model).",
        "# Publish a transform with: ros2 run tf2_ros static_transform_publisher, followed by the",
        "# items of its static_transform_publisher list.",
        f"format: {_yaml('slacbench-ros-tf-2')}",
        f"parent_frame: {_yaml(parent_frame)}",
        f"world_frame: {_yaml(WORLD_FRAME_TEXT)}",
        f"z_reference: {_yaml(rig.z_reference)}",
        f"point_height_m: {_yaml(rig.point_height)}",
        f"pose_6dof_parameters: {_yaml(list(CAMERA6_PARAMETERS))}",
        "pose_6dof_convention: " + _yaml(
            "x, y, z of the camera centre (m, z above the floor); roll, pitch, yaw (rad) of "
            "R = Rz(yaw) Ry(pitch) Rx(roll), the link frame (x forward, y left, z up) in the "
            "parent frame, the link's URDF rpy"),
        f"covariance_axes: {_yaml(list(POSE_COVARIANCE_AXES))}",
        "covariance_convention: " + _yaml(
            "position in the parent frame (m), then small rotations about the fixed axes of the "
            "parent frame (rad); the same for the link and the optical frame; covariance_6dof "
            "is over pose_6dof_parameters (m, rad)"),
        f"fixed_by_model: {_yaml([])}",
        "transforms:",
    ]
    lines += _transform_lines(static_transforms(rig, parent_frame=parent_frame,
                                                with_link=with_link))
    lines.append("cameras:")
    for cam in rig.cameras:
        cov = None if cam.pose_cov is None else pose_covariance_ros(cam.pose, cam.pose_cov)
        lines += [
            f"  - name: {_yaml(cam.name)}",
            f"    link_frame: {_yaml(cam.link_frame if with_link else None)}",
            f"    optical_frame: {_yaml(cam.optical_frame)}",
            f"    pose_6dof: {_yaml(cam.pose)}",
            f"    height_above_point_m: {_yaml(cam.drop)}",
            f"    covariance_6dof: {_yaml(cam.pose_cov)}",
            f"    covariance: {_yaml(cov)}",
            f"    optical_translation: {_yaml(cam.center)}",
            f"    optical_rotation_xyzw: {_yaml(cam.optical_quaternion)}",
        ]
    return "\n".join(lines) + "\n"


def _transform_lines(transforms: tuple[StaticTransform, ...]) -> list[str]:
    lines = []
    for tf in transforms:
        lines += [
            f"  - parent: {_yaml(tf.parent)}",
            f"    child: {_yaml(tf.child)}",
            f"    translation: {_yaml(tf.translation)}",
            f"    rotation_xyzw: {_yaml(tf.quaternion)}",
            f"    rpy: {_yaml(tf.rpy)}",
            f"    static_transform_publisher: {_yaml(tf.publisher_arguments())}",
        ]
    return lines


def urdf(rig: RigExport, *, parent_frame: str = "world", with_link: bool = True) -> str:
    """The cameras' transforms as a URDF ``<robot>`` of fixed ``<joint>`` s with ``<origin xyz rpy>``."""
    transforms = static_transforms(rig, parent_frame=parent_frame, with_link=with_link)
    lines = ['<?xml version="1.0"?>',
             f"<!-- Cameras calibrated by slacbench; world z reference: {rig.z_reference} -->",
             '<robot name="slac_cameras">',
             f'  <link name="{parent_frame}"/>']
    for tf in transforms:
        xyz = " ".join(_num(v) for v in tf.translation)
        rpy = " ".join(_num(v) for v in tf.rpy)
        lines += [
            f'  <link name="{tf.child}"/>',
            f'  <joint name="{tf.parent}_to_{tf.child}" type="fixed">',
            f'    <parent link="{tf.parent}"/>',
            f'    <child link="{tf.child}"/>',
            f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
            "  </joint>",
        ]
    lines.append("</robot>")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------------------------
# KITTI trajectories
# ----------------------------------------------------------------------------------------------


def kitti_poses(poses: ArrayLike) -> FloatArray:
    """Planar poses ``(T, 3)`` ``[x m, y m, yaw rad]`` -> KITTI rows ``(T, 12)``.

    Each row is the 3x4 pose ``[R | t]`` row-major with ``R = Rz(yaw)`` and ``t = (x, y, 0)``.
    """
    p = _checked_poses("poses", poses)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    zero, one = np.zeros_like(c), np.ones_like(c)
    return np.column_stack([c, -s, zero, p[:, 0], s, c, zero, p[:, 1], zero, zero, one, zero])


def kitti_text(poses: ArrayLike) -> str:
    """KITTI trajectory text: one line of 12 numbers per pose (see :func:`kitti_poses`)."""
    buffer = io.StringIO()
    np.savetxt(buffer, kitti_poses(poses), fmt="%.12e")
    return buffer.getvalue()


def times_text(timestamps: ArrayLike) -> str:
    """One timestamp (s) per line, the KITTI ``times.txt`` companion of :func:`kitti_text`."""
    buffer = io.StringIO()
    np.savetxt(buffer, np.asarray(timestamps, dtype=float).reshape(-1, 1), fmt="%.9f")
    return buffer.getvalue()


# ----------------------------------------------------------------------------------------------
# Writing a run's exports
# ----------------------------------------------------------------------------------------------


def write_exports(out_dir: str | Path, recording: Recording, estimate: Estimate, *,
                  parent_frame: str = "world", with_link: bool = True,
                  point_height: float | None = None, bag: bool = True) -> dict[str, Path]:
    """Write the calibration and trajectory exports of one run into ``out_dir``.

    Returns ``{kind: path}`` for the files written, kinds as in :data:`FILE_NAMES`. The camera
    files (``opencv``, ``tf``, ``urdf``) are written when the recording has cameras and the
    estimate reports camera poses; ``kitti_groundtruth`` when the recording has the true robot
    path; ``bag`` (a ROS 2 bag directory, :func:`slacbench.eval.bag_export.write_bag`) unless
    ``bag`` is False. Every file is rendered before the first is written (bad input leaves the
    folder as it was) and each is written under a temporary name and renamed
    (:func:`slacbench.core.output.write_text`; a failed write, a full disk, is an
    :class:`OSError` naming the file and leaves no temporary). Bad input (NaN poses, shapes that
    do not match the recording) raises :class:`ExportError` naming the field.
    """
    times, robot, truth = run_paths(recording, estimate)
    texts = {"kitti_estimate": kitti_text(robot), "kitti_times": times_text(times)}
    if truth is not None:
        texts["kitti_groundtruth"] = kitti_text(truth)
    if has_camera_estimates(recording, estimate):
        rig = rig_export(recording, estimate, point_height=point_height)
        texts["opencv"] = opencv_yaml(rig)
        texts["tf"] = ros_tf_yaml(rig, parent_frame=parent_frame, with_link=with_link)
        texts["urdf"] = urdf(rig, parent_frame=parent_frame, with_link=with_link)
    if bag:
        # bag_export builds on this module, so it is imported here, not at the top.
        from slacbench.eval import bag_export

        # Built (and so checked) before the first file is written.
        messages = bag_export.estimate_messages(recording, estimate, parent_frame=parent_frame,
                                                with_link=with_link, point_height=point_height)
    out = Path(out_dir)
    with naming(out):
        out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    for kind, text in texts.items():
        path = out / FILE_NAMES[kind]
        write_text(path, text)
        paths[kind] = path
    if bag:
        paths["bag"] = bag_export.write_bag(out / FILE_NAMES["bag"], messages)
    return paths


def has_camera_estimates(recording: Recording, estimate: Estimate) -> bool:
    """Whether the run has cameras to export: the recording has some and the estimate poses."""
    return bool(recording.n_cameras) and estimate.cameras is not None


def run_paths(recording: Recording,
              estimate: Estimate) -> tuple[FloatArray, FloatArray, FloatArray | None]:
    """A run's checked timestamps ``(T,)`` s, estimated path and true path ``(T, 3)`` or None.

    Paths are ``[x m, y m, yaw rad]`` per frame. The estimate must have one finite pose per
    recording frame at the recording's timestamps (within 1 ns), else :class:`ExportError`
    naming the field.
    """
    robot = _checked_poses("estimate.robot", estimate.robot)
    times = _checked_times("estimate.timestamps", estimate.timestamps, robot.shape[0])
    if robot.shape[0] != recording.n_frames:
        raise ExportError(f"estimate.robot has {robot.shape[0]} rows, the recording "
                          f"{recording.n_frames} frames")
    # One clock serves the estimate and the ground truth: their frames must coincide.
    if not np.allclose(times, recording.timestamps, rtol=0.0, atol=1e-9):
        raise ExportError("estimate.timestamps differ from the recording's timestamps")
    truth = recording.ground_truth
    true_path = None
    if truth is not None and truth.robot is not None:
        true_path = _checked_poses("recording ground-truth robot", truth.robot)
    return times, robot, true_path
