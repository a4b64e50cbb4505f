"""GTSAM smoothers with 6-DOF (``Pose3``) cameras: the pixel factor over the shared ``project6``
against GTSAM's own retractions, the camera prior in the ``Pose3`` tangent, and batch and iSAM2
on a small recording of four tilted ceiling-height cameras with distorting lenses: convergence
from the priors, covariance consistency (NEES) and the conformance suite."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.models import LensIntrinsics, OdometryNoise
from slacbench.core.recording import CameraRig, GroundTruth, Prior, Recording
from slacbench.estimators import gtsam_factors as gf
from slacbench.estimators.base import Estimate
from slacbench.estimators.gtsam_smoothers import (
    BatchSmootherConfig,
    GtsamBatchSmoother,
    GtsamIsam2Smoother,
)
from slacbench.estimators.testing import estimator_checks
from slacbench.eval.trajectory import align_se2

POINT_HEIGHT = 0.3  # m above the floor
PIXEL_SIGMA = 1.0  # px
#: [x, y, z, roll, pitch, yaw] (m, rad): four cameras near the ceiling pitched 45-75 deg down,
#: looking in at the middle of a 5 m x 4.5 m room.
TRUE_CAMERAS = np.array([
    [-2.5, -2.0, 2.7, math.radians(2.0), math.radians(50.0), math.radians(40.0)],
    [2.5, -2.0, 2.9, math.radians(-3.0), math.radians(60.0), math.radians(130.0)],
    [2.5, 2.5, 2.6, math.radians(1.0), math.radians(45.0), math.radians(-135.0)],
    [0.0, 0.5, 3.0, math.radians(0.5), math.radians(75.0), math.radians(-90.0)],
])
#: A wide lens with barrel and a little tangential distortion (no k3: GTSAM's Cal3DS2 has none).
LENS = LensIntrinsics(fx=300.0, fy=300.0, k1=-0.2, k2=0.04, p1=5e-4, p2=-3e-4)
#: Hand-measured priors: 0.3 m, 0.1 m in height, 5 deg on each angle (1-sigma).
PRIOR_SIGMAS = np.array([0.3, 0.3, 0.1, *np.radians([5.0, 5.0, 5.0])])


def figure_eight(n_frames: int) -> np.ndarray:
    """Poses ``(T, 3)`` (m, rad) of one and a half laps of a figure of eight about the room's
    middle, heading along the direction of travel."""
    a = np.linspace(0.0, 3.0 * np.pi, n_frames)
    xy = np.column_stack([1.8 * np.cos(a), 0.3 + 1.1 * np.sin(2.0 * a) + 0.2 * np.sin(a)])
    step = np.diff(xy, axis=0)
    yaw = np.arctan2(step[:, 1], step[:, 0])
    return np.column_stack([xy, np.append(yaw, yaw[-1])])


def build_recording(rng: np.random.Generator, n_frames: int = 100, dt: float = 0.3) -> Recording:
    """A 6-DOF recording drawn from rng: odometry with the default noise, detections from
    ``project6`` of the truth plus pixel noise, camera priors drawn about the truth."""
    truth = figure_eight(n_frames)
    noise = OdometryNoise()
    odometry = models.relative_increments(truth)
    for k in range(1, n_frames):
        cov = models.odometry_covariance(odometry[k], noise)
        odometry[k] = odometry[k] + rng.multivariate_normal(np.zeros(3), cov)
    n = TRUE_CAMERAS.shape[0]
    lenses = (LENS,) * n
    pixels, _, in_view = models.project6(truth, TRUE_CAMERAS, lenses, POINT_HEIGHT)
    noisy = pixels + rng.normal(0.0, PIXEL_SIGMA, size=pixels.shape)
    detected = in_view & np.all((noisy >= 0) & (noisy < [LENS.width, LENS.height]), axis=-1)
    rig = CameraRig(camera_dim=6, lenses=lenses, point_height=POINT_HEIGHT,
                    pixel_cov=np.tile(PIXEL_SIGMA**2 * np.eye(2), (n, 1, 1)),
                    detections=np.where(detected[..., None], noisy, np.nan), detected=detected)
    prior = Prior(robot_mean=truth[0], robot_cov=np.diag([0.01, 0.01, 0.01]) ** 2,
                  camera_mean=TRUE_CAMERAS + rng.normal(0.0, PRIOR_SIGMAS, size=(n, 6)),
                  camera_cov=np.tile(np.diag(PRIOR_SIGMAS**2), (n, 1, 1)))
    return Recording(name="ceiling-hand-built", timestamps=dt * np.arange(n_frames),
                     odometry=odometry, odometry_noise=noise, prior=prior, cameras=rig,
                     ground_truth=GroundTruth(robot=truth, cameras=TRUE_CAMERAS))


@pytest.fixture(scope="module")
def recording() -> Recording:
    return build_recording(np.random.default_rng(3))


@pytest.fixture(scope="module")
def batch(recording: Recording) -> Estimate:
    return GtsamBatchSmoother().run(recording, np.random.default_rng(0))


@pytest.fixture(scope="module")
def isam2(recording: Recording) -> Estimate:
    return GtsamIsam2Smoother().run(recording, np.random.default_rng(0))


# -- factor and prior ----------------------------------------------------------------------------


def _values(robot: np.ndarray, camera: np.ndarray) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(gf.robot_key(0), gf.pose2(robot))
    values.insert(gf.camera_key(0), gf.pose3(camera))
    return values


def _numeric_jacobians(factor: gtsam.NonlinearFactor, values: gtsam.Values,
                       eps: float = 1e-6) -> list[np.ndarray]:
    """Central differences of the unwhitened error along GTSAM's own retraction of the robot
    ``Pose2`` and the camera ``Pose3``."""
    out = []
    for key, dim, at in ((gf.robot_key(0), 3, values.atPose2), (gf.camera_key(0), 6, values.atPose3)):
        cols = []
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = eps
            plus, minus = gtsam.Values(values), gtsam.Values(values)
            plus.update(key, at(key).retract(d))
            minus.update(key, at(key).retract(-d))
            cols.append((factor.unwhitenedError(plus) - factor.unwhitenedError(minus)) / (2 * eps))
        out.append(np.column_stack(cols))
    return out


def test_pose3_of_a_camera_is_the_models_world_from_body_pose() -> None:
    camera = np.array([1.0, -2.0, 2.7, 0.05, 1.2, -2.4])
    pose = gf.pose3(camera)
    np.testing.assert_allclose(pose.rotation().matrix(),
                               gtsam.Rot3.Ypr(camera[5], camera[4], camera[3]).matrix(), atol=1e-12)
    np.testing.assert_allclose(pose.translation(), camera[:3])
    np.testing.assert_allclose(gf.pose3_array(pose), camera, atol=1e-12)
    # Pose3's retraction is the model's camera6_retract.
    xi = np.array([0.02, -0.01, 0.03, 0.1, -0.05, 0.02])
    np.testing.assert_allclose(gf.pose3_array(pose.retract(xi)),
                               models.camera6_retract(camera, xi), atol=1e-12)


@pytest.mark.parametrize("camera", list(range(TRUE_CAMERAS.shape[0])))
def test_pixel6_factor_error_and_jacobians_match_gtsam_numerics(camera: int) -> None:
    robot = np.array([0.4, 0.6, 0.9])
    cam = TRUE_CAMERAS[camera]
    px, _, in_view = models.project6(robot, cam, LENS, POINT_HEIGHT)
    assert in_view[0, 0]
    z = px[0, 0] + np.array([1.5, -2.0])
    factor = gf.pixel6_factor(gf.robot_key(0), gf.camera_key(0), z, np.eye(2), LENS, POINT_HEIGHT)
    # A camera away from the truth, so the Jacobians are checked off the solution too.
    values = _values(robot + [0.05, -0.03, 0.2], models.camera6_retract(cam, [0.02, 0.03, -0.01,
                                                                             0.05, -0.04, 0.1]))
    a, _ = factor.linearize(values).jacobian()  # unit noise: the unwhitened Jacobians
    numeric = _numeric_jacobians(factor, values)
    np.testing.assert_allclose(a[:, :3], numeric[0], rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(a[:, 3:], numeric[1], rtol=1e-6, atol=1e-5)
    at_truth = _values(robot, cam)
    np.testing.assert_allclose(factor.unwhitenedError(at_truth), [-1.5, 2.0], atol=1e-9)
    assert factor.error(at_truth) == pytest.approx(0.5 * (1.5**2 + 2.0**2))


def test_camera_prior_is_the_euler_covariance_in_the_pose3_tangent(recording: Recording) -> None:
    """To first order the Pose3 prior's error is the Mahalanobis distance of the Euler-angle
    parameter step under the recording's (6, 6) prior covariance."""
    prior = [f for f in gf.prior_factors(recording) if isinstance(f, gtsam.PriorFactorPose3)]
    assert len(prior) == recording.n_cameras
    j = 2
    mean, cov = recording.prior.camera_mean[j], recording.prior.camera_cov[j]
    step = 1e-4 * np.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0])
    values = gtsam.Values()
    values.insert(gf.camera_key(j), gf.pose3(mean + step))
    assert prior[j].error(values) == pytest.approx(0.5 * step @ np.linalg.solve(cov, step),
                                                   rel=1e-3)


def test_graph_of_a_6dof_recording_is_zero_at_noise_free_truth(recording: Recording) -> None:
    truth = recording.ground_truth
    assert truth is not None and truth.robot is not None and recording.cameras is not None
    pixels, _, _ = models.project6(truth.robot, truth.cameras, recording.cameras.lenses,
                                   POINT_HEIGHT)
    exact = Recording(
        name="exact", timestamps=recording.timestamps,
        odometry=models.relative_increments(truth.robot), odometry_noise=recording.odometry_noise,
        prior=Prior(robot_mean=truth.robot[0], robot_cov=recording.prior.robot_cov,
                    camera_mean=truth.cameras, camera_cov=recording.prior.camera_cov),
        cameras=CameraRig(camera_dim=6, lenses=recording.cameras.lenses, point_height=POINT_HEIGHT,
                          pixel_cov=recording.cameras.pixel_cov,
                          detections=np.where(recording.cameras.detected[..., None], pixels, np.nan),
                          detected=recording.cameras.detected),
        ground_truth=truth)
    graph = gf.build_graph(exact)
    n_det = int(recording.cameras.detected.sum())
    assert graph.size() == 1 + recording.n_cameras + (recording.n_frames - 1) + n_det
    values = gf.initial_values(exact, "truth")
    assert graph.error(values) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(gf.values_to_arrays(exact, values)["cameras"], truth.cameras,
                               atol=1e-12)


# -- smoothers -----------------------------------------------------------------------------------


def _aligned_errors(est: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-camera position (m) and geodesic rotation (deg) errors of cameras ``(n, 6)`` after
    the planar SE(2) gauge fit of their positions (which moves x, y and yaw only)."""
    tx, ty, angle = align_se2(est[:, :2], ref[:, :2])
    c, s = math.cos(angle), math.sin(angle)
    moved = est.copy()
    moved[:, 0] = c * est[:, 0] - s * est[:, 1] + tx
    moved[:, 1] = s * est[:, 0] + c * est[:, 1] + ty
    moved[:, 5] = models.wrap_angle(est[:, 5] + angle)
    trans = np.linalg.norm(moved[:, :3] - ref[:, :3], axis=1)
    relative = np.swapaxes(models.camera6_rotations(moved), -1, -2) @ models.camera6_rotations(ref)
    return trans, np.degrees(np.linalg.norm(models.so3_log(relative), axis=1))


@pytest.mark.parametrize("which", ["batch", "isam2"])
def test_smoothers_bring_6dof_cameras_from_the_prior_to_the_truth(
        recording: Recording, which: str, request: pytest.FixtureRequest) -> None:
    est: Estimate = request.getfixturevalue(which)
    assert est.cameras is not None and est.cameras_cov is not None
    assert est.cameras.shape == (recording.n_frames, 4, 6)
    assert est.cameras_cov.shape == (recording.n_frames, 4, 6, 6)
    truth = recording.ground_truth
    assert truth is not None and truth.cameras is not None
    trans, rot = _aligned_errors(est.cameras[-1], truth.cameras)
    prior_trans, prior_rot = _aligned_errors(recording.prior.camera_mean, truth.cameras)
    assert trans.max() < 0.04 and trans.max() < 0.2 * prior_trans.max(), trans
    assert rot.max() < 1.0 and rot.max() < 0.2 * prior_rot.max(), rot
    # Height, roll and pitch are fixed by the images, not the gauge: absolutely right too.
    assert np.abs(est.cameras[-1][:, 2] - truth.cameras[:, 2]).max() < 0.03
    assert np.degrees(np.abs(est.cameras[-1][:, 3:5] - truth.cameras[:, 3:5])).max() < 1.0
    # The covariance is over the parameter vector: far below the prior's in z, roll and pitch.
    sigma = np.sqrt(np.diagonal(est.cameras_cov[-1], axis1=-2, axis2=-1))
    assert np.all(sigma[:, 2:5] < 0.2 * PRIOR_SIGMAS[2:5])


def test_isam2_final_cameras_agree_with_the_batch(batch: Estimate, isam2: Estimate) -> None:
    assert batch.cameras is not None and isam2.cameras is not None
    assert batch.cameras_cov is not None and isam2.cameras_cov is not None
    np.testing.assert_allclose(isam2.cameras[-1][:, :3], batch.cameras[-1][:, :3], atol=2e-3)
    np.testing.assert_allclose(isam2.cameras[-1][:, 3:], batch.cameras[-1][:, 3:], atol=2e-3)
    # Same marginals: standard deviations within 5 %, correlations within 0.05.
    sigma_b = np.sqrt(np.diagonal(batch.cameras_cov[-1], axis1=-2, axis2=-1))
    sigma_i = np.sqrt(np.diagonal(isam2.cameras_cov[-1], axis1=-2, axis2=-1))
    np.testing.assert_allclose(sigma_i, sigma_b, rtol=0.05)
    np.testing.assert_allclose(isam2.cameras_cov[-1] / (sigma_i[..., None] * sigma_i[..., None, :]),
                               batch.cameras_cov[-1] / (sigma_b[..., None] * sigma_b[..., None, :]),
                               atol=0.05)


def test_batch_covariance_is_consistent_over_seeds() -> None:
    """NEES of each camera's final 6-vector (absolute: the covariance includes the gauge the
    priors leave) over a few seeds: chi-square with 6 degrees of freedom, mean 6."""
    nees = []
    config = BatchSmootherConfig(max_iterations=20)
    for seed in range(3):
        rec = build_recording(np.random.default_rng(100 + seed), n_frames=60, dt=0.5)
        est = GtsamBatchSmoother(config).run(rec, np.random.default_rng(0))
        assert est.cameras is not None and est.cameras_cov is not None
        assert rec.ground_truth is not None and rec.ground_truth.cameras is not None
        error = est.cameras[-1] - rec.ground_truth.cameras
        error[:, 3:] = models.wrap_angle(error[:, 3:])
        nees += [float(e @ np.linalg.solve(s, e)) for e, s in zip(error, est.cameras_cov[-1],
                                                                   strict=True)]
    # 12 draws of chi2(6): their mean has std 1; a covariance off by 2x in every direction
    # would move it to 3 or 12.
    assert 3.5 < np.mean(nees) < 9.5, nees


def test_both_smoothers_declare_6dof_cameras(recording: Recording) -> None:
    for cls in (GtsamBatchSmoother, GtsamIsam2Smoother):
        assert cls.camera_dof == (3, 6)
        assert cls().supports(recording) is None


@pytest.mark.parametrize("cls", [GtsamBatchSmoother, GtsamIsam2Smoother], ids=lambda c: c.name)
def test_conformance_on_a_6dof_recording(cls: type) -> None:
    short = build_recording(np.random.default_rng(8), n_frames=25, dt=0.8)
    for check in estimator_checks(cls, recordings=[lambda: short]):
        check()
