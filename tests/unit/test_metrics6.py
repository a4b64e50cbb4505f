"""Metrics of 6-DOF cameras: position, geodesic rotation and per-axis errors of known
perturbations (absolute and SE(2)-aligned), NEES of dimension 6, divergence residuals through
``project6``, and the metric sets of 6-DOF (``ceiling-4cam``) and planar recordings."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.base import Estimate
from slacbench.eval import cameras as cm
from slacbench.eval import consistency as cs
from slacbench.eval import divergence as dv
from slacbench.eval import metric_catalogue as mc
from slacbench.eval.score import ScoreError, score

#: [x, y, z, roll, pitch, yaw] (m, rad): two wall cameras tilted down, one on the ceiling.
TRUE_CAMERAS = np.array([
    [-3.0, -0.5, 2.2, math.radians(2.0), math.radians(25.0), math.radians(5.0)],
    [3.0, 2.0, 2.5, math.radians(-3.0), math.radians(40.0), math.radians(-150.0)],
    [0.3, -0.2, 2.8, math.radians(1.0), math.radians(80.0), math.radians(90.0)],
])


def _gauge_moved(cameras: np.ndarray, tx: float, ty: float, angle: float) -> np.ndarray:
    """Cameras ``(n, 6)`` after a rotation ``angle`` about the world vertical and a shift
    (tx, ty), built from rotation matrices (not from the parameter vector's yaw)."""
    rz = models.rotation_from_euler([0.0, 0.0, angle])
    centre = cameras[:, :3] @ rz.T + [tx, ty, 0.0]
    rpy = models.euler_from_rotation(rz @ models.camera6_rotations(cameras))
    return np.column_stack([centre, rpy])


@pytest.fixture(scope="module")
def recording() -> Recording:
    """The first 20 s (101 frames) of ``ceiling-4cam``, seed 0."""
    sc = load_scenario("ceiling-4cam")
    return simulate(replace(sc, robot=replace(sc.robot, duration=20.0)), seed=0)


# ---------------------------------------------------------------------------------------------
# errors of known perturbations
# ---------------------------------------------------------------------------------------------


def test_a_vertical_rotation_and_shift_of_every_camera_is_pure_gauge() -> None:
    angle = math.radians(7.0)
    est = _gauge_moved(TRUE_CAMERAS, 0.4, -0.25, angle)
    err = cm.camera6_errors(est, TRUE_CAMERAS)
    # absolute: every camera turned by 7 deg about the vertical, moved by Rz p + t - p
    expected_shift = np.linalg.norm(est[:, :3] - TRUE_CAMERAS[:, :3], axis=1)
    np.testing.assert_allclose(err.trans_m, expected_shift, rtol=1e-12)
    assert np.all(err.trans_m > 0.1)
    np.testing.assert_allclose(err.rot_deg, 7.0, rtol=1e-9)
    np.testing.assert_allclose(err.yaw_deg, 7.0, rtol=1e-9)
    np.testing.assert_allclose([err.roll_deg, err.pitch_deg], 0.0, atol=1e-9)
    # aligned: nothing left
    for aligned in (err.trans_aligned_m, err.rot_aligned_deg, err.roll_aligned_deg,
                    err.pitch_aligned_deg, err.yaw_aligned_deg):
        np.testing.assert_allclose(aligned, 0.0, atol=1e-9)
    np.testing.assert_allclose(err.alignment[2], -angle, atol=1e-12)


def test_a_pitch_error_shows_in_rotation_and_pitch_and_survives_alignment() -> None:
    tilted = TRUE_CAMERAS.copy()
    tilted[1, 4] += math.radians(2.0)
    tilted[1, 2] += 0.05  # and 5 cm in height: the 3-D position error sees z
    for est in (tilted, _gauge_moved(tilted, -0.3, 0.2, math.radians(-12.0))):
        err = cm.camera6_errors(est, TRUE_CAMERAS)
        np.testing.assert_allclose(err.rot_aligned_deg, [0.0, 2.0, 0.0], atol=1e-9)
        np.testing.assert_allclose(err.pitch_aligned_deg, [0.0, 2.0, 0.0], atol=1e-9)
        np.testing.assert_allclose(err.roll_aligned_deg, 0.0, atol=1e-9)
        np.testing.assert_allclose(err.yaw_aligned_deg, 0.0, atol=1e-9)
        # the SE(2) fit is on x, y only: a height error survives it too
        np.testing.assert_allclose(err.trans_aligned_m, [0.0, 0.05, 0.0], atol=1e-9)
    err = cm.camera6_errors(tilted, TRUE_CAMERAS)
    np.testing.assert_allclose(err.rot_deg, [0.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(err.pitch_deg, [0.0, 2.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(err.trans_m, [0.0, 0.05, 0.0], atol=1e-12)


def test_rotation_error_is_the_geodesic_angle_and_angle_errors_wrap() -> None:
    truth = np.array([[0.0, 0.0, 2.5, 0.1, 0.6, math.pi - 0.01],
                      [3.0, 1.0, 2.5, -0.2, 1.2, 0.3]])
    w = np.array([[0.0, 0.0, 0.0], [0.03, -0.02, 0.05]])  # body-frame rotation vectors (rad)
    est = models.camera6_retract(truth, np.column_stack([w, np.zeros((2, 3))]))
    est[0, 5] = -math.pi + 0.01  # 0.02 rad of yaw across the wrap
    err = cm.camera6_errors(est, truth)
    assert err.rot_deg[1] == pytest.approx(math.degrees(np.linalg.norm(w[1])), rel=1e-9)
    assert err.rot_deg[0] == pytest.approx(math.degrees(0.02), rel=1e-6)
    assert err.yaw_deg[0] == pytest.approx(math.degrees(0.02), rel=1e-9)
    # over time: position and rotation of every update; the last equals the final errors
    over_time = np.stack([truth, est])
    trans, rot = cm.errors_over_time(over_time, truth)
    assert rot is not None and trans.shape == rot.shape == (2, 2)
    np.testing.assert_allclose(trans[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(rot[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(rot[1], err.rot_deg, rtol=1e-12)
    _, rot_aligned = cm.errors_over_time(over_time, truth, aligned=True)
    assert rot_aligned is not None
    np.testing.assert_allclose(rot_aligned[1], err.rot_aligned_deg, rtol=1e-9, atol=1e-12)


def test_one_camera_has_nan_aligned_errors_and_bad_input_is_refused() -> None:
    err = cm.camera6_errors(TRUE_CAMERAS[:1] + 0.01, TRUE_CAMERAS[:1])
    assert np.isfinite(err.rot_deg).all() and np.isnan(err.rot_aligned_deg).all()
    assert np.isnan(err.pitch_aligned_deg).all() and np.isnan(err.alignment).all()
    with pytest.raises(cm.CalibrationErrorInputError, match=r"\(k, 6\)"):
        cm.camera6_errors(TRUE_CAMERAS[:, :3], TRUE_CAMERAS[:, :3])
    bad = TRUE_CAMERAS.copy()
    bad[0, 4] = np.nan
    with pytest.raises(cm.CalibrationErrorInputError, match="NaN"):
        cm.camera6_errors(bad, TRUE_CAMERAS)


# ---------------------------------------------------------------------------------------------
# NEES
# ---------------------------------------------------------------------------------------------


def test_nees_of_a_consistent_6dof_estimate_is_six() -> None:
    rng = np.random.default_rng(4)
    n = 1500
    a = rng.standard_normal((n, 6, 6))
    cov = a @ np.swapaxes(a, 1, 2) * 1e-3 + 1e-4 * np.eye(6)
    truth = np.tile([1.0, 2.0, 2.8, 0.05, 0.9, math.pi - 0.02], (n, 1))
    draws = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.standard_normal((n, 6)))
    # the parameter vector's angles as an estimator reports them: wrapped (yaw crosses pi)
    est = truth + draws
    est[:, 3:] = models.wrap_angle(est[:, 3:])
    assert np.any(est[:, 5] < 0)
    mean = cs.mean_nees(cs.camera6_nees(est, cov, truth))
    lo, hi = cs.nees_interval(6, n, 0.999)
    assert lo < mean < hi
    assert cs.mean_nees(cs.camera6_nees(est, cov / 4.0, truth)) > hi
    assert np.isnan(cs.camera6_nees(est, None, truth)).all()


# ---------------------------------------------------------------------------------------------
# divergence
# ---------------------------------------------------------------------------------------------


def _estimate(rec: Recording, cameras: np.ndarray, cov: np.ndarray | None = None) -> Estimate:
    t = rec.n_frames
    return Estimate(timestamps=rec.timestamps, robot=np.array(rec.ground_truth.robot),
                    update_seconds=np.full(t, 1e-3),
                    robot_cov=np.broadcast_to(1e-4 * np.eye(3), (t, 3, 3)).copy(),
                    cameras=np.broadcast_to(cameras, (t, *cameras.shape)).copy(),
                    cameras_cov=None if cov is None else np.broadcast_to(
                        cov, (t, *cov.shape)).copy())


def test_residuals_of_the_truth_go_through_project6(recording: Recording) -> None:
    rig = recording.cameras
    truth = recording.ground_truth
    got = dv.camera_residuals(recording, _estimate(recording, truth.cameras))
    pixels, _, _ = models.project6(truth.robot, truth.cameras, rig.lenses, rig.point_height)
    sigma = math.sqrt(rig.pixel_cov[0, 0, 0])
    expected = np.concatenate([np.linalg.norm(pixels[rig.detected[:, i], i]
                                              - rig.detections[rig.detected[:, i], i], axis=1)
                               for i in range(rig.n)]) / sigma
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    # a consistent fit: about the 75th percentile of a chi with 2 dof (1.67)
    p75 = dv.residual_p75(recording, _estimate(recording, truth.cameras))
    assert 1.3 < p75 < 2.1
    assert not dv.diverged(p75, _estimate(recording, truth.cameras))


def test_a_wild_6dof_estimate_is_flagged_diverged(recording: Recording) -> None:
    wild = np.array(recording.ground_truth.cameras)
    wild[:, :2] += [0.8, -0.6]
    wild[:, 4] += math.radians(15.0)
    est = _estimate(recording, wild)
    p75 = dv.residual_p75(recording, est)
    assert p75 > 3 * dv.DIVERGED_RESIDUAL and dv.diverged(p75, est)
    s = score(recording, est)
    assert s["diverged"] == 1.0 and s["residual_p75"] == pytest.approx(p75)


def test_a_camera_turned_away_counts_its_detections_as_image_sized_residuals(
        recording: Recording) -> None:
    rig = recording.cameras
    turned = np.array(recording.ground_truth.cameras)
    turned[0, 4] = math.radians(-80.0)  # looking up at the ceiling: the floor is behind camera 0
    got = dv.camera_residuals(recording, _estimate(recording, turned))
    seen = int(rig.detected[:, 0].sum())
    lens = rig.lenses[0]
    image = math.hypot(lens.width, lens.height) / math.sqrt(rig.pixel_cov[0, 0, 0])
    np.testing.assert_allclose(got[:seen], image, rtol=1e-9)


# ---------------------------------------------------------------------------------------------
# score: the metric sets
# ---------------------------------------------------------------------------------------------


def test_a_6dof_score_has_the_6dof_metric_set(recording: Recording) -> None:
    truth = recording.ground_truth
    cams = np.array(truth.cameras)
    cams[2, 3] += math.radians(1.5)  # roll of the camera 65 deg down
    cov = np.tile(np.diag([0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3]), (4, 1, 1))
    s = score(recording, _estimate(recording, cams, cov))
    names = mc.names_for(4, 0, 0, camera_dim=6)
    assert set(s) <= set(names) and "nees_cameras" not in s
    assert {n for n in names if not mc.metric(n).reported_for(3)} <= set(s)
    assert s["camera2_roll_err_deg"] == pytest.approx(1.5)
    assert s["camera2_rot_err_deg"] == pytest.approx(1.5)
    assert s["camera2_roll_err_aligned_deg"] == pytest.approx(1.5)
    assert s["camera_rot_err_deg"] == pytest.approx(1.5 / 2.0)
    assert s["camera0_pitch_err_deg"] == pytest.approx(0.0, abs=1e-9)
    assert s["nees_cameras6"] == pytest.approx(math.radians(1.5) ** 2 / 1e-3 / 4)
    # no bound given: bounds and ratios NaN, errors finite
    assert np.isnan(s["camera2_rot_bound_deg"]) and np.isnan(s["camera2_rot_err_over_bound"])
    # convergence on position and rotation with absolute thresholds
    s_abs = score(recording, _estimate(recording, cams), convergence_trans_m=0.01,
                  convergence_yaw_deg=1.0)
    assert np.isnan(s_abs["convergence_update"])
    s_abs = score(recording, _estimate(recording, cams), convergence_trans_m=0.01,
                  convergence_yaw_deg=2.0)
    assert s_abs["convergence_update"] == 0.0
    with pytest.raises(ScoreError, match=r"\(101, 4, 6\)"):
        score(recording, _estimate(recording, cams[:, :3]))


def test_the_planar_metric_set_is_unchanged() -> None:
    from slacbench.datasets.scenario import load_scenario
    from slacbench.datasets.simulator import simulate
    from slacbench.estimators.dead_reckoning import DeadReckoningEstimator

    sc = load_scenario("tiny-2cam")
    rec = simulate(replace(sc, robot=replace(sc.robot, duration=8.0)), seed=0)
    s = score(rec, DeadReckoningEstimator().run(rec, np.random.default_rng(0)))
    assert set(s) <= set(mc.names_for(2, 0, 0))
    # the planar camera keys, written out: no rotation, roll or pitch keys join them
    quantities = [("trans_err_m", "trans_bound_m", "trans_err_over_bound"),
                  ("yaw_err_deg", "yaw_bound_deg", "yaw_err_over_bound"),
                  ("trans_err_aligned_m", "trans_bound_aligned_m", "trans_err_aligned_over_bound"),
                  ("yaw_err_aligned_deg", "yaw_bound_aligned_deg", "yaw_err_aligned_over_bound")]
    expected = {f"{prefix}_{name}" for prefix in ("camera0", "camera1", "camera")
                for triple in quantities for name in triple}
    # and the worst camera's ratio, the faults table's cell, which every camera run reports
    expected |= {"camera_worst_err_over_bound", "camera_worst_err_aligned_over_bound"}
    assert {k for k in s if k.startswith("camera")} == expected
    assert "nees_cameras" in s and "nees_cameras6" not in s
    # a 6-DOF recording of as many cameras adds exactly the 6-DOF-only names, nees_cameras6 in
    # place of nees_cameras
    six = set(mc.names_for(2, 0, 0, camera_dim=6))
    assert set(mc.names_for(2, 0, 0)) - six == {"nees_cameras"}
    assert {k for k in six - set(mc.names_for(2, 0, 0)) if not k.startswith("camera")} == {
        "nees_cameras6"}
    assert all(mc.metric(k).reported_for(6) and not mc.metric(k).reported_for(3)
               for k in six - set(mc.names_for(2, 0, 0)))


def test_a_6dof_score_against_its_bound(recording: Recording) -> None:
    from slacbench.eval.bound import compute_bound

    truth = recording.ground_truth
    t = recording.n_frames
    # converging from the prior's size of error onto a small final one
    offset = np.array([0.3, -0.2, 0.08, *np.radians([4.0, -3.0, 5.0])])
    decay = (np.exp(-np.arange(t) / 6.0) + 0.01)[:, None, None]
    cams = np.array(truth.cameras)[None] + decay * offset
    est = replace(_estimate(recording, truth.cameras,
                            np.tile(np.diag([0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3]), (4, 1, 1))),
                  cameras=cams)
    b = compute_bound(recording)
    s = score(recording, est, b)
    err = cm.camera6_errors(cams[-1], truth.cameras)
    for k in range(recording.n_cameras):
        assert s[f"camera{k}_rot_bound_deg"] == b.camera_rot_deg[k]
        assert s[f"camera{k}_pitch_bound_aligned_deg"] == b.camera_pitch_aligned_deg[k]
        assert s[f"camera{k}_trans_bound_m"] == b.camera_trans_m[k]
        assert s[f"camera{k}_rot_err_over_bound"] == pytest.approx(
            err.rot_deg[k] / b.camera_rot_deg[k])
        assert s[f"camera{k}_roll_err_aligned_over_bound"] == pytest.approx(
            err.roll_aligned_deg[k] / b.camera_roll_aligned_deg[k])
    assert s["camera_pitch_err_over_bound"] == pytest.approx(
        np.sqrt(np.mean(err.pitch_deg**2)) / np.sqrt(np.mean(b.camera_pitch_deg**2)))
    # convergence on the 3-D position and the geodesic rotation against twice the bound
    trans, rot = cm.errors_over_time(cams, truth.cameras)
    assert rot is not None
    expected = cm.convergence_update(np.concatenate([trans, rot], axis=1),
                                     np.r_[2 * b.camera_trans_m, 2 * b.camera_rot_deg])
    assert expected is not None and 0 < expected < t and s["convergence_update"] == expected
    assert np.isfinite(s["convergence_update_aligned"])
    # every metric only a 6-DOF recording has is finite here
    six_only = [spec.name for spec in mc.CATALOGUE if not spec.reported_for(3)]
    assert not [n for n in six_only if not any(
        np.isfinite(v) for key, v in s.items() if mc.metric(key).name == n)]
