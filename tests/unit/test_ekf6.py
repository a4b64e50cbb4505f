"""The joint EKF with 6-DOF cameras: the error state over each camera's Pose3 tangent, the
iterated update as one frame's MAP, convergence and consistency on ``ceiling-4cam``, and the
conformance suite on a 6-DOF recording."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.ekf import (
    EKFConfig,
    SLACExtendedKalmanFilter,
    SLACKalmanFilter,
    initial_state,
)
from slacbench.estimators.testing import estimator_checks


@pytest.fixture(scope="module")
def ceiling() -> Recording:
    return simulate(load_scenario("ceiling-4cam"), 0)


def camera_errors(cameras: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (m) and geodesic rotation error (deg) of cameras ``(n, 6)``."""
    rel = np.swapaxes(models.camera6_rotations(cameras), -1, -2) @ models.camera6_rotations(truth)
    return (np.linalg.norm(cameras[:, :3] - truth[:, :3], axis=1),
            np.degrees(np.linalg.norm(models.so3_log(rel), axis=1)))


def parameter_error(cameras: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``cameras - truth`` ``(n, 6)`` with the angles wrapped."""
    err = cameras - truth
    err[:, 3:] = models.wrap_angle(err[:, 3:])
    return err


@pytest.mark.parametrize("scale", [1e-6, 4e-3, 0.05, 0.6, 2.5])
def test_the_retraction_jacobian_is_se3s_right_jacobian(scale):
    rng = np.random.default_rng(3)
    camera = np.array([0.4, -1.0, 2.7, 0.1, 1.1, -2.0])
    xi = scale * rng.normal(size=6)
    moved = models.camera6_retract(camera, xi)
    h = 1e-6
    numeric = np.empty((6, 6))
    for j in range(6):
        d = np.zeros(6)
        d[j] = h
        numeric[:, j] = (models.camera6_local(moved, models.camera6_retract(camera, xi + d))
                         - models.camera6_local(moved, models.camera6_retract(camera, xi - d))) / (2 * h)
    np.testing.assert_allclose(models.camera6_retract_jacobian(xi), numeric, atol=1e-8)
    # Batched like every model function.
    batch = models.camera6_retract_jacobian(np.stack([xi, 2 * xi]))
    np.testing.assert_allclose(batch[0], models.camera6_retract_jacobian(xi))


def test_the_prior_enters_the_tangent_and_comes_back_as_given(ceiling):
    kf = SLACKalmanFilter(ceiling, EKFConfig())
    kf.x, kf.P = initial_state(ceiling)
    lay = ceiling.layout
    to_tangent = models.camera6_params_to_tangent(ceiling.prior.camera_mean[1])
    np.testing.assert_allclose(kf.P[lay.camera(1), lay.camera(1)],
                               to_tangent @ ceiling.prior.camera_cov[1] @ to_tangent.T)
    snap = SLACExtendedKalmanFilter().snapshot(type("S", (), {"filter": kf, "used": 0})())
    assert snap.cameras is not None and snap.cameras_cov is not None
    np.testing.assert_array_equal(snap.cameras, ceiling.prior.camera_mean)
    np.testing.assert_allclose(snap.cameras_cov, ceiling.prior.camera_cov, atol=1e-15)


def test_the_measurement_jacobian_is_the_tangents_one(ceiling):
    kf = SLACKalmanFilter(ceiling, EKFConfig())
    x, _ = initial_state(ceiling)
    kf.x = x
    meas = kf.frame_measurements(0)
    assert meas is not None and len(meas.cameras) >= 2
    H = kf.measurement_jacobian(x, meas)
    h = 1e-6
    numeric = np.empty_like(H)
    for j in range(x.size):
        d = np.zeros(x.size)
        d[j] = h
        numeric[:, j] = (kf.measurement_function(kf.retract(x, d), meas)
                         - kf.measurement_function(kf.retract(x, -d), meas)) / (2 * h)
    np.testing.assert_allclose(H, numeric, atol=1e-4 * np.abs(H).max())


def test_the_measurements_do_not_see_the_gauge(ceiling):
    """The planar gauge (a world translation and a turn about the vertical) leaves every
    predicted pixel as it is: the measurement Jacobian annihilates the gauge basis."""
    kf = SLACKalmanFilter(ceiling, EKFConfig())
    x, _ = initial_state(ceiling)
    kf.x = x
    meas = kf.frame_measurements(0)
    assert meas is not None
    H = kf.measurement_jacobian(x, meas)
    G = kf.gauge_basis(x)
    assert np.abs(H @ G).max() < 1e-9 * np.abs(H).max()
    moved = kf.retract(x, G @ np.array([1e-3, -2e-3, 1e-3]))
    np.testing.assert_allclose(kf.measurement_function(moved, meas),
                               kf.measurement_function(x, meas), atol=1e-3)
    projection = kf.gauge_projection(x)
    np.testing.assert_allclose(projection @ G, 0.0, atol=1e-12)
    np.testing.assert_allclose(projection @ projection, projection, atol=1e-12)


def test_the_iterated_update_nearly_reaches_the_frames_map(ceiling):
    """Gauss-Newton in the prior's tangent with the gauge held: within a thousandth of the
    minimum of the frame's cost ``|e|^2_P0 + |z - h(x0 (+) e)|^2_R`` (a generic solver's),
    which one linearization (the plain EKF) misses."""
    kf = SLACKalmanFilter(ceiling, EKFConfig(iterations=30))
    x0, P0 = initial_state(ceiling)
    kf.x, kf.P = x0.copy(), P0.copy()
    meas = kf.frame_measurements(0)
    assert meas is not None
    kf.update_frame(0)
    prior_root = np.linalg.cholesky(np.linalg.inv(P0))
    noise_root = np.linalg.cholesky(np.linalg.inv(meas.R))

    def cost(e: np.ndarray) -> float:
        predicted = kf.measurement_function(kf.retract(x0, e), meas)
        return float(np.sum((prior_root.T @ e) ** 2)
                     + np.sum((noise_root.T @ (meas.z - predicted)) ** 2))

    def residual(e: np.ndarray) -> np.ndarray:
        predicted = kf.measurement_function(kf.retract(x0, e), meas)
        return np.concatenate([prior_root.T @ e, noise_root.T @ (meas.z - predicted)])

    best = least_squares(residual, np.zeros_like(x0), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    minimum = float(np.sum(best.fun ** 2))
    iterated = cost(kf.state_difference(kf.x, x0))
    assert minimum <= iterated < minimum * 1.001
    plain = SLACKalmanFilter(ceiling, EKFConfig(iterations=1))
    plain.x, plain.P = x0.copy(), P0.copy()
    plain.update_frame(0)
    assert cost(plain.state_difference(plain.x, x0)) > 1.05 * minimum


def test_ekf_calibrates_ceiling_cameras_well_below_their_prior(ceiling):
    truth = ceiling.ground_truth.cameras
    est = SLACExtendedKalmanFilter().run(ceiling, np.random.default_rng(0))
    assert est.cameras is not None and est.cameras.shape == (ceiling.n_frames, 4, 6)
    assert est.cameras_cov is not None and est.cameras_cov.shape == (ceiling.n_frames, 4, 6, 6)
    pos0, rot0 = camera_errors(ceiling.prior.camera_mean, truth)
    pos, rot = camera_errors(est.cameras[-1], truth)
    # Prior sigmas: 0.3 m on x and y, 0.1 m in height, 5 deg on each angle. What is left is
    # mostly the planar gauge (x, y and yaw of the whole scene), which only the priors fix.
    assert pos0.mean() > 0.25 and rot0.mean() > 4.0
    assert pos.max() < 0.2 and rot.max() < 2.0
    # Height, roll and pitch are not in the gauge: the images fix them.
    err = parameter_error(est.cameras[-1], truth)
    assert np.abs(err[:, 2]).max() < 0.03
    assert np.degrees(np.abs(err[:, 3:5])).max() < 0.6


@pytest.mark.parametrize("iterations", [1, 3])
def test_camera_covariance_is_consistent_over_seeds(iterations):
    """The final cameras' NEES over the 6-dim parameter vector, averaged over 3 seeds and 4
    cameras (12 values, each 6 dof when consistent; the EKF is slightly optimistic)."""
    nees = []
    for seed in range(3):
        rec = simulate(load_scenario("ceiling-4cam"), seed).window(0, 100)
        est = SLACExtendedKalmanFilter(EKFConfig(iterations=iterations)).run(
            rec, np.random.default_rng(0))
        assert est.cameras is not None and est.cameras_cov is not None
        err = parameter_error(est.cameras[-1], rec.ground_truth.cameras)
        nees += [float(e @ np.linalg.solve(cov, e)) for e, cov in zip(err, est.cameras_cov[-1],
                                                                       strict=True)]
        cov = est.cameras_cov
        np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), atol=1e-12)
        assert np.linalg.eigvalsh(cov).min() > 0
    assert 3.0 < np.mean(nees) < 12.0, nees


@pytest.fixture(scope="module")
def short_ceiling(ceiling) -> Recording:
    return ceiling.window(0, 40)


@pytest.mark.parametrize("check", range(7))
def test_conformance_on_a_6dof_recording(short_ceiling, check):
    checks = estimator_checks(SLACExtendedKalmanFilter, [lambda: short_ceiling])
    assert len(checks) == 7
    checks[check]()


def test_ekf_handles_both_camera_models(ceiling):
    assert SLACExtendedKalmanFilter().supports(ceiling) is None
    assert SLACExtendedKalmanFilter.camera_dof == (3, 6)
