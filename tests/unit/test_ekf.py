"""Tests of the joint SLAC EKF: convergence on a small scenario, model consistency, ranges."""

from __future__ import annotations

import numpy as np
import pytest

from slacbench.core.models import wrap_angle
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.base import ConfigError
from slacbench.estimators.ekf import EKFConfig, SLACExtendedKalmanFilter, SLACKalmanFilter, initial_state


@pytest.fixture(scope="module")
def tiny() -> Recording:
    return simulate(load_scenario("tiny-2cam"), 0)


def _camera_errors(rec: Recording, cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    assert rec.ground_truth is not None and rec.ground_truth.cameras is not None
    e = cams - rec.ground_truth.cameras
    return np.hypot(e[:, 0], e[:, 1]), np.abs(wrap_angle(e[:, 2]))


def test_iterated_ekf_converges_on_tiny_scenario(tiny: Recording) -> None:
    est = SLACExtendedKalmanFilter(EKFConfig(iterations=10)).run(tiny, np.random.default_rng(0))
    pos0, yaw0 = _camera_errors(tiny, tiny.prior.camera_mean)
    pos, yaw = _camera_errors(tiny, est.cameras[-1])
    # Seed 0's prior is 1.4 m off for camera 0; the filter brings both cameras within 10 cm.
    assert pos0.max() > 1.0
    assert pos.max() < 0.10
    assert np.degrees(yaw).max() < 1.5
    assert tiny.ground_truth is not None and tiny.ground_truth.robot is not None
    rob = np.hypot(*(est.robot[:, :2] - tiny.ground_truth.robot[:, :2]).T)
    assert np.sqrt(np.mean(rob**2)) < 0.08


def test_plain_ekf_improves_on_a_good_prior_seed() -> None:
    # Seed 7's prior is close enough for a single linearization per frame (the plain EKF, no
    # longer the default).
    rec = simulate(load_scenario("tiny-2cam"), 7)
    est = SLACExtendedKalmanFilter(EKFConfig(iterations=1, gate_chi2=0.0)).run(
        rec, np.random.default_rng(0))
    pos0, _ = _camera_errors(rec, rec.prior.camera_mean)
    pos, _ = _camera_errors(rec, est.cameras[-1])
    assert pos.max() < 0.5 * pos0.max()


def test_estimate_shapes_and_covariances(tiny: Recording) -> None:
    est = SLACExtendedKalmanFilter().run(tiny, np.random.default_rng(0))
    t = tiny.n_frames
    assert est.robot.shape == (t, 3) and est.cameras.shape == (t, 2, 3)
    assert est.robot_cov is not None and est.cameras_cov is not None
    for cov in (est.robot_cov[-1], est.cameras_cov[-1, 0], est.cameras_cov[-1, 1]):
        np.testing.assert_allclose(cov, cov.T, atol=1e-12)
        assert np.linalg.eigvalsh(cov).min() > 0
    assert np.all(np.abs(est.robot[:, 2]) <= np.pi)
    assert np.all(np.abs(est.cameras[..., 2]) <= np.pi)
    # Camera uncertainty only shrinks: no process noise on the static cameras by default.
    tr = np.trace(est.cameras_cov, axis1=-2, axis2=-1)
    assert np.all(np.diff(tr, axis=0) <= 1e-12)


def test_iterated_update_with_one_iteration_equals_filterpy_update(tiny: Recording) -> None:
    plain = SLACKalmanFilter(tiny, EKFConfig(iterations=1))
    x, P = initial_state(tiny)
    plain.x, plain.P = x.copy(), P.copy()
    meas = plain.frame_measurements(0)
    assert meas is not None
    plain.update(meas.z, plain.measurement_jacobian, plain.measurement_function, R=meas.R,
                 args=(meas,), hx_args=(meas,))
    one = SLACKalmanFilter(tiny, EKFConfig(iterations=1))
    one.x, one.P = x.copy(), P.copy()
    one._iterated_update(meas)
    np.testing.assert_allclose(one.x, plain.x, atol=1e-12)
    np.testing.assert_allclose(one.P, plain.P, atol=1e-12)


def test_measurement_jacobian_matches_finite_differences(tiny: Recording) -> None:
    kf = SLACKalmanFilter(tiny, EKFConfig())
    kf.x, kf.P = initial_state(tiny)
    meas = kf.frame_measurements(0)
    assert meas is not None
    H = kf.measurement_jacobian(kf.x, meas)
    eps = 1e-6
    num = np.zeros_like(H)
    for i in range(kf.x.shape[0]):
        d = np.zeros_like(kf.x)
        d[i] = eps
        num[:, i] = (kf.measurement_function(kf.x + d, meas)
                     - kf.measurement_function(kf.x - d, meas)) / (2 * eps)
    np.testing.assert_allclose(H, num, atol=1e-4)


def test_no_detections_is_dead_reckoning(tiny: Recording) -> None:
    from dataclasses import replace

    assert tiny.cameras is not None
    blind = replace(tiny, cameras=replace(tiny.cameras,
                                          detected=np.zeros_like(tiny.cameras.detected)))
    est = SLACExtendedKalmanFilter().run(blind, np.random.default_rng(0))
    np.testing.assert_allclose(est.cameras[-1], tiny.prior.camera_mean)
    assert np.all(est.diagnostics["measurements_used"] == 0)


def test_inputs_unchanged_and_deterministic(tiny: Recording) -> None:
    a = SLACExtendedKalmanFilter(EKFConfig(iterations=3)).run(tiny, np.random.default_rng(1))
    b = SLACExtendedKalmanFilter(EKFConfig(iterations=3)).run(tiny, np.random.default_rng(2))
    np.testing.assert_array_equal(a.robot, b.robot)
    np.testing.assert_array_equal(a.cameras, b.cameras)


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ConfigError):
        EKFConfig(iterations=0)
    with pytest.raises(ConfigError):
        EKFConfig(gate_chi2=-1.0)


def test_gate_rejects_an_outlier(tiny: Recording) -> None:
    from dataclasses import replace

    assert tiny.cameras is not None
    det = np.array(tiny.cameras.detections)
    k = int(np.flatnonzero(tiny.cameras.detected[:, 0])[40])
    det[k, 0] = [5.0, 470.0]
    wild = replace(tiny, cameras=replace(tiny.cameras, detections=det))
    gated = SLACExtendedKalmanFilter(EKFConfig(iterations=5, gate_chi2=13.8)).run(
        wild, np.random.default_rng(0))
    clean = SLACExtendedKalmanFilter(EKFConfig(iterations=5, gate_chi2=13.8)).run(
        tiny, np.random.default_rng(0))
    assert gated.diagnostics["measurements_used"][k] < clean.diagnostics["measurements_used"][k]


def range_recording() -> Recording:
    """40 s of the beacons-4 scenario: four beacons surveyed to 1 m, ranges 5 % long."""
    return simulate(load_scenario("beacons-4"), 1).window(0, 200)


def test_ekf_estimates_beacons_and_range_scale() -> None:
    rec = range_recording()
    est = SLACExtendedKalmanFilter(EKFConfig(iterations=3)).run(rec, np.random.default_rng(0))
    assert est.beacons is not None and est.range_calibration is not None
    assert rec.ground_truth is not None and rec.ground_truth.beacons is not None
    err0 = np.hypot(*(rec.prior.beacon_mean - rec.ground_truth.beacons).T)
    err = np.hypot(*(est.beacons[-1] - rec.ground_truth.beacons).T)
    assert err.max() < 0.5 * err0.max()
    assert abs(est.range_calibration[-1, 0, 0] - 1.05) < 0.01
