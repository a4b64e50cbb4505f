"""Scenario files and the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from slacbench.core.models import project, relative_increments, se2_between
from slacbench.datasets.scenario import ScenarioError, builtin_scenarios, load_scenario
from slacbench.datasets.simulator import camera_heights, simulate, true_cameras


def test_builtin_scenarios_load_and_simulate():
    names = builtin_scenarios()
    assert {"paper-3cam", "hall-5cam", "sparse-overlap"} <= set(names)
    for name in names:
        sc = load_scenario(name)
        rec = simulate(sc, 0)
        assert rec.n_cameras == len(sc.cameras.mounts)
        assert rec.n_frames == sc.robot.n_frames
        # Every camera sees the robot for a good stretch of the run (in a building, whose
        # cameras each see one room or the corridor, 10 s or more); every beacon is heard.
        if rec.n_cameras:
            seen_s = rec.cameras.detected.sum(axis=0) / sc.robot.rate
            assert seen_s.min() > min(0.2 * sc.robot.duration, 10.0)
        if sc.beacons.positions:
            assert np.bincount(rec.ranges.beacon, minlength=rec.n_beacons).min() > 50


def test_paper_scenario_mirrors_the_experiment():
    sc = load_scenario("paper-3cam")
    rec = simulate(sc, 1)
    assert rec.n_cameras == 3
    assert np.allclose(np.diff(rec.timestamps), 0.2)  # 5 Hz
    speed = np.hypot(*np.diff(rec.ground_truth.robot[:, :2], axis=0).T) / 0.2
    assert np.isclose(np.median(speed), 0.4, rtol=0.02)
    intr = rec.cameras.intrinsics[0]
    assert (intr.width, intr.height) == (640, 480)


def test_same_seed_same_recording_and_streams_are_independent():
    sc = load_scenario("tiny-2cam")
    a, b = simulate(sc, 5), simulate(sc, 5)
    assert np.array_equal(a.odometry, b.odometry)
    assert np.array_equal(a.cameras.detections, b.cameras.detections, equal_nan=True)
    c = simulate(sc, 6)
    assert not np.array_equal(a.odometry, c.odometry)


def test_detections_are_noisy_projections_of_the_truth():
    sc = load_scenario("paper-3cam")
    rec = simulate(sc, 2)
    cams, heights = true_cameras(sc), camera_heights(sc)
    for k in range(3):
        seen = rec.cameras.detected[:, k]
        px, _, _ = project(rec.ground_truth.robot[seen], cams[k], rec.cameras.intrinsics[k],
                           heights[k])
        resid = rec.cameras.detections[seen, k] - px
        assert abs(resid.std() - sc.cameras.pixel_sigma) < 0.3
        assert np.abs(resid.mean(axis=0)).max() < 0.5


def test_odometry_noise_and_wheel_scale():
    from dataclasses import replace

    sc = load_scenario("tiny-2cam")
    sc = replace(sc, odometry=replace(sc.odometry, wheel_scale_error=0.05))
    rec = simulate(sc, 4)
    true_u = relative_increments(rec.ground_truth.robot)
    ratio = np.hypot(*rec.odometry[1:, :2].T).sum() / np.hypot(*true_u[1:, :2].T).sum()
    assert abs(ratio - 1.05) < 0.01
    assert not np.allclose(se2_between(rec.ground_truth.robot[:-1], rec.ground_truth.robot[1:]),
                           rec.odometry[1:])


def test_priors_are_rough_like_a_tape_measure():
    sc = load_scenario("paper-3cam")
    errs = []
    for seed in range(20):
        rec = simulate(sc, seed)
        errs.append(rec.prior.camera_mean[:, :2] - rec.ground_truth.cameras[:, :2])
    assert 0.35 < np.std(errs) < 0.65  # 0.5 m sigma


def test_user_toml_path_and_bad_files(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('name = "mine"\n[cameras]\nmounts = [{ x = 0.0, y = 3.0, yaw_deg = 0.0 }]\n')
    rec = simulate(load_scenario(str(path)), 0)
    assert rec.name == "mine" and rec.n_cameras == 1
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nspeed = 1")
    with pytest.raises(ScenarioError, match="cannot parse"):
        load_scenario(str(bad))
    typo = tmp_path / "typo.toml"
    typo.write_text("[robot]\nsped = 1.0\n")
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario(str(typo))
    section_typo = tmp_path / "section.toml"
    section_typo.write_text("[lazer]\nn_beams = 90\n")
    with pytest.raises(ScenarioError, match="unknown top-level key 'lazer'"):
        load_scenario(str(section_typo))
    neg = tmp_path / "neg.toml"
    neg.write_text("[robot]\nspeed = -1.0\n")
    with pytest.raises(ScenarioError, match="positive"):
        load_scenario(str(neg))
    with pytest.raises(ScenarioError, match="no scenario"):
        load_scenario("does-not-exist")


def test_range_beacons_follow_the_shared_range_model():
    from slacbench.core.models import predict_range

    sc = load_scenario("beacons-4")
    rec = simulate(sc, 3)
    r = rec.ranges
    assert rec.n_cameras == 0 and rec.n_beacons == 4
    truth = predict_range(rec.ground_truth.robot[r.frame], rec.ground_truth.beacons[r.beacon],
                          rec.ground_truth.range_calibration[0])
    resid = r.value - truth
    assert abs(resid.std() - sc.beacons.sigma) < 0.01 and abs(resid.mean()) < 0.01
    assert np.allclose(rec.ground_truth.range_calibration, [[1.05, 0.0]])
    assert np.allclose(rec.prior.range_calibration_mean, [[1.0, 0.0]])
    assert rec.layout.dim == 3 + 8 + 2
