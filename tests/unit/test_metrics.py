"""Metrics: trajectory alignment and ATE (cross-checked against evo), camera and beacon errors,
convergence, NEES and the flat score."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from slacbench.core.models import wrap_angle
from slacbench.eval import cameras as cm
from slacbench.eval import trajectory as tr


def _wiggly_trajectory(n: int = 60, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, n)
    xy = np.column_stack([3 + 2 * np.cos(t), 2 + 1.5 * np.sin(2 * t)]) + 0.05 * rng.standard_normal((n, 2))
    yaw = wrap_angle(t + 0.1 * rng.standard_normal(n))
    return np.column_stack([xy, yaw])


# ---------------------------------------------------------------------------------------------
# trajectory
# ---------------------------------------------------------------------------------------------


@given(tx=st.floats(-5, 5), ty=st.floats(-5, 5), angle=st.floats(-3.1, 3.1))
@settings(max_examples=40, deadline=None)
def test_align_se2_recovers_a_known_transform(tx: float, ty: float, angle: float) -> None:
    ref = _wiggly_trajectory()
    g = np.array([tx, ty, angle])
    # est = g^-1 applied to ref, so aligning est onto ref must give back g.
    inv = np.array([-(np.cos(angle) * tx + np.sin(angle) * ty),
                    np.sin(angle) * tx - np.cos(angle) * ty, -angle])
    est = tr.apply_se2(inv, ref)
    found = tr.align_se2(est, ref)
    np.testing.assert_allclose(found[:2], g[:2], atol=1e-9)
    assert abs(wrap_angle(found[2] - g[2])) < 1e-9
    assert tr.ate(est, ref, aligned=True) < 1e-9
    assert tr.heading_rmse(est, ref, aligned=True) < 1e-9


def test_ate_of_a_shifted_trajectory() -> None:
    ref = _wiggly_trajectory()
    est = ref + np.array([0.3, -0.4, 0.0])
    assert tr.ate(est, ref) == pytest.approx(0.5)
    assert tr.heading_rmse(est, ref) == pytest.approx(0.0)
    assert tr.ate(est, ref, aligned=True) == pytest.approx(0.0, abs=1e-12)
    yawed = ref + np.array([0.0, 0.0, 0.2])
    assert tr.heading_rmse(yawed, ref) == pytest.approx(0.2)


def test_heading_error_wraps() -> None:
    ref = np.array([[0.0, 0.0, np.pi - 0.01], [1.0, 0.0, -np.pi + 0.01]])
    est = np.array([[0.0, 0.0, -np.pi + 0.01], [1.0, 0.0, np.pi - 0.01]])
    assert tr.heading_rmse(est, ref) == pytest.approx(0.02)


def test_inputs_are_not_modified_and_bad_shapes_raise() -> None:
    ref = _wiggly_trajectory()
    est = ref + 0.1
    before = est.copy()
    tr.ate(est, ref, aligned=True)
    tr.align_trajectory(est, ref)
    np.testing.assert_array_equal(est, before)
    with pytest.raises(tr.TrajectoryError, match="length"):
        tr.ate(est[:-1], ref)
    with pytest.raises(tr.TrajectoryError, match="NaN"):
        tr.ate(np.full_like(ref, np.nan), ref)


def test_single_point_alignment_is_a_translation() -> None:
    g = tr.align_se2([[1.0, 2.0]], [[3.0, 5.0]])
    np.testing.assert_allclose(g, [2.0, 3.0, 0.0])


@pytest.mark.parametrize("align", [False, True])
def test_ate_matches_evo(align: bool) -> None:
    from evo.core import metrics
    from evo.core.trajectory import PoseTrajectory3D

    def to_evo(poses: np.ndarray) -> PoseTrajectory3D:
        n = poses.shape[0]
        xyz = np.column_stack([poses[:, :2], np.zeros(n)])
        quat = np.column_stack([np.cos(poses[:, 2] / 2), np.zeros(n), np.zeros(n),
                                np.sin(poses[:, 2] / 2)])
        return PoseTrajectory3D(xyz, quat, np.arange(n, dtype=float))

    rng = np.random.default_rng(7)
    ref = _wiggly_trajectory(200, seed=1)
    # A drifting estimate: rotated, shifted and noisy, so alignment matters.
    est = tr.apply_se2([0.4, -0.2, 0.15], ref) + np.column_stack(
        [np.cumsum(0.01 * rng.standard_normal((200, 2)), axis=0), 0.02 * rng.standard_normal(200)])
    before = est.copy()
    t_ref, t_est = to_evo(ref), to_evo(est)
    if align:
        t_est.align(t_ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((t_ref, t_est))
    assert tr.ate(est, ref, aligned=align) == pytest.approx(ape.get_statistic(
        metrics.StatisticsType.rmse), rel=1e-9)
    np.testing.assert_array_equal(est, before)


# ---------------------------------------------------------------------------------------------
# cameras and beacons
# ---------------------------------------------------------------------------------------------


TRUE_CAMERAS = np.array([[0.0, 3.0, 0.0], [8.0, 1.5, np.pi], [4.0, 6.0, -np.pi / 2]])


def test_camera_errors_absolute_and_aligned() -> None:
    g = np.array([0.5, -0.3, 0.1])
    est = tr.apply_se2(g, TRUE_CAMERAS)
    err = cm.camera_errors(est, TRUE_CAMERAS)
    assert np.all(err.trans_m > 0.1)
    np.testing.assert_allclose(err.yaw_deg, np.degrees(0.1))
    # A pure gauge shift has zero aligned error.
    np.testing.assert_allclose(err.trans_aligned_m, 0.0, atol=1e-9)
    np.testing.assert_allclose(err.yaw_aligned_deg, 0.0, atol=1e-7)
    # One camera moved: absolute error only on that camera.
    moved = TRUE_CAMERAS.copy()
    moved[1, 0] += 0.2
    err2 = cm.camera_errors(moved, TRUE_CAMERAS)
    np.testing.assert_allclose(err2.trans_m, [0.0, 0.2, 0.0], atol=1e-12)
    assert err2.trans_rms_m == pytest.approx(0.2 / np.sqrt(3))
    assert 0 < err2.trans_aligned_rms_m < err2.trans_rms_m


def test_single_camera_has_nan_aligned_errors() -> None:
    err = cm.camera_errors(TRUE_CAMERAS[:1] + 0.1, TRUE_CAMERAS[:1])
    assert np.isfinite(err.trans_m).all()
    assert np.isnan(err.trans_aligned_m).all() and np.isnan(err.yaw_aligned_deg).all()


def test_beacon_errors() -> None:
    ref = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 4.0]])
    err = cm.beacon_errors(ref + [0.3, 0.4], ref)
    np.testing.assert_allclose(err.trans_m, 0.5)
    np.testing.assert_allclose(err.trans_aligned_m, 0.0, atol=1e-12)


def test_errors_over_time_and_convergence() -> None:
    t = 50
    decay = np.exp(-np.arange(t) / 5.0)[:, None, None]
    est = TRUE_CAMERAS[None] + decay * np.array([0.5, -0.5, 0.3])
    trans, yaw = cm.errors_over_time(est, TRUE_CAMERAS)
    assert trans.shape == (t, 3) and yaw is not None and yaw.shape == (t, 3)
    np.testing.assert_allclose(trans[0], np.hypot(0.5, 0.5))
    # Error below 0.05 m from update ceil(5 ln(0.7071/0.05)) = 14 on.
    k = cm.convergence_update(trans, 0.05)
    assert k == int(np.ceil(5 * np.log(np.hypot(0.5, 0.5) / 0.05)))
    both = np.concatenate([trans, yaw], axis=1)
    thresholds = np.r_[np.full(3, 0.05), np.full(3, 1.0)]
    k_both = cm.convergence_update(both, thresholds)
    assert k_both is not None and k_both >= k
    assert cm.convergence_update(trans, 1e-6) is None
    # A late excursion resets convergence.
    spiky = trans.copy()
    spiky[40, 1] = 1.0
    assert cm.convergence_update(spiky, 0.05) == 41
    aligned, _ = cm.errors_over_time(est, TRUE_CAMERAS, aligned=True)
    assert aligned.shape == (t, 3)


# ---------------------------------------------------------------------------------------------
# NEES
# ---------------------------------------------------------------------------------------------


def test_nees_golden_values_and_wrapping() -> None:
    from slacbench.eval import consistency as cs

    truth = np.array([[0.0, 0.0, np.pi - 0.05], [1.0, 1.0, 0.0]])
    est = np.array([[0.3, -0.4, -np.pi + 0.05], [1.0, 1.0, 0.0]])
    cov = np.stack([np.diag([0.01, 0.04, 0.01]), np.eye(3)])
    got = cs.robot_nees(est, cov, truth)
    np.testing.assert_allclose(got, [0.09 / 0.01 + 0.16 / 0.04 + 0.01 / 0.01, 0.0])
    bad = cov.copy()
    bad[1] = np.diag([1.0, -1.0, 1.0])
    assert np.isnan(cs.robot_nees(est, bad, truth)[1])
    assert np.isnan(cs.robot_nees(est, None, truth)).all()
    assert np.isnan(cs.mean_nees([np.nan]))


def test_nees_of_a_consistent_estimator_is_the_dimension() -> None:
    from slacbench.eval import consistency as cs

    rng = np.random.default_rng(3)
    n = 2000
    a = rng.standard_normal((n, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) * 0.01 + 1e-3 * np.eye(3)
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((n, 3)))
    truth = np.zeros((n, 3))
    mean = cs.mean_nees(cs.nees(err, cov, truth))
    lo, hi = cs.nees_interval(3, n, 0.999)
    assert lo < mean < hi
    assert cs.mean_nees(cs.nees(err, cov / 4.0, truth)) > hi  # overconfident by 2x in std


# ---------------------------------------------------------------------------------------------
# score and aggregate
# ---------------------------------------------------------------------------------------------


def _tiny_recording(seed: int = 0):
    from slacbench.datasets.scenario import load_scenario
    from slacbench.datasets.simulator import simulate

    return simulate(load_scenario("tiny-2cam"), seed=seed)


def test_dead_reckoning_score_without_and_with_bound() -> None:
    from slacbench.estimators.dead_reckoning import DeadReckoningEstimator
    from slacbench.eval.bound import compute_bound
    from slacbench.eval.score import score

    rec = _tiny_recording()
    est = DeadReckoningEstimator().run(rec, np.random.default_rng(0))
    s = score(rec, est)
    assert all(isinstance(v, float) for v in s.values())
    assert np.isfinite(s["robot_ate_m"]) and s["robot_ate_m"] > 0
    assert s["robot_ate_m"] == pytest.approx(tr.ate(est.robot, rec.ground_truth.robot))
    assert np.isfinite(s["camera1_trans_err_m"]) and np.isfinite(s["nees_robot"])
    for key in ("robot_ate_over_bound", "camera_trans_err_over_bound", "camera0_yaw_bound_deg",
                "convergence_update"):
        assert np.isnan(s[key]), key
    b = compute_bound(rec)
    sb = score(rec, est, b)
    assert sb["robot_ate_over_bound"] == pytest.approx(s["robot_ate_m"] / b.robot_ate_m)
    assert sb["camera1_trans_err_over_bound"] == pytest.approx(
        s["camera1_trans_err_m"] / b.camera_trans_m[1])
    assert sb["camera_yaw_err_aligned_over_bound"] > 1.0
    # Cameras at their priors never reach twice the bound.
    assert np.isnan(sb["convergence_update"])
    assert sb["ms_per_update"] > 0 and sb["realtime_factor"] > 0


def test_score_without_truth_is_nan_not_wrong() -> None:
    from dataclasses import replace

    from slacbench.estimators.dead_reckoning import DeadReckoningEstimator
    from slacbench.eval.score import score

    rec = _tiny_recording()
    est = DeadReckoningEstimator().run(rec, np.random.default_rng(0))
    s = score(replace(rec, ground_truth=None), est)
    assert np.isnan(s["robot_ate_m"]) and np.isnan(s["camera_trans_err_m"])
    assert np.isnan(s["nees_robot"])
    assert np.isfinite(s["ms_per_update"])


def test_convergence_of_a_synthetic_estimate() -> None:
    from slacbench.estimators.base import Estimate
    from slacbench.eval.bound import compute_bound
    from slacbench.eval.score import ScoreError, score

    rec = _tiny_recording()
    truth = rec.ground_truth
    t = rec.n_frames
    decay = np.exp(-np.arange(t) / 8.0)[:, None, None]
    cams = truth.cameras[None] + decay * np.array([0.4, -0.3, 0.2])
    est = Estimate(timestamps=rec.timestamps, robot=np.array(truth.robot),
                   update_seconds=np.full(t, 1e-3), cameras=cams)
    b = compute_bound(rec)
    s = score(rec, est, b)
    assert s["robot_ate_m"] == 0.0
    trans, yaw = cm.errors_over_time(cams, truth.cameras)
    expected = cm.convergence_update(np.concatenate([trans, yaw], axis=1),
                                     np.r_[2 * b.camera_trans_m, 2 * b.camera_yaw_deg])
    assert expected is not None and s["convergence_update"] == expected
    assert s["convergence_time_s"] == pytest.approx(rec.timestamps[expected] - rec.timestamps[0])
    s_abs = score(rec, est, None, convergence_trans_m=0.01, convergence_yaw_deg=0.5)
    k_abs = cm.convergence_update(np.concatenate([trans, yaw], axis=1),
                                  np.r_[np.full(2, 0.01), np.full(2, 0.5)])
    assert s_abs["convergence_update"] == k_abs
    assert np.isfinite(s["convergence_update_aligned"])
    assert s["realtime_factor"] == pytest.approx((rec.timestamps[-1] - rec.timestamps[0]) / (t * 1e-3))
    with pytest.raises(ScoreError, match="cameras"):
        score(rec, Estimate(timestamps=rec.timestamps, robot=np.array(truth.robot),
                            update_seconds=np.zeros(t), cameras=cams[:, :1]))


def test_single_camera_scores_nan_aligned() -> None:
    from slacbench.datasets.scenario import load_scenario
    from slacbench.datasets.simulator import simulate
    from slacbench.estimators.dead_reckoning import DeadReckoningEstimator
    from slacbench.eval.bound import compute_bound
    from slacbench.eval.score import score

    sc = load_scenario("tiny-2cam")
    from dataclasses import replace

    one = replace(sc, cameras=replace(sc.cameras, mounts=sc.cameras.mounts[:1]))
    rec = simulate(one, seed=0)
    est = DeadReckoningEstimator().run(rec, np.random.default_rng(0))
    s = score(rec, est, compute_bound(rec))
    assert np.isfinite(s["camera0_trans_err_m"]) and np.isfinite(s["camera0_trans_err_over_bound"])
    assert np.isnan(s["camera0_trans_err_aligned_m"]) and np.isnan(s["camera_yaw_bound_aligned_deg"])


def test_aggregate_rmse_over_seeds_and_ratio() -> None:
    from slacbench.eval.score import aggregate

    rows = [
        {"camera0_trans_err_m": 0.3, "camera0_trans_bound_m": 0.1,
         "camera0_trans_err_over_bound": 3.0, "robot_ate_m": 1.0},
        {"camera0_trans_err_m": 0.4, "camera0_trans_bound_m": 0.1,
         "camera0_trans_err_over_bound": 4.0, "robot_ate_m": float("nan")},
    ]
    a = aggregate(rows)
    assert a["n_runs"] == 2
    assert a["camera0_trans_err_rms_m"] == pytest.approx(np.sqrt((0.09 + 0.16) / 2))
    assert a["camera0_trans_err_rms_over_bound"] == pytest.approx(np.sqrt(0.125) / 0.1)
    assert a["robot_ate_m_mean"] == 1.0
    assert "robot_ate_rms_m" not in a  # no bound in these rows
    text = aggregate([{"status": "ok", "robot_ate_m": "0.5"}, {"status": "ok", "robot_ate_m": "nan"}])
    assert "status_mean" not in text and text["robot_ate_m_mean"] == 0.5


def _estimate_near_truth(rec):
    """An estimate of every part of the state that converges onto the truth, with covariances."""
    from slacbench.estimators.base import Estimate

    truth = rec.ground_truth
    t = rec.n_frames
    decay = np.exp(-np.arange(t) / 8.0)
    robot = np.array(truth.robot) + 0.01
    cams = beacons = cams_cov = beacons_cov = cal = None
    if rec.n_cameras:
        cams = truth.cameras[None] + decay[:, None, None] * np.array([0.4, -0.3, 0.2])
        cams_cov = np.broadcast_to(0.01 * np.eye(3), (t, rec.n_cameras, 3, 3)).copy()
    if rec.n_beacons:
        beacons = truth.beacons[None] + decay[:, None, None] * np.array([0.5, 0.2])
        beacons_cov = np.broadcast_to(0.01 * np.eye(2), (t, rec.n_beacons, 2, 2)).copy()
    if truth.range_calibration is not None:
        cal = np.broadcast_to(truth.range_calibration + [0.01, 0.02],
                              (t, *truth.range_calibration.shape)).copy()
    return Estimate(timestamps=rec.timestamps, robot=robot, update_seconds=np.full(t, 1e-3),
                    robot_cov=np.broadcast_to(1e-3 * np.eye(3), (t, 3, 3)).copy(), cameras=cams,
                    cameras_cov=cams_cov, beacons=beacons, beacons_cov=beacons_cov,
                    range_calibration=cal)


def test_score_returns_exactly_the_catalogued_metrics() -> None:
    """Every name score() returns is catalogued with its bound and ratio, and a camera and a
    beacon recording together give a finite value for every catalogue entry."""
    from dataclasses import replace

    from slacbench.datasets.scenario import load_scenario
    from slacbench.datasets.simulator import simulate
    from slacbench.eval import metric_catalogue as mc
    from slacbench.eval.bound import compute_bound
    from slacbench.eval.score import score

    finite: set[str] = set()
    for name in ("tiny-2cam", "beacons-4"):
        sc = load_scenario(name)
        rec = simulate(replace(sc, robot=replace(sc.robot, duration=min(sc.robot.duration, 40.0))),
                       seed=0)
        s = score(rec, _estimate_near_truth(rec), compute_bound(rec), peak_memory_mb=12.0)
        assert s["diverged"] == 0.0 and s["residual_p75"] < 5.0
        allowed = set(mc.names_for(rec.n_cameras, rec.n_beacons,
                                   rec.prior.range_calibration_mean.shape[0]))
        assert set(s) <= allowed, sorted(set(s) - allowed)
        for key, value in s.items():
            spec = mc.metric(key)
            if spec.bound is not None:
                assert mc.bound_of(key) in s and mc.ratio_of(key) in s, key
            if np.isfinite(value):
                finite.add(spec.name)
    # planar recordings: the 6-DOF-only metrics are checked in test_metrics6.py
    never = [spec.name for spec in mc.CATALOGUE if spec.name not in finite and spec.reported_for(3)]
    assert not never, never
