"""Cramér-Rao bound of the SLAC problem: the best covariance any unbiased estimator can reach.

The Fisher information of the whole problem -- priors, odometry, pixel detections and ranges
-- is the Gauss-Newton information of the factor graph of :mod:`slacbench.estimators.gtsam_factors`
linearized at the ground truth. Its inverse bounds the error covariance. Because the factors'
Jacobians depend on the true state and on which measurements exist, but not on the measured
values, the bound is the same for every noise realization with the same detection pattern; it
is a deterministic function of the recording.

The problem is linearized directly in additive world coordinates from the shared model's
Jacobians (:mod:`slacbench.core.models`: the pose composition for odometry,
:func:`~slacbench.core.models.project_jacobians`, :func:`~slacbench.core.models.range_jacobians`),
which is the GTSAM graph's linearization up to the change of tangent coordinates. Robot poses
are ``[x m, y m, yaw rad]``; a camera is the recording's parameter vector (``camera_dim`` d):
planar ``[x, y, yaw]`` or 6-DOF ``[x, y, z, roll, pitch, yaw]`` (m, rad), the vector the priors'
covariances and the estimators' ``cameras_cov`` are over. A 6-DOF camera's pixel Jacobian is
:func:`~slacbench.core.models.project6_jacobians`' tangent one chained to that vector,
``J_tangent @ camera6_params_to_tangent(c_true)``. Nothing of the size of the whole problem is
ever inverted: the information is sparse (robot poses form a block-tridiagonal chain, each
measurement couples one pose to one or two sensors) and only the static state (cameras,
beacons, calibration; ``s`` numbers) is dense.

What is computed (all covariances in additive world coordinates):

- Linearization point: the truth, with prior means and odometry centred on it (see
  :func:`centred_recording`), so the bound does not depend on the noise realization.
- Smoothing bound: with all frames, the marginal covariance of every robot pose ``(T, 3, 3)``,
  camera ``(n, d, d)``, beacon ``(m, 2, 2)`` and range calibration group ``(g, 2, 2)``: the
  sparse information is Schur-complemented onto the static state, eliminating the robot chain
  block-tridiagonally in O(T s^2); robot blocks follow from the same factorization. Robot ATE
  bound ``sqrt(mean_k trace(cov_k[:2, :2]))`` (m) and heading bound ``sqrt(mean_k cov_k[2, 2])``
  (rad).
- Gauge-aligned bounds. Odometry and detections determine robot and sensors only relative to
  each other; the world frame is pinned only by the priors. With metric odometry and a robot
  point on the floor plane that gauge is SE(2) for 6-DOF cameras too: height, roll and pitch
  are fixed by the images and only x, y and the rotation about the vertical are left to the
  priors. The aligned error of :mod:`slacbench.eval.cameras` removes the best-fit SE(2)
  transform of the estimated sensor positions ``(x, y)`` onto the true ones. Linearized at the
  truth, that alignment is a linear map ``M`` of the error: with ``G`` the ``(2k, 3)`` matrix
  of rows ``[I_2, J (p_j - mean p)]``, ``J`` the 90-degree rotation, the aligned position error
  is ``(I - G G^+) dp`` and each yaw error drops the fitted rotation (a rotation about the
  vertical adds to the yaw only: ``Rz(a) Rz(yaw) Ry(pitch) Rx(roll) = Rz(yaw + a) ...``); a
  6-DOF camera's z, roll and pitch are left as they are. The aligned bound is
  ``M Sigma M^T`` over the sensors' joint covariance (NaN for fewer than two sensors);
  ``M - I`` has rank 3, so its per-sensor blocks need only the diagonal blocks of Sigma and
  three combinations of its columns. For the robot the same projection over all T positions
  gives the aligned ATE bound.
- Calibration states (:class:`BoundStates`, off by default: the bound is then exactly the one
  without them). ``odometry_scale`` adds the wheels' scale ``[s_t, s_r]`` (measured over true
  translation and rotation, prior N(1, diag(``Prior.odometry_scale_std``^2)), linearized at
  the truth's ``odometry_scale`` or 1): pose k follows ``x_{k-1} (+) calibrate_increments(u_k,
  s)``, so the odometry rows gain ``d x_k / d s`` = the composition's increment Jacobian @
  :func:`~slacbench.core.models.calibrate_increments_jacobian`. ``time_offsets`` adds one
  clock offset per camera (s, prior N(0, ``Prior.camera_time_offset_std``^2), linearized at
  the truth's ``camera_time_offset`` or 0): camera j sees at frame k the robot at
  :func:`~slacbench.core.models.shift_pose` ``(x_k, v_k, delta_j)`` with ``v_k`` the true
  :func:`~slacbench.core.models.body_velocity`, so its rows are projected from that pose and
  gain the column ``J_robot @ J_offset`` (:func:`~slacbench.core.models.shift_pose_jacobians`).
  Both are static states behind the sensors; the SE(2) gauge does not move them, so their
  aligned bound is their bound, and the aligned camera bounds are formed as without them.
- A bumped camera (``GroundTruth.camera_track``: it moved at frame b, the last frame whose
  pose differs from the one before, and kept its new pose) is two parameter blocks: its pose
  before the bump (linearized at ``camera_track[0]``, measured by its frames < b) and after it
  (``camera_track[-1]``, frames >= b), each with the recording's prior covariance of that
  camera and no factor between them, as an estimator that splits the camera's variable at the
  change has them: detections before a bump say nothing about the pose after it. The block
  before is an extra static block behind the others; camera k of every field (smoothing,
  aligned, per update) is the block after, where the final estimate should be, and the SE(2)
  alignment is fitted over those blocks' true positions, as the aligned camera error is. The
  SE(2) gauge moves the block before as any other sensor; the bound of a world where no camera
  moved is exactly the one without this.
- Filtering bound after every update: the information of frames ``0..k`` only, marginalized
  onto ``[robot pose k, sensors]``, by the covariance form of the information recursion (a
  Kalman filter at the truth: odometry propagates the robot, frame k's measurements are a
  low-rank update touching the sensors seen at k), which is exact for the linearized problem
  and costs O(r s^2) per frame for r measurement rows; at the last frame it equals the
  smoothing bound of the sensors. Gives camera ``(T, n, d, d)`` (absolute and aligned), beacon
  ``(T, m, 2, 2)`` and the filtered robot pose ``(T, 3, 3)``.

Scalar summaries use the root of summed variances: camera position bound ``sqrt(var_x +
var_y)`` (planar) or ``sqrt(var_x + var_y + var_z)`` (6-DOF; m, the RMS position error an
efficient estimator would reach), the per-angle bounds ``sqrt(var_yaw)`` (and roll, pitch) and
the rotation bound ``sqrt(trace cov(w))`` of the rotation tangent ``w = W d[roll, pitch, yaw]``
(``W`` the Euler-rate matrix at the true pose: the RMS geodesic rotation angle; the yaw bound
for planar cameras), reported in deg.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, overload

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
import scipy.sparse as sp
from numpy.typing import NDArray

from slacbench.core import models
from slacbench.core.errors import InputError
from slacbench.core.layout import StateLayout
from slacbench.core.models import relative_increments
from slacbench.eval.score import bump_frames

if TYPE_CHECKING:
    from slacbench.core.recording import CameraRig, Recording
    from slacbench.estimators.base import Estimate

FloatArray = NDArray[np.float64]


class BoundError(InputError):
    """The bound cannot be computed for this recording (e.g. no ground truth)."""


@dataclass(frozen=True)
class BoundStates:
    """The calibration states a bound includes beside the robot and the sensors (see the
    module docstring): the odometry scale ``[s_t, s_r]`` and one clock offset per camera.

    An estimate is scored against the bound with the states it estimates (:meth:`of`), so its
    error / bound ratios compare it with the best estimator of the same unknowns.
    """

    odometry_scale: bool = False
    time_offsets: bool = False

    def __post_init__(self) -> None:
        for name in ("odometry_scale", "time_offsets"):
            if not isinstance(getattr(self, name), bool):
                raise BoundError(f"bound state {name} must be true or false, got "
                                 f"{getattr(self, name)!r}")

    @classmethod
    def of(cls, estimate: Estimate) -> BoundStates:
        """The states ``estimate`` estimates: the scale when it has ``odometry_scale``, the
        clock offsets when it has ``camera_time_offset``."""
        return cls(odometry_scale=estimate.odometry_scale is not None,
                   time_offsets=estimate.camera_time_offset is not None)

    @property
    def names(self) -> tuple[str, ...]:
        """The included states' names, e.g. ``("odometry_scale",)``; empty for none."""
        return tuple(name for name in ("odometry_scale", "time_offsets") if getattr(self, name))


class _CameraBound:
    """A read-only attribute of :class:`CramerRaoBound`: one scalar bound per camera, computed
    from one of its camera covariance fields ``(..., n, d, d)``.

    quantity: ``"trans"`` the square root of the position block's trace (x, y; x, y, z for
    6-DOF cameras; m), ``"yaw"``, ``"roll"``, ``"pitch"`` that angle's standard deviation (deg;
    NaN for an angle the camera model does not have) or ``"rot"`` the rotation bound (deg, see
    :func:`_camera_rot_deg`). Returns ``(..., n)``.
    """

    def __init__(self, quantity: str, cov_field: str) -> None:
        self.quantity = quantity
        self.cov_field = cov_field

    @overload
    def __get__(self, bound: None, owner: type) -> _CameraBound: ...

    @overload
    def __get__(self, bound: CramerRaoBound, owner: type) -> FloatArray: ...

    def __get__(self, bound: CramerRaoBound | None, owner: type) -> FloatArray | _CameraBound:
        if bound is None:
            return self
        cov = getattr(bound, self.cov_field)
        if self.quantity == "trans":
            return _camera_position_m(cov)
        if self.quantity == "rot":
            return _camera_rot_deg(cov, bound.camera_euler_rate)
        return _camera_angle_deg(cov, self.quantity)


@dataclass(frozen=True)
class CramerRaoBound:
    """Cramér-Rao bound of one recording; see the module docstring for definitions.

    Covariances are in additive world coordinates: robot poses (m, m, rad), cameras over their
    parameter vector of d = 3 (planar ``[x, y, yaw]``) or 6 (``[x, y, z, roll, pitch, yaw]``)
    entries (m, rad), beacons (m, m). Aligned arrays are NaN when there are fewer than two
    sensors of that kind. ``camera_euler_rate`` ``(n, 3, 3)`` is, for 6-DOF cameras, the
    Euler-rate matrix ``W`` at each true camera pose (rotation tangent ``w = W d[roll, pitch,
    yaw]``) that the rotation bounds need; ``(0, 3, 3)`` for planar cameras.
    ``linearized_at_prior`` names the parts without ground truth that were linearized at their
    prior mean instead. ``odometry_scale_cov`` ``(2, 2)`` (fraction^2) and
    ``camera_time_offset_cov`` ``(n, n)`` (s^2) are the smoothing covariances of the
    calibration states (:class:`BoundStates`) where the bound includes them, else ``(0, 0)``.
    """

    robot_cov: FloatArray  # (T, 3, 3) smoothing
    robot_filter_cov: FloatArray  # (T, 3, 3) filtering (frames 0..k)
    camera_cov: FloatArray  # (n, d, d)
    camera_cov_aligned: FloatArray  # (n, d, d)
    camera_cov_per_update: FloatArray  # (T, n, d, d)
    camera_cov_aligned_per_update: FloatArray  # (T, n, d, d)
    beacon_cov: FloatArray  # (m, 2, 2)
    beacon_cov_aligned: FloatArray  # (m, 2, 2)
    beacon_cov_per_update: FloatArray  # (T, m, 2, 2)
    calibration_cov: FloatArray  # (g, 2, 2)
    robot_ate_m: float
    robot_ate_aligned_m: float
    robot_heading_rad: float
    linearized_at_prior: tuple[str, ...] = field(default=())
    camera_euler_rate: FloatArray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    odometry_scale_cov: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))
    camera_time_offset_cov: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

    def __post_init__(self) -> None:
        shape = np.shape(self.camera_cov)
        if len(shape) != 3 or shape[1] not in _CAMERA_AXES or shape[2] != shape[1]:
            raise ValueError(f"camera_cov must be (n, 3, 3) or (n, 6, 6), got {shape}")
        n, d = shape[0], shape[1]
        t = np.shape(self.camera_cov_per_update)[:1]
        for name, want in (("camera_cov_aligned", (n, d, d)),
                           ("camera_cov_per_update", (*t, n, d, d)),
                           ("camera_cov_aligned_per_update", (*t, n, d, d)),
                           ("camera_euler_rate", (n if d == 6 else 0, 3, 3))):
            if np.shape(getattr(self, name)) != want:
                raise ValueError(f"{name} must have shape {want} for {n} cameras of "
                                 f"dimension {d}, got {np.shape(getattr(self, name))}")
        for name, size in (("odometry_scale_cov", 2), ("camera_time_offset_cov", n)):
            if np.shape(getattr(self, name)) not in ((0, 0), (size, size)):
                raise ValueError(f"{name} must have shape (0, 0) or ({size}, {size}) for {n} "
                                 f"cameras, got {np.shape(getattr(self, name))}")

    @property
    def states(self) -> BoundStates:
        """The calibration states this bound includes."""
        return BoundStates(odometry_scale=self.odometry_scale_cov.size > 0,
                           time_offsets=self.camera_time_offset_cov.size > 0)

    @property
    def odometry_scale_std(self) -> FloatArray:
        """``(2,)`` std of the odometry scale ``[s_t, s_r]`` (fraction); NaN when the bound
        does not include it."""
        if not self.odometry_scale_cov.size:
            return np.full(2, np.nan)
        return _std(self.odometry_scale_cov)

    @property
    def camera_time_offset_std(self) -> FloatArray:
        """``(n,)`` std of each camera's clock offset (s); NaN when the bound does not include
        them."""
        if not self.camera_time_offset_cov.size:
            return np.full(self.camera_cov.shape[0], np.nan)
        return _std(self.camera_time_offset_cov)

    @property
    def camera_dim(self) -> int:
        """3 for planar cameras, 6 for 6-DOF ones (the size of a camera's block)."""
        return int(self.camera_cov.shape[-1])

    # -- per-sensor scalar bounds ------------------------------------------------------------
    # Cameras ``(n,)`` from the smoothing bound, ``(T, n)`` after every update: position (m),
    # yaw, roll and pitch (deg; roll and pitch NaN for planar cameras) and rotation (deg); see
    # :class:`_CameraBound`.

    camera_trans_m = _CameraBound("trans", "camera_cov")
    camera_yaw_deg = _CameraBound("yaw", "camera_cov")
    camera_roll_deg = _CameraBound("roll", "camera_cov")
    camera_pitch_deg = _CameraBound("pitch", "camera_cov")
    camera_rot_deg = _CameraBound("rot", "camera_cov")
    camera_trans_aligned_m = _CameraBound("trans", "camera_cov_aligned")
    camera_yaw_aligned_deg = _CameraBound("yaw", "camera_cov_aligned")
    camera_roll_aligned_deg = _CameraBound("roll", "camera_cov_aligned")
    camera_pitch_aligned_deg = _CameraBound("pitch", "camera_cov_aligned")
    camera_rot_aligned_deg = _CameraBound("rot", "camera_cov_aligned")
    camera_trans_per_update_m = _CameraBound("trans", "camera_cov_per_update")
    camera_yaw_per_update_deg = _CameraBound("yaw", "camera_cov_per_update")
    camera_roll_per_update_deg = _CameraBound("roll", "camera_cov_per_update")
    camera_pitch_per_update_deg = _CameraBound("pitch", "camera_cov_per_update")
    camera_rot_per_update_deg = _CameraBound("rot", "camera_cov_per_update")
    camera_trans_aligned_per_update_m = _CameraBound("trans", "camera_cov_aligned_per_update")
    camera_yaw_aligned_per_update_deg = _CameraBound("yaw", "camera_cov_aligned_per_update")
    camera_roll_aligned_per_update_deg = _CameraBound("roll", "camera_cov_aligned_per_update")
    camera_pitch_aligned_per_update_deg = _CameraBound("pitch", "camera_cov_aligned_per_update")
    camera_rot_aligned_per_update_deg = _CameraBound("rot", "camera_cov_aligned_per_update")

    @property
    def beacon_trans_m(self) -> FloatArray:
        """``(m,)`` beacon position bound (m)."""
        return _trans(self.beacon_cov)

    @property
    def beacon_trans_aligned_m(self) -> FloatArray:
        return _trans(self.beacon_cov_aligned)

    @property
    def beacon_trans_per_update_m(self) -> FloatArray:
        return _trans(self.beacon_cov_per_update)

    @property
    def camera_std(self) -> FloatArray:
        """``(n, d)`` std of each camera parameter (m, rad)."""
        return _std(self.camera_cov)

    @property
    def camera_std_aligned(self) -> FloatArray:
        """``(n, d)`` gauge-aligned std of each camera parameter (m, rad)."""
        return _std(self.camera_cov_aligned)

    @property
    def camera_std_per_update(self) -> FloatArray:
        """``(T, n, d)`` std of each camera parameter (m, rad) after every update."""
        return _std(self.camera_cov_per_update)

    @property
    def beacon_std(self) -> FloatArray:
        """``(m, 2)`` std of beacon x, y (m)."""
        return _std(self.beacon_cov)

    @property
    def robot_std(self) -> FloatArray:
        """``(T, 3)`` smoothing std of x, y (m) and yaw (rad)."""
        return _std(self.robot_cov)


#: Index of each angle inside a camera's block, by camera dimension.
_CAMERA_AXES: dict[int, dict[str, int]] = {3: {"yaw": 2}, 6: {"roll": 3, "pitch": 4, "yaw": 5}}


def _std(cov: FloatArray) -> FloatArray:
    return np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))


def _trans(cov: FloatArray) -> FloatArray:
    return np.sqrt(cov[..., 0, 0] + cov[..., 1, 1])


def _camera_position_m(cov: FloatArray) -> FloatArray:
    """``(...)`` sqrt of the trace of the position block of camera covariances ``(..., d, d)``:
    x, y for planar cameras, x, y, z for 6-DOF ones (m)."""
    if cov.shape[-1] == 3:
        return _trans(cov)
    return np.sqrt(cov[..., 0, 0] + cov[..., 1, 1] + cov[..., 2, 2])


def _camera_angle_deg(cov: FloatArray, angle: str) -> FloatArray:
    """``(...)`` standard deviation (deg) of one camera angle of covariances ``(..., d, d)``;
    NaN for an angle the camera model does not have (a planar camera's roll and pitch)."""
    i = _CAMERA_AXES[cov.shape[-1]].get(angle)
    if i is None:
        return np.full(cov.shape[:-2], np.nan)
    return np.degrees(np.sqrt(cov[..., i, i]))


def _camera_rot_deg(cov: FloatArray, euler_rate: FloatArray) -> FloatArray:
    """``(...)`` rotation bound (deg) of camera covariances ``(..., n, d, d)``: sqrt(trace of
    ``W S W^T``) over the angle block ``S`` with ``W`` ``(n, 3, 3)``; the yaw bound if d = 3."""
    if cov.shape[-1] == 3:
        return _camera_angle_deg(cov, "yaw")
    trace = np.einsum("nab,...nbc,nac->...n", euler_rate, cov[..., 3:, 3:], euler_rate)
    return np.degrees(np.sqrt(np.maximum(trace, 0.0)))


# ----------------------------------------------------------------------------------------------
# Gauge alignment, linearized
# ----------------------------------------------------------------------------------------------


def _gauge_rows(positions: FloatArray) -> FloatArray:
    """``(k, 2, 3)``: how a small SE(2) motion ``[tx m, ty m, theta rad]`` about the centroid
    moves each of the positions ``(k, 2)`` (m): ``[I_2, J (p_j - mean p)]``."""
    p = np.asarray(positions, dtype=float)
    c = p - p.mean(axis=0)  # centring only improves conditioning; the residual is the same
    g = np.zeros((p.shape[0], 2, 3))
    g[:, 0, 0] = 1.0
    g[:, 1, 1] = 1.0
    g[:, 0, 2] = -c[:, 1]
    g[:, 1, 2] = c[:, 0]
    return g


def _gauge_alignment_factors(positions: FloatArray, d: int) -> tuple[FloatArray, FloatArray]:
    """Low-rank form ``M = I + L F`` of :func:`gauge_alignment_map` (k >= 2 sensors).

    d: the size of a sensor's error, 2 ``[dx, dy]``, 3 ``[dx, dy, dyaw]`` or 6 ``[dx, dy, dz,
    droll, dpitch, dyaw]``. Returns ``L (d k, 3)``: how the fitted transform ``[tx m, ty m,
    theta rad]`` moves each sensor's error, and ``F (3, d k)``: the fitted transform from the
    errors (zero on everything but x and y).
    """
    k = positions.shape[0]
    g = _gauge_rows(positions)
    g2 = g.reshape(2 * k, 3)
    # Fitted transform from the position errors: gauge = -pinv(G) dp.
    fit = -np.linalg.solve(g2.T @ g2, g2.T).reshape(3, k, 2)
    lmap = np.zeros((k, d, 3))
    lmap[:, :2] = g
    fmap = np.zeros((3, k, d))
    fmap[:, :, :2] = fit
    if d > 2:
        # Each yaw error drops the fitted rotation; z, roll and pitch are not moved by it.
        lmap[:, _CAMERA_AXES[d]["yaw"], 2] = 1.0
    return lmap.reshape(d * k, 3), fmap.reshape(3, d * k)


def gauge_alignment_map(positions: FloatArray, with_yaw: bool,
                        camera_dim: int = 3) -> FloatArray:
    """Linear map from sensor errors to gauge-aligned errors, linearized at the truth.

    positions: ``(k, 2)`` true positions (m). The error vector stacks per sensor ``[dx, dy]``,
    or with ``with_yaw`` a camera's parameter error of ``camera_dim`` entries: ``[dx, dy,
    dyaw]`` (3) or ``[dx, dy, dz, droll, dpitch, dyaw]`` (6), on which the SE(2) alignment
    moves x, y and yaw only. Returns ``(d k, d k)``; all NaN for k < 2.
    """
    k = np.asarray(positions).shape[0]
    d = _error_dim(with_yaw, camera_dim)
    if k < 2:
        return np.full((d * k, d * k), np.nan)
    lmap, fmap = _gauge_alignment_factors(positions, d)
    return np.eye(d * k) + lmap @ fmap


def _error_dim(with_yaw: bool, camera_dim: int) -> int:
    if camera_dim not in _CAMERA_AXES:
        raise ValueError(f"camera_dim must be 3 or 6, got {camera_dim!r}")
    return camera_dim if with_yaw else 2


@dataclass(frozen=True)
class _Alignment:
    """The gauge alignment of one kind of sensor as ``M = I + L F`` (see
    :func:`_gauge_alignment_factors`); ``None`` factors for fewer than two sensors."""

    k: int
    d: int
    lmap: FloatArray | None  # (d k, 3)
    fmap: FloatArray | None  # (3, d k)

    def __post_init__(self) -> None:
        if (self.lmap is None) != (self.k < 2):
            raise ValueError("alignment factors exist exactly for two or more sensors")

    @classmethod
    def of(cls, positions: FloatArray, d: int) -> _Alignment:
        """positions ``(k, 2)`` (m); d the size of a sensor's error (2, 3 or 6)."""
        k = positions.shape[0]
        if k < 2:
            return cls(k, d, None, None)
        return cls(k, d, *_gauge_alignment_factors(positions, d))

    def project(self, joint: FloatArray) -> FloatArray:
        """``F joint``: ``(d k, d k)`` -> ``(3, d k)`` (NaN for fewer than two sensors)."""
        if self.fmap is None:
            return np.full((3, self.d * self.k), np.nan)
        return self.fmap @ joint

    def blocks(self, diag: FloatArray, f_joint: FloatArray) -> FloatArray:
        """Per-sensor blocks ``(..., k, d, d)`` of ``M joint M^T``.

        diag: ``(..., k, d, d)`` the joint covariance's diagonal blocks; f_joint:
        ``(..., 3, d k)`` its :meth:`project`. Only these are needed because ``M - I`` has
        rank 3: block j is ``S_jj + L_j (F S)_j + (F S)_j^T L_j^T + L_j (F S F^T) L_j^T``.
        """
        if self.lmap is None or self.fmap is None:
            return np.full(diag.shape, np.nan)
        k, d = self.k, self.d
        lj = self.lmap.reshape(k, d, 3)
        fs_j = f_joint.reshape(f_joint.shape[:-1] + (k, d))  # (..., 3, k, d)
        cross = np.einsum("jab,...bjc->...jac", lj, fs_j)
        fsf = f_joint @ self.fmap.T  # (..., 3, 3)
        fsf = 0.5 * (fsf + np.swapaxes(fsf, -1, -2))
        gauge = np.einsum("jab,...bc,jdc->...jad", lj, fsf, lj)
        return diag + cross + np.swapaxes(cross, -1, -2) + gauge


# ----------------------------------------------------------------------------------------------
# Linearization
# ----------------------------------------------------------------------------------------------


def centred_recording(recording: Recording) -> tuple[Recording, tuple[str, ...]]:
    """The recording with every prior mean at the truth and odometry equal to the true increments.

    This is the linearization point of the bound. The Fisher information of a Gaussian prior
    is its inverse covariance whatever the measured value, but the odometry covariance depends
    on the increment, so it is taken at the true one; a factor graph built from the centred
    recording (:mod:`slacbench.estimators.gtsam_factors`) has zero error at the truth, and its
    manifold factors linearize to exactly the model used here. Pixel and range Jacobians do not
    involve the measured values at all.
    """
    gt = recording.ground_truth
    if gt is None or gt.robot is None:
        raise BoundError("the Cramér-Rao bound needs a ground-truth robot trajectory")
    if recording.n_cameras and gt.cameras is None:
        raise BoundError("the Cramér-Rao bound needs ground-truth camera poses")
    if recording.n_beacons and gt.beacons is None:
        raise BoundError("the Cramér-Rao bound needs ground-truth beacon positions")
    at_prior: tuple[str, ...] = ()
    p = recording.prior
    cal = gt.range_calibration
    if p.range_calibration_mean.shape[0] and cal is None:
        # Calibration only scales the range Jacobians; with no truth the prior mean stands in.
        cal = np.array(p.range_calibration_mean)
        at_prior = ("range_calibration",)
    robot = np.asarray(gt.robot)
    prior = replace(
        p, robot_mean=robot[0],
        camera_mean=np.asarray(gt.cameras) if recording.n_cameras else p.camera_mean,
        beacon_mean=np.asarray(gt.beacons) if recording.n_beacons else p.beacon_mean,
        range_calibration_mean=cal if cal is not None else p.range_calibration_mean)
    truth = replace(gt, range_calibration=cal)
    centred = replace(recording, prior=prior, odometry=relative_increments(robot),
                      ground_truth=truth)
    return centred, at_prior


def _bound_layout(recording: Recording, states: BoundStates) -> StateLayout:
    """The bound's joint state: the recording's layout with the calibration states ``states``
    and one bump segment per bumped camera (:func:`_bumps`), its pose before the bump. Its
    static state (everything after the robot, :attr:`StateLayout.static`) is what the bound
    keeps beside the robot's poses, indexed from 0 (:meth:`StateLayout.in_static`)."""
    split = _bumps(recording)
    return replace(recording.layout.with_calibration(wheel_scale=states.odometry_scale,
                                                     clock_offsets=states.time_offsets),
                   split_cameras=tuple(split), split_frames=tuple(split.values()))


def _static_dim(layout: StateLayout) -> int:
    """Entries of the static state."""
    return layout.dim - layout.static.start


def _scale_dim(layout: StateLayout) -> int:
    """Entries of the odometry scale: 2, or 0 without it."""
    sl = layout.scale_slice
    return 0 if sl is None else sl.stop - sl.start


def _static_indices(layout: StateLayout, block: slice | None) -> NDArray[np.intp]:
    """``block``'s indices in the static state (none for None)."""
    if block is None:
        return np.zeros(0, dtype=np.intp)
    sl = layout.in_static(block)
    return np.arange(sl.start, sl.stop, dtype=np.intp)


def _row_width(layout: StateLayout) -> int:
    """Static entries a measurement row can touch: a camera's block (and its clock offset),
    or a beacon and its calibration group (4)."""
    return max(layout.camera_dim + (1 if layout.offset_slice is not None else 0), 4)


def _sensor_blocks(layout: StateLayout, static: FloatArray
                   ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Diagonal blocks of the static state's ``(..., s, s)``: cameras ``(..., n, d, d)``,
    beacons ``(..., m, 2, 2)``, calibration groups ``(..., g, 2, 2)``."""
    st = layout.in_static
    return (_diagonal_blocks(static, st(layout.cameras).start, layout.n_cameras,
                             layout.camera_dim),
            _diagonal_blocks(static, st(layout.beacons).start, layout.n_beacons, 2),
            _diagonal_blocks(static, st(layout.range_calibrations).start,
                             layout.range_calibration_groups, 2))


def _bumps(recording: Recording) -> dict[int, int]:
    """The cameras whose true pose moved (a bump, ``GroundTruth.camera_track``), each with the
    frame b it moved at (:func:`~slacbench.eval.score.bump_frames`: the last frame whose pose
    differs from the one before); empty for a still world."""
    gt = recording.ground_truth
    if gt is None or gt.camera_track is None or not recording.n_cameras:
        return {}
    frames = bump_frames(np.asarray(gt.camera_track, dtype=float))
    return {int(j): int(frames[j]) for j in np.flatnonzero(frames >= 0)}


def _diagonal_blocks(cov: FloatArray, start: int, count: int, d: int) -> FloatArray:
    """``(..., count, d, d)`` diagonal blocks (a copy) of ``cov (..., N, N)`` from index
    ``start``."""
    part = cov[..., start:start + d * count, start:start + d * count]
    split = part.reshape(part.shape[:-2] + (count, d, count, d))
    return np.moveaxis(np.diagonal(split, axis1=-4, axis2=-2), -1, -3).copy()


@dataclass(frozen=True)
class _LinearModel:
    """The SLAC problem linearized at the truth, in additive world coordinates.

    State: robot poses ``[x m, y m, yaw rad]`` per frame and the static state of the bound's
    :class:`~slacbench.core.layout.StateLayout` (:func:`_bound_layout`; everything after its
    robot, indexed from 0). Odometry: ``dx_k = transition[k-1] dx_{k-1} + w``, ``w`` of
    covariance ``process_cov[k-1]`` (the increment noise pushed through the pose composition).
    Measurements (pixels and ranges): whitened Jacobian rows, sorted by frame; row i involves
    the robot at ``row_frame[i]`` through ``row_robot[i] (3,)`` and static entries
    ``row_cols[i] (w,)`` with values ``row_vals[i] (w,)`` (unused slots hold value 0), ``w``
    the layout's :func:`_row_width`. With the odometry scale in the state,
    ``dx_k = transition[k-1] dx_{k-1} + scale_map[k-1] ds + w`` (``scale_map`` ``(T-1, 3,
    n_scale)``, empty without it).
    """

    layout: StateLayout
    robot_prior_cov: FloatArray  # (3, 3)
    static_prior_cov: FloatArray  # (s, s), block diagonal
    transition: FloatArray  # (T-1, 3, 3)
    process_cov: FloatArray  # (T-1, 3, 3)
    row_frame: NDArray[np.intp]  # (R,)
    row_robot: FloatArray  # (R, 3)
    row_cols: NDArray[np.intp]  # (R, w)
    row_vals: FloatArray  # (R, w)
    scale_map: FloatArray  # (T-1, 3, n_scale)

    def __post_init__(self) -> None:
        t1, r, s = self.transition.shape[0], self.row_frame.shape[0], _static_dim(self.layout)
        w = _row_width(self.layout)
        if (self.robot_prior_cov.shape != (3, 3) or self.static_prior_cov.shape != (s, s)
                or self.transition.shape != (t1, 3, 3) or self.process_cov.shape != (t1, 3, 3)
                or self.scale_map.shape != (t1, 3, _scale_dim(self.layout))
                or self.row_robot.shape != (r, 3) or self.row_cols.shape != (r, w)
                or self.row_vals.shape != (r, w)):
            raise ValueError("inconsistent shapes in the linearized model")
        if r and (np.any(np.diff(self.row_frame) < 0) or self.row_frame[-1] > t1):
            raise ValueError("measurement rows must be sorted by frame and inside the recording")

    @property
    def n_frames(self) -> int:
        return self.transition.shape[0] + 1

    def frame_rows(self) -> NDArray[np.intp]:
        """``(T + 1,)``: rows of frame k are ``frame_rows[k]:frame_rows[k + 1]``."""
        return np.searchsorted(self.row_frame, np.arange(self.n_frames + 1))


def _whitener(cov: FloatArray) -> FloatArray:
    """``(..., d, d)`` W with ``W^T W = cov^-1``: whitened rows are ``W @ J``."""
    # cov = C C^T (Cholesky), so cov^-1 = C^-T C^-1 and W = C^-1.
    chol = np.linalg.cholesky(cov)
    return np.linalg.solve(chol, np.broadcast_to(np.eye(cov.shape[-1]), cov.shape))


def _linearize(recording: Recording, states: BoundStates) -> _LinearModel:
    """Linearize a centred recording (:func:`centred_recording`) at its truth, from the shared
    model's Jacobians (:mod:`slacbench.core.models`), with the calibration states ``states``."""
    gt = recording.ground_truth
    assert gt is not None and gt.robot is not None
    robot = np.asarray(gt.robot, dtype=float)
    p = recording.prior
    layout = _bound_layout(recording, states)
    st = layout.in_static
    width = _row_width(layout)
    # x_k = x_{k-1} (+) (u_k + w_k): the composition's Jacobians carry state and noise.
    u = np.asarray(recording.odometry, dtype=float)[1:]
    transition, noise_map = models.se2_compose_jacobians(robot[:-1], u)
    q = models.odometry_covariance(u, recording.odometry_noise)
    process = noise_map @ q @ np.swapaxes(noise_map, -1, -2)
    scale_map = np.zeros((u.shape[0], 3, _scale_dim(layout)))
    if layout.scale_slice is not None:
        # The wheels read u_meas = [s_t ux, s_t uy, s_r uyaw] of the true increment u, and the
        # motion model applies calibrate_increments(u_meas, s) = u.
        s_true = (np.ones(2) if gt.odometry_scale is None
                  else np.asarray(gt.odometry_scale, dtype=float))
        measured = u * s_true[[0, 0, 1]]
        scale_map = noise_map @ models.calibrate_increments_jacobian(measured, s_true)

    s_dim = _static_dim(layout)
    static_prior = np.zeros((s_dim, s_dim))
    blocks = ([(layout.camera(k), p.camera_cov[k]) for k in range(layout.n_cameras)]
              + [(layout.beacon(j), p.beacon_cov[j]) for j in range(layout.n_beacons)]
              + [(layout.range_calibration_group(g), p.range_calibration_cov[g])
                 for g in range(layout.range_calibration_groups)]
              # The pose before a bump is a camera of its own, as loose as the recording's
              # prior.
              + [(layout.camera_before(j), p.camera_cov[j]) for j in layout.split_cameras])
    for block, cov in blocks:
        at = st(block)
        static_prior[at, at] = np.asarray(cov, dtype=float)
    i_scale = _static_indices(layout, layout.scale_slice)
    if i_scale.size:
        static_prior[i_scale, i_scale] = np.asarray(p.odometry_scale_std, dtype=float) ** 2
    i_offset = _static_indices(layout, layout.offset_slice)
    static_prior[i_offset, i_offset] = p.camera_time_offset_std ** 2

    frames, robot_rows, cols, vals = [], [], [], []
    rig = recording.cameras
    if rig is not None:
        cams = np.asarray(gt.cameras, dtype=float)
        d = layout.camera_dim
        offsets = np.zeros(recording.n_cameras)
        if layout.offset_slice is not None:
            velocity = models.body_velocity(recording.odometry, recording.timestamps)
            if gt.camera_time_offset is not None:
                offsets = np.asarray(gt.camera_time_offset, dtype=float)
        # With people in view a camera also detects them: only the frames that imaged the robot
        # itself carry information about it.
        robot_seen = rig.detected if gt.robot_seen is None else gt.robot_seen
        split = dict(zip(layout.split_cameras, layout.split_frames, strict=True))
        for j in range(recording.n_cameras):
            seen_all = np.flatnonzero(robot_seen[:, j])
            # (frames, true camera pose, first column of its block): a bumped camera's frames
            # before the bump measure its earlier pose, a parameter block of its own.
            base_j = st(layout.camera(j)).start
            parts = [(seen_all, cams[j], base_j)]
            if j in split:
                assert gt.camera_track is not None
                before = seen_all < split[j]
                parts = [(seen_all[before], np.asarray(gt.camera_track[0, j], dtype=float),
                          st(layout.camera_before(j)).start), (seen_all[~before], cams[j], base_j)]
            w = _whitener(np.asarray(rig.pixel_cov[j], dtype=float))
            for seen, cam, base in parts:
                if not seen.size:
                    continue
                frames.append(np.repeat(seen, 2))
                val = np.zeros((2 * seen.size, width))
                if layout.offset_slice is not None:
                    # The camera saw the robot at shift_pose(x_k, v_k, delta_j): project that
                    # pose and chain its Jacobians onto the pose at k and the offset.
                    delta = np.full(seen.size, offsets[j])
                    shifted = models.shift_pose(robot[seen], velocity[seen], delta)
                    j_shift, j_offset = models.shift_pose_jacobians(robot[seen], velocity[seen],
                                                                    delta)
                    j_r, j_c = _camera_jacobians(shifted, cam, rig, j)
                    robot_rows.append((w @ j_r @ j_shift).reshape(-1, 3))
                    col = np.r_[base + np.arange(d), layout.clock_offset(j) - layout.static.start]
                    val[:, d] = (w @ (j_r @ j_offset[..., None])).reshape(-1)
                else:
                    j_r, j_c = _camera_jacobians(robot[seen], cam, rig, j)
                    robot_rows.append((w @ j_r).reshape(-1, 3))
                    # A planar camera's rows pad their fourth slot with a repeat of its first
                    # column.
                    col = base + np.arange(width) % d
                cols.append(np.broadcast_to(col, (2 * seen.size, width)))
                val[:, :d] = (w @ j_c).reshape(-1, d)
                vals.append(val)
    r = recording.ranges
    if r is not None and r.frame.size:
        beacon = np.asarray(r.beacon, dtype=np.intp)
        group = np.zeros_like(beacon) if r.calibration_groups <= 1 else beacon
        cal = (np.asarray(gt.range_calibration, dtype=float)[group] if r.calibration_groups
               else np.array([1.0, 0.0]))
        j_r, j_b, j_cal = models.range_jacobians(robot[r.frame], np.asarray(gt.beacons)[beacon],
                                                 cal, r.antenna)
        b0 = st(layout.beacons).start + 2 * beacon
        g0 = st(layout.range_calibrations).start + 2 * group
        frames.append(np.asarray(r.frame, dtype=np.intp))
        robot_rows.append(j_r / r.sigma)
        slots = [b0, b0 + 1, g0, g0 + 1] if r.calibration_groups else [b0, b0 + 1, b0, b0]
        cols.append(np.stack(slots + [b0] * (width - 4), axis=1))
        val = np.zeros((beacon.size, width))
        val[:, :2] = j_b / r.sigma
        if r.calibration_groups:
            val[:, 2:4] = j_cal / r.sigma
        vals.append(val)
    frame = np.concatenate(frames) if frames else np.zeros(0, dtype=np.intp)
    order = np.argsort(frame, kind="stable")

    def stacked(parts: list[NDArray[Any]], width: int, dtype: type) -> NDArray[Any]:
        return (np.concatenate(parts)[order] if parts else np.zeros((0, width))).astype(dtype)

    return _LinearModel(
        layout=layout, robot_prior_cov=np.asarray(p.robot_cov, dtype=float),
        static_prior_cov=static_prior, transition=transition, process_cov=process,
        row_frame=frame[order].astype(np.intp), row_robot=stacked(robot_rows, 3, float),
        row_cols=stacked(cols, width, np.intp), row_vals=stacked(vals, width, float),
        scale_map=scale_map)


def _camera_jacobians(robot: FloatArray, camera: FloatArray, rig: CameraRig, j: int
                      ) -> tuple[FloatArray, FloatArray]:
    """Pixel Jacobians of camera j at its true parameters ``camera (d,)`` for robot poses
    ``(N, 3)``: w.r.t. the robot ``(N, 2, 3)`` and the camera's parameter vector ``(N, 2, d)``
    (px/m, px/rad). A 6-DOF camera's tangent Jacobian is chained to ``[x, y, z, roll, pitch,
    yaw]``, the vector its prior covariance is over."""
    if rig.camera_dim == 3:
        return models.project_jacobians(robot, camera, rig.intrinsics[j], float(rig.heights[j]))
    assert rig.point_height is not None  # a validated 6-DOF rig has one
    j_r, j_tangent = models.project6_jacobians(robot, camera, rig.lenses[j], rig.point_height)
    return j_r[:, 0], j_tangent[:, 0] @ models.camera6_params_to_tangent(camera)


# ----------------------------------------------------------------------------------------------
# The robot chain: block-tridiagonal information
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _ChainCholesky:
    """Cholesky factor ``L`` of a symmetric positive definite block-tridiagonal matrix.

    inv_diag: ``(T, b, b)`` inverses of L's diagonal blocks; lower: ``(T-1, b, b)`` its
    sub-diagonal blocks ``L[k+1, k]``. Built by :func:`_factor_chain`.
    """

    inv_diag: FloatArray
    lower: FloatArray

    def __post_init__(self) -> None:
        t, b = self.inv_diag.shape[0], self.inv_diag.shape[1]
        if self.inv_diag.shape != (t, b, b) or self.lower.shape != (max(t - 1, 0), b, b):
            raise ValueError("chain factor blocks have inconsistent shapes")

    def solve(self, rhs: FloatArray) -> FloatArray:
        """``A^-1 rhs`` for ``rhs (T, b, q)``; returns ``(T, b, q)``."""
        z, low = self.inv_diag, self.lower
        y = np.empty_like(rhs)
        y[0] = z[0] @ rhs[0]
        for k in range(1, rhs.shape[0]):
            y[k] = z[k] @ (rhs[k] - low[k - 1] @ y[k - 1])
        x = np.empty_like(rhs)
        x[-1] = z[-1].T @ y[-1]
        for k in range(rhs.shape[0] - 2, -1, -1):
            x[k] = z[k].T @ (y[k] - low[k].T @ x[k + 1])
        return x

    def inverse_diagonal(self) -> FloatArray:
        """``(T, b, b)`` diagonal blocks of ``A^-1``, without forming it.

        From ``A^-1 L = L^-T``: ``S_kk = Z_k^T Z_k + G_k^T S_{k+1,k+1} G_k`` with
        ``Z_k = L_kk^-1`` and ``G_k = L_{k+1,k} Z_k``.
        """
        z, low = self.inv_diag, self.lower
        out = np.empty_like(z)
        out[-1] = z[-1].T @ z[-1]
        g = low @ z[:-1]
        zz = np.swapaxes(z, -1, -2) @ z
        for k in range(z.shape[0] - 2, -1, -1):
            out[k] = zz[k] + g[k].T @ out[k + 1] @ g[k]
        return 0.5 * (out + np.swapaxes(out, -1, -2))


def _factor_chain(diag: FloatArray, sub: FloatArray) -> _ChainCholesky:
    """Factor the block-tridiagonal SPD matrix with diagonal blocks ``diag (T, b, b)`` and
    sub-diagonal blocks ``sub (T-1, b, b)`` (``A[k+1, k]``); raises ``LinAlgError`` if it is
    not positive definite."""
    t, b = diag.shape[0], diag.shape[1]
    inv_diag = np.empty((t, b, b))
    lower = np.empty((max(t - 1, 0), b, b))
    eye = np.eye(b)
    for k in range(t):
        block = diag[k] - lower[k - 1] @ lower[k - 1].T if k else diag[k]
        inv_diag[k] = np.linalg.solve(np.linalg.cholesky(block), eye)
        if k < t - 1:
            lower[k] = sub[k] @ inv_diag[k].T
    return _ChainCholesky(inv_diag, lower)


# ----------------------------------------------------------------------------------------------
# The bound
# ----------------------------------------------------------------------------------------------


def compute_bound(recording: Recording, states: BoundStates = BoundStates()) -> CramerRaoBound:
    """The Cramér-Rao bound of ``recording`` at its ground truth (see the module docstring),
    with the calibration states ``states`` (none by default)."""
    recording, at_prior = centred_recording(recording)
    model = _linearize(recording, states)
    gt = recording.ground_truth
    assert gt is not None and gt.robot is not None
    truth_robot = np.asarray(gt.robot)
    layout = model.layout
    n, d = layout.n_cameras, layout.camera_dim
    truth_cams = np.asarray(gt.cameras) if n else np.zeros((0, d))
    truth_beacons = np.asarray(gt.beacons) if recording.n_beacons else np.zeros((0, 2))
    cam_align = _Alignment.of(truth_cams[:, :2], d)
    beacon_align = _Alignment.of(truth_beacons, 2)
    euler_rate = (models.camera6_params_to_tangent(truth_cams)[:, :3, 3:] if d == 6
                  else np.zeros((0, 3, 3)))

    smooth = _smooth(model, truth_robot)
    camera_cov, beacon_cov, cal_cov = _sensor_blocks(layout, smooth.static_cov)
    st_cams, st_beacons = layout.in_static(layout.cameras), layout.in_static(layout.beacons)
    cams_joint = smooth.static_cov[st_cams, st_cams]
    beacons_joint = smooth.static_cov[st_beacons, st_beacons]
    trace_xy = smooth.robot_cov[:, 0, 0] + smooth.robot_cov[:, 1, 1]

    robot_filter, cam_t, beacon_t, f_cam_t = _filter(model, cam_align)
    return CramerRaoBound(
        robot_cov=smooth.robot_cov,
        robot_filter_cov=robot_filter,
        camera_cov=camera_cov,
        camera_cov_aligned=cam_align.blocks(camera_cov, cam_align.project(cams_joint)),
        camera_cov_per_update=cam_t,
        camera_cov_aligned_per_update=cam_align.blocks(cam_t, f_cam_t),
        beacon_cov=beacon_cov,
        beacon_cov_aligned=beacon_align.blocks(beacon_cov, beacon_align.project(beacons_joint)),
        beacon_cov_per_update=beacon_t,
        calibration_cov=cal_cov,
        robot_ate_m=float(np.sqrt(np.mean(trace_xy))),
        robot_ate_aligned_m=smooth.ate_aligned_m,
        robot_heading_rad=float(np.sqrt(np.mean(smooth.robot_cov[:, 2, 2]))),
        linearized_at_prior=at_prior,
        camera_euler_rate=euler_rate,
        odometry_scale_cov=_block(smooth.static_cov, _static_indices(layout, layout.scale_slice)),
        camera_time_offset_cov=_block(smooth.static_cov,
                                      _static_indices(layout, layout.offset_slice)),
    )


def _block(cov: FloatArray, at: NDArray[np.intp]) -> FloatArray:
    """The ``(size, size)`` diagonal block of ``cov`` at the indices ``at (size,)`` (a copy;
    ``(0, 0)`` for none)."""
    return cov[np.ix_(at, at)].copy()


def _information(model: _LinearModel) -> sp.csr_matrix:
    """Sparse Fisher information ``(3T + s, 3T + s)`` of the whole problem: ``A^T A`` over the
    whitened Jacobian ``A`` of priors, odometry and measurements; robot poses first (time
    order), then the static state."""
    t, s = model.n_frames, _static_dim(model.layout)
    rows, cols, vals = [], [], []
    row = 0

    def block(jac: FloatArray, col0: NDArray[np.intp]) -> None:
        # jac (N, r, d) whitened blocks, placed at rows row.., columns col0[i]..col0[i]+d.
        nonlocal row
        num, r, d = jac.shape
        rr = row + np.arange(num * r).reshape(num, r)
        rows.append(np.repeat(rr[:, :, None], d, axis=2).ravel())
        cols.append(np.broadcast_to(col0[:, None, None] + np.arange(d), (num, r, d)).ravel())
        vals.append(jac.ravel())

    def advance(count: int) -> None:
        nonlocal row
        row += count

    # Priors: robot start and every static block, whitened.
    block(_whitener(model.robot_prior_cov)[None], np.array([0]))
    advance(3)
    prior = model.static_prior_cov
    if s:
        w = _whitener(prior)  # block diagonal, so its whitener is too
        block(w[None], np.array([3 * t]))
        advance(s)
    # Odometry: residual dx_k - F dx_{k-1}, covariance Q.
    if t > 1:
        w = _whitener(model.process_cov)
        k = np.arange(1, t)
        block(-w @ model.transition, 3 * (k - 1))
        block(w, 3 * k)
        scale = _static_indices(model.layout, model.layout.scale_slice)
        if scale.size:
            block(-w @ model.scale_map, np.full(t - 1, 3 * t + scale[0]))
        advance(3 * (t - 1))
    # Measurements: one whitened row each.
    r = model.row_frame.shape[0]
    rr = row + np.arange(r)
    rows += [np.repeat(rr, 3), np.repeat(rr, model.row_cols.shape[1])]
    cols += [(3 * model.row_frame[:, None] + np.arange(3)).ravel(),
             (3 * t + model.row_cols).ravel()]
    vals += [model.row_robot.ravel(), model.row_vals.ravel()]
    row += r
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(row, 3 * t + s))
    a.eliminate_zeros()  # the padding of the measurement rows and the prior's off-blocks
    return (a.T @ a).tocsr()


@dataclass(frozen=True)
class _Smoothing:
    """Smoothing marginals (additive world coordinates): robot ``(T, 3, 3)``, the static
    state's joint covariance ``(s, s)`` and the aligned ATE bound (m)."""

    robot_cov: FloatArray
    static_cov: FloatArray
    ate_aligned_m: float


def _smooth(model: _LinearModel, truth_robot: FloatArray) -> _Smoothing:
    """Marginals of the whole problem by a Schur complement onto the static state.

    The robot chain's information ``A_rr`` is block tridiagonal, so it is factored in O(T)
    (:func:`_factor_chain`); with ``W = A_rr^-1 A_rs``, the static covariance is
    ``S_ss = (A_ss - A_sr W)^-1`` (s x s, dense: every camera is coupled to every other
    through the trajectory) and the robot blocks are ``(A_rr^-1)_kk + W_k S_ss W_k^T``.
    """
    t, s = model.n_frames, _static_dim(model.layout)
    info = _information(model)
    # Block-tridiagonal entries of the robot chain, read from the sparse matrix.
    i, j = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    k = np.arange(t)[:, None, None]
    diag = np.asarray(info[(3 * k + i).ravel(), (3 * k + j).ravel()]).reshape(t, 3, 3)
    k1 = k[:-1]
    sub = np.asarray(info[(3 * k1 + 3 + i).ravel(), (3 * k1 + j).ravel()]).reshape(t - 1, 3, 3)
    chain = _factor_chain(diag, sub)
    coupling = info[:3 * t, 3 * t:].toarray().reshape(t, 3, s)
    w = chain.solve(coupling)  # (T, 3, s)
    # Products over all robot rows as single (3T, s) matrix products.
    schur = info[3 * t:, 3 * t:].toarray() - coupling.reshape(3 * t, s).T @ w.reshape(3 * t, s)
    static_cov = _spd_inverse(schur)
    ws = (w.reshape(3 * t, s) @ static_cov).reshape(t, 3, s)
    robot_cov = chain.inverse_diagonal() + np.einsum("tis,tjs->tij", ws, w)
    robot_cov = 0.5 * (robot_cov + np.swapaxes(robot_cov, -1, -2))
    return _Smoothing(robot_cov, static_cov,
                      _aligned_ate_bound(chain, w, static_cov, truth_robot, robot_cov))


def _spd_inverse(a: FloatArray) -> FloatArray:
    """Inverse of a small symmetric positive definite matrix ``(s, s)`` by Cholesky; raises
    ``LinAlgError`` if it is not positive definite (a sensor the data cannot determine)."""
    if a.shape[0] == 0:
        return np.zeros((0, 0))
    inv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(a, lower=True), np.eye(a.shape[0]))
    return 0.5 * (inv + inv.T)


def _aligned_ate_bound(chain: _ChainCholesky, w: FloatArray, static_cov: FloatArray,
                       truth_robot: FloatArray, robot_cov: FloatArray) -> float:
    """Bound on the SE(2)-aligned ATE: ``sqrt((tr S_qq - tr((G^T G)^-1 G^T S_qq G)) / T)``.

    S_qq is the joint covariance of all robot positions; with ``R`` the ``(3T, 3)`` functionals
    ``G`` on the robot rows, ``R^T S_rr R = R^T A_rr^-1 R + (W^T R)^T S_ss (W^T R)``: three
    chain solves.
    """
    t = truth_robot.shape[0]
    if t < 2:
        return float("nan")
    g = np.zeros((t, 3, 3))  # per pose: rows x, y (yaw row zero), columns tx, ty, theta
    g[:, :2] = _gauge_rows(truth_robot[:, :2])
    wr = w.reshape(3 * t, -1).T @ g.reshape(3 * t, 3)  # (s, 3)
    gsg = np.einsum("tij,tik->jk", g, chain.solve(g)) + wr.T @ static_cov @ wr
    gtg = np.einsum("tij,tik->jk", g, g)
    explained = float(np.trace(np.linalg.solve(gtg, gsg)))
    total = float(np.sum(robot_cov[:, 0, 0] + robot_cov[:, 1, 1]))
    return float(np.sqrt(max(total - explained, 0.0) / t))


def _filter(model: _LinearModel, cam_align: _Alignment
            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Filtering bound after every update: frames 0..k marginalized onto ``[robot_k, static]``.

    The covariance form of the information recursion (a Kalman filter at the truth, exact for
    the linearized problem): odometry propagates the robot rows; frame k's measurements are a
    rank-r update with ``r`` their rows, ``P -= B^T B`` with ``B = chol(H P H^T + I)^-1 H P``,
    where H touches only the robot and the sensors measured at k. No inverse of the state.

    Returns the robot ``(T, 3, 3)``, camera ``(T, n, d, d)`` and beacon ``(T, m, 2, 2)``
    covariances and the cameras' joint covariance projected for alignment ``(T, 3, d n)``
    (:meth:`_Alignment.project`).
    """
    layout, t = model.layout, model.n_frames
    n, m, dim = layout.n_cameras, layout.n_beacons, layout.dim
    d = layout.camera_dim
    robot_out = np.empty((t, 3, 3))
    cam_out = np.empty((t, n, d, d))
    beacon_out = np.empty((t, m, 2, 2))
    f_cam_out = np.empty((t, 3, d * n))
    p = np.zeros((dim, dim))
    p[:3, :3] = model.robot_prior_cov
    p[layout.static, layout.static] = model.static_prior_cov
    bounds = model.frame_rows()
    scale = (np.zeros(0, dtype=np.intp) if layout.scale_slice is None  # its rows in the state
             else np.arange(layout.scale_slice.start, layout.scale_slice.stop))
    for k in range(t):
        if k:
            a = model.transition[k - 1]
            if scale.size:
                b = model.scale_map[k - 1]
                p[:3] = a @ p[:3] + b @ p[scale]
                corner = p[:3, :3] @ a.T + p[:3, scale] @ b.T
            else:
                p[:3] = a @ p[:3]
                corner = p[:3, :3] @ a.T
            p[3:, :3] = p[:3, 3:].T  # written from the rows, so P stays exactly symmetric
            p[:3, :3] = 0.5 * (corner + corner.T) + model.process_cov[k - 1]
        lo, hi = bounds[k], bounds[k + 1]
        if hi > lo:
            p = _measurement_update(p, model.row_robot[lo:hi], model.row_cols[lo:hi],
                                    model.row_vals[lo:hi])
        robot_out[k] = p[:3, :3]
        cams = p[layout.cameras, layout.cameras]
        cam_out[k] = _diagonal_blocks(cams, 0, n, d)
        beacon_out[k] = _diagonal_blocks(p, layout.beacons.start, m, 2)
        f_cam_out[k] = cam_align.project(cams)
    return robot_out, cam_out, beacon_out, f_cam_out


def _measurement_update(p: FloatArray, robot: FloatArray, cols: NDArray[np.intp],
                        vals: FloatArray) -> FloatArray:
    """Covariance ``(N, N)`` after one frame's whitened rows (:class:`_LinearModel`):
    ``robot (r, 3)`` on the robot, ``vals (r, w)`` at static columns ``cols (r, w)``.

    H has at most 3 + w entries per row, so ``P H^T`` and ``H P H^T`` are gathered column
    combinations; only ``B^T B`` is a dense product (the rank-r update itself).
    """
    state_cols = 3 + cols
    pht = p[:, :3] @ robot.T + np.einsum("nrk,rk->nr", p[:, state_cols], vals)  # (N, r)
    innovation = (robot @ pht[:3] + np.einsum("rk,rkl->rl", vals, pht[state_cols])
                  + np.eye(robot.shape[0]))
    chol = np.linalg.cholesky(0.5 * (innovation + innovation.T))
    # An explicit inverse of the small triangular factor and one product beat a triangular
    # solve with N right-hand sides; the upper triangle stays zero.
    chol_inv, info = scipy.linalg.lapack.dtrtri(chol, lower=1)
    if info:
        raise np.linalg.LinAlgError("singular innovation in the filtering bound")
    b = chol_inv @ pht.T  # (r, N)
    return p - b.T @ b


# ----------------------------------------------------------------------------------------------
# Caching
# ----------------------------------------------------------------------------------------------


def bound_fingerprint(recording: Recording, states: BoundStates = BoundStates()) -> str:
    """Hex digest of everything the bound with the calibration states ``states`` depends on,
    for keying a cache of bounds.

    The truth, which detections and ranges exist (not their values), intrinsics and heights
    (6-DOF cameras: lenses and the detected point's height), pixel covariances, odometry noise,
    range sigma and antenna, and the prior covariances; with calibration states, which ones,
    their priors and truths, and (clock offsets) the timestamps the robot's velocity is taken
    over. Without them the digest is the one it always was.
    """
    import hashlib
    from dataclasses import astuple

    h = hashlib.sha256(b"slacbench-bound-v1")

    def feed(a: object) -> None:
        arr = np.ascontiguousarray(np.asarray(a, dtype=float))
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())

    gt = recording.ground_truth
    if gt is not None:
        for part in (gt.robot, gt.cameras, gt.beacons, gt.range_calibration):
            feed(np.zeros(0) if part is None else part)
    feed(recording.timestamps.shape)
    h.update(repr(astuple(recording.odometry_noise)).encode())
    p = recording.prior
    for part in (p.robot_cov, p.camera_cov, p.beacon_cov, p.range_calibration_cov):
        feed(part)
    if gt is None or gt.range_calibration is None:
        feed(p.range_calibration_mean)  # the linearization point stands in for the truth
    rig = recording.cameras
    if rig is not None:
        feed(rig.detected)
        if gt is not None and gt.robot_seen is not None:  # other digests stay as they were
            feed(gt.robot_seen)
        feed(rig.heights)
        feed(rig.pixel_cov)
        h.update(repr([astuple(i) for i in rig.intrinsics]).encode())
        if rig.camera_dim == 6:  # planar rigs keep the digest they always had
            h.update(repr((rig.camera_dim, rig.point_height,
                           [astuple(lens) for lens in rig.lenses])).encode())
    r = recording.ranges
    if r is not None:
        feed(r.frame)
        feed(r.beacon)
        feed(r.antenna)
        h.update(repr((r.sigma, r.calibration_groups)).encode())
    split = _bumps(recording)
    if split:  # a still world keeps the digest it always had
        assert gt is not None and gt.camera_track is not None
        h.update(repr(sorted(split.items())).encode())
        feed(np.asarray(gt.camera_track)[0, sorted(split)])
    if states.names:
        h.update(repr(states.names).encode())
        scale = None if gt is None else gt.odometry_scale
        offsets = None if gt is None else gt.camera_time_offset
        if states.odometry_scale:
            feed(p.odometry_scale_std)
            feed(np.zeros(0) if scale is None else scale)
        if states.time_offsets:
            feed(p.camera_time_offset_std)
            feed(np.zeros(0) if offsets is None else offsets)
            feed(recording.timestamps)
    return h.hexdigest()


_ARRAY_FIELDS = ("robot_cov", "robot_filter_cov", "camera_cov", "camera_cov_aligned",
                 "camera_cov_per_update", "camera_cov_aligned_per_update", "beacon_cov",
                 "beacon_cov_aligned", "beacon_cov_per_update", "calibration_cov",
                 "camera_euler_rate", "odometry_scale_cov", "camera_time_offset_cov")
_SCALAR_FIELDS = ("robot_ate_m", "robot_ate_aligned_m", "robot_heading_rad")


def save_bound(bound: CramerRaoBound, path: str) -> None:
    """Write a bound to an ``.npz`` file (read back with :func:`load_bound`)."""
    arrays = {name: np.asarray(getattr(bound, name)) for name in _ARRAY_FIELDS}
    arrays.update({name: np.array(getattr(bound, name)) for name in _SCALAR_FIELDS})
    arrays["linearized_at_prior"] = np.array(list(bound.linearized_at_prior), dtype=str)
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]


def load_bound(path: str) -> CramerRaoBound:
    """Read a bound written by :func:`save_bound`; a malformed file raises :class:`BoundError`."""
    try:
        with np.load(path, allow_pickle=False) as npz:
            kw: dict[str, object] = {name: np.array(npz[name]) for name in _ARRAY_FIELDS}
            kw.update({name: float(npz[name]) for name in _SCALAR_FIELDS})
            kw["linearized_at_prior"] = tuple(str(s) for s in npz["linearized_at_prior"])
        # Constructing validates the shapes: a camera dimension other than 3 or 6 or arrays of
        # different camera counts are a malformed file too.
        return CramerRaoBound(**kw)  # type: ignore[arg-type]
    except (OSError, KeyError, ValueError) as exc:
        raise BoundError(f"cannot read bound file {path}: {exc}") from None
