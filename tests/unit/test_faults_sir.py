"""The SIR particle filter under issue 14's faults: people's blobs, a bumped camera, wheels
that read long and camera clocks that run ahead. Each feature is off by default; each test
injects its fault on a short recording and checks the estimated quantity against the truth."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import ConfigError
from slacbench.estimators.sir import (
    SIRConfig,
    SIRParticleFilter,
    fault_frame_log_likelihood,
    frame_log_likelihood,
    innovation_nis,
    respread_camera,
    sample_prior,
)


@cache
def faulted(name: str, seed: int, *edits: tuple[str, float]) -> Recording:
    """A built-in scenario with fault edits (``section.key``, value), simulated from seed."""
    return SourceSpec(name, scenario_set=edits).load(seed)


def planar_errors(rec: Recording, cameras: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per camera: position error (m) and |yaw error| (deg) of planar cameras ``(n, 3)``."""
    truth = rec.ground_truth.cameras
    return (np.hypot(*(cameras[:, :2] - truth[:, :2]).T),
            np.degrees(np.abs(models.wrap_angle(cameras[:, 2] - truth[:, 2]))))


def run(rec: Recording, seed: int = 0, **settings: object) -> object:
    cfg = SIRConfig(**{"particles_min": 2000, "particles_max": 4000, **settings})
    return SIRParticleFilter(cfg).run(rec, np.random.default_rng(seed))


# -- config ------------------------------------------------------------------------------------


def test_fault_settings_default_to_the_paper_filter():
    cfg = SIRConfig()
    assert cfg.associate and cfg.outlier_probability == 0.0
    assert not (cfg.change_detection or cfg.calibrate_odometry or cfg.estimate_time_offset)
    assert (cfg.change_window, cfg.change_count, cfg.change_chi2) == (10, 6, 13.8)


@pytest.mark.parametrize("kwargs, match", [
    ({"outlier_probability": 1.0}, "outlier_probability"),
    ({"outlier_probability": -0.1}, "outlier_probability"),
    ({"change_window": 5, "change_count": 6}, "change_count"),
    ({"change_count": 0}, "change_count"),
    ({"change_chi2": 0.0}, "change_chi2"),
    ({"change_chi2": float("nan")}, "change_chi2"),
    ({"calibrate_odometry": "yes"}, "calibrate_odometry"),
    ({"change_window": 2.5}, "change_window must be an integer"),
])
def test_bad_fault_settings_are_one_line_config_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SIRConfig(**kwargs)


# -- the pieces --------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["tiny-2cam", "ceiling-4cam"])
def test_one_detection_without_clutter_or_offset_is_the_plain_likelihood(name):
    rec = faulted(name, 1).window(0, 30)
    rng = np.random.default_rng(2)
    particles = sample_prior(rec, 300, rng)
    offsets = rec.layout.with_calibration(clock_offsets=True)
    zero_offsets = np.concatenate([particles, np.zeros((300, rec.n_cameras))], axis=1)
    velocity = models.body_velocity(rec.odometry, rec.timestamps)
    checked = 0
    for k in range(rec.n_frames):
        plain = frame_log_likelihood(particles, k, rec)
        blob = fault_frame_log_likelihood(particles, k, rec, rec.layout, None, True, 0.0)
        shifted = fault_frame_log_likelihood(zero_offsets, k, rec, offsets, velocity, True, 0.0)
        if plain is None:
            assert blob is None and shifted is None
            continue
        checked += 1
        np.testing.assert_allclose(blob, plain, rtol=0, atol=1e-12 * np.abs(plain).max())
        np.testing.assert_allclose(shifted, plain, rtol=0, atol=1e-12 * np.abs(plain).max())
    assert checked > 10


def test_clutter_weight_floors_the_likelihood_of_a_wrong_blob():
    rec = faulted("tiny-2cam", 1).window(0, 30)
    k = int(np.flatnonzero(rec.cameras.detected[:, 0])[0])
    particles = sample_prior(rec, 200, np.random.default_rng(3))
    columns = rec.layout
    one = dataclasses.replace(rec.cameras, detected=rec.cameras.detected & (np.arange(2) == 0))
    rec1 = dataclasses.replace(rec, cameras=one)
    plain = fault_frame_log_likelihood(particles, k, rec1, columns, None, True, 0.0)
    robust = fault_frame_log_likelihood(particles, k, rec1, columns, None, True, 0.2)
    intr = rec.cameras.intrinsics[0]
    floor = np.log(0.2 / (intr.width * intr.height))
    assert np.all(robust >= floor - 1e-12) and np.all(robust >= np.log(0.8) + plain - 1e-12)
    assert np.any(plain < floor - 10)  # most prior particles would be ruled out without it


def test_innovation_nis_of_a_cloud_at_the_truth_is_the_pixel_noise_distance():
    rec = faulted("tiny-2cam", 1).window(0, 30)
    k = int(np.flatnonzero(rec.cameras.detected[:, 1])[0])
    truth = np.r_[rec.ground_truth.robot[k], rec.ground_truth.cameras.ravel()]
    particles = np.repeat(truth[None], 50, axis=0)
    columns = rec.layout
    px, _, _ = models.project(truth[None, :3], truth[6:9], rec.cameras.intrinsics[1],
                              rec.cameras.heights[1])
    r = np.array([3.0, -1.0])
    nis = innovation_nis(particles, np.full(50, 1 / 50), k, 1, px + r, rec, columns, None)
    assert nis == pytest.approx(r @ np.linalg.solve(rec.cameras.pixel_cov[1], r), rel=1e-9)
    # the nearest of several blobs is the measurement
    far = np.vstack([px + 200.0, px + r])
    assert innovation_nis(particles, np.full(50, 1 / 50), k, 1, far, rec, columns,
                          None) == pytest.approx(nis, rel=1e-9)


def test_respread_moves_one_camera_by_its_prior_spread():
    rec = faulted("tiny-2cam", 1)
    particles = np.repeat(np.r_[rec.ground_truth.robot[0], rec.ground_truth.cameras.ravel()][None],
                          20000, axis=0)
    out = respread_camera(particles, rec.layout, 1, rec.prior.camera_cov[1],
                          np.random.default_rng(4))
    np.testing.assert_array_equal(out[:, :6], particles[:, :6])
    moved = out[:, 6:9] - particles[:, 6:9]
    moved[:, 2] = models.wrap_angle(moved[:, 2])
    # 20,000 draws: each covariance entry within a few of its standard errors
    np.testing.assert_allclose(np.cov(moved.T), rec.prior.camera_cov[1], rtol=0.05,
                               atol=0.02 * np.abs(rec.prior.camera_cov[1]).max())
    assert np.all(particles[:, 6:9] == rec.ground_truth.cameras[1])  # the input is unchanged


# -- each fault, injected and recovered from ---------------------------------------------------

BUMP = (("bump.camera", 1), ("bump.time_s", 8.0), ("bump.translation_m", 0.1),
        ("bump.rotation_deg", 5.0))


def test_change_detection_leaves_a_still_world_alone():
    """No camera moved: no camera is re-spread, and the outliers left out of the weighting
    are a few detections of the pixel noise's tail and the cloud's early overconfidence."""
    rec = faulted("tiny-2cam", 1).window(0, 50)
    est = run(rec, 1, particles_min=1000, particles_max=2000, change_detection=True)
    np.testing.assert_array_equal(est.diagnostics["camera_changes"], 0.0)
    assert est.diagnostics["camera_outliers"][-1] <= 0.05 * rec.cameras.detected.sum()
    assert "camera_changes" not in run(rec.window(0, 5), 1).diagnostics


def test_a_bumped_camera_is_respread_once_and_reconverges_on_its_new_pose():
    rec = faulted("tiny-2cam", 1, *BUMP).window(0, 90)
    track = rec.ground_truth.camera_track
    bump = int(np.flatnonzero(np.any(track[1:, 1] != track[:-1, 1], axis=1))[0]) + 1
    est = run(rec, 1, change_detection=True)
    changes = est.diagnostics["camera_changes"]
    changed = np.flatnonzero(np.diff(np.r_[0.0, changes]))
    assert changes[-1] == 1 and bump <= changed[0] <= bump + 15, (bump, changed)
    # The camera turned 5 deg: it ends nearer its new yaw than its old one.
    final = est.cameras[-1, 1, 2]
    new_yaw, old_yaw = track[-1, 1, 2], track[0, 1, 2]
    assert abs(np.degrees(models.wrap_angle(new_yaw - old_yaw))) == pytest.approx(5.0, abs=0.01)
    assert abs(models.wrap_angle(final - new_yaw)) < 0.5 * abs(models.wrap_angle(final - old_yaw))


def test_blobs_of_people_are_told_from_the_robot():
    """Half the time a person is in the room: a third of the detections a filter without data
    association would read (each camera's largest blob) are the person; weighing every blob
    with a clutter weight keeps both cameras near their truth."""
    rec = faulted("tiny-2cam", 1, ("people.count", 1), ("people.presence", 0.5),
                  ("people.visit_s", 2.0))
    clean = faulted("tiny-2cam", 1).cameras
    both = rec.cameras.detected & clean.detected
    wrong = np.hypot(*(rec.cameras.detections - clean.detections)[both].T) > 5.0
    assert rec.cameras.blobs is not None and wrong.mean() > 0.3
    position, yaw = planar_errors(rec, run(rec, 1, outlier_probability=0.2).cameras[-1])
    assert np.all(position < 0.15) and np.all(yaw < 1.0), (position, yaw)


def test_wheel_scale_is_estimated_from_a_10_percent_long_odometry():
    rec = faulted("tiny-2cam", 1, ("wheels.scale_error", 0.1))
    est = run(rec, 1, calibrate_odometry=True)
    truth = rec.ground_truth.odometry_scale
    assert est.odometry_scale.shape == (rec.n_frames, 2)
    np.testing.assert_allclose(est.odometry_scale[0], 1.0, atol=0.01)  # the prior's mean
    # the prior mean was 10 % off; the estimate ends within 1 %
    assert abs(est.odometry_scale[-1, 0] - truth[0]) < 0.01, (est.odometry_scale[-1], truth)
    assert abs(est.odometry_scale[-1, 1] - truth[1]) < 0.05, (est.odometry_scale[-1], truth)


def test_the_clock_offset_likelihood_of_the_true_state_peaks_at_the_true_offset():
    rec = faulted("tiny-2cam", 0, ("clocks.offset_s", 0.2)).window(0, 50)
    truth = rec.ground_truth
    columns = rec.layout.with_calibration(clock_offsets=True)
    velocity = models.body_velocity(rec.odometry, rec.timestamps)
    grid = np.linspace(0.0, 0.4, 9)
    total = np.zeros(grid.size)
    for k in range(rec.n_frames):
        state = np.r_[truth.robot[k], truth.cameras.ravel()]
        particles = np.column_stack([np.repeat(state[None], grid.size, 0), grid, grid])
        ll = fault_frame_log_likelihood(particles, k, rec, columns, velocity, True, 0.0)
        total += 0.0 if ll is None else ll
    assert grid[np.argmax(total)] == pytest.approx(0.2)
    assert total.max() - total[0] > 100  # no offset is far less likely than the true one


def test_the_fault_states_run_on_6dof_cameras():
    rec = faulted("ceiling-4cam", 0, ("clocks.offset_s", 0.1), ("wheels.scale_error", 0.02),
                  ("robot.duration", 4.0))
    est = run(rec, 0, particles_min=500, particles_max=1000, calibrate_odometry=True,
              estimate_time_offset=True, change_detection=True, outlier_probability=0.1)
    assert est.cameras.shape == (rec.n_frames, 4, 6)
    assert est.odometry_scale.shape == (rec.n_frames, 2)
    assert est.camera_time_offset.shape == (rec.n_frames, 4)
    assert np.all(np.isfinite(est.cameras)) and np.all(np.isfinite(est.camera_time_offset))
    assert est.diagnostics["camera_changes"].shape == (rec.n_frames,)
