"""GTSAM smoothers with 6-DOF (``Pose3``) cameras: the pixel factor over the shared ``project6``
against GTSAM's own retractions, the camera prior in the ``Pose3`` tangent, and batch and iSAM2
on a small recording of four tilted ceiling-height cameras with distorting lenses: convergence
from the priors, covariance consistency (NEES) and the conformance suite."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.models import LensIntrinsics, OdometryNoise
from slacbench.core.recording import CameraRig, GroundTruth, Prior, Recording
from slacbench.estimators import gtsam_builtin as gb
from slacbench.estimators import gtsam_factors as gf
from slacbench.estimators.base import Estimate
from slacbench.estimators.gtsam_smoothers import (
    BatchSmootherConfig,
    GtsamBatchSmoother,
    GtsamIsam2Smoother,
    Isam2SmootherConfig,
)
from slacbench.estimators.testing import estimator_checks
from slacbench.eval.cameras import camera6_errors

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


@pytest.fixture(scope="module")
def batch_builtin(recording: Recording) -> Estimate:
    return GtsamBatchSmoother(BatchSmootherConfig(formulation="builtin")).run(
        recording, np.random.default_rng(0))


@pytest.fixture(scope="module")
def isam2_builtin(recording: Recording) -> Estimate:
    return GtsamIsam2Smoother(Isam2SmootherConfig(formulation="builtin")).run(
        recording, np.random.default_rng(0))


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
    the planar SE(2) gauge fit, as the metrics measure them."""
    errors = camera6_errors(est, ref)
    return errors.trans_aligned_m, errors.rot_aligned_deg


@pytest.mark.parametrize("which", ["batch", "isam2", "batch_builtin", "isam2_builtin"])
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
    priors leave) over a few seeds: chi-square with 6 degrees of freedom, mean 6. The built-in
    formulation keeps it quick; it has the custom one's minimum and marginals (test below)."""
    nees = []
    config = BatchSmootherConfig(formulation="builtin")
    for seed in range(4):
        rec = build_recording(np.random.default_rng(100 + seed), n_frames=60, dt=0.5)
        est = GtsamBatchSmoother(config).run(rec, np.random.default_rng(0))
        assert est.cameras is not None and est.cameras_cov is not None
        assert rec.ground_truth is not None and rec.ground_truth.cameras is not None
        error = est.cameras[-1] - rec.ground_truth.cameras
        error[:, 3:] = models.wrap_angle(error[:, 3:])
        nees += [float(e @ np.linalg.solve(s, e)) for e, s in zip(error, est.cameras_cov[-1],
                                                                   strict=True)]
    # 16 draws of chi2(6): their mean has std 0.87; a covariance off by 2x in every direction
    # would move it to 3 or 12.
    assert 3.8 < np.mean(nees) < 9.0, nees


def test_both_smoothers_declare_6dof_cameras(recording: Recording) -> None:
    for cls in (GtsamBatchSmoother, GtsamIsam2Smoother):
        assert cls.camera_dof == (3, 6)
        assert cls().supports(recording) is None


@pytest.mark.parametrize("cls", [GtsamBatchSmoother, GtsamIsam2Smoother], ids=lambda c: c.name)
def test_conformance_on_a_6dof_recording(cls: type) -> None:
    short = build_recording(np.random.default_rng(8), n_frames=25, dt=0.8)
    for check in estimator_checks(cls, recordings=[lambda: short]):
        check()


# -- the built-in formulation ----------------------------------------------------------------------


def test_builtin_projection_factor_is_the_pixel6_factor(recording: Recording) -> None:
    """GTSAM's projection factor on (camera Pose3, point Point3) gives the shared model's error,
    and its camera Jacobian the shared model's, in the same Pose3 tangent."""
    robot = np.array([-0.7, 1.1, 2.0])
    camera = models.camera6_retract(TRUE_CAMERAS[1], [0.02, -0.03, 0.01, 0.04, 0.05, -0.02])
    z = np.array([300.0, 250.0])
    custom = gf.pixel6_factor(gf.robot_key(0), gf.camera_key(0), z, np.eye(2), LENS, POINT_HEIGHT)
    builtin = gb.projection6_factor(gb.point_key(0), gf.camera_key(0), z, np.eye(2),
                                    gb.cal3ds2(LENS))
    values = _values(robot, camera)
    values.insert(gb.point_key(0), np.array([robot[0], robot[1], POINT_HEIGHT]))
    np.testing.assert_allclose(builtin.unwhitenedError(values), custom.unwhitenedError(values),
                               atol=1e-9)
    a_custom, _ = custom.linearize(values).jacobian()
    a_builtin, _ = builtin.linearize(values).jacobian()  # columns: camera (6), point (3)
    np.testing.assert_allclose(a_builtin[:, :6], a_custom[:, 3:], rtol=1e-9, atol=1e-8)


def test_point_tie_jacobians_match_gtsam_numerics() -> None:
    factor = gb.point_factor(gf.robot_key(0), gb.point_key(0), POINT_HEIGHT)
    values = gtsam.Values()
    values.insert(gf.robot_key(0), gf.pose2([0.4, -0.2, 2.3]))
    values.insert(gb.point_key(0), np.array([0.41, -0.25, 0.27]))
    a, _ = factor.linearize(gtsam.Values(values)).jacobian()
    a = a * gb.POINT_TIE_SIGMA  # unwhiten
    eps = 1e-6
    for col, (key, dim) in enumerate(((gf.robot_key(0), 3), (gb.point_key(0), 3))):
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = eps
            plus, minus = gtsam.Values(values), gtsam.Values(values)
            if col == 0:
                plus.update(key, values.atPose2(key).retract(d))
                minus.update(key, values.atPose2(key).retract(-d))
            else:
                plus.update(key, values.atPoint3(key) + d)
                minus.update(key, values.atPoint3(key) - d)
            numeric = (factor.unwhitenedError(plus) - factor.unwhitenedError(minus)) / (2 * eps)
            np.testing.assert_allclose(a[:, 3 * col + i], numeric, atol=1e-8)
    np.testing.assert_allclose(factor.unwhitenedError(values), [0.01, -0.05, 0.27 - POINT_HEIGHT],
                               atol=1e-12)


def test_builtin_formulation_reaches_the_custom_minimum(batch: Estimate, batch_builtin: Estimate,
                                                        isam2: Estimate,
                                                        isam2_builtin: Estimate) -> None:
    for custom, builtin, atol in ((batch, batch_builtin, 1e-4), (isam2, isam2_builtin, 0.01)):
        assert custom.cameras is not None and builtin.cameras is not None
        assert custom.cameras_cov is not None and builtin.cameras_cov is not None
        np.testing.assert_allclose(builtin.cameras[-1], custom.cameras[-1], atol=atol)
        np.testing.assert_allclose(builtin.robot, custom.robot, atol=atol)
    assert batch.cameras_cov is not None and batch_builtin.cameras_cov is not None
    np.testing.assert_allclose(batch_builtin.cameras_cov[-1], batch.cameras_cov[-1], rtol=1e-3,
                               atol=1e-9)


def test_builtin_formulation_refuses_a_lens_with_k3_in_one_line(recording: Recording) -> None:
    assert recording.cameras is not None
    lenses = list(recording.cameras.lenses)
    lenses[2] = dataclasses.replace(LENS, k3=0.004)
    rec = dataclasses.replace(recording, cameras=dataclasses.replace(recording.cameras,
                                                                     lenses=tuple(lenses)))
    for cls, config in ((GtsamBatchSmoother, BatchSmootherConfig(formulation="builtin")),
                        (GtsamIsam2Smoother, Isam2SmootherConfig(formulation="builtin"))):
        reason = cls(config).supports(rec)
        assert reason is not None and "\n" not in reason
        assert reason.startswith(f"{cls.name}: formulation=builtin") and "camera 2" in reason
        assert cls().supports(rec) is None  # the custom formulation models k3
    with pytest.raises(gf.FactorGraphError, match="k3"):
        GtsamBatchSmoother(BatchSmootherConfig(formulation="builtin")).run(
            rec, np.random.default_rng(0))
