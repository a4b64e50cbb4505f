"""Scoring faults: a kidnap found in the truth and the robot's recovery from it, people (a blob
table) reporting the worst camera's error / bound, and the odometry scale's and clock offsets'
errors against the bound with those states, which the run pipeline picks for an estimate that
has them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators import registry
from slacbench.estimators.base import Estimate
from slacbench.eval import bound as bd
from slacbench.eval import metric_catalogue as mc
from slacbench.eval.pipeline import run_estimator
from slacbench.eval.score import ROBOT_RECOVERY_M, fault_truths, kidnap_frames, score

KIDNAP_S = 8.0
WHEELS_AND_CLOCKS = (("wheels.scale_error", 0.02), ("wheels.wheelbase_error", 0.01),
                     ("clocks.offset_s", 0.1))
BOTH = bd.BoundStates(odometry_scale=True, time_offsets=True)


def _load(*scenario_set: tuple[str, object], frames: int | None = None) -> Recording:
    rec = SourceSpec(source="tiny-2cam", scenario_set=scenario_set).load(0)
    return rec if frames is None else rec.window(0, frames)


def _estimate(rec: Recording, robot: np.ndarray | None = None, **fields: np.ndarray) -> Estimate:
    """The truth as an estimate (cameras at their truth with a small covariance)."""
    gt = rec.ground_truth
    t, n = rec.n_frames, rec.n_cameras
    return Estimate(timestamps=rec.timestamps,
                    robot=np.array(gt.robot) if robot is None else robot,
                    update_seconds=np.full(t, 1e-3),
                    cameras=np.repeat(np.asarray(gt.cameras)[None], t, axis=0),
                    cameras_cov=np.broadcast_to(1e-4 * np.eye(3), (t, n, 3, 3)).copy(), **fields)


def _assert_fault_names(metrics: dict[str, float], n_cameras: int, faults: set[str]) -> None:
    """The metrics are a clean recording's plus exactly the fault metrics of ``faults``."""
    clean = set(mc.names_for(n_cameras, 0, 0))
    with_faults = set(mc.names_for(n_cameras, 0, 0, faults=faults))  # type: ignore[arg-type]
    assert set(metrics) <= with_faults
    assert set(metrics) - clean == with_faults - clean


def test_a_kidnap_is_the_jump_the_odometry_does_not_explain() -> None:
    kidnapped = _load(("kidnap.time_s", KIDNAP_S))
    frame = int(KIDNAP_S * 5)  # tiny-2cam runs at 5 Hz
    assert kidnap_frames(kidnapped).tolist() == [frame]
    assert fault_truths(kidnapped) == {"kidnap"}
    # Clean wheels, slipping wheels (the odometry loses up to its whole step) and lying wheels
    # are no kidnap.
    for rec in (_load(), _load(("wheels.slip_rate_per_min", 30.0),
                               ("wheels.slip_translation_max", 0.0)),
                _load(("wheels.scale_error", 0.05))):
        assert kidnap_frames(rec).size == 0
        assert "kidnap" not in fault_truths(rec)


def test_robot_recovery_counts_the_updates_until_the_error_stays_under_half_a_metre() -> None:
    rec = _load(("kidnap.time_s", KIDNAP_S))
    k = int(kidnap_frames(rec)[0])
    truth = np.array(rec.ground_truth.robot)
    lagging = truth.copy()
    lagging[k:k + 15, 0] += 2.0  # still where it was lifted for 15 updates
    lagging[k + 20, 1] += 0.9 * ROBOT_RECOVERY_M  # a later excursion within the threshold
    s = score(rec, _estimate(rec, lagging))
    assert s["robot_recovery_updates"] == 15.0 and s["robot_recovered"] == 1.0
    lost = truth.copy()
    lost[k:, 0] += 2.0
    s = score(rec, _estimate(rec, lost))
    assert math.isnan(s["robot_recovery_updates"]) and s["robot_recovered"] == 0.0
    s = score(rec, _estimate(rec))
    assert s["robot_recovery_updates"] == 0.0 and s["robot_recovered"] == 1.0
    _assert_fault_names(s, rec.n_cameras, {"kidnap"})
    # the worst camera's ratio is reported too, here without a bound
    assert math.isnan(s["camera_worst_err_over_bound"])


def test_people_in_view_report_the_worst_camera() -> None:
    rec = _load(("people.count", 1), ("people.presence", 1.0), frames=40)
    assert rec.cameras.blobs is not None and fault_truths(rec) == {"blob table"}
    s = score(rec, _estimate(rec), bd.compute_bound(rec))
    _assert_fault_names(s, rec.n_cameras, {"blob table"})
    ratios = [s[f"camera{k}_{q}_err_over_bound"] for k in range(2) for q in ("trans", "yaw")]
    assert s["camera_worst_err_over_bound"] == max(ratios)
    assert math.isfinite(s["camera_worst_err_aligned_over_bound"])


def test_scale_and_offset_errors_are_scored_against_the_bound_with_those_states() -> None:
    rec = _load(*WHEELS_AND_CLOCKS, frames=40)
    gt = rec.ground_truth
    t = rec.n_frames
    scale_err, offset_err = np.array([0.004, -0.01]), np.array([0.02, -0.03])
    est = _estimate(rec, odometry_scale=np.tile(gt.odometry_scale + scale_err, (t, 1)),
                    camera_time_offset=np.tile(gt.camera_time_offset + offset_err, (t, 1)))
    assert bd.BoundStates.of(est) == BOTH
    bound = bd.compute_bound(rec, BOTH)
    s = score(rec, est, bound)
    std, std_ms = bound.odometry_scale_std, 1000.0 * bound.camera_time_offset_std
    for i, name in enumerate(("trans", "rot")):
        assert s[f"odometry_{name}_scale_err"] == pytest.approx(scale_err[i])
        assert s[f"odometry_{name}_scale_bound"] == std[i]
        assert s[f"odometry_{name}_scale_err_over_bound"] == pytest.approx(abs(scale_err[i])
                                                                          / std[i])
    for k in range(2):
        assert s[f"camera{k}_time_offset_err_ms"] == pytest.approx(1000.0 * offset_err[k])
        assert s[f"camera{k}_time_offset_bound_ms"] == pytest.approx(std_ms[k])
        assert s[f"camera{k}_time_offset_err_over_bound"] == pytest.approx(
            1000.0 * abs(offset_err[k]) / std_ms[k])
    assert s["camera_time_offset_err_over_bound"] == pytest.approx(
        np.sqrt(np.mean((1000.0 * offset_err) ** 2)) / np.sqrt(np.mean(std_ms**2)))
    # A bound that knows the scale and the clocks has no bound of them: NaN, errors stand.
    plain = score(rec, est, bd.compute_bound(rec))
    assert math.isnan(plain["odometry_trans_scale_bound"])
    assert math.isnan(plain["camera0_time_offset_err_over_bound"])
    assert plain["odometry_trans_scale_err"] == s["odometry_trans_scale_err"]
    assert set(s) == set(plain)
    _assert_fault_names(s, 2, {"odometry scale truth", "clock offset truth"})


def test_the_pipeline_scores_a_calibrating_estimate_against_the_bound_with_its_states() -> None:
    source = SourceSpec(source="tiny-2cam", scenario_set=WHEELS_AND_CLOCKS, window=(0, 30))
    rec = source.load(0)

    def cached(_: Recording) -> bd.CramerRaoBound:
        raise AssertionError("the bound without calibration states was asked for")

    est = registry.create("gtsam-batch", {"calibrate_odometry": "true",
                                          "estimate_time_offset": "true"})
    record = run_estimator(est, rec, 0, source, bound_of=cached)
    want = bd.compute_bound(rec, BOTH)
    m = record.metrics
    assert m["odometry_trans_scale_bound"] == want.odometry_scale_std[0]
    assert m["camera1_time_offset_bound_ms"] == pytest.approx(1000.0 * want.camera_time_offset_std[1])
    assert m["camera0_trans_bound_aligned_m"] == want.camera_trans_aligned_m[0]
    # An estimator without those states gets the bound bound_of gives, and its ratios use it.
    plain = bd.compute_bound(rec)
    record = run_estimator(registry.create("dead-reckoning"), rec, 0, source,
                           bound_of=lambda _: plain)
    assert record.metrics["camera0_trans_bound_aligned_m"] == plain.camera_trans_aligned_m[0]
    assert math.isnan(record.metrics["odometry_trans_scale_bound"])


def test_fault_metrics_follow_the_catalogue_conventions() -> None:
    names = [s.name for s in mc.ALL_METRICS]
    assert len(names) == len(set(names))
    for spec in mc.FAULT_CATALOGUE:
        assert set(spec.needs) <= set(mc.NEEDS) and spec.needs, spec.name
        assert (spec.better is None) == (spec.kind == "bound"), spec.name
        # every fault metric is gated by the fault it is about
        assert any(n in mc.FAULT_TRUTH_NEEDS or n == "fault truth" for n in spec.needs), spec.name
        if spec.ratio is None:
            continue
        bound, ratio = mc.metric(spec.bound), mc.metric(spec.ratio)
        assert bound.kind == "bound" and ratio.kind == "ratio" and bound.unit == spec.unit
        assert spec.name == spec.ratio.removesuffix(mc.RATIO_SUFFIX) + mc.UNIT_SUFFIX[spec.unit]
    assert mc.seed_rms_of("camera1_time_offset_err_ms") == (
        "camera1_time_offset_err_rms_ms", "camera1_time_offset_err_rms_over_bound")
    # a recording without a fault keeps exactly the metrics it always had
    assert not set(mc.names_for(3, 0, 0)) & {s.name for s in mc.FAULT_CATALOGUE}

