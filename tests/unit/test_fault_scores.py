"""The fault metrics: a bumped camera's recovery, the worst camera's error / bound, and the errors
of the estimated odometry scale and clock offsets; a recording without fault truth scores as
before."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.base import Estimate
from slacbench.eval import metric_catalogue as mc
from slacbench.eval.bound import CramerRaoBound, compute_bound
from slacbench.eval.score import bump_frames, score

BUMP_FRAME = 20
#: A knock of 50 cm along x and 10 deg of yaw: well outside twice the bound of 80 frames.
BUMP = np.array([0.50, 0.0, math.radians(10.0)])


@pytest.fixture(scope="module")
def clean() -> Recording:
    return simulate(load_scenario("tiny-2cam"), 0).window(0, 80)


@pytest.fixture(scope="module")
def bound(clean: Recording) -> CramerRaoBound:
    return compute_bound(clean)


def _bumped(rec: Recording) -> Recording:
    """Camera 0 knocked by :data:`BUMP` at :data:`BUMP_FRAME`; camera 1 still."""
    gt = rec.ground_truth
    assert gt is not None and gt.cameras is not None
    track = np.repeat(gt.cameras[None], rec.n_frames, axis=0)
    track[BUMP_FRAME:, 0] += BUMP
    truth = dataclasses.replace(gt, camera_track=track, cameras=track[-1].copy())
    return dataclasses.replace(rec, ground_truth=truth)


def _estimate(rec: Recording, cameras: np.ndarray, **fields: np.ndarray) -> Estimate:
    gt = rec.ground_truth
    assert gt is not None and gt.robot is not None
    t = rec.n_frames
    return Estimate(timestamps=rec.timestamps, robot=np.array(gt.robot),
                    update_seconds=np.full(t, 1e-3), cameras=cameras,
                    cameras_cov=np.broadcast_to(1e-4 * np.eye(3), (t, rec.n_cameras, 3, 3)).copy(),
                    **fields)


def _following(rec: Recording, lag: int) -> np.ndarray:
    """Camera estimates equal to the truth, except camera 0 keeps its old pose ``lag`` updates
    after the bump."""
    gt = rec.ground_truth
    assert gt is not None and gt.camera_track is not None
    cams = np.array(gt.camera_track)
    cams[BUMP_FRAME:BUMP_FRAME + lag, 0] -= BUMP
    return cams


def test_bump_frames() -> None:
    track = np.zeros((10, 3, 3))
    track[4:, 1, 0] = 0.1
    track[2:, 2, 2] = 0.1
    track[7:, 2, 2] = 0.2  # knocked twice: recovery counts from the last jump
    assert bump_frames(track).tolist() == [-1, 4, 7]


def test_a_camera_that_follows_its_truth_after_30_updates_recovers_in_30(
        clean: Recording, bound: CramerRaoBound) -> None:
    rec = _bumped(clean)
    # the bump is far outside twice the bound, so the lagging updates count as not recovered
    assert 2 * bound.camera_trans_m[0] < BUMP[0]
    assert 2 * bound.camera_yaw_deg[0] < math.degrees(BUMP[2])
    s = score(rec, _estimate(rec, _following(rec, 30)), bound)
    assert s["camera0_recovery_updates"] == 30.0 and s["camera0_recovered"] == 1.0
    assert s["camera_recovery_updates"] == 30.0 and s["camera_recovered"] == 1.0
    # aligned: the lagging pose stays outside twice the aligned bound after the alignment too
    assert s["camera0_recovery_updates_aligned"] == 30.0
    assert s["camera_recovered_aligned"] == 1.0
    # camera 1 did not move: no recovery to measure, and its errors are zero as before
    assert np.isnan(s["camera1_recovery_updates"]) and np.isnan(s["camera1_recovered"])
    assert s["camera1_trans_err_m"] == pytest.approx(0.0, abs=1e-12)
    # convergence is measured against the truth at each frame: converged before the bump
    # would be at update 0; the lag after it pushes it to the end of the lag
    assert s["convergence_update"] == BUMP_FRAME + 30


def test_a_camera_that_never_recovers_scores_nan_and_0(clean: Recording,
                                                       bound: CramerRaoBound) -> None:
    rec = _bumped(clean)
    s = score(rec, _estimate(rec, _following(rec, rec.n_frames)), bound)
    assert np.isnan(s["camera0_recovery_updates"]) and s["camera0_recovered"] == 0.0
    assert np.isnan(s["camera_recovery_updates"]) and s["camera_recovered"] == 0.0
    assert np.isnan(s["camera_recovery_updates_aligned"]) and s["camera_recovered_aligned"] == 0.0
    # the final error is the bump, against the camera's final truth
    assert s["camera0_trans_err_m"] == pytest.approx(BUMP[0])
    assert s["camera0_yaw_err_deg"] == pytest.approx(10.0)
    # without a bound there is no threshold: unknown, not "never"
    s = score(rec, _estimate(rec, _following(rec, rec.n_frames)))
    assert np.isnan(s["camera0_recovered"]) and np.isnan(s["camera_recovered"])


def test_the_worst_ratio_is_the_largest_per_camera_ratio(clean: Recording,
                                                         bound: CramerRaoBound) -> None:
    rec = _bumped(clean)
    cams = _following(rec, 0)
    cams[-1, 1] += [0.01, -0.02, 0.004]
    cams[-1, 0] += [0.0, 0.005, -0.003]
    s = score(rec, _estimate(rec, cams), bound)
    for aligned in ("", "_aligned"):
        per_camera = [s[f"camera{k}_{q}_err{aligned}_over_bound"] for k in range(2)
                      for q in ("trans", "yaw")]
        assert all(np.isfinite(per_camera))
        assert s[f"camera_worst_err{aligned}_over_bound"] == max(per_camera)


def test_odometry_scale_and_clock_offset_errors(clean: Recording,
                                                bound: CramerRaoBound) -> None:
    gt = clean.ground_truth
    assert gt is not None
    truth = dataclasses.replace(gt, odometry_scale=np.array([1.02, 0.99]),
                                camera_time_offset=np.array([0.1, -0.05]))
    rec = dataclasses.replace(clean, ground_truth=truth)
    t = rec.n_frames
    scale = np.tile([1.021, 0.985], (t, 1))
    offset = np.tile([0.104, -0.047], (t, 1))
    cams = np.repeat(np.array(gt.cameras)[None], t, axis=0)
    s = score(rec, _estimate(rec, cams, odometry_scale=scale, camera_time_offset=offset), bound)
    assert s["odometry_trans_scale_err"] == pytest.approx(0.001)
    assert s["odometry_rot_scale_err"] == pytest.approx(-0.005)
    assert s["camera0_time_offset_err_ms"] == pytest.approx(4.0)
    assert s["camera1_time_offset_err_ms"] == pytest.approx(3.0)
    assert s["camera_time_offset_err_ms"] == pytest.approx(math.sqrt((16 + 9) / 2))
    planar = set(mc.names_for(2, 0, 0))
    assert set(s) - planar == set(mc.names_for(2, 0, 0, faults={"odometry scale truth",
                                                                "clock offset truth"})) - planar
    assert "camera0_recovery_updates" not in s  # no camera track: no recovery metrics
    # an estimator that does not estimate them: the metrics are there, NaN
    s = score(rec, _estimate(rec, cams), bound)
    assert np.isnan(s["odometry_trans_scale_err"]) and np.isnan(s["camera_time_offset_err_ms"])


def test_a_recording_without_fault_truth_scores_exactly_as_before(
        clean: Recording, bound: CramerRaoBound) -> None:
    gt = clean.ground_truth
    assert gt is not None
    cams = np.repeat(np.array(gt.cameras)[None], clean.n_frames, axis=0) + [0.01, 0.0, 0.002]
    est = _estimate(clean, cams)
    s = score(clean, est, bound)
    assert set(s) <= set(mc.names_for(2, 0, 0))
    assert not {k for k in s if mc.metric(k) in mc.FAULT_CATALOGUE}
    # a camera track that never moves changes no shared metric's value
    still = dataclasses.replace(gt, camera_track=np.repeat(np.array(gt.cameras)[None],
                                                           clean.n_frames, axis=0))
    s_still = score(dataclasses.replace(clean, ground_truth=still), est, bound)
    shared = {k: v for k, v in s_still.items() if k in s and not mc.is_machine_dependent(k)}
    np.testing.assert_equal(shared, {k: s[k] for k in shared})
    assert np.isnan(s_still["camera_recovered"])
    assert s_still["camera_worst_err_over_bound"] == max(
        s[f"camera{k}_{q}_err_over_bound"] for k in range(2) for q in ("trans", "yaw"))


def test_slac_run_prints_the_6dof_rotation_and_fault_metrics() -> None:
    from slacbench.eval.commands.run import summary_lines

    metrics = {"camera_trans_err_m": 0.05, "camera_rot_err_deg": 0.7, "camera0_rot_err_deg": 0.6,
               "nees_cameras6": 6.5, "camera_worst_err_over_bound": 1.8,
               "camera0_recovery_updates": 31.0, "camera0_recovered": 1.0,
               "camera1_recovered": math.nan, "odometry_trans_scale_err": 0.001,
               "camera_time_offset_err_ms": 4.0}
    lines = summary_lines(metrics)
    assert [line for line in lines if not line.startswith("  ")] == [
        "cameras:", "consistency:", "faults:"]
    names = [line.split()[0] for line in lines if line.startswith("  ")]
    assert names == ["camera_trans_err_m", "camera_rot_err_deg", "camera0_rot_err_deg",
                     "nees_cameras6", "camera_worst_err_over_bound", "camera0_recovery_updates",
                     "camera0_recovered", "odometry_trans_scale_err", "camera_time_offset_err_ms"]
