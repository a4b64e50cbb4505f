"""The shared system model: SE(2) algebra, odometry motion, planar and 6-DOF cameras, ranges.

Every estimator, the simulator and the Cramér-Rao bound call these functions; none of them
re-derives the math. Conventions, fixed once for the whole project:

- Rows are items: N poses or particles are an ``(N, 3)`` array ``[x m, y m, yaw rad]``.
  A single pose may be passed as ``(3,)``; broadcasting follows numpy rules.
- Odometry increments ``u = [dx, dy, dphi]`` are expressed in the robot frame at the start of
  the step (the paper's eq. 13): ``x_k = x_{k-1} (+) u``.
- Camera extrinsics are planar ``[x_c, y_c, phi_c]`` in the world frame with a known height of
  the camera above the robot's detected point (eq. 4-6), or, in the 6-DOF section at the end,
  ``[x, y, z, roll, pitch, yaw]`` (m, rad; R = Rz(yaw) Ry(pitch) Rx(roll), optical axis along
  the body x axis) with OpenCV lens distortion; zero roll and pitch is the planar camera.
- Functions never modify their arguments; they return new arrays.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from slacbench.core.errors import InputError
from slacbench.core.layout import StateLayout as StateLayout

FloatArray = NDArray[np.float64]

LOG_2PI = float(np.log(2.0 * np.pi))


# ----------------------------------------------------------------------------------------------
# SE(2)
# ----------------------------------------------------------------------------------------------


def wrap_angle(angle: ArrayLike) -> FloatArray:
    """Wrap angles (rad, any shape) to [-pi, pi)."""
    a = np.asarray(angle, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def circular_mean(
    angles: ArrayLike, weights: ArrayLike | None = None, axis: int = 0
) -> FloatArray:
    """Weighted circular mean of angles (rad) along ``axis``; weights need not be normalized."""
    a = np.asarray(angles, dtype=float)
    if weights is None:
        s = np.sin(a).mean(axis=axis)
        c = np.cos(a).mean(axis=axis)
    else:
        w = np.asarray(weights, dtype=float)
        s = np.tensordot(w, np.sin(a), axes=([0], [axis])) if w.ndim == 1 else (w * np.sin(a)).sum(axis)
        c = np.tensordot(w, np.cos(a), axes=([0], [axis])) if w.ndim == 1 else (w * np.cos(a)).sum(axis)
    return np.arctan2(s, c)


def se2_compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Pose composition ``a (+) b``: b expressed in a's frame, returned in the world frame.

    a, b: ``(..., 3)`` broadcastable. Returns ``(..., 3)`` with the yaw wrapped.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    t = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack(np.broadcast_arrays(x, y, t), axis=-1)


def se2_inverse(a: ArrayLike) -> FloatArray:
    """Inverse pose: ``se2_compose(a, se2_inverse(a))`` is the identity. ``(..., 3)``."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, wrap_angle(-a[..., 2])], axis=-1)


def se2_between(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Relative pose of b seen from a, ``a^-1 (+) b``. ``(..., 3)``."""
    return se2_compose(se2_inverse(a), b)


def se2_compose_jacobians(a: ArrayLike, b: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Jacobians of ``se2_compose(a, b)`` w.r.t. a and b (additive perturbations on [x, y, yaw]).

    a, b: ``(N, 3)``. Returns ``(J_a, J_b)``, each ``(N, 3, 3)``.
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_2d(np.asarray(b, dtype=float))
    a, b = np.broadcast_arrays(a, b)
    n = a.shape[0]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    ja = np.zeros((n, 3, 3))
    ja[:, 0, 0] = 1.0
    ja[:, 1, 1] = 1.0
    ja[:, 2, 2] = 1.0
    ja[:, 0, 2] = -s * b[:, 0] - c * b[:, 1]
    ja[:, 1, 2] = c * b[:, 0] - s * b[:, 1]
    jb = np.zeros((n, 3, 3))
    jb[:, 0, 0] = c
    jb[:, 0, 1] = -s
    jb[:, 1, 0] = s
    jb[:, 1, 1] = c
    jb[:, 2, 2] = 1.0
    return ja, jb


def integrate_odometry(start: ArrayLike, increments: ArrayLike) -> FloatArray:
    """Dead-reckon a trajectory: ``(3,)`` start, ``(T, 3)`` increments (row 0 ignored) -> ``(T, 3)``."""
    u = np.asarray(increments, dtype=float)
    out = np.empty_like(u)
    pose = np.asarray(start, dtype=float).copy()
    out[0] = pose
    for k in range(1, u.shape[0]):
        pose = se2_compose(pose, u[k])
        out[k] = pose
    return out


def relative_increments(poses: ArrayLike) -> FloatArray:
    """Inverse of :func:`integrate_odometry`: ``(T, 3)`` poses -> ``(T, 3)`` increments, row 0 zero."""
    p = np.asarray(poses, dtype=float)
    out = np.zeros_like(p)
    out[1:] = se2_between(p[:-1], p[1:])
    return out


def pose_tangent_to_world(yaw: float) -> FloatArray:
    """``(3, 3)`` map from the body-frame SE(2) tangent to additive world ``[x, y, yaw]``.

    The body-frame tangent is the one of a right perturbation ``p (+) xi`` (GTSAM's ``Pose2.retract``).

    ``d_world = M @ xi`` with ``M = blkdiag(R(yaw), 1)``; its inverse is ``M.T``.
    """
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def world_cov_to_tangent(pose: ArrayLike, cov: ArrayLike) -> FloatArray:
    """Covariance ``(3, 3)`` of additive world ``[x, y, yaw]`` -> the body-frame tangent at ``pose``."""
    m = pose_tangent_to_world(float(np.asarray(pose, dtype=float)[2]))
    c = m.T @ np.asarray(cov, dtype=float) @ m
    return 0.5 * (c + c.T)


def tangent_cov_to_world(pose: ArrayLike, cov: ArrayLike) -> FloatArray:
    """Covariance ``(3, 3)`` in the body-frame tangent at ``pose`` -> additive world ``[x, y, yaw]``."""
    m = pose_tangent_to_world(float(np.asarray(pose, dtype=float)[2]))
    c = m @ np.asarray(cov, dtype=float) @ m.T
    return 0.5 * (c + c.T)


# ----------------------------------------------------------------------------------------------
# Odometry motion model (eq. 12-13)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OdometryNoise:
    """Noise of one odometry increment, as standard deviations that grow with the motion.

    ``kind="increment"``: independent Gaussian noise on ``[dx, dy, dphi]`` of the increment with
    std ``trans_floor + trans_per_m * d`` (m) on dx and dy, and
    ``rot_floor + rot_per_rad * |dphi| + rot_per_m * d`` (rad) on dphi, where d is the
    distance travelled (m).

    ``kind="alpha"``: the Thrun / AMCL differential-drive model (rot1, trans, rot2) with
    ``alphas = (a1, a2, a3, a4)``; as in AMCL these are *variance* coefficients:
    var(rot) = a1 rot^2 + a2 trans^2, var(trans) = a3 trans^2 + a4 (rot1^2 + rot2^2), with
    each rotation folded to its distance from 0 or pi (backward motion is not penalized).
    """

    kind: Literal["increment", "alpha"] = "increment"
    trans_floor: float = 0.002
    trans_per_m: float = 0.05
    rot_floor: float = 0.002
    rot_per_rad: float = 0.05
    rot_per_m: float = 0.02
    alphas: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 0.2)

    def __post_init__(self) -> None:
        if self.kind not in ("increment", "alpha"):
            raise InputError(f"odometry noise kind must be 'increment' or 'alpha', not {self.kind!r}")
        values = (self.trans_floor, self.trans_per_m, self.rot_floor, self.rot_per_rad,
                  self.rot_per_m, *self.alphas)
        if not all(np.isfinite(v) and v >= 0 for v in values):
            raise InputError("odometry noise parameters must be finite and non-negative")
        if len(self.alphas) != 4:
            raise InputError("alphas must have four entries")
        if self.kind == "increment" and (self.trans_floor <= 0 or self.rot_floor <= 0):
            raise InputError("increment noise needs positive floors (a zero covariance is singular)")


def odometry_covariance(increments: ArrayLike, noise: OdometryNoise) -> FloatArray:
    """Covariance of increment noise on ``[dx, dy, dphi]``: ``(..., 3)`` -> ``(..., 3, 3)``.

    For ``kind="alpha"`` the (rot1, trans, rot2) covariance is propagated linearly to the
    increment, with a small floor so the result stays invertible for a robot standing still.
    """
    u = np.asarray(increments, dtype=float)
    d = np.hypot(u[..., 0], u[..., 1])
    cov = np.zeros(u.shape[:-1] + (3, 3))
    if noise.kind == "increment":
        st = noise.trans_floor + noise.trans_per_m * d
        sr = noise.rot_floor + noise.rot_per_rad * np.abs(u[..., 2]) + noise.rot_per_m * d
        cov[..., 0, 0] = st**2
        cov[..., 1, 1] = st**2
        cov[..., 2, 2] = sr**2
        return cov
    rot1, trans, rot2 = increment_to_rtr(u)
    var = np.stack(_rtr_variances(rot1, trans, rot2, noise.alphas), axis=-1)
    jac = rtr_to_increment_jacobian(rot1, trans, rot2)
    cov = np.einsum("...ij,...j,...kj->...ik", jac, var, jac)
    floor = np.diag([1e-6, 1e-6, 1e-6])
    return cov + floor


def _rtr_variances(
    rot1: FloatArray, trans: FloatArray, rot2: FloatArray, alphas: tuple[float, float, float, float]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """AMCL's variances of (rot1, trans, rot2) for the differential model (rad^2, m^2, rad^2).

    As AMCL does, the rotations enter the noise folded to their distance from 0 or pi, so that
    driving backwards (rot1 near pi) is as noisy as driving forwards, not pi^2 times noisier.
    """
    a1, a2, a3, a4 = alphas
    r1 = np.minimum(np.abs(wrap_angle(rot1)), np.abs(wrap_angle(rot1 - np.pi)))
    r2 = np.minimum(np.abs(wrap_angle(rot2)), np.abs(wrap_angle(rot2 - np.pi)))
    return (a1 * r1**2 + a2 * trans**2, a3 * trans**2 + a4 * (r1**2 + r2**2),
            a1 * r2**2 + a2 * trans**2)


def increment_to_rtr(increments: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Split increments ``(..., 3)`` into (rot1 rad, trans m, rot2 rad) of the differential model."""
    u = np.asarray(increments, dtype=float)
    trans = np.hypot(u[..., 0], u[..., 1])
    # Below 1 mm the heading of travel is undefined: AMCL uses rot1 = 0 there.
    rot1 = np.where(trans < 1e-3, 0.0, np.arctan2(u[..., 1], u[..., 0]))
    rot2 = wrap_angle(u[..., 2] - rot1)
    return rot1, trans, rot2


def rtr_to_increment(rot1: ArrayLike, trans: ArrayLike, rot2: ArrayLike) -> FloatArray:
    """(rot1, trans, rot2) -> increment ``[dx, dy, dphi]`` ``(..., 3)``."""
    r1 = np.asarray(rot1, dtype=float)
    t = np.asarray(trans, dtype=float)
    r2 = np.asarray(rot2, dtype=float)
    return np.stack(np.broadcast_arrays(t * np.cos(r1), t * np.sin(r1), wrap_angle(r1 + r2)), -1)


def rtr_to_increment_jacobian(rot1: ArrayLike, trans: ArrayLike, rot2: ArrayLike) -> FloatArray:
    """Jacobian of :func:`rtr_to_increment` w.r.t. (rot1, trans, rot2): ``(..., 3, 3)``."""
    r1 = np.asarray(rot1, dtype=float)
    t = np.asarray(trans, dtype=float)
    r1, t = np.broadcast_arrays(r1, t)
    jac = np.zeros(r1.shape + (3, 3))
    jac[..., 0, 0] = -t * np.sin(r1)
    jac[..., 0, 1] = np.cos(r1)
    jac[..., 1, 0] = t * np.cos(r1)
    jac[..., 1, 1] = np.sin(r1)
    jac[..., 2, 0] = 1.0
    jac[..., 2, 2] = 1.0
    return jac


def motion_predict(poses: ArrayLike, increment: ArrayLike) -> FloatArray:
    """Noise-free motion: ``(N, 3)`` poses, ``(3,)`` or ``(N, 3)`` increment -> ``(N, 3)``."""
    return se2_compose(poses, increment)


def motion_jacobians(poses: ArrayLike, increment: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Jacobians of :func:`motion_predict` w.r.t. the pose and the increment, each ``(N, 3, 3)``."""
    return se2_compose_jacobians(poses, increment)


def sample_motion(
    poses: ArrayLike, increment: ArrayLike, noise: OdometryNoise, rng: np.random.Generator
) -> FloatArray:
    """Draw next poses: ``(N, 3)`` poses and one ``(3,)`` increment -> ``(N, 3)`` new poses."""
    p = np.atleast_2d(np.asarray(poses, dtype=float))
    u = np.asarray(increment, dtype=float)
    n = p.shape[0]
    if noise.kind == "increment":
        std = np.sqrt(np.diagonal(odometry_covariance(u, noise), axis1=-2, axis2=-1))
        noisy = u + rng.standard_normal((n, 3)) * std
    else:
        rot1, trans, rot2 = increment_to_rtr(u)
        std = np.sqrt(np.array(_rtr_variances(rot1, trans, rot2, noise.alphas)))
        e = rng.standard_normal((n, 3)) * std
        noisy = rtr_to_increment(rot1 - e[:, 0], trans - e[:, 1], rot2 - e[:, 2])
    return se2_compose(p, noisy)


def motion_log_density(
    prev: ArrayLike, nxt: ArrayLike, increment: ArrayLike, noise: OdometryNoise
) -> FloatArray:
    """Gaussian log-density of moving from ``prev`` to ``nxt`` given the increment, ``(N,)``.

    Uses the increment-space Gaussian with :func:`odometry_covariance` for both noise kinds.
    """
    u = np.asarray(increment, dtype=float)
    actual = se2_between(prev, nxt)
    r = actual - u
    r[..., 2] = wrap_angle(r[..., 2])
    cov = odometry_covariance(u, noise)
    cov = np.broadcast_to(cov, r.shape[:-1] + (3, 3))
    sol = np.linalg.solve(cov, r[..., None])[..., 0]
    maha = np.einsum("...i,...i->...", r, sol)
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * (maha + logdet + 3 * LOG_2PI)


# ----------------------------------------------------------------------------------------------
# Planar camera (eq. 4-6)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics ``A = [[f, skew, cx], [0, f, cy], [0, 0, 1]]`` (px) and image size (px)."""

    f: float = 400.0
    skew: float = 0.0
    cx: float = 320.0
    cy: float = 240.0
    width: int = 640
    height: int = 480

    def __post_init__(self) -> None:
        if not (np.isfinite(self.f) and self.f > 0):
            raise InputError("focal length f must be positive (px)")
        if not all(np.isfinite(v) for v in (self.skew, self.cx, self.cy)):
            raise InputError("intrinsics must be finite")
        if self.width <= 0 or self.height <= 0:
            raise InputError("image width and height must be positive (px)")

    def matrix(self) -> FloatArray:
        """The 3x3 matrix A of eq. 4."""
        return np.array([[self.f, self.skew, self.cx], [0.0, self.f, self.cy], [0.0, 0.0, 1.0]])


#: Depth (m) below which a point counts as behind or on the camera.
MIN_DEPTH = 0.05


def camera_frame(points: ArrayLike, cameras: ArrayLike, height: ArrayLike) -> FloatArray:
    """World points ``(N, 2)`` (or poses ``(N, 3)``) into camera coordinates ``(N, 3)`` (m).

    cameras: ``(N, 3)`` or ``(3,)`` planar extrinsics; height: camera height above the point (m),
    scalar or ``(N,)``. Columns: X right, Y down, Z along the horizontal optical axis.
    """
    p = np.asarray(points, dtype=float)
    c = np.asarray(cameras, dtype=float)
    dx = p[..., 0] - c[..., 0]
    dy = p[..., 1] - c[..., 1]
    cp, sp = np.cos(c[..., 2]), np.sin(c[..., 2])
    x_cam = sp * dx - cp * dy
    z_cam = cp * dx + sp * dy
    y_cam = np.broadcast_to(np.asarray(height, dtype=float), z_cam.shape)
    return np.stack(np.broadcast_arrays(x_cam, y_cam, z_cam), axis=-1)


def project(
    robot_poses: ArrayLike,
    camera_poses: ArrayLike,
    intrinsics: CameraIntrinsics,
    height: ArrayLike,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Project the robot's detected point into a camera (eq. 4-6).

    robot_poses: ``(N, 3)`` or ``(N, 2)`` (m, rad; yaw is not used: a centroid has no heading).
    camera_poses: ``(N, 3)`` or ``(3,)`` (m, rad). height: camera above the point (m).
    Returns ``pixels (N, 2)`` px, ``depth (N,)`` m along the optical axis, and ``in_view (N,)``:
    in front of the camera and inside the image.
    """
    xyz = camera_frame(robot_poses, camera_poses, height)
    depth = xyz[..., 2]
    pixels = project_camera_points(xyz, intrinsics)
    u, v = pixels[..., 0], pixels[..., 1]
    in_view = (
        (depth > MIN_DEPTH)
        & (u >= 0) & (u < intrinsics.width)
        & (v >= 0) & (v < intrinsics.height)
    )
    return pixels, depth, in_view


def world_points_to_camera(
    points: ArrayLike, camera: ArrayLike, mount_height: float
) -> FloatArray:
    """3-D world points ``(N, 3)`` ``[x, y, z]`` (m, z above the floor) into camera coordinates.

    camera: ``(3,)`` planar extrinsics; mount_height: the camera's height above the floor (m).
    Returns ``(N, 3)`` [X right, Y down, Z along the optical axis] (m), as :func:`camera_frame`
    with the height of the camera above each point, ``Y = mount_height - z``.
    """
    p = np.asarray(points, dtype=float)
    return camera_frame(p[..., :2], camera, mount_height - p[..., 2])


def project_camera_points(points_camera: ArrayLike, intrinsics: CameraIntrinsics) -> FloatArray:
    """Pinhole part of eq. 4: camera coordinates ``(N, 3)`` (m, Z > 0) -> pixels ``(N, 2)`` px.

    The same mapping :func:`project` applies after :func:`camera_frame`; callers clip points
    with ``Z <= MIN_DEPTH`` first (no finite pixel exists for them).
    """
    xyz = np.asarray(points_camera, dtype=float)
    z = xyz[..., 2]
    safe = np.where(np.abs(z) < 1e-9, 1e-9, z)
    u = (intrinsics.f * xyz[..., 0] + intrinsics.skew * xyz[..., 1]) / safe + intrinsics.cx
    v = intrinsics.f * xyz[..., 1] / safe + intrinsics.cy
    return np.stack([u, v], axis=-1)


def project_jacobians(
    robot_poses: ArrayLike,
    camera_poses: ArrayLike,
    intrinsics: CameraIntrinsics,
    height: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Analytic Jacobians of :func:`project` pixels w.r.t. the robot pose and the camera pose.

    Returns ``J_robot (N, 2, 3)`` (the yaw column is zero) and ``J_camera (N, 2, 3)``, px per m
    and px per rad.
    """
    r = np.atleast_2d(np.asarray(robot_poses, dtype=float))
    c = np.atleast_2d(np.asarray(camera_poses, dtype=float))
    # Rows broadcast; the robot's yaw column is dropped first, so shapes differ in width.
    n = max(r.shape[0], c.shape[0])
    r = np.broadcast_to(r[:, :2], (n, 2))
    c = np.broadcast_to(c, (n, 3))
    h = np.broadcast_to(np.asarray(height, dtype=float), (n,))
    dx = r[:, 0] - c[:, 0]
    dy = r[:, 1] - c[:, 1]
    cp, sp = np.cos(c[:, 2]), np.sin(c[:, 2])
    xc = sp * dx - cp * dy
    zc = cp * dx + sp * dy
    zc = np.where(np.abs(zc) < 1e-9, 1e-9, zc)
    f, s = intrinsics.f, intrinsics.skew
    # d(xc)/d(x, y) and d(zc)/d(x, y) for the robot point; the camera gets the negatives.
    dxc = np.stack([sp, -cp], axis=-1)
    dzc = np.stack([cp, sp], axis=-1)
    num_u = f * xc + s * h
    du = (f * dxc * zc[:, None] - num_u[:, None] * dzc) / zc[:, None] ** 2
    dv = -(f * h)[:, None] * dzc / zc[:, None] ** 2
    j_robot = np.zeros((n, 2, 3))
    j_robot[:, 0, :2] = du
    j_robot[:, 1, :2] = dv
    j_cam = np.zeros((n, 2, 3))
    j_cam[:, 0, :2] = -du
    j_cam[:, 1, :2] = -dv
    # Rotating the camera: d(xc)/dphi = zc, d(zc)/dphi = -xc.
    dxc_dphi = zc
    dzc_dphi = -xc
    j_cam[:, 0, 2] = (f * dxc_dphi * zc - num_u * dzc_dphi) / zc**2
    j_cam[:, 1, 2] = -(f * h) * dzc_dphi / zc**2
    return j_robot, j_cam


def backproject(
    pixels: ArrayLike, camera_poses: ArrayLike, intrinsics: CameraIntrinsics, height: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Invert :func:`project`: pixels ``(N, 2)`` -> world points ``(N, 2)`` (m) and depth ``(N,)``.

    The row v fixes the depth (``Z = f h / (v - cy)``), the column u the lateral offset. Pixels
    at or above the principal row have no finite depth and give NaN.
    """
    px = np.asarray(pixels, dtype=float)
    c = np.asarray(camera_poses, dtype=float)
    h = np.asarray(height, dtype=float)
    dv = px[..., 1] - intrinsics.cy
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(dv > 0, intrinsics.f * h / np.where(dv > 0, dv, 1.0), np.nan)
    x_cam = ((px[..., 0] - intrinsics.cx) * depth - intrinsics.skew * h) / intrinsics.f
    cp, sp = np.cos(c[..., 2]), np.sin(c[..., 2])
    x = c[..., 0] + cp * depth + sp * x_cam
    y = c[..., 1] + sp * depth - cp * x_cam
    return np.stack(np.broadcast_arrays(x, y), axis=-1), depth


def pixel_log_likelihood(
    predicted: ArrayLike,
    depth: ArrayLike,
    measured: ArrayLike,
    covariance: ArrayLike,
    intrinsics: CameraIntrinsics | LensIntrinsics,
) -> FloatArray:
    """Log of the 2-D Gaussian pixel likelihood of eq. 16 for N predictions, ``(N,)``.

    predicted: ``(N, 2)`` px; depth: ``(N,)`` m; measured: ``(2,)`` px; covariance ``(2, 2)`` px^2.
    A prediction behind the camera (depth <= MIN_DEPTH) has no meaningful pixel: it gets the
    likelihood of a residual as large as the image itself, so it is very unlikely but finite.
    """
    pred = np.asarray(predicted, dtype=float)
    z = np.asarray(measured, dtype=float)
    cov = np.asarray(covariance, dtype=float)
    r = pred - z
    behind = np.asarray(depth) <= MIN_DEPTH
    if np.any(behind):
        r = np.where(behind[..., None], [float(intrinsics.width), float(intrinsics.height)], r)
    info = np.linalg.inv(cov)
    maha = (r[..., 0] ** 2 * info[0, 0] + 2 * r[..., 0] * r[..., 1] * info[0, 1]
            + r[..., 1] ** 2 * info[1, 1])
    _, logdet = np.linalg.slogdet(cov)
    return -0.5 * maha - 0.5 * logdet - LOG_2PI


def cameras_log_likelihood(
    robot_xy: ArrayLike,
    camera_poses: ArrayLike,
    detections: ArrayLike,
    detected: ArrayLike,
    intrinsics: tuple[CameraIntrinsics, ...],
    heights: ArrayLike,
    covariances: ArrayLike,
) -> FloatArray:
    """Joint log-likelihood of one frame's detections over all cameras (eq. 15), ``(N,)``.

    robot_xy: ``(N, 2|3)``; camera_poses: ``(N, n, 3)`` (one set per particle) or ``(n, 3)``;
    detections: ``(n, 2)`` px; detected: ``(n,)`` bool (cameras that saw nothing contribute 0);
    heights: ``(n,)`` m; covariances: ``(n, 2, 2)`` px^2.
    """
    r = np.asarray(robot_xy, dtype=float)
    cams = np.asarray(camera_poses, dtype=float)
    z = np.asarray(detections, dtype=float)
    seen = np.asarray(detected, dtype=bool)
    h = np.asarray(heights, dtype=float)
    cov = np.asarray(covariances, dtype=float)
    total = np.zeros(r.shape[0])
    for k in np.flatnonzero(seen):
        cam_k = cams[:, k] if cams.ndim == 3 else cams[k]
        px, depth, _ = project(r, cam_k, intrinsics[k], h[k])
        total += pixel_log_likelihood(px, depth, z[k], cov[k], intrinsics[k])
    return total


# ----------------------------------------------------------------------------------------------
# Range sensor (beacons)
# ----------------------------------------------------------------------------------------------


def _antenna_position(robot_poses: FloatArray, antenna: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World x, y ``(N,)`` (m) of an antenna at offset ``(2,)`` (m) in the robot frame."""
    c, s = np.cos(robot_poses[:, 2]), np.sin(robot_poses[:, 2])
    return (robot_poses[:, 0] + c * antenna[0] - s * antenna[1],
            robot_poses[:, 1] + s * antenna[0] + c * antenna[1])


def predict_range(
    robot_poses: ArrayLike,
    beacons: ArrayLike,
    calibration: ArrayLike = (1.0, 0.0),
    antenna: ArrayLike = (0.0, 0.0),
) -> FloatArray:
    """Measured range from the robot's antenna to a beacon: ``scale * distance + offset`` (m).

    robot_poses: ``(N, 3)``; beacons: ``(N, 2)`` or ``(2,)`` (m); calibration ``(N, 2)`` or
    ``(2,)`` = (scale, offset m); antenna: ``(2,)`` offset in the robot frame (m). ``(N,)``.
    """
    r = np.atleast_2d(np.asarray(robot_poses, dtype=float))
    b = np.asarray(beacons, dtype=float)
    cal = np.asarray(calibration, dtype=float)
    ax, ay = _antenna_position(r, np.asarray(antenna, dtype=float))
    dist = np.hypot(ax - b[..., 0], ay - b[..., 1])
    return cal[..., 0] * dist + cal[..., 1]


def range_jacobians(
    robot_poses: ArrayLike,
    beacons: ArrayLike,
    calibration: ArrayLike = (1.0, 0.0),
    antenna: ArrayLike = (0.0, 0.0),
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Jacobians of :func:`predict_range` w.r.t. robot pose ``(N, 3)``, beacon ``(N, 2)`` and
    calibration ``(N, 2)``. Near-zero distances use a unit direction to stay finite."""
    r = np.atleast_2d(np.asarray(robot_poses, dtype=float))
    n = r.shape[0]
    b = np.broadcast_to(np.asarray(beacons, dtype=float), (n, 2))
    cal = np.broadcast_to(np.asarray(calibration, dtype=float), (n, 2))
    ant = np.asarray(antenna, dtype=float)
    c, s = np.cos(r[:, 2]), np.sin(r[:, 2])
    ax, ay = _antenna_position(r, ant)
    ex, ey = ax - b[:, 0], ay - b[:, 1]
    dist = np.hypot(ex, ey)
    safe = np.where(dist < 1e-9, 1.0, dist)
    ux = np.where(dist < 1e-9, 1.0, ex / safe)
    uy = np.where(dist < 1e-9, 0.0, ey / safe)
    scale = cal[:, 0]
    j_robot = np.zeros((n, 3))
    j_robot[:, 0] = scale * ux
    j_robot[:, 1] = scale * uy
    dax_dt = -s * ant[0] - c * ant[1]
    day_dt = c * ant[0] - s * ant[1]
    j_robot[:, 2] = scale * (ux * dax_dt + uy * day_dt)
    j_beacon = -j_robot[:, :2].copy()
    j_cal = np.stack([dist, np.ones(n)], axis=-1)
    return j_robot, j_beacon, j_cal


def laser_range_jacobians(
    robot_poses: ArrayLike,
    mount: ArrayLike,
    bearings: ArrayLike,
    ranges: ArrayLike,
    normals: ArrayLike,
) -> FloatArray:
    """Jacobian of laser ranges w.r.t. the robot pose, for beams ending on planar surfaces.

    A beam from the laser origin o along d = (cos phi, sin phi) meets the plane n . p = c at
    r = (c - n . o) / (n . d), so dr/do = -n / (n . d) and dr/dphi = -r (n . d_perp) / (n . d).
    robot_poses: ``(N, 3)``; mount: ``(3,)`` laser pose in the robot frame; bearings: ``(B,)``
    rad in the laser frame; ranges: ``(N, B)`` m; normals: ``(N, B, 2)`` unit surface normals
    (world frame). Returns ``(N, B, 3)`` in m/m, m/m, m/rad; beams with n . d = 0 get 0.
    """
    p = np.atleast_2d(np.asarray(robot_poses, dtype=float))
    m = np.asarray(mount, dtype=float)
    b = np.asarray(bearings, dtype=float)
    r = np.asarray(ranges, dtype=float)
    n = np.asarray(normals, dtype=float)
    c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
    # Derivative of the laser origin R(theta) m_xy with respect to theta.
    do_dt = np.stack([-s * m[0] - c * m[1], c * m[0] - s * m[1]], axis=-1)[:, None, :]
    phi = p[:, 2:3] + m[2] + b[None, :]
    d = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    d_perp = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    nd = np.einsum("nbi,nbi->nb", n, d)
    safe = np.where(np.abs(nd) < 1e-12, np.inf, nd)
    jac = np.empty(r.shape + (3,))
    jac[..., :2] = -n / safe[..., None]
    jac[..., 2] = (-np.einsum("nbi,nbi->nb", n, np.broadcast_to(do_dt, n.shape))
                   - r * np.einsum("nbi,nbi->nb", n, d_perp)) / safe
    return jac


def range_log_likelihood(predicted: ArrayLike, measured: float, sigma: float) -> FloatArray:
    """Gaussian log-likelihood of a measured range (m) given predictions ``(N,)``, std sigma (m)."""
    r = (np.asarray(predicted, dtype=float) - measured) / sigma
    return -0.5 * r**2 - np.log(sigma) - 0.5 * LOG_2PI


# ----------------------------------------------------------------------------------------------
# Joint state layout
# ----------------------------------------------------------------------------------------------
#
# The layout (robot, cameras, beacons, range calibration, the calibration states and the
# bound's bump segments) is declared once in :mod:`slacbench.core.layout`; it is re-exported
# here, where the models that fill its blocks live.

# ----------------------------------------------------------------------------------------------
# 6-DOF cameras with lens distortion
# ----------------------------------------------------------------------------------------------
#
# A camera is an SE(3) pose in the world, the 6-vector ``[x, y, z, roll, pitch, yaw]`` (m, rad):
# its centre (z above the floor) and the world-from-body rotation
# ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF's rpy, GTSAM's ``Rot3.Ypr(yaw, pitch, roll)``) of a
# camera body frame with x forward along the optical axis, y left and z up (REP-103). Positive
# pitch looks down, roll turns the image about the optical axis. The optical frame is the
# planar model's (X right, Y down, Z forward), ``optical = OPTICAL_FROM_BODY @ body``, so a camera
# with zero roll and pitch at ``z = h + point_height`` is the planar camera ``[x, y, yaw]`` at
# height h above the detected point, pixel for pixel.
#
# The tangent of a camera pose is GTSAM's ``Pose3`` one: ``xi = [w, v]`` (rad, m), rotation first,
# a right perturbation in the body frame, ``T (+) xi = T Exp(xi)`` (``Pose3.retract``). To first
# order the rotation becomes ``R Exp(w)`` and the centre ``c + R v``. Jacobians with respect to a
# camera are with respect to this tangent; :func:`camera6_params_to_tangent` chains them to the
# Euler-angle vector, :func:`camera6_tangent_to_params` carries covariances back.
#
# Lenses follow OpenCV: undistorted normalized coordinates ``(x, y) = (X / Z, Y / Z)`` become
# ``x' = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`` and
# ``y' = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y``, then
# ``u = fx x' + skew y' + cx``, ``v = fy y' + cy`` (px).

#: Rotation from a camera's body frame (x forward, y left, z up) to its optical frame
#: (X right, Y down, Z forward).
OPTICAL_FROM_BODY = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
OPTICAL_FROM_BODY.setflags(write=False)


#: Largest magnitude of a distortion coefficient a lens may have (real ones are of order 1).
MAX_DISTORTION_COEFFICIENT = 1e4


def _check_lens_number(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise InputError(f"lens intrinsics: {name} must be a number, got {value!r}")
    if not np.isfinite(value):
        raise InputError(f"lens intrinsics: {name} must be finite, got {value!r}")


@dataclass(frozen=True)
class LensIntrinsics:
    """Intrinsics of a real lens, as an intrinsic (chessboard) calibration gives them.

    Pinhole ``K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`` (px), the image size (px) and
    OpenCV's distortion coefficients ``k1, k2, p1, p2, k3`` (dimensionless; all zero: none).
    The distortion must not fold back inside the image: a radial polynomial that stops growing
    before the image's border leaves pixels that no direction reaches (and maps two directions
    to one pixel), which no lens does.
    """

    fx: float = 400.0
    fy: float = 400.0
    cx: float = 320.0
    cy: float = 240.0
    skew: float = 0.0
    width: int = 640
    height: int = 480
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3"):
            _check_lens_number(name, getattr(self, name))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise InputError(f"lens intrinsics: {name} must be positive (px), "
                                 f"got {getattr(self, name)!r}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
                raise InputError(f"lens intrinsics: {name} must be a positive integer (px), got {value!r}")
        for name in ("k1", "k2", "p1", "p2", "k3"):
            # A calibration's coefficients are of order 1; past this the polynomial overflows.
            if abs(getattr(self, name)) > MAX_DISTORTION_COEFFICIENT:
                raise InputError(f"lens intrinsics: {name} = {getattr(self, name):g} is no lens's "
                                 f"distortion (|{name}| <= {MAX_DISTORTION_COEFFICIENT:g})")
        # Every pixel of the image border must be the image of a direction; then so is the inside.
        edge = np.linspace(0.0, 1.0, 17)
        border = np.concatenate([np.stack([edge * self.width, np.zeros(17)], -1),
                                 np.stack([edge * self.width, np.full(17, float(self.height))], -1),
                                 np.stack([np.zeros(17), edge * self.height], -1),
                                 np.stack([np.full(17, float(self.width)), edge * self.height], -1)])
        coefficients = (f"distortion (k1, k2, p1, p2, k3) = ({self.k1:g}, {self.k2:g}, {self.p1:g}, "
                        f"{self.p2:g}, {self.k3:g})")
        directions = undistort_pixels(border, self)
        unreached = np.isnan(directions).any(axis=-1)
        if unreached.any():
            u, v = border[np.argmax(unreached)]
            raise InputError(f"lens intrinsics: {coefficients} folds back inside the image: no "
                             f"direction reaches pixel ({u:g}, {v:g})")
        # Nor may the map fold inside the border (the tangential terms can bend it over where
        # the radial growth nearly stalls): its Jacobian stays positive on the imaged disc.
        radius = np.linspace(0.0, float(np.hypot(*directions.T).max()), 48)[:, None]
        angle = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)[None, :]
        j00, j01, j11 = _distort_jacobian(radius * np.cos(angle), radius * np.sin(angle),
                                          _lens_arrays(self, None))
        folded = j00 * j11 - j01 * j01 <= 0
        if folded.any():
            where = float(np.broadcast_to(radius, folded.shape)[folded].min())
            raise InputError(f"lens intrinsics: {coefficients} folds back inside the image at "
                             f"normalized radius {where:.4g}")

    @classmethod
    def from_pinhole(cls, intrinsics: CameraIntrinsics, k1: float = 0.0, k2: float = 0.0,
                     p1: float = 0.0, p2: float = 0.0, k3: float = 0.0) -> LensIntrinsics:
        """The planar model's intrinsics (``fx = fy = f``) with the given distortion."""
        return cls(fx=intrinsics.f, fy=intrinsics.f, cx=intrinsics.cx, cy=intrinsics.cy,
                   skew=intrinsics.skew, width=intrinsics.width, height=intrinsics.height,
                   k1=k1, k2=k2, p1=p1, p2=p2, k3=k3)

    def matrix(self) -> FloatArray:
        """The 3x3 pinhole matrix K (px)."""
        return np.array([[self.fx, self.skew, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def distortion(self) -> FloatArray:
        """OpenCV's distortion vector ``(5,)``: ``k1, k2, p1, p2, k3``."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    def fold_radius(self) -> float:
        """Undistorted normalized radius where the radial distortion stops growing (inf: never).

        The first positive root of ``d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)] = 0``; directions
        beyond it are not imaged (their distorted pixel would be a ghost of a nearer direction).
        """
        return _fold_radius(float(self.k1), float(self.k2), float(self.k3))

    def pixel_to_distorted(self, pixels: ArrayLike) -> FloatArray:
        """Pixels ``(..., 2)`` px -> distorted normalized coordinates ``(..., 2)`` (K inverted)."""
        px = np.asarray(pixels, dtype=float)
        y = (px[..., 1] - self.cy) / self.fy
        x = (px[..., 0] - self.cx - self.skew * y) / self.fx
        return np.stack([x, y], axis=-1)


@functools.lru_cache(maxsize=1024)
def _fold_radius(k1: float, k2: float, k3: float) -> float:
    """:meth:`LensIntrinsics.fold_radius` of the radial coefficients, computed once per set:
    every projection through a lens asks for it, and the polynomial's roots cost more than the
    projection of a few points."""
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0])
    real = roots[(np.abs(roots.imag) <= 1e-9 * np.maximum(1.0, np.abs(roots.real)))
                 & (roots.real > 0)].real
    return float(np.sqrt(real.min())) if real.size else float("inf")


#: One lens for every camera, or one per camera.
Lenses = LensIntrinsics | tuple[LensIntrinsics, ...]


@dataclass(frozen=True)
class _LensArrays:
    """Lens parameters as arrays that broadcast against a camera axis (``(C,)``) or scalars."""

    fx: FloatArray
    fy: FloatArray
    cx: FloatArray
    cy: FloatArray
    skew: FloatArray
    k1: FloatArray
    k2: FloatArray
    p1: FloatArray
    p2: FloatArray
    k3: FloatArray
    width: FloatArray
    height: FloatArray
    fold: FloatArray


def _lens_arrays(intrinsics: Lenses, n_cameras: int | None) -> _LensArrays:
    """One lens for every camera (scalars), or one per camera along the camera axis ``(C,)``."""
    if isinstance(intrinsics, LensIntrinsics):
        lenses: tuple[LensIntrinsics, ...] = (intrinsics,)
    elif isinstance(intrinsics, tuple | list) and all(isinstance(x, LensIntrinsics) for x in intrinsics):
        lenses = tuple(intrinsics)
    else:
        raise TypeError(f"6-DOF cameras need LensIntrinsics or a tuple of them, got {intrinsics!r}")
    # Callers build lenses and cameras from one validated rig: a mismatch is a bug, not input.
    if not isinstance(intrinsics, LensIntrinsics) and len(lenses) != n_cameras:
        raise ValueError(f"got {len(lenses)} lens intrinsics for {n_cameras} cameras")
    names = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3", "width", "height")
    values = {name: np.array([float(getattr(lens, name)) for lens in lenses]) for name in names}
    values["fold"] = np.array([lens.fold_radius() for lens in lenses])
    if isinstance(intrinsics, LensIntrinsics):
        values = {name: v[0] for name, v in values.items()}
    return _LensArrays(**values)


def _distort(x: FloatArray, y: FloatArray, lens: _LensArrays) -> tuple[FloatArray, FloatArray]:
    """OpenCV's distortion of undistorted normalized ``x, y`` (any shape): distorted ``x', y'``."""
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    radial = 1.0 + r2 * (lens.k1 + r2 * (lens.k2 + r2 * lens.k3))
    return (x * radial + 2.0 * lens.p1 * xy + lens.p2 * (r2 + 2.0 * xx),
            y * radial + lens.p1 * (r2 + 2.0 * yy) + 2.0 * lens.p2 * xy)


def _distort_jacobian(x: FloatArray, y: FloatArray, lens: _LensArrays
                      ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Entries ``d x'/d x``, ``d x'/d y`` (= ``d y'/d x``) and ``d y'/d y`` of :func:`_distort`."""
    xx, yy = x * x, y * y
    r2 = xx + yy
    radial = 1.0 + r2 * (lens.k1 + r2 * (lens.k2 + r2 * lens.k3))
    growth = 2.0 * (lens.k1 + r2 * (2.0 * lens.k2 + 3.0 * r2 * lens.k3))  # 2 d radial / d r^2
    cross = x * y * growth + 2.0 * lens.p1 * x + 2.0 * lens.p2 * y
    return (radial + xx * growth + 2.0 * lens.p1 * y + 6.0 * lens.p2 * x, cross,
            radial + yy * growth + 6.0 * lens.p1 * y + 2.0 * lens.p2 * x)


#: Safeguarded Newton iterations on the radial distortion; bisection alone needs about 55.
_RADIAL_ITERATIONS = 80
#: Damped Newton iterations adding the tangential terms to the radial solution, and the
#: halvings of one step; a few iterations suffice for every lens but near-stalled ones.
_UNDISTORT_ITERATIONS = 30
_STEP_HALVINGS = 30


def _radial(r: FloatArray, lens: _LensArrays) -> tuple[FloatArray, FloatArray]:
    """Distorted radius ``r (1 + k1 r^2 + k2 r^4 + k3 r^6)`` and its derivative in r."""
    s = r * r
    return (r * (1.0 + s * (lens.k1 + s * (lens.k2 + s * lens.k3))),
            1.0 + s * (3.0 * lens.k1 + s * (5.0 * lens.k2 + 7.0 * s * lens.k3)))


def _radial_inverse(rd: FloatArray, lens: _LensArrays) -> FloatArray:
    """Undistorted radius whose radial image is ``rd`` (>= 0), on [0, fold]; the fold radius
    where ``rd`` lies beyond what the lens reaches. Newton's steps inside a shrinking bracket,
    bisection where a step leaves it, so it converges for every lens."""
    fold = np.broadcast_to(lens.fold, rd.shape)
    unbounded = ~np.isfinite(fold)
    hi = np.where(unbounded, np.maximum(2.0 * rd, 1.0), fold)
    # Without a fold the radial image grows without bound: doubling brackets every radius.
    for _ in range(64):
        short = unbounded & (_radial(hi, lens)[0] < rd)
        if not short.any():
            break
        hi = np.where(short, 2.0 * hi, hi)
    lo = np.zeros_like(hi)
    r = np.clip(rd, lo, hi)
    for _ in range(_RADIAL_ITERATIONS):
        f, df = _radial(r, lens)
        f = f - rd
        lo = np.where(f <= 0, r, lo)
        hi = np.where(f >= 0, r, hi)
        newton = r - f / df
        step = np.where((newton > lo) & (newton < hi), newton, 0.5 * (lo + hi))
        done = not np.any(np.abs(step - r) > 1e-15 * (1.0 + r))
        r = step
        if done:
            break
    return r


def _undistort(xd: FloatArray, yd: FloatArray, lens: _LensArrays) -> tuple[FloatArray, FloatArray]:
    """Invert :func:`_distort`: undistorted ``x, y``, NaN where no direction inside the fold
    radius has that distorted image. The radial terms are inverted first (one-dimensional and
    monotonic up to the fold), damped Newton steps on the whole map then add the tangential ones."""
    # Pixels far outside any image (a point behind the camera) may overflow; they end as NaN.
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        rd = np.hypot(xd, yd)
        r = _radial_inverse(rd, lens)
        scale = np.where(rd > 0, r / np.where(rd > 0, rd, 1.0), 1.0)
        x, y = xd * scale, yd * scale

        def residual(x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            fx, fy = _distort(x, y, lens)
            return fx - xd, fy - yd, np.hypot(fx - xd, fy - yd)

        def inside_fold(x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
            # Iterates stay inside the fold circle, where the map is one-to-one.
            radius = np.hypot(x, y)
            shrink = np.where(radius > lens.fold, lens.fold / radius, 1.0)
            return x * shrink, y * shrink

        ex, ey, error = residual(x, y)
        for _ in range(_UNDISTORT_ITERATIONS):
            open_ = error > 1e-15
            if not open_.any():
                break
            j00, j01, j11 = _distort_jacobian(x, y, lens)
            det = j00 * j11 - j01 * j01
            dx = (j11 * ex - j01 * ey) / det
            dy = (j00 * ey - j01 * ex) / det
            # Where the full step does not reduce the residual (a lens whose radial growth
            # nearly stalls bends the map strongly), halve it until it does.
            t = np.ones_like(error)
            for _ in range(_STEP_HALVINGS):
                xn, yn = inside_fold(x - t * dx, y - t * dy)
                exn, eyn, errn = residual(xn, yn)
                worse = open_ & ~(errn < error)
                if not worse.any():
                    break
                t = np.where(worse, 0.5 * t, t)
            better = open_ & ~worse
            x, y = np.where(better, xn, x), np.where(better, yn, y)
            ex, ey = np.where(better, exn, ex), np.where(better, eyn, ey)
            error = np.where(better, errn, error)
        ok = (error <= 1e-12) & (np.hypot(x, y) <= lens.fold)
    return np.where(ok, x, np.nan), np.where(ok, y, np.nan)


def distort_normalized(normalized: ArrayLike, intrinsics: LensIntrinsics) -> FloatArray:
    """Undistorted normalized coordinates ``(..., 2)`` -> distorted ones ``(..., 2)`` (OpenCV)."""
    n = np.asarray(normalized, dtype=float)
    return np.stack(_distort(n[..., 0], n[..., 1], _lens_arrays(intrinsics, None)), axis=-1)


def undistort_pixels(pixels: ArrayLike, intrinsics: LensIntrinsics) -> FloatArray:
    """Pixels ``(..., 2)`` px -> undistorted normalized coordinates ``(..., 2)`` (``X/Z, Y/Z``).

    The inverse of the lens model to rounding (about 1e-15); a pixel that no direction inside the
    lens's fold radius reaches gives NaN.
    """
    d = intrinsics.pixel_to_distorted(pixels)
    return np.stack(_undistort(d[..., 0], d[..., 1], _lens_arrays(intrinsics, None)), axis=-1)


def project_lens_points(points_camera: ArrayLike, intrinsics: LensIntrinsics) -> FloatArray:
    """Optical-frame points ``(..., 3)`` (m, Z > 0) -> pixels ``(..., 2)`` through the lens.

    The 6-DOF counterpart of :func:`project_camera_points`, distortion included; callers clip
    points with ``Z <= MIN_DEPTH`` first.
    """
    p = np.asarray(points_camera, dtype=float)
    return _lens_pixels(p, _lens_arrays(intrinsics, None))[0]


def _normalized(optical: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Undistorted normalized ``X / Z``, ``Y / Z`` and ``1 / Z`` of optical points ``(..., 3)``."""
    z = optical[..., 2]
    inv_z = 1.0 / np.where(np.abs(z) < 1e-9, 1e-9, z)
    return optical[..., 0] * inv_z, optical[..., 1] * inv_z, inv_z


def _lens_pixels(optical: FloatArray, lens: _LensArrays) -> tuple[FloatArray, FloatArray]:
    """Optical points ``(..., 3)`` -> pixels ``(..., 2)`` and undistorted normalized radius."""
    x, y, _ = _normalized(optical)
    xd, yd = _distort(x, y, lens)
    pixels = np.stack([lens.fx * xd + lens.skew * yd + lens.cx, lens.fy * yd + lens.cy], axis=-1)
    return pixels, np.hypot(x, y)


def _lens_pixel_jacobian(optical: FloatArray, lens: _LensArrays) -> FloatArray:
    """``d pixel / d optical`` ``(..., 2, 3)`` of :func:`_lens_pixels`."""
    x, y, inv_z = _normalized(optical)
    j00, j01, j11 = _distort_jacobian(x, y, lens)
    # d pixel / d normalized = K[:2, :2] @ d distorted / d normalized.
    a00 = (lens.fx * j00 + lens.skew * j01) * inv_z
    a01 = (lens.fx * j01 + lens.skew * j11) * inv_z
    a10 = lens.fy * j01 * inv_z
    a11 = lens.fy * j11 * inv_z
    rows = [[a00, a01, -(a00 * x + a01 * y)], [a10, a11, -(a10 * x + a11 * y)]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def rotation_from_euler(rpy: ArrayLike) -> FloatArray:
    """``[roll, pitch, yaw]`` ``(..., 3)`` rad -> ``R = Rz(yaw) Ry(pitch) Rx(roll)`` ``(..., 3, 3)``."""
    a = np.asarray(rpy, dtype=float)
    cr, sr = np.cos(a[..., 0]), np.sin(a[..., 0])
    cp, sp = np.cos(a[..., 1]), np.sin(a[..., 1])
    cy, sy = np.cos(a[..., 2]), np.sin(a[..., 2])
    rows = [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]
    return np.stack([np.stack(row, axis=-1) for row in rows], axis=-2)


def euler_from_rotation(rotation: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` -> ``[roll, pitch, yaw]`` ``(..., 3)`` rad.

    Pitch in [-pi/2, pi/2], roll and yaw in (-pi, pi]. At pitch +-pi/2 (a camera looking
    straight down or up) only roll -+ yaw is defined: roll is set to 0 there.
    """
    r = np.asarray(rotation, dtype=float)
    cos_pitch = np.hypot(r[..., 0, 0], r[..., 1, 0])
    pitch = np.arctan2(-r[..., 2, 0], cos_pitch)
    locked = cos_pitch < 1e-10
    roll = np.where(locked, 0.0, np.arctan2(r[..., 2, 1], r[..., 2, 2]))
    yaw = np.where(locked, np.arctan2(-r[..., 0, 1], r[..., 1, 1]),
                   np.arctan2(r[..., 1, 0], r[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def _hat(w: FloatArray) -> FloatArray:
    """Skew-symmetric matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``hat(a) b = a x b``."""
    out = np.zeros(w.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -w[..., 2], w[..., 1]
    out[..., 1, 0], out[..., 1, 2] = w[..., 2], -w[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -w[..., 1], w[..., 0]
    return out


def _so3_coefficients(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``sin(t)/t``, ``(1 - cos t)/t^2`` and ``(t - sin t)/t^3``, by their series near 0."""
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / t**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / t**3)
    return a, b, c


def so3_exp(rotation_vector: ArrayLike) -> FloatArray:
    """Rodrigues' formula: rotation vectors ``(..., 3)`` rad -> rotation matrices ``(..., 3, 3)``."""
    w = np.asarray(rotation_vector, dtype=float)
    a, b, _ = _so3_coefficients(np.linalg.norm(w, axis=-1))
    k = _hat(w)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rotation: ArrayLike) -> FloatArray:
    """Rotation matrices ``(..., 3, 3)`` -> rotation vectors ``(..., 3)`` rad, angle in [0, pi].

    Near pi the axis comes from the symmetric part, where the antisymmetric one vanishes.
    """
    r = np.asarray(rotation, dtype=float)
    w = 0.5 * np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                        r[..., 1, 0] - r[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(w, axis=-1)
    cos = 0.5 * (np.trace(r, axis1=-2, axis2=-1) - 1.0)
    theta = np.arctan2(sin, cos)
    ratio = np.where(sin > 1e-12, theta / np.where(sin > 1e-12, sin, 1.0), 1.0 + theta**2 / 6.0)
    general = w * ratio[..., None]
    # (R + R^T)/2 = cos I + (1 - cos) a a^T; its largest diagonal entry gives a well-scaled axis.
    outer = (0.5 * (r + np.swapaxes(r, -1, -2)) - cos[..., None, None] * np.eye(3)) / (
        1.0 - np.minimum(cos, 0.0))[..., None, None]
    i = np.argmax(np.diagonal(outer, axis1=-2, axis2=-1), axis=-1)
    column = np.take_along_axis(outer, i[..., None, None], axis=-1)[..., 0]
    # the symmetric part's axis is only used near pi; elsewhere its column may be zero
    norm = np.linalg.norm(column, axis=-1, keepdims=True)
    axis = column / np.where(norm > 0.0, norm, 1.0)
    axis = np.where(np.sum(axis * w, axis=-1, keepdims=True) < 0, -axis, axis)
    return np.where((cos < -0.9)[..., None], axis * theta[..., None], general)


def camera6_rotations(cameras6: ArrayLike) -> FloatArray:
    """World-from-body rotations ``(..., 3, 3)`` of cameras ``(..., 6)``."""
    return rotation_from_euler(np.asarray(cameras6, dtype=float)[..., 3:6])


def camera6_retract(cameras6: ArrayLike, tangent: ArrayLike) -> FloatArray:
    """GTSAM's ``Pose3.retract``: cameras ``(..., 6)`` moved by ``T Exp(xi)``, ``xi = [w, v]``
    ``(..., 6)`` (rad, m) in the body frame. Returns ``(..., 6)`` ``[x, y, z, roll, pitch, yaw]``."""
    c = np.asarray(cameras6, dtype=float)
    xi = np.asarray(tangent, dtype=float)
    w, v = xi[..., :3], xi[..., 3:]
    rot = camera6_rotations(c)
    _, b, cc = _so3_coefficients(np.linalg.norm(w, axis=-1))
    k = _hat(w)
    left_jacobian = np.eye(3) + b[..., None, None] * k + cc[..., None, None] * (k @ k)
    centre = c[..., :3] + (rot @ (left_jacobian @ v[..., None]))[..., 0]
    rpy = euler_from_rotation(rot @ so3_exp(w))
    return np.concatenate(np.broadcast_arrays(centre, rpy), axis=-1)


def camera6_local(cameras6: ArrayLike, others: ArrayLike) -> FloatArray:
    """GTSAM's ``Pose3.localCoordinates``: the tangent ``(..., 6)`` ``[w, v]`` with
    ``camera6_retract(cameras6, xi) == others`` (poses ``(..., 6)``)."""
    a = np.asarray(cameras6, dtype=float)
    b = np.asarray(others, dtype=float)
    ra, rb = camera6_rotations(a), camera6_rotations(b)
    ra_t = np.swapaxes(ra, -1, -2)
    w = so3_log(ra_t @ rb)
    t = (ra_t @ (b[..., :3] - a[..., :3])[..., None])[..., 0]
    theta = np.linalg.norm(w, axis=-1)
    a_coef, b_coef, _ = _so3_coefficients(theta)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    # Inverse of the left Jacobian: I - hat/2 + (1 - t sin t / (2 (1 - cos t))) / t^2 hat^2.
    d = np.where(small, 1.0 / 12.0 + theta**2 / 720.0,
                 (1.0 - a_coef / (2.0 * b_coef)) / safe**2)
    k = _hat(w)
    inverse_left = np.eye(3) - 0.5 * k + d[..., None, None] * (k @ k)
    v = (inverse_left @ t[..., None])[..., 0]
    return np.concatenate(np.broadcast_arrays(w, v), axis=-1)


def camera6_retract_jacobian(tangent: ArrayLike) -> FloatArray:
    """The right Jacobian ``(..., 6, 6)`` of SE(3) at tangents ``xi = [w, v]`` ``(..., 6)``
    (rad, m): ``T Exp(xi + d) = T Exp(xi) Exp(J d)`` to first order in ``d``, so
    ``camera6_local(camera6_retract(c, xi), camera6_retract(c, xi + d)) = J @ d``
    (GTSAM's ``Pose3.ExpmapDerivative``).

    In the ``[w, v]`` order it is ``[[Jr(w), 0], [Q(-v, -w), Jr(w)]]``, Jr the right Jacobian of
    SO(3) and Q Barfoot's coupling term (State Estimation for Robotics, eq. 7.86); near
    ``|w| = 0`` its coefficients come from their series.
    """
    xi = np.asarray(tangent, dtype=float)
    w, v = -xi[..., :3], -xi[..., 3:]
    theta = np.linalg.norm(w, axis=-1)
    _, b, c = _so3_coefficients(theta)
    ww, vv = _hat(w), _hat(v)
    rot = np.eye(3) + b[..., None, None] * ww + c[..., None, None] * (ww @ ww)
    small = theta < 1e-2
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    q2 = np.where(small, 1.0 / 24.0 - t2 / 720.0, (t2 + 2.0 * np.cos(t) - 2.0) / (2.0 * t**4))
    q3 = np.where(small, 1.0 / 120.0 - t2 / 2520.0,
                  (2.0 * t - 3.0 * np.sin(t) + t * np.cos(t)) / (2.0 * t**5))
    wv, vw, wvw = ww @ vv, vv @ ww, ww @ vv @ ww
    coupling = (0.5 * vv + c[..., None, None] * (wv + vw + wvw)
                + q2[..., None, None] * (ww @ wv + vw @ ww - 3.0 * wvw)
                + q3[..., None, None] * (wvw @ ww + ww @ wvw))
    out = np.zeros(xi.shape[:-1] + (6, 6))
    out[..., :3, :3] = out[..., 3:, 3:] = rot
    out[..., 3:, :3] = coupling
    return out


def _euler_rate_matrix(cameras6: FloatArray) -> FloatArray:
    """``W (..., 3, 3)`` with body angular rate ``w = W d[roll, pitch, yaw]``."""
    roll, pitch = cameras6[..., 3], cameras6[..., 4]
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    out = np.zeros(roll.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 0, 2] = -sp
    out[..., 1, 1] = cr
    out[..., 1, 2] = sr * cp
    out[..., 2, 1] = -sr
    out[..., 2, 2] = cr * cp
    return out


def camera6_params_to_tangent(cameras6: ArrayLike) -> FloatArray:
    """``(..., 6, 6)`` map of additive ``d[x, y, z, roll, pitch, yaw]`` to the tangent ``[w, v]``.

    ``J_params = J_tangent @ camera6_params_to_tangent(c)`` turns a Jacobian with respect to the
    tangent into one with respect to the Euler-angle vector. Defined at every pitch.
    """
    c = np.asarray(cameras6, dtype=float)
    out = np.zeros(c.shape[:-1] + (6, 6))
    out[..., :3, 3:] = _euler_rate_matrix(c)
    out[..., 3:, :3] = np.swapaxes(camera6_rotations(c), -1, -2)
    return out


def camera6_tangent_to_params(cameras6: ArrayLike) -> FloatArray:
    """``(..., 6, 6)`` map of the tangent ``[w, v]`` to additive ``d[x, y, z, roll, pitch, yaw]``.

    The inverse of :func:`camera6_params_to_tangent`, e.g. a tangent covariance ``S`` becomes
    ``M S M^T`` over the Euler-angle vector. Infinite at pitch +-pi/2 (Euler angles' gimbal lock).
    """
    c = np.asarray(cameras6, dtype=float)
    roll, pitch = c[..., 3], c[..., 4]
    cr, sr = np.cos(roll), np.sin(roll)
    with np.errstate(divide="ignore"):
        sec = 1.0 / np.cos(pitch)
    tp = np.sin(pitch) * sec
    out = np.zeros(c.shape[:-1] + (6, 6))
    out[..., :3, 3:] = camera6_rotations(c)
    out[..., 3, 0] = 1.0
    out[..., 3, 1] = sr * tp
    out[..., 3, 2] = cr * tp
    out[..., 4, 1] = cr
    out[..., 4, 2] = -sr
    out[..., 5, 1] = sr * sec
    out[..., 5, 2] = cr * sec
    return out


def camera6_world_from_optical(cameras6: ArrayLike) -> FloatArray:
    """Homogeneous world-from-optical transforms ``(..., 4, 4)`` of cameras ``(..., 6)`` (m).

    The ``Pose3`` of GTSAM's ``PinholeCamera`` (whose ``Cal3DS2`` is this lens model without
    k3) and the inverse of OpenCV's extrinsics ``[R | t]``. Its right-perturbation tangent is the
    body one turned into the optical frame: ``xi_optical = blkdiag(F, F) @ xi_body`` with
    ``F = OPTICAL_FROM_BODY``.
    """
    c = np.asarray(cameras6, dtype=float)
    out = np.zeros(c.shape[:-1] + (4, 4))
    out[..., :3, :3] = camera6_rotations(c) @ OPTICAL_FROM_BODY.T
    out[..., :3, 3] = c[..., :3]
    out[..., 3, 3] = 1.0
    return out


def _camera6_body(points: FloatArray, cameras6: FloatArray) -> tuple[FloatArray, FloatArray]:
    """World points ``(..., 3)`` into camera bodies ``(..., 3)`` (m), with the rotations."""
    rot = camera6_rotations(cameras6)
    d = points - cameras6[..., :3]
    # body = R^T d, written out: batched 3x3 products are slow in numpy.
    body = d[..., 0:1] * rot[..., 0, :] + d[..., 1:2] * rot[..., 1, :] + d[..., 2:3] * rot[..., 2, :]
    return body, rot


def camera6_frame(points: ArrayLike, cameras6: ArrayLike) -> FloatArray:
    """World points ``(..., 3)`` ``[x, y, z]`` (m, z above the floor) into the optical frames of
    cameras ``(..., 6)`` (broadcast): ``(..., 3)`` [X right, Y down, Z along the optical axis]."""
    body, _ = _camera6_body(np.asarray(points, dtype=float), np.asarray(cameras6, dtype=float))
    return _optical_from_body(body)


def _optical_from_body(body: FloatArray) -> FloatArray:
    """``OPTICAL_FROM_BODY @ body`` for points ``(..., 3)``: X = -y, Y = -z, Z = x."""
    return np.stack([-body[..., 1], -body[..., 2], body[..., 0]], axis=-1)


def _project6_setup(robot_poses: ArrayLike, cameras6: ArrayLike, point_height: ArrayLike
                    ) -> tuple[FloatArray, FloatArray]:
    """Robot points ``(N, 1, 3)`` and cameras ``(1 | N, C, 6)`` of :func:`project6`."""
    r = np.atleast_2d(np.asarray(robot_poses, dtype=float))
    c = np.asarray(cameras6, dtype=float)
    if c.ndim == 1:
        c = c[None]
    if c.ndim == 2:
        c = c[None]
    if r.ndim != 2 or r.shape[1] not in (2, 3) or c.ndim != 3 or c.shape[-1] != 6:
        raise ValueError(f"project6 needs robot poses (N, 3) and cameras (C, 6) or (N, C, 6), got "
                         f"{np.shape(robot_poses)} and {np.shape(cameras6)}")
    h = np.broadcast_to(np.asarray(point_height, dtype=float), r.shape[:1])
    points = np.stack([r[:, 0], r[:, 1], h], axis=-1)[:, None, :]
    return points, c


def _project6_pixels(robot_poses: ArrayLike, cameras6: ArrayLike, intrinsics: Lenses,
                     point_height: ArrayLike
                     ) -> tuple[FloatArray, FloatArray, FloatArray, _LensArrays]:
    """:func:`project6`'s pixels ``(N, C, 2)``, depth ``(N, C)`` and undistorted normalized
    radius ``(N, C)`` (same arguments), with the lens arrays."""
    points, c = _project6_setup(robot_poses, cameras6, point_height)
    lens = _lens_arrays(intrinsics, c.shape[1])
    optical = camera6_frame(points, c)
    pixels, radius = _lens_pixels(optical, lens)
    return pixels, optical[..., 2], radius, lens


def project6(
    robot_poses: ArrayLike,
    cameras6: ArrayLike,
    intrinsics: Lenses,
    point_height: ArrayLike,
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Project the robot's detected point through 6-DOF cameras with distorting lenses.

    robot_poses: ``(N, 3)`` (or ``(3,)``: N = 1) planar poses (m, rad; the yaw is not used);
    cameras6: ``(C, 6)`` (or ``(6,)``: C = 1), or ``(N, C, 6)`` one set per particle, each
    ``[x, y, z, roll, pitch, yaw]`` (m, rad); intrinsics: one lens for all cameras or one per
    camera; point_height: the detected point's height above the floor (m), scalar or ``(N,)``.
    Returns ``pixels (N, C, 2)`` px, ``depth (N, C)`` m along the optical axis and
    ``in_view (N, C)``: in front of the camera, inside the lens's fold radius and the image.
    """
    pixels, depth, radius, lens = _project6_pixels(robot_poses, cameras6, intrinsics, point_height)
    u, v = pixels[..., 0], pixels[..., 1]
    in_view = ((depth > MIN_DEPTH) & (radius <= lens.fold)
               & (u >= 0) & (u < lens.width) & (v >= 0) & (v < lens.height))
    return pixels, depth, in_view


def project6_jacobians(
    robot_poses: ArrayLike,
    cameras6: ArrayLike,
    intrinsics: Lenses,
    point_height: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Analytic Jacobians of :func:`project6` pixels (same arguments), distortion included.

    Returns ``J_robot (N, C, 2, 3)`` w.r.t. additive ``[x, y, yaw]`` (px/m, the yaw column is
    zero) and ``J_camera (N, C, 2, 6)`` w.r.t. the camera's tangent ``[w, v]`` (px/rad, px/m;
    right perturbation, GTSAM's ``Pose3`` convention).
    """
    points, c = _project6_setup(robot_poses, cameras6, point_height)
    lens = _lens_arrays(intrinsics, c.shape[1])
    body, rot = _camera6_body(points, c)
    d_optical = _lens_pixel_jacobian(_optical_from_body(body), lens)
    # d pixel / d body = d_optical @ OPTICAL_FROM_BODY.
    d_body = np.stack([d_optical[..., 2], -d_optical[..., 0], -d_optical[..., 1]], axis=-1)
    n, cams = body.shape[0], body.shape[1]
    j_robot = np.zeros((n, cams, 2, 3))
    # body = R^T (p - c): d body / d p = R^T, of which the robot moves only x and y.
    for j in range(2):
        j_robot[..., j] = np.sum(d_body * rot[..., None, j, :], axis=-1)
    j_camera = np.empty((n, cams, 2, 6))
    # To first order body' = body + hat(body) w - v under T Exp([w, v]); g^T hat(b) = g x b.
    j_camera[..., :3] = np.cross(d_body, body[..., None, :])
    j_camera[..., 3:] = -d_body
    return j_robot, j_camera


def cameras6_log_likelihood(
    robot_xy: ArrayLike,
    cameras6: ArrayLike,
    detections: ArrayLike,
    detected: ArrayLike,
    intrinsics: tuple[LensIntrinsics, ...],
    point_height: float,
    covariances: ArrayLike,
) -> FloatArray:
    """Joint log-likelihood of one frame's detections over 6-DOF cameras (eq. 15), ``(N,)``.

    robot_xy: ``(N, 2|3)`` m; cameras6: ``(N, n, 6)`` (one set per particle) or ``(n, 6)``;
    detections: ``(n, 2)`` px; detected: ``(n,)`` bool (cameras that saw nothing contribute 0);
    intrinsics: one lens per camera; point_height: m above the floor; covariances
    ``(n, 2, 2)`` px^2. Each seen camera adds :func:`pixel_log_likelihood` of its
    :func:`project6` pixel. A point behind a camera or beyond its lens's fold radius has no
    meaningful pixel (beyond the fold the polynomial maps it onto a ghost of a nearer direction)
    and scores as a point behind the camera does; a point in front but outside the image keeps
    its pixel's residual, so the likelihood stays smooth across the image's border.
    """
    r = np.atleast_2d(np.asarray(robot_xy, dtype=float))
    cams = np.asarray(cameras6, dtype=float)
    z = np.asarray(detections, dtype=float)
    cov = np.asarray(covariances, dtype=float)
    seen = np.flatnonzero(np.asarray(detected, dtype=bool))
    total = np.zeros(r.shape[0])
    if not seen.size:
        return total
    lenses = tuple(intrinsics[k] for k in seen)
    pixels, depth, radius, lens = _project6_pixels(
        r, cams[:, seen] if cams.ndim == 3 else cams[seen], lenses, point_height)
    # Depth 0 (<= MIN_DEPTH) marks the directions the lens does not image.
    imaged_depth = np.where(radius <= lens.fold, depth, 0.0)
    for j, k in enumerate(seen):
        total += pixel_log_likelihood(pixels[:, j], imaged_depth[:, j], z[k], cov[k], lenses[j])
    return total


def backproject6(
    pixels: ArrayLike,
    cameras6: ArrayLike,
    intrinsics: Lenses,
    point_height: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """Invert :func:`project6`: pixels to the points at ``point_height`` that they see.

    pixels: ``(..., C, 2)`` px; cameras6: ``(..., C, 6)`` (broadcast); intrinsics: one lens or
    one per camera; point_height: m above the floor. Returns world points ``(..., C, 2)`` (x, y in
    m) and their depth ``(..., C)`` m along the optical axis; NaN where the pixel's ray does not
    meet the plane in front of the camera or the pixel has no undistorted direction.
    """
    px = np.asarray(pixels, dtype=float)
    c = np.asarray(cameras6, dtype=float)
    lens = _lens_arrays(intrinsics, c.shape[-2] if c.ndim >= 2 else 1)
    yd = (px[..., 1] - lens.cy) / lens.fy
    xd = (px[..., 0] - lens.cx - lens.skew * yd) / lens.fx
    x, y = _undistort(xd, yd, lens)
    # The ray with optical Z = 1 is (1, -x, -y) in the body frame (x forward, y left, z up).
    rot = camera6_rotations(c)
    ray = rot[..., :, 0] - x[..., None] * rot[..., :, 1] - y[..., None] * rot[..., :, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (np.asarray(point_height, dtype=float) - c[..., 2]) / ray[..., 2]
    depth = np.where(depth > MIN_DEPTH, depth, np.nan)
    points = c[..., :2] + depth[..., None] * ray[..., :2]
    return points, depth


# ----------------------------------------------------------------------------------------------
# Faults: wheel calibration, camera clock offsets, several blobs per camera
# ----------------------------------------------------------------------------------------------


def calibrate_increments(increments: ArrayLike, scale: ArrayLike) -> FloatArray:
    """The true odometry increment from a measured one, ``(..., 3)`` (m, m, rad).

    increments: ``(..., 3)`` measured; scale: ``(..., 2)`` ``[s_t, s_r]``, the measured over the
    true translation and rotation (a wheel-scale error reads ``s_t = 1 + error``; a wheelbase
    error turns rotation by ``s_r``). Returns ``[ux / s_t, uy / s_t, uyaw / s_r]``.
    """
    u = np.asarray(increments, dtype=float)
    s = np.asarray(scale, dtype=float)
    return np.stack(np.broadcast_arrays(u[..., 0] / s[..., 0], u[..., 1] / s[..., 0],
                                        u[..., 2] / s[..., 1]), axis=-1)


def calibrate_increments_jacobian(increments: ArrayLike, scale: ArrayLike) -> FloatArray:
    """Jacobian of :func:`calibrate_increments` w.r.t. the scale ``[s_t, s_r]``, ``(..., 3, 2)``."""
    u = np.asarray(increments, dtype=float)
    s = np.asarray(scale, dtype=float)
    shape = np.broadcast_shapes(u.shape[:-1], s.shape[:-1])
    jac = np.zeros((*shape, 3, 2))
    jac[..., 0, 0] = -u[..., 0] / s[..., 0] ** 2
    jac[..., 1, 0] = -u[..., 1] / s[..., 0] ** 2
    jac[..., 2, 1] = -u[..., 2] / s[..., 1] ** 2
    return jac


def body_velocity(increments: ArrayLike, timestamps: ArrayLike) -> FloatArray:
    """The robot's body-frame velocity at each frame from its odometry, ``(T, 3)`` (m/s, m/s, rad/s).

    increments: ``(T, 3)`` odometry (row k moves frame k-1 to frame k, in frame k-1's axes; row
    0 is zero); timestamps: ``(T,)`` s, increasing. At an inner frame the mean of the rates of
    the increments into and out of it (the one into it turned into frame k's axes); one-sided
    at the ends; zero for a single frame. Measured odometry is used as it is: a wheel-scale
    error changes the velocity by that fraction, second order in a clock offset.
    """
    u = np.asarray(increments, dtype=float)
    t = np.asarray(timestamps, dtype=float)
    n = u.shape[0]
    out = np.zeros((n, 3))
    if n < 2:
        return out
    dt = np.diff(t)[:, None]
    c, s = np.cos(u[1:, 2]), np.sin(u[1:, 2])
    into = np.column_stack([c * u[1:, 0] + s * u[1:, 1], -s * u[1:, 0] + c * u[1:, 1],
                            u[1:, 2]]) / dt  # step k-1 -> k in frame k's axes
    out_of = u[1:] / dt  # step k -> k+1, already in frame k's axes
    out[0] = out_of[0]
    out[-1] = into[-1]
    out[1:-1] = 0.5 * (into[:-1] + out_of[1:])
    return out


def shift_pose(poses: ArrayLike, velocity: ArrayLike, offset: ArrayLike) -> FloatArray:
    """The pose at time ``t - offset``, to first order ``pose (+) (-offset * velocity)``, ``(..., 3)``.

    poses: ``(..., 3)`` at t; velocity: ``(..., 3)`` body-frame (:func:`body_velocity`); offset:
    ``(...)`` s. A camera whose clock runs ``offset`` ahead of the odometry's filed under frame
    k the robot as it was at ``shift_pose(x_k, v_k, offset)``.
    """
    v = np.asarray(velocity, dtype=float)
    d = np.asarray(offset, dtype=float)
    return se2_compose(poses, -d[..., None] * v)


def shift_pose_jacobians(poses: ArrayLike, velocity: ArrayLike, offset: ArrayLike
                         ) -> tuple[FloatArray, FloatArray]:
    """Jacobians of :func:`shift_pose` w.r.t. the pose ``(..., 3, 3)`` and the offset ``(..., 3)``."""
    p = np.asarray(poses, dtype=float)
    v = np.asarray(velocity, dtype=float)
    d = np.asarray(offset, dtype=float)
    step = -d[..., None] * v
    shape = np.broadcast_shapes(p.shape, step.shape)
    p_flat = np.broadcast_to(p, shape).reshape(-1, 3)
    step_flat = np.broadcast_to(step, shape).reshape(-1, 3)
    j_pose, j_step = se2_compose_jacobians(p_flat, step_flat)
    v_flat = np.broadcast_to(v, shape).reshape(-1, 3)
    j_offset = -np.einsum("nij,nj->ni", j_step, v_flat)
    return j_pose.reshape(*shape, 3), j_offset.reshape(shape)


def blob_log_likelihood(
    predicted: ArrayLike,
    blobs: ArrayLike,
    covariance: ArrayLike,
    outlier_probability: float,
    image_area: float,
    *,
    depth: ArrayLike | None = None,
    intrinsics: CameraIntrinsics | LensIntrinsics | None = None,
) -> FloatArray:
    """Log-likelihood of one camera's blobs at one frame for N predicted robot pixels, ``(N,)``.

    predicted: ``(N, 2)`` px; blobs: ``(B, 2)`` px; covariance ``(2, 2)`` px^2;
    outlier_probability w in [0, 1); image_area A (px^2). One of the B blobs is the robot with
    probability 1 - w (each equally likely a priori), else what was detected is clutter uniform
    over the image: ``log(w / A + (1 - w) / B * sum_j N(z_j; h, cov))``. B = 1 and w = 0 is
    :func:`pixel_log_likelihood` exactly; B = 0 (the camera saw nothing) contributes 0. With
    ``depth`` ``(N,)`` m and ``intrinsics``, predictions behind the camera score as in
    :func:`pixel_log_likelihood`.
    """
    pred = np.atleast_2d(np.asarray(predicted, dtype=float))
    z = np.asarray(blobs, dtype=float).reshape(-1, 2)
    if not 0.0 <= outlier_probability < 1.0:
        raise ValueError(f"outlier_probability must be in [0, 1), got {outlier_probability}")
    if z.shape[0] == 0:
        return np.zeros(pred.shape[0])
    if depth is None or intrinsics is None:
        depth_arr = np.full(pred.shape[0], np.inf)
        lens: CameraIntrinsics | LensIntrinsics = intrinsics or CameraIntrinsics()
    else:
        depth_arr, lens = np.asarray(depth, dtype=float), intrinsics
    per_blob = np.stack([pixel_log_likelihood(pred, depth_arr, zj, covariance, lens)
                         for zj in z], axis=-1)  # (N, B)
    if z.shape[0] == 1 and outlier_probability == 0.0:
        return per_blob[:, 0]
    top = per_blob.max(axis=-1)
    robot = top + np.log(np.exp(per_blob - top[:, None]).sum(axis=-1)) - np.log(z.shape[0])
    if outlier_probability == 0.0:
        return robot
    return np.logaddexp(np.log(outlier_probability / image_area),
                        np.log1p(-outlier_probability) + robot)


def associate_blobs(
    predicted: ArrayLike,
    innovation_cov: ArrayLike,
    blob_pixels: ArrayLike,
    blob_cameras: ArrayLike,
    gate_chi2: float,
) -> NDArray[np.intp]:
    """For each of C cameras, the index of its blob nearest its predicted pixel, ``(C,)``.

    predicted: ``(C, 2)`` px; innovation_cov: ``(C, 2, 2)`` px^2 (the predicted pixel's
    uncertainty plus the pixel noise); blob_pixels: ``(B, 2)`` px; blob_cameras: ``(B,)`` the
    camera index of each blob; gate_chi2: the largest squared Mahalanobis distance accepted
    (0 or inf: no gate). Returns an index into the blobs, or -1 where the camera has no blob
    within the gate (or its prediction is not finite).
    """
    pred = np.asarray(predicted, dtype=float).reshape(-1, 2)
    cov = np.asarray(innovation_cov, dtype=float).reshape(-1, 2, 2)
    z = np.asarray(blob_pixels, dtype=float).reshape(-1, 2)
    cam = np.asarray(blob_cameras, dtype=np.intp).reshape(-1)
    gate = np.inf if gate_chi2 <= 0 else float(gate_chi2)
    chosen = np.full(pred.shape[0], -1, dtype=np.intp)
    for c in np.unique(cam[(cam >= 0) & (cam < pred.shape[0])]):
        if not np.all(np.isfinite(pred[c])) or not np.all(np.isfinite(cov[c])):
            continue
        idx = np.flatnonzero(cam == c)
        r = z[idx] - pred[c]
        maha = np.einsum("bi,ij,bj->b", r, np.linalg.inv(cov[c]), r)
        best = int(np.argmin(maha))
        if maha[best] <= gate:
            chosen[c] = idx[best]
    return chosen
