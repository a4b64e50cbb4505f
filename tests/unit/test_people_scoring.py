"""Scoring with people in view: the bound counts only the frames that imaged the robot, and
the residual check judges an estimate by the blobs it could have chosen."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators.base import Estimate
from slacbench.eval import divergence as dv
from slacbench.eval.bound import compute_bound


@cache
def _crowded() -> Recording:
    sc = load_scenario("tiny-2cam")
    sc = dataclasses.replace(sc, robot=dataclasses.replace(sc.robot, duration=20.0),
                             people=dataclasses.replace(sc.people, count=2, presence=0.6,
                                                        visit_s=2.0))
    return simulate(sc, 4)


def _truth_estimate(rec: Recording) -> Estimate:
    gt = rec.ground_truth
    assert gt is not None and gt.cameras is not None
    t = rec.n_frames
    return Estimate(timestamps=rec.timestamps, robot=np.array(gt.robot),
                    update_seconds=np.full(t, 1e-3),
                    cameras=np.broadcast_to(gt.cameras, (t, *gt.cameras.shape)).copy())


def test_the_bound_counts_only_frames_that_imaged_the_robot():
    rec = _crowded()
    gt = rec.ground_truth
    assert gt is not None and gt.robot_seen is not None
    # People make detections where the robot was hidden or out of view.
    assert np.count_nonzero(rec.cameras.detected & ~gt.robot_seen) > 0
    honest = compute_bound(rec)
    as_detected = compute_bound(dataclasses.replace(
        rec, ground_truth=dataclasses.replace(gt, robot_seen=None)))
    # Taking every detection for the robot's would claim more information than there is.
    assert np.all(honest.camera_trans_aligned_m >= as_detected.camera_trans_aligned_m - 1e-12)
    assert np.any(honest.camera_trans_aligned_m > 1.01 * as_detected.camera_trans_aligned_m)
    # Where the robot was seen wherever it was detected, the bound is what it was.
    same = dataclasses.replace(gt, robot_seen=rec.cameras.detected)
    np.testing.assert_array_equal(
        compute_bound(dataclasses.replace(rec, ground_truth=same)).camera_trans_aligned_m,
        as_detected.camera_trans_aligned_m)


def test_the_truth_is_not_diverged_among_people():
    rec = _crowded()
    est = _truth_estimate(rec)
    r = dv.residual_p75(rec, est)
    assert r == pytest.approx(1.67, rel=0.25)
    assert not dv.diverged(r, est)
    # Judged by the largest blob alone, the same truth would be far off.
    alone = dataclasses.replace(rec, cameras=dataclasses.replace(rec.cameras, blobs=None))
    assert dv.residual_p75(alone, est) > r
