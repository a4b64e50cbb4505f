"""Cramér-Rao bound: agreement with dense and per-prefix GTSAM marginals (every field, every
update, with cameras, beacons and range calibration), monotonicity, gauge alignment against
the nonlinear alignment, and the expected size on paper-3cam."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import gtsam
import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.models import project
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario, scenario_from_dict
from slacbench.datasets.simulator import simulate
from slacbench.estimators import gtsam_factors as gf
from slacbench.eval import bound as bd
from slacbench.eval.cameras import beacon_errors, camera_errors


@cache
def _tiny() -> Recording:
    return simulate(load_scenario("tiny-2cam"), seed=2)


@cache
def _tiny_bound() -> bd.CramerRaoBound:
    return bd.compute_bound(_tiny())


@cache
def _paper() -> bd.CramerRaoBound:
    return bd.compute_bound(simulate(load_scenario("paper-3cam"), seed=0))


def _dense_world_covariance(rec: Recording, frames: int | None = None) -> np.ndarray:
    """Full covariance (additive world coordinates, keys_of order) of the GTSAM graph of the
    first ``frames`` frames (None: all), linearized at the truth, by a dense inverse."""
    rec, _ = bd.centred_recording(rec)
    values = gf.initial_values(rec, "truth", frames=frames)
    graph = gf.build_graph(rec, frames=frames)
    keys = list(gf.keys_of(rec, frames=frames))
    ordering = gtsam.Ordering()
    for k in keys:
        ordering.push_back(k)
    a, _ = graph.linearize(values).jacobian(ordering)
    cov = np.linalg.inv(a.T @ a)
    t = np.eye(cov.shape[0])
    col = 0
    for k in keys:
        if chr(gtsam.Symbol(k).chr()) in "xc":
            t[col:col + 3, col:col + 3] = models.pose_tangent_to_world(values.atPose2(k).theta())
            col += 3
        else:
            col += 2
    return t @ cov @ t.T


def test_smoothing_bound_matches_dense_inverse() -> None:
    rec, b = _tiny(), _tiny_bound()
    cov = _dense_world_covariance(rec)
    t = rec.n_frames
    for k in (0, 17, t - 1):
        np.testing.assert_allclose(b.robot_cov[k], cov[3 * k:3 * k + 3, 3 * k:3 * k + 3],
                                   rtol=1e-6, atol=1e-12)
    for j in range(rec.n_cameras):
        o = 3 * t + 3 * j
        np.testing.assert_allclose(b.camera_cov[j], cov[o:o + 3, o:o + 3], rtol=1e-6, atol=1e-12)
    # Aligned ATE bound: the SE(2) gauge projection of the full position covariance.
    q = rec.ground_truth.robot[:, :2]
    pos = np.concatenate([[3 * k, 3 * k + 1] for k in range(t)])
    m = bd.gauge_alignment_map(q, with_yaw=False)
    s_qq = cov[np.ix_(pos, pos)]
    expected = np.sqrt(np.trace(m @ s_qq @ m.T) / t)
    assert b.robot_ate_aligned_m == pytest.approx(expected, rel=1e-6)
    assert b.robot_ate_m == pytest.approx(np.sqrt(np.trace(s_qq) / t), rel=1e-6)


def _blocks(cov: np.ndarray, d: int) -> np.ndarray:
    """``(k, d, d)`` diagonal blocks of ``cov (d k, d k)``."""
    k = cov.shape[0] // d
    return np.array([cov[d * j:d * j + d, d * j:d * j + d] for j in range(k)]).reshape(k, d, d)


def _assert_cov_close(got: np.ndarray, want: np.ndarray, rtol: float = 1e-8) -> None:
    """Covariances ``(..., d, d)`` equal entry by entry relative to ``sqrt(var_i var_j)``."""
    var = np.diagonal(want, axis1=-2, axis2=-1)
    scale = np.sqrt(var[..., :, None] * var[..., None, :])
    assert np.all(var > 0)
    assert float(np.max(np.abs(got - want) / scale)) < rtol


@pytest.mark.parametrize("groups", [0, 1, 3])
def test_bound_equals_dense_inverse_of_every_prefix(groups: int) -> None:
    """Every field of the sparse bound against dense inverses of the GTSAM information of each
    prefix of a recording with two cameras, three beacons and range calibration."""
    scenario = scenario_from_dict({
        "name": "cameras-and-beacons", "room": {"width": 6.0, "depth": 5.0},
        "robot": {"path": "loop", "duration": 20.0, "margin": 1.5},
        "cameras": {"pixel_sigma": 2.0, "mounts": [
            {"x": 0.0, "y": 2.5, "yaw_deg": 0.0, "mount_height": 1.2},
            {"x": 6.0, "y": 1.0, "yaw_deg": 160.0, "mount_height": 1.2}]},
        "beacons": {"positions": [[0.5, 0.5], [5.5, 4.5], [0.5, 4.5]], "rate": 0.5,
                    "scale": 1.05, "calibration_groups": groups}})
    rec = simulate(scenario, seed=1).window(0, 20)
    b = bd.compute_bound(rec)
    t, n, m = rec.n_frames, rec.n_cameras, rec.n_beacons
    truth = rec.ground_truth
    cam_map = bd.gauge_alignment_map(truth.cameras[:, :2], with_yaw=True)
    beacon_map = bd.gauge_alignment_map(truth.beacons, with_yaw=False)

    def sensors(cov: np.ndarray, frames: int) -> tuple[np.ndarray, ...]:
        c0, b0 = 3 * frames, 3 * frames + 3 * n
        cams = cov[c0:b0, c0:b0]
        beacons = cov[b0:b0 + 2 * m, b0:b0 + 2 * m]
        aligned = cam_map @ cams @ cam_map.T
        cal = cov[b0 + 2 * m:, b0 + 2 * m:]
        return (_blocks(cams, 3), _blocks(aligned, 3), _blocks(beacons, 2),
                _blocks(beacon_map @ beacons @ beacon_map.T, 2), _blocks(cal, 2))

    for k in range(t):
        cov = _dense_world_covariance(rec, frames=k + 1)
        cams, aligned, beacons, _, _ = sensors(cov, k + 1)
        _assert_cov_close(b.robot_filter_cov[k], cov[3 * k:3 * k + 3, 3 * k:3 * k + 3])
        _assert_cov_close(b.camera_cov_per_update[k], cams)
        _assert_cov_close(b.camera_cov_aligned_per_update[k], aligned)
        _assert_cov_close(b.beacon_cov_per_update[k], beacons)
    # The whole recording: the smoothing bound.
    cams, aligned, beacons, beacons_aligned, cal = sensors(cov, t)
    robot = np.stack([cov[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(t)])
    _assert_cov_close(b.robot_cov, robot)
    _assert_cov_close(b.camera_cov, cams)
    _assert_cov_close(b.camera_cov_aligned, aligned)
    _assert_cov_close(b.beacon_cov, beacons)
    _assert_cov_close(b.beacon_cov_aligned, beacons_aligned)
    assert b.calibration_cov.shape == (groups, 2, 2)
    if groups:
        _assert_cov_close(b.calibration_cov, cal)
    pos = np.concatenate([[3 * k, 3 * k + 1] for k in range(t)])
    q_map = bd.gauge_alignment_map(truth.robot[:, :2], with_yaw=False)
    s_qq = cov[np.ix_(pos, pos)]
    assert b.robot_ate_m == pytest.approx(np.sqrt(np.trace(s_qq) / t), rel=1e-9)
    assert b.robot_ate_aligned_m == pytest.approx(np.sqrt(np.trace(q_map @ s_qq @ q_map.T) / t),
                                                  rel=1e-9)
    assert b.robot_heading_rad == pytest.approx(np.sqrt(np.mean(robot[:, 2, 2])), rel=1e-9)


def test_per_update_bound_matches_prefix_graphs() -> None:
    b = _tiny_bound()
    rec, _ = bd.centred_recording(_tiny())
    truth = rec.ground_truth
    for k in (0, 5, 40):
        graph = gf.build_graph(rec, frames=k + 1)
        vals = gf.initial_values(rec, "truth", frames=k + 1)
        marg = gtsam.Marginals(graph, vals)
        for j in range(rec.n_cameras):
            want = models.tangent_cov_to_world(truth.cameras[j], marg.marginalCovariance(gf.camera_key(j)))
            np.testing.assert_allclose(b.camera_cov_per_update[k, j], want, rtol=1e-6, atol=1e-14)
        want_r = models.tangent_cov_to_world(truth.robot[k], marg.marginalCovariance(gf.robot_key(k)))
        np.testing.assert_allclose(b.robot_filter_cov[k], want_r, rtol=1e-6, atol=1e-14)
    np.testing.assert_allclose(b.camera_cov_per_update[-1], b.camera_cov, rtol=1e-8, atol=1e-14)
    # Information only accumulates: the bound never grows from one update to the next.
    tr_t = b.camera_trans_per_update_m
    assert np.all(np.diff(tr_t, axis=0) <= 1e-9)


def test_bound_does_not_depend_on_measured_values() -> None:
    rec = _tiny()
    truth = rec.ground_truth
    det = np.array(rec.cameras.detections)
    for j in range(rec.n_cameras):
        px, _, _ = project(truth.robot, truth.cameras[j], rec.cameras.intrinsics[j],
                           rec.cameras.heights[j])
        seen = rec.cameras.detected[:, j]
        det[seen, j] = px[seen]
    exact = replace(rec, cameras=replace(rec.cameras, detections=det),
                    odometry=np.array(rec.odometry) * 1.0)
    b = bd.compute_bound(exact)
    np.testing.assert_allclose(b.camera_cov, _tiny_bound().camera_cov, rtol=1e-9)
    again = bd.compute_bound(rec)
    np.testing.assert_array_equal(again.camera_cov_per_update, _tiny_bound().camera_cov_per_update)


def test_fewer_detections_give_a_larger_bound() -> None:
    rec, b = _tiny(), _tiny_bound()
    seen = np.array(rec.cameras.detected)
    seen[::2, 1] = False  # camera 1 loses every other detection
    fewer = replace(rec, cameras=replace(rec.cameras, detected=seen))
    bf = bd.compute_bound(fewer)
    assert bf.camera_trans_m[1] > b.camera_trans_m[1]
    assert np.all(bf.camera_trans_m >= b.camera_trans_m - 1e-12)
    assert bf.robot_ate_m >= b.robot_ate_m
    # Dropping camera 1 entirely: camera 0 and the robot lose information.
    none = np.array(rec.cameras.detected)
    none[:, 1] = False
    bn = bd.compute_bound(replace(rec, cameras=replace(rec.cameras, detected=none)))
    assert bn.camera_trans_m[0] >= bf.camera_trans_m[0] - 1e-12
    assert bn.robot_ate_aligned_m > b.robot_ate_aligned_m
    # A camera that never sees the robot keeps its prior.
    np.testing.assert_allclose(bn.camera_cov[1], rec.prior.camera_cov[1], rtol=1e-6, atol=1e-12)


def test_gauge_alignment_map_matches_nonlinear_alignment() -> None:
    rng = np.random.default_rng(0)
    truth = np.array([[0.0, 3.0, 0.0], [8.0, 1.5, np.pi], [4.0, 6.0, -np.pi / 2]])
    m = bd.gauge_alignment_map(truth[:, :2], with_yaw=True)
    for _ in range(5):
        delta = 1e-4 * rng.standard_normal(9)
        est = truth + delta.reshape(3, 3)
        err = camera_errors(est, truth)
        lin = (m @ delta).reshape(3, 3)
        np.testing.assert_allclose(err.trans_aligned_m, np.hypot(lin[:, 0], lin[:, 1]),
                                   rtol=1e-3, atol=1e-9)
        np.testing.assert_allclose(err.yaw_aligned_deg, np.degrees(np.abs(lin[:, 2])),
                                   rtol=1e-3, atol=1e-7)
    pts = truth[:, :2]
    mb = bd.gauge_alignment_map(pts, with_yaw=False)
    delta = 1e-4 * rng.standard_normal(6)
    errb = beacon_errors(pts + delta.reshape(3, 2), pts)
    lin = (mb @ delta).reshape(3, 2)
    np.testing.assert_allclose(errb.trans_aligned_m, np.hypot(lin[:, 0], lin[:, 1]), rtol=1e-3)
    # A pure gauge motion is removed entirely; a single sensor has no aligned bound.
    gauge = np.tile([0.01, -0.02, 0.0], 3)
    np.testing.assert_allclose(m @ gauge, 0.0, atol=1e-15)
    assert np.isnan(bd.gauge_alignment_map(pts[:1], with_yaw=True)).all()


def test_paper_bound_has_the_expected_size() -> None:
    """5 cm / 2 deg start prior: absolute camera std of several cm to ~20 cm and about the
    prior's 2 deg (the gauge), aligned errors one order smaller."""
    b = _paper()
    assert b.camera_trans_m.shape == (3,)
    assert np.all((b.camera_trans_m > 0.05) & (b.camera_trans_m < 0.25))
    assert np.all((b.camera_yaw_deg > 1.0) & (b.camera_yaw_deg < 2.5))
    assert np.all(b.camera_trans_aligned_m < 0.3 * b.camera_trans_m)
    assert np.all(b.camera_yaw_aligned_deg < 0.3 * b.camera_yaw_deg)
    assert 0 < b.robot_ate_aligned_m < b.robot_ate_m
    assert b.camera_std_per_update.shape == (301, 3, 3)
    # The first update knows little more than the 0.5 m prior.
    assert np.all(b.camera_trans_per_update_m[0] > 0.3)


def test_ranges_and_beacons_enter_the_bound() -> None:
    rec = simulate(load_scenario("beacons-4"), seed=0)
    rec = rec.window(0, 150)
    b = bd.compute_bound(rec)
    assert b.beacon_cov.shape == (4, 2, 2) and b.camera_cov.shape == (0, 3, 3)
    prior_trans = np.sqrt(np.trace(rec.prior.beacon_cov, axis1=1, axis2=2))
    assert np.all(b.beacon_trans_m < prior_trans)
    assert np.all(b.beacon_trans_aligned_m < b.beacon_trans_m)
    assert b.calibration_cov.shape == (1, 2, 2)
    assert b.beacon_trans_per_update_m.shape == (150, 4)


def test_missing_truth_is_a_clear_error() -> None:
    rec = _tiny()
    with pytest.raises(bd.BoundError, match="ground-truth robot"):
        bd.compute_bound(replace(rec, ground_truth=None))


def test_fingerprint_and_save_load(tmp_path) -> None:
    rec, b = _tiny(), _tiny_bound()
    fp = bd.bound_fingerprint(rec)
    odometry = np.array(rec.odometry) + 1e-3
    odometry[0] = 0.0  # the increment into the first frame is zero
    noisy = replace(rec, odometry=odometry)
    assert bd.bound_fingerprint(noisy) == fp  # measured values do not matter
    seen = np.array(rec.cameras.detected)
    seen[3, 0] = not seen[3, 0]
    det = np.array(rec.cameras.detections)
    det[3, 0] = [320.0, 400.0]
    other = replace(rec, cameras=replace(rec.cameras, detected=seen, detections=det))
    assert bd.bound_fingerprint(other) != fp
    path = str(tmp_path / "bound.npz")
    bd.save_bound(b, path)
    back = bd.load_bound(path)
    np.testing.assert_array_equal(back.camera_cov_per_update, b.camera_cov_per_update)
    assert back.robot_ate_aligned_m == b.robot_ate_aligned_m
    assert back.linearized_at_prior == b.linearized_at_prior
    with pytest.raises(bd.BoundError, match="cannot read"):
        bd.load_bound(str(tmp_path / "missing.npz"))


def test_benchmark_reference_is_the_same_bound() -> None:
    """The benchmark's speed ratio compares like with like: its reference, the previous GTSAM
    and dense implementation, gives the same bound (its aligned ATE loses a few more digits)."""
    from slacbench.eval.bench.bound import previous_compute_bound, relative_differences

    diff = relative_differences(previous_compute_bound(_tiny()), _tiny_bound())
    assert diff.pop("robot_ate_aligned_m") < 1e-7
    assert max(diff.values()) < 1e-9
