"""The Rao-Blackwellized particle filter with 6-DOF cameras: per-particle error-state Gaussians
over each camera's Pose3 tangent, their iterated update as the MAP of one detection, the gauge
on x, y and yaw, calibration on ``ceiling-4cam`` and the conformance suite."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.rbpf import (
    GaugePrior,
    RaoBlackwellizedParticleFilter,
    RBPFConfig,
    camera_measurement,
    iterated_update,
    mixture_moments,
)
from slacbench.estimators.testing import estimator_checks


@pytest.fixture(scope="module")
def ceiling() -> Recording:
    return simulate(load_scenario("ceiling-4cam"), 0)


def test_the_sensor_update_is_one_detections_map(ceiling):
    """With the robot held at a pose, a camera Gaussian (mean, covariance over the tangent at
    the mean) updated by one detection lands where a generic solver of
    ``|e|^2_P + |z - h(mean (+) e)|^2_R`` does; two particles at once."""
    k = int(np.flatnonzero(ceiling.cameras.detected[:, 2])[10])
    meas = camera_measurement(ceiling, k, 2)
    assert meas.pose3
    poses = np.stack([ceiling.ground_truth.robot[k], ceiling.ground_truth.robot[k] + 0.05])
    means = np.stack([ceiling.prior.camera_mean[2], ceiling.ground_truth.cameras[2]])
    to_tangent = models.camera6_params_to_tangent(means)
    covs = to_tangent @ ceiling.prior.camera_cov[2] @ np.swapaxes(to_tangent, 1, 2)
    new_means, new_covs, applies = iterated_update(poses, means, covs, meas, 30)
    assert applies.all()
    noise_root = np.linalg.cholesky(np.linalg.inv(meas.R))
    for i in range(2):
        prior_root = np.linalg.cholesky(np.linalg.inv(covs[i]))

        def residual(e: np.ndarray, i: int = i, prior_root: np.ndarray = prior_root) -> np.ndarray:
            moved = models.camera6_retract(means[i], e)
            pixels = meas.predict(poses[i:i + 1], moved[None])[0][0]
            return np.concatenate([prior_root.T @ e, noise_root.T @ (meas.z - pixels)])

        best = least_squares(residual, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15)
        found = models.camera6_local(means[i], new_means[i])
        np.testing.assert_allclose(found, best.x, atol=1e-7)
        np.testing.assert_allclose(new_covs[i], new_covs[i].T)
        assert np.linalg.eigvalsh(new_covs[i]).min() > 0


def test_mixture_moments_are_over_the_parameter_vector(ceiling):
    """Two slots over the tangent: the moments carry each covariance to the parameters."""
    means = np.stack([ceiling.ground_truth.cameras[3], ceiling.prior.camera_mean[3]])
    covs = np.stack([np.diag([1e-4, 2e-4, 3e-4, 1e-2, 2e-2, 3e-2])] * 2)
    table = np.array([[0], [1]])
    weights = np.array([0.25, 0.75])
    mean, cov = mixture_moments(means, covs, table, weights, (3, 4, 5), None,
                                models.camera6_tangent_to_params)
    carry = models.camera6_tangent_to_params(means)
    spread = means - mean[0]
    spread[:, 3:] = models.wrap_angle(spread[:, 3:])
    expected = (np.einsum("s,sij->ij", weights, carry @ covs @ np.swapaxes(carry, 1, 2))
                + np.einsum("s,si,sj->ij", weights, spread, spread))
    np.testing.assert_allclose(cov[0], expected, rtol=1e-12, atol=1e-15)


def test_the_gauge_moves_x_y_and_yaw_of_a_6dof_camera(ceiling):
    gauge = GaugePrior.of(ceiling)
    cams = ceiling.ground_truth.cameras
    shift = np.array([0.1, -0.2, 0.05])
    moved, cov = gauge.apply(cams, np.zeros((4, 6, 6)), shift, np.zeros((3, 3)))
    np.testing.assert_array_equal(moved[:, 2:5], cams[:, 2:5])
    np.testing.assert_allclose(moved[:, 5], models.wrap_angle(cams[:, 5] + 0.05))
    turned = (cams[:, :2] - gauge.pivot) @ np.array([[np.cos(0.05), np.sin(0.05)],
                                                      [-np.sin(0.05), np.cos(0.05)]])
    np.testing.assert_allclose(moved[:, :2], turned + gauge.pivot + shift[:2])
    # The cameras' own rotation is that of the world about the vertical.
    turn = models.rotation_from_euler(np.array([0.0, 0.0, 0.05]))
    np.testing.assert_allclose(models.camera6_rotations(moved), turn @ models.camera6_rotations(cams),
                               atol=1e-12)
    # The prior's own mean needs no shift.
    start = ceiling.prior.robot_mean
    fitted, _ = gauge.fit(start, np.zeros((3, 3)), ceiling.prior.camera_mean, None)
    np.testing.assert_allclose(fitted, 0.0, atol=1e-12)


def test_rbpf_calibrates_ceiling_cameras_well_below_their_prior(ceiling):
    rec = ceiling.window(0, 150)
    config = RBPFConfig(particles=32, iterations=2, proposal_iterations=1)
    est = RaoBlackwellizedParticleFilter(config).run(rec, np.random.default_rng(0))
    assert est.cameras is not None and est.cameras.shape == (150, 4, 6)
    assert est.cameras_cov is not None and est.cameras_cov.shape == (150, 4, 6, 6)
    assert np.linalg.eigvalsh(est.cameras_cov[-1]).min() > 0
    truth = rec.ground_truth.cameras
    err = est.cameras[-1] - truth
    err[:, 3:] = models.wrap_angle(err[:, 3:])
    prior = rec.prior.camera_mean - truth
    # Prior sigmas 0.3 m (x, y), 0.1 m (z), 5 deg; what is left is mostly the planar gauge.
    assert np.linalg.norm(prior[:, :3], axis=1).mean() > 0.25
    assert np.linalg.norm(err[:, :3], axis=1).max() < 0.15
    assert np.abs(err[:, 2]).max() < 0.05
    assert np.degrees(np.abs(err[:, 3:5])).max() < 0.8
    assert np.degrees(np.abs(err[:, 5])).max() < 1.5


class SmallRBPF(RaoBlackwellizedParticleFilter):
    """The rbpf with 32 particles by default, to keep the conformance suite fast."""

    def __init__(self, config: RBPFConfig | None = None) -> None:
        super().__init__(config if config is not None
                         else RBPFConfig(particles=32, iterations=2, proposal_iterations=1))


@pytest.fixture(scope="module")
def short_ceiling(ceiling) -> Recording:
    return ceiling.window(0, 15)


@pytest.mark.parametrize("check", range(7))
def test_conformance_on_a_6dof_recording(short_ceiling, check):
    checks = estimator_checks(SmallRBPF, [lambda: short_ceiling])
    assert len(checks) == 7
    checks[check]()


def test_rbpf_handles_both_camera_models(ceiling):
    assert RaoBlackwellizedParticleFilter().supports(ceiling) is None
    assert RaoBlackwellizedParticleFilter.camera_dof == (3, 6)
