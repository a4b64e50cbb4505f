"""Tests of the GTSAM smoothers and of the built-in bearing-range camera formulation."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from slacbench.core.models import (
    CameraIntrinsics,
    integrate_odometry,
    project,
    tangent_cov_to_world,
    wrap_angle,
)
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.base import ConfigError
from slacbench.estimators.gtsam_builtin import bearing_range_factor, pixel_to_bearing_range
from slacbench.estimators.gtsam_factors import FactorGraphError, camera_key, pixel_factor, pose2, robot_key
from slacbench.estimators.gtsam_smoothers import (
    BatchSmootherConfig,
    GtsamBatchSmoother,
    GtsamIsam2Smoother,
    Isam2Session,
    Isam2SmootherConfig,
    levenberg_marquardt,
    measured_cameras,
    smoother_graph,
    smoother_initial_values,
    variable_dims,
)


@pytest.fixture(scope="module")
def tiny() -> Recording:
    return simulate(load_scenario("tiny-2cam"), 0)


@pytest.fixture(scope="module")
def batch_custom(tiny: Recording):  # type: ignore[no-untyped-def]
    return GtsamBatchSmoother().run(tiny, np.random.default_rng(0))


def _camera_errors(rec: Recording, cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    assert rec.ground_truth is not None and rec.ground_truth.cameras is not None
    e = cams - rec.ground_truth.cameras
    return np.hypot(e[:, 0], e[:, 1]), np.abs(wrap_angle(e[:, 2]))


# -- built-in formulation -----------------------------------------------------------------------


def test_pixel_to_bearing_range_inverts_projection() -> None:
    intr = CameraIntrinsics(f=400.0, skew=3.0)
    robot = np.array([[3.0, 1.0, 0.0], [5.0, -2.0, 1.0]])
    cam = np.array([0.5, 0.2, 0.3])
    px, _, _ = project(robot, cam, intr, 0.95)
    br, _ = pixel_to_bearing_range(px, intr, 0.95)
    d = robot[:, :2] - cam[:2]
    np.testing.assert_allclose(br[:, 1], np.hypot(d[:, 0], d[:, 1]), atol=1e-9)
    np.testing.assert_allclose(br[:, 0], wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - cam[2]),
                               atol=1e-9)


def test_pixel_to_bearing_range_jacobian_matches_finite_differences() -> None:
    intr = CameraIntrinsics(f=420.0, skew=2.0, cx=310.0, cy=250.0)
    px = np.array([[100.0, 300.0], [500.0, 420.0]])
    _, jac = pixel_to_bearing_range(px, intr, 1.1)
    eps = 1e-5
    for i in range(2):
        d = np.zeros(2)
        d[i] = eps
        num = (pixel_to_bearing_range(px + d, intr, 1.1)[0]
               - pixel_to_bearing_range(px - d, intr, 1.1)[0]) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, i], num, rtol=1e-6, atol=1e-9)


def _linear_system(factor: gtsam.NonlinearFactor, values: gtsam.Values, order: list[int]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Information matrix and vector of the linearized factor, columns in ``order``'s keys."""
    lin = factor.linearize(values)
    a, b = lin.jacobian()
    keys = list(factor.keys())
    cols = np.concatenate([np.arange(3) + 3 * keys.index(k) for k in order])
    a = a[:, cols]
    return a.T @ a, a.T @ b


@pytest.mark.parametrize("offset", [np.zeros(3), np.array([0.03, -0.02, 0.0])])
def test_builtin_and_custom_camera_factors_agree(tiny: Recording, offset: np.ndarray) -> None:
    rig, gt = tiny.cameras, tiny.ground_truth
    assert rig is not None and gt is not None and gt.robot is not None and gt.cameras is not None
    k = int(np.flatnonzero(rig.detected[:, 1])[10])
    j = 1
    truth_px, _, _ = project(gt.robot[k][None], gt.cameras[j], rig.intrinsics[j], rig.heights[j])
    z = truth_px[0] + np.array([1.5, -2.0])
    values = gtsam.Values()
    values.insert(robot_key(k), pose2(gt.robot[k] + offset))
    values.insert(camera_key(j), pose2(gt.cameras[j]))
    args = (robot_key(k), camera_key(j), z, rig.pixel_cov[j], rig.intrinsics[j],
            float(rig.heights[j]))
    custom, builtin = pixel_factor(*args), bearing_range_factor(*args)
    order = [robot_key(k), camera_key(j)]
    info_c, vec_c = _linear_system(custom, values, order)
    info_b, vec_b = _linear_system(builtin, values, order)
    # Same whitened error and information to first order in the (few-pixel) residual.
    assert builtin.error(values) == pytest.approx(custom.error(values), rel=0.05)
    scale = np.abs(info_c).max()
    np.testing.assert_allclose(info_b, info_c, atol=0.03 * scale)
    np.testing.assert_allclose(vec_b, vec_c, atol=0.05 * np.abs(vec_c).max())


def test_builtin_and_custom_factors_agree_exactly_at_zero_residual(tiny: Recording) -> None:
    rig, gt = tiny.cameras, tiny.ground_truth
    assert rig is not None and gt is not None and gt.robot is not None and gt.cameras is not None
    k = int(np.flatnonzero(rig.detected[:, 0])[5])
    z, _, _ = project(gt.robot[k][None], gt.cameras[0], rig.intrinsics[0], rig.heights[0])
    values = gtsam.Values()
    values.insert(robot_key(k), pose2(gt.robot[k]))
    values.insert(camera_key(0), pose2(gt.cameras[0]))
    args = (robot_key(k), camera_key(0), z[0], rig.pixel_cov[0], rig.intrinsics[0],
            float(rig.heights[0]))
    custom, builtin = pixel_factor(*args), bearing_range_factor(*args)
    order = [robot_key(k), camera_key(0)]
    assert custom.error(values) < 1e-18 and builtin.error(values) < 1e-18
    info_c, _ = _linear_system(custom, values, order)
    info_b, _ = _linear_system(builtin, values, order)
    np.testing.assert_allclose(info_b, info_c, rtol=1e-6, atol=1e-6 * np.abs(info_c).max())


def test_builtin_factor_rejects_pixel_without_depth() -> None:
    intr = CameraIntrinsics()
    with pytest.raises(FactorGraphError):
        bearing_range_factor(robot_key(0), camera_key(0), [300.0, intr.cy - 1.0], np.eye(2),
                             intr, 1.0)


# -- smoothers ----------------------------------------------------------------------------------


def test_batch_converges_on_tiny_scenario(tiny: Recording, batch_custom) -> None:  # type: ignore[no-untyped-def]
    pos0, _ = _camera_errors(tiny, tiny.prior.camera_mean)
    pos, yaw = _camera_errors(tiny, batch_custom.cameras[-1])
    assert pos0.max() > 1.0
    assert pos.max() < 0.06
    assert np.degrees(yaw).max() < 1.0
    assert tiny.ground_truth is not None and tiny.ground_truth.robot is not None
    err = np.hypot(*(batch_custom.robot[:, :2] - tiny.ground_truth.robot[:, :2]).T)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert batch_custom.diagnostics["final_error"][0] < batch_custom.diagnostics["initial_error"][0]


def test_builtin_batch_matches_custom_batch(tiny: Recording, batch_custom) -> None:  # type: ignore[no-untyped-def]
    builtin = GtsamBatchSmoother(BatchSmootherConfig(formulation="builtin")).run(
        tiny, np.random.default_rng(0))
    np.testing.assert_allclose(builtin.cameras[-1, :, :2], batch_custom.cameras[-1, :, :2],
                               atol=0.01)
    np.testing.assert_allclose(builtin.cameras[-1, :, 2], batch_custom.cameras[-1, :, 2],
                               atol=np.radians(0.2))
    np.testing.assert_allclose(builtin.cameras_cov[-1], batch_custom.cameras_cov[-1],
                               rtol=0.05, atol=1e-6)


def test_isam2_final_estimate_matches_batch(tiny: Recording, batch_custom) -> None:  # type: ignore[no-untyped-def]
    est = GtsamIsam2Smoother().run(tiny, np.random.default_rng(0))
    np.testing.assert_allclose(est.cameras[-1, :, :2], batch_custom.cameras[-1, :, :2],
                               atol=0.005)
    np.testing.assert_allclose(est.cameras[-1, :, 2], batch_custom.cameras[-1, :, 2],
                               atol=np.radians(0.1))
    smoothed = np.column_stack([est.diagnostics[f"smoothed_{c}"] for c in ("x", "y", "yaw")])
    np.testing.assert_allclose(smoothed[:, :2], batch_custom.robot[:, :2], atol=0.01)
    # The online estimate of the last frame is the smoothed one there.
    np.testing.assert_allclose(est.robot[-1], smoothed[-1], atol=1e-9)
    np.testing.assert_allclose(est.cameras_cov[-1], batch_custom.cameras_cov[-1],
                               rtol=0.05, atol=1e-6)
    # Camera uncertainty shrinks as frames arrive.
    tr = np.trace(est.cameras_cov, axis1=-2, axis2=-1)
    assert tr[-1, 0] < 0.05 * tr[0, 0]


def test_isam2_adds_only_new_factors(tiny: Recording) -> None:
    est = GtsamIsam2Smoother(Isam2SmootherConfig(covariances=False)).run(
        tiny, np.random.default_rng(0))
    graph = smoother_graph(tiny, Isam2SmootherConfig())
    assert est.diagnostics["factors"].sum() == graph.size()
    assert tiny.cameras is not None
    per_frame = 1 + tiny.cameras.detected[1:].sum(axis=1)
    np.testing.assert_array_equal(est.diagnostics["factors"][1:], per_frame)


def test_robust_kernel_resists_outliers(tiny: Recording) -> None:
    assert tiny.cameras is not None
    det = np.array(tiny.cameras.detections)
    rows = np.flatnonzero(tiny.cameras.detected[:, 1])[::6]
    rng = np.random.default_rng(3)
    det[rows, 1] = np.column_stack([rng.uniform(0, 640, rows.size), rng.uniform(250, 480, rows.size)])
    wild = replace(tiny, cameras=replace(tiny.cameras, detections=det))
    plain = GtsamBatchSmoother(BatchSmootherConfig(formulation="builtin", covariances=False)).run(
        wild, np.random.default_rng(0))
    robust = GtsamBatchSmoother(BatchSmootherConfig(formulation="builtin", robust="cauchy",
                                                    covariances=False)).run(
        wild, np.random.default_rng(0))
    err_plain, _ = _camera_errors(tiny, plain.cameras[-1])
    err_robust, _ = _camera_errors(tiny, robust.cameras[-1])
    assert err_robust[1] < 0.5 * err_plain[1]
    assert err_robust.max() < 0.1


def test_smoothers_estimate_beacons_and_range_scale() -> None:
    # 40 s of the beacons-4 scenario: four beacons surveyed to 1 m, ranges 5 % long.
    rec = simulate(load_scenario("beacons-4"), 1).window(0, 200)
    assert rec.ground_truth is not None and rec.ground_truth.beacons is not None
    err0 = np.hypot(*(rec.prior.beacon_mean - rec.ground_truth.beacons).T)
    batch = GtsamBatchSmoother().run(rec, np.random.default_rng(0))
    online = GtsamIsam2Smoother(Isam2SmootherConfig(covariances=False)).run(
        rec, np.random.default_rng(0))
    for est in (batch, online):
        assert est.beacons is not None and est.range_calibration is not None
        err = np.hypot(*(est.beacons[-1] - rec.ground_truth.beacons).T)
        assert err.max() < 0.25 * err0.max()
        assert abs(est.range_calibration[-1, 0, 0] - 1.05) < 0.005
    assert batch.beacons is not None and online.beacons is not None
    np.testing.assert_allclose(online.beacons[-1], batch.beacons[-1], atol=0.01)


def test_bad_configs_are_rejected() -> None:
    with pytest.raises(ConfigError):
        BatchSmootherConfig(formulation="analytic")
    with pytest.raises(ConfigError):
        BatchSmootherConfig(robust="l1")
    with pytest.raises(ConfigError):
        Isam2SmootherConfig(relinearize_skip=0)
    with pytest.raises(ConfigError):
        BatchSmootherConfig(max_iterations=0)


def test_python_levenberg_marquardt_matches_gtsam_optimizer(tiny: Recording) -> None:
    cfg = BatchSmootherConfig()
    graph = smoother_graph(tiny, cfg)
    start = smoother_initial_values(tiny)
    ours, iterations = levenberg_marquardt(graph, start, variable_dims(tiny))
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-6)
    params.setAbsoluteErrorTol(1e-6)
    reference = gtsam.LevenbergMarquardtOptimizer(graph, start, params).optimize()
    assert 1 <= iterations < 100
    assert graph.error(ours) == pytest.approx(graph.error(reference), rel=1e-6)
    for j in range(tiny.n_cameras):
        np.testing.assert_allclose(ours.atPose2(camera_key(j)).translation(),
                                   reference.atPose2(camera_key(j)).translation(), atol=1e-5)


def test_isam2_runs_on_the_online_driver(tiny: Recording) -> None:
    """iSAM2 is an OnlineEstimator: every update timed, progress reported, the smoothed
    trajectory added once all frames are in."""
    from slacbench.estimators.base import OnlineEstimator

    rec = tiny.window(0, 15)
    smoother = GtsamIsam2Smoother(Isam2SmootherConfig(covariances=False))
    assert isinstance(smoother, OnlineEstimator)
    done: list[int] = []
    smoother.progress = lambda k, total: done.append(k)
    est = smoother.run(rec, np.random.default_rng(0))
    assert done == list(range(2, rec.n_frames + 1))
    assert est.update_seconds.shape == (rec.n_frames,) and np.all(est.update_seconds > 0)
    assert est.diagnostics["smoothed_x"].shape == (rec.n_frames,)
    np.testing.assert_allclose(est.diagnostics["smoothed_x"][-1], est.robot[-1, 0], atol=1e-9)


def test_batch_reaches_the_truth_from_a_badly_drifted_dead_reckoning_start() -> None:
    """hall-5cam with ten times the odometry noise: dead reckoning ends 5 m (RMS) from the true
    path. Levenberg-Marquardt started there settles in a wrong minimum (camera error 23 m,
    ATE 12 m, 39 s: ``initialization="dead-reckoning"``, measured); started from the iSAM2
    pass it lands near the truth."""
    scenario = load_scenario("hall-5cam")
    scenario = replace(scenario, odometry=replace(scenario.odometry, trans_per_m=0.25,
                                                  rot_per_rad=0.5, rot_per_m=0.5))
    rec = simulate(scenario, 0)
    assert rec.ground_truth is not None and rec.ground_truth.robot is not None
    truth = rec.ground_truth.robot
    drift = integrate_odometry(rec.prior.robot_mean, rec.odometry)[:, :2] - truth[:, :2]
    assert np.sqrt(np.mean(np.sum(drift**2, axis=1))) > 4.0
    est = GtsamBatchSmoother(BatchSmootherConfig(covariances=False)).run(
        rec, np.random.default_rng(0))
    pos, yaw = _camera_errors(rec, est.cameras[-1])
    prior_pos, _ = _camera_errors(rec, rec.prior.camera_mean)
    assert pos.max() < 0.6 and pos.max() < 0.5 * prior_pos.max()
    assert np.degrees(yaw).max() < 10.0
    err = est.robot[:, :2] - truth[:, :2]
    assert np.sqrt(np.mean(np.sum(err**2, axis=1))) < 0.35
    assert est.diagnostics["final_error"][0] < est.diagnostics["initial_error"][0]


def test_batch_initializations_reach_the_same_minimum_on_the_paper_room(tiny: Recording,
                                                                         batch_custom) -> None:  # type: ignore[no-untyped-def]
    old = GtsamBatchSmoother(BatchSmootherConfig(initialization="dead-reckoning")).run(
        tiny, np.random.default_rng(0))
    np.testing.assert_allclose(batch_custom.cameras[-1], old.cameras[-1], atol=1e-4)
    np.testing.assert_allclose(batch_custom.robot, old.robot, atol=1e-4)
    assert batch_custom.diagnostics["final_error"][0] == pytest.approx(
        old.diagnostics["final_error"][0], rel=1e-6)


def test_isam2_carries_unmeasured_covariances_and_refreshes_all_at_the_last_frame(
        tiny: Recording) -> None:
    """Only the cameras a frame measured get new marginals; a carried one is not smaller than
    the exact one (new information only shrinks a marginal; relinearization moves it by
    about 1 %), and the last frame's are exact."""
    session = Isam2Session(tiny, Isam2SmootherConfig())
    assert tiny.cameras is not None
    carried = 0
    for k in range(tiny.n_frames):
        snap = session.update(k)
        assert snap.cameras is not None and snap.cameras_cov is not None
        exact = np.stack([tangent_cov_to_world(snap.cameras[j],
                                               session.isam.marginalCovariance(camera_key(j)))
                          for j in range(tiny.n_cameras)])
        fresh = (set(range(tiny.n_cameras)) if k in (0, tiny.n_frames - 1)
                 else set(measured_cameras(tiny, k)))
        for j in range(tiny.n_cameras):
            if j in fresh:
                np.testing.assert_allclose(snap.cameras_cov[j], exact[j], rtol=1e-9, atol=1e-12)
            else:
                carried += 1
                scale = np.linalg.eigvalsh(exact[j]).max()
                assert np.linalg.eigvalsh(snap.cameras_cov[j] - exact[j]).min() > -0.02 * scale
    assert carried > 0


def test_unknown_initialization_is_rejected() -> None:
    with pytest.raises(ConfigError, match="initialization"):
        BatchSmootherConfig(initialization="truth")
