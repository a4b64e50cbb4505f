"""The SIR particle filter: config and presets, the pieces of one update, and convergence."""

from __future__ import annotations

import dataclasses
import math
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import GroundTruth, Prior, RangeMeasurements, Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.estimators import registry
from slacbench.estimators.base import ConfigError, apply_overrides
from slacbench.estimators.particles import deviations, weighted_covariance, weighted_mean
from slacbench.estimators.sir import (
    PRESETS,
    SIRConfig,
    SIRParticleFilter,
    frame_log_likelihood,
    sample_prior,
)
from slacbench.estimators.sir import _shrink_static as shrink_static


@cache
def tiny() -> Recording:
    return simulate(load_scenario("tiny-2cam"), 3)


# -- config ------------------------------------------------------------------------------------


def test_registered_as_sir():
    assert registry.load("sir") is SIRParticleFilter


def test_presets_are_complete_configs():
    paper = SIRConfig.from_preset("paper")
    assert isinstance(paper, SIRConfig) and paper is PRESETS["paper"]
    assert (paper.particles_min, paper.particles_max) == (20_000, 200_000)
    assert paper.resample_threshold == 1.0 and paper.static_noise == "random-walk"
    assert paper.resampler == "multinomial" and paper.tempering_ess == 0.0
    assert paper.max_tempering_stages == 1
    default = SIRConfig()
    assert PRESETS["default"] == default
    assert default.static_noise == "shrinkage" and default.resampler == "systematic"
    assert (default.tempering_ess, default.max_tempering_stages) == (0.9, 60)
    # No field is left to be filled in later: asdict records what runs.
    assert all(v is not None for v in dataclasses.asdict(paper).values())
    with pytest.raises(ConfigError, match="preset"):
        SIRConfig.from_preset("fast")


def test_overrides_start_from_the_preset_wherever_it_is_listed():
    cfg = apply_overrides(SIRConfig(), {"particles_min": "100", "particles_max": "200",
                                        "preset": "paper", "resample_threshold": "0.5",
                                        "cloud_updates": "0,5,9"})
    want = dataclasses.replace(PRESETS["paper"], particles_min=100, particles_max=200,
                               resample_threshold=0.5, cloud_updates=(0, 5, 9))
    assert cfg == want
    assert dataclasses.asdict(cfg)["static_noise"] == "random-walk"
    assert apply_overrides(SIRConfig(), {"preset": "default"}) == SIRConfig()
    with pytest.raises(ConfigError, match="preset must be one of default, paper"):
        apply_overrides(SIRConfig(), {"preset": "fast"})
    with pytest.raises(ConfigError, match="valid: .*preset"):
        apply_overrides(SIRConfig(), {"presett": "paper"})


def test_numeric_fields_are_stored_as_their_types():
    cfg = SIRConfig(particles_min=2000.0, walk_xy=1)
    assert type(cfg.particles_min) is int and type(cfg.walk_xy) is float


@pytest.mark.parametrize("kwargs, match", [
    ({"particles_min": 10, "particles_max": 5}, "particles_min"),
    ({"resampler": "bogus"}, "resampler"),
    ({"resample_threshold": 0.0}, "resample_threshold"),
    ({"static_noise": "jitter"}, "static_noise"),
    ({"shrinkage_discount": 1.5}, "shrinkage_discount"),
    ({"shrinkage_scope": "robot"}, "shrinkage_scope"),
    ({"kernel": "cuda"}, "kernel"),
    ({"tempering_ess": 1.0}, "tempering_ess"),
    ({"walk_xy": -1.0}, "walk_xy"),
    ({"particles_max": 2.5}, "particles_max must be an integer"),
    ({"cloud_updates": (-1,)}, "cloud_updates"),
    ({"threads": -1}, "threads"),
])
def test_bad_config_raises_one_line_config_error(kwargs, match):
    with pytest.raises(ConfigError, match=match) as info:
        SIRConfig(**kwargs)
    assert "\n" not in str(info.value)


# -- pieces of an update -------------------------------------------------------------------------


def test_sample_prior_moments():
    rec = tiny()
    p = sample_prior(rec, 40_000, np.random.default_rng(1))
    layout = rec.layout
    assert p.shape == (40_000, layout.dim)
    np.testing.assert_allclose(p[:, :2].mean(0), rec.prior.robot_mean[:2], atol=0.005)
    cam = p[:, layout.camera(1)]
    np.testing.assert_allclose(np.cov(cam[:, :2].T), rec.prior.camera_cov[1][:2, :2], rtol=0.05,
                               atol=0.005)
    assert np.all(np.abs(p[:, list(layout.angle_indices)]) <= math.pi)


def test_frame_log_likelihood_is_the_models_sum():
    rec = tiny()
    rng = np.random.default_rng(2)
    p = sample_prior(rec, 200, rng)
    k = int(np.flatnonzero(rec.cameras.detected.all(axis=1))[0])
    got = frame_log_likelihood(p, k, rec)
    want = np.zeros(200)
    for j in range(rec.n_cameras):
        px, depth, _ = models.project(p[:, :3], p[:, rec.layout.camera(j)],
                                      rec.cameras.intrinsics[j], rec.cameras.heights[j])
        want += models.pixel_log_likelihood(px, depth, rec.cameras.detections[k, j],
                                            rec.cameras.pixel_cov[j], rec.cameras.intrinsics[j])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


def test_shrinkage_keeps_mean_and_spread_and_makes_copies_distinct():
    layout = models.StateLayout(n_cameras=2)
    rng = np.random.default_rng(4)
    parents = rng.normal(0.0, 0.2, (500, layout.dim))
    p = np.repeat(parents, 20, axis=0)  # 20 identical copies of each parent, as after resampling
    before = p.copy()
    out = shrink_static(p, layout, 0.98, rng)
    np.testing.assert_array_equal(p, before)
    np.testing.assert_allclose(out[:, :3], p[:, :3], rtol=0, atol=1e-12)
    assert np.unique(out[:, 3]).size == out.shape[0]
    joint = shrink_static(p, layout, 0.98, rng, first_column=0)
    assert np.unique(joint[:, 0]).size == joint.shape[0]
    w = np.full(p.shape[0], 1.0 / p.shape[0])
    cov_in = weighted_covariance(deviations(p[:, 3:], p[:, 3:].mean(0), ()), w)
    cov_out = weighted_covariance(deviations(out[:, 3:], out[:, 3:].mean(0), ()), w)
    np.testing.assert_allclose(np.diag(cov_out), np.diag(cov_in), rtol=0.1)
    np.testing.assert_allclose(out[:, 3:].mean(0), p[:, 3:].mean(0), atol=0.02)


# -- whole runs ----------------------------------------------------------------------------------


def _camera_errors(rec: Recording, cams: np.ndarray) -> np.ndarray:
    d = cams - rec.ground_truth.cameras
    return np.hypot(d[:, 0], d[:, 1])


@pytest.mark.parametrize("seed", [10, 12])
def test_converges_on_small_scenario(seed):
    from slacbench.eval.bound import compute_bound
    from slacbench.eval.score import score

    rec = simulate(load_scenario("tiny-2cam"), seed)
    cfg = SIRConfig(particles_min=2000, particles_max=4000)
    est = SIRParticleFilter(cfg).run(rec, np.random.default_rng(seed))
    metrics = score(rec, est, compute_bound(rec))
    final_err = _camera_errors(rec, est.final_cameras)
    # Priors are 0.5 m / 10 deg per axis; every camera must end well inside that spread and
    # within a few times its Cramer-Rao bound (the 10-seed accuracy table is measured apart).
    prior_spread = np.sqrt(rec.prior.camera_cov[:, 0, 0] + rec.prior.camera_cov[:, 1, 1])
    assert np.all(final_err < 0.5 * prior_spread), (final_err, prior_spread)
    for k in range(rec.n_cameras):
        assert metrics[f"camera{k}_trans_err_over_bound"] < 3.5, metrics
        assert metrics[f"camera{k}_yaw_err_over_bound"] < 3.5, metrics
    assert metrics["robot_ate_over_bound"] < 3.5, metrics
    d = est.diagnostics
    assert d["particles"].shape == (rec.n_frames,) and np.all(d["particles"] >= 2000)
    assert np.all((d["ess"] > 0) & (d["ess"] <= 4000 + 1e-6))


def test_paper_preset_runs_and_resamples_every_weighted_frame():
    rec = tiny().window(0, 30)
    cfg = dataclasses.replace(PRESETS["paper"], particles_min=500, particles_max=2000)
    est = SIRParticleFilter(cfg).run(rec, np.random.default_rng(0))
    weighted = rec.cameras.detected.any(axis=1)
    np.testing.assert_array_equal(est.diagnostics["resampled"] == 1.0, weighted)
    assert np.all(est.diagnostics["tempering_stages"][weighted] == 1)
    assert np.all(np.isfinite(est.cameras))


def test_clouds_at_chosen_updates_do_not_change_the_estimate():
    rec = tiny().window(0, 20)
    base = SIRConfig(particles_min=300, particles_max=600)
    with_clouds = SIRConfig(particles_min=300, particles_max=600, cloud_updates=(0, 10, 19, 99),
                            cloud_size=50)
    a = SIRParticleFilter(base).run(rec, np.random.default_rng(5))
    b = SIRParticleFilter(with_clouds).run(rec, np.random.default_rng(5))
    np.testing.assert_array_equal(a.cameras, b.cameras)
    np.testing.assert_array_equal(b.diagnostics["cloud_updates"], [0, 10, 19])
    assert b.diagnostics["clouds"].shape == (3, 50, rec.layout.dim)


def _range_recording() -> Recording:
    """A square drive among three beacons with one shared (scale, offset) calibration."""
    rng = np.random.default_rng(8)
    n_frames = 80
    t = np.arange(n_frames) * 0.2
    theta = 2 * math.pi * t / t[-1]
    truth = np.column_stack([3 + 2 * np.cos(theta), 3 + 2 * np.sin(theta), theta + math.pi / 2])
    truth[:, 2] = models.wrap_angle(truth[:, 2])
    odo = models.relative_increments(truth)
    beacons = np.array([[0.0, 0.0], [6.0, 0.5], [3.0, 7.0]])
    cal = np.array([1.02, 0.1])
    frames, ids, values = [], [], []
    for k in range(0, n_frames, 2):
        for b in range(3):
            r = float(models.predict_range(truth[k:k + 1], beacons[b], cal)[0])
            frames.append(k)
            ids.append(b)
            values.append(r + rng.normal(0, 0.05))
    ranges = RangeMeasurements(frame=np.array(frames), beacon=np.array(ids),
                               value=np.array(values), sigma=0.05, beacon_ids=("a", "b", "c"))
    prior = Prior(robot_mean=truth[0], robot_cov=np.diag([1e-4, 1e-4, 1e-4]),
                  beacon_mean=beacons + rng.normal(0, 0.5, (3, 2)),
                  beacon_cov=np.broadcast_to(np.eye(2) * 0.5**2, (3, 2, 2)).copy(),
                  range_calibration_mean=np.array([[1.0, 0.0]]),
                  range_calibration_cov=np.array([np.diag([0.03**2, 0.2**2])]))
    return Recording(name="ring", timestamps=t, odometry=odo,
                     odometry_noise=models.OdometryNoise(), prior=prior, ranges=ranges,
                     ground_truth=GroundTruth(robot=truth, beacons=beacons,
                                              range_calibration=cal[None]))


def test_range_beacons_and_calibration_are_estimated():
    rec = _range_recording()
    cfg = SIRConfig(particles_min=2000, particles_max=4000)
    est = SIRParticleFilter(cfg).run(rec, np.random.default_rng(0))
    assert est.cameras is None
    assert est.beacons.shape == (rec.n_frames, 3, 2)
    assert est.range_calibration.shape == (rec.n_frames, 1, 2)
    prior_err = np.hypot(*(rec.prior.beacon_mean - rec.ground_truth.beacons).T)
    final_err = np.hypot(*(est.beacons[-1] - rec.ground_truth.beacons).T)
    assert final_err.mean() < 0.5 * prior_err.mean(), (final_err, prior_err)


def test_recording_without_sensors_only_predicts():
    rec = tiny()
    bare = Recording(name="bare", timestamps=rec.timestamps[:10], odometry=rec.odometry[:10],
                     odometry_noise=rec.odometry_noise,
                     prior=Prior(robot_mean=rec.prior.robot_mean, robot_cov=rec.prior.robot_cov))
    est = SIRParticleFilter(SIRConfig(particles_min=200, particles_max=400)).run(
        bare, np.random.default_rng(0))
    dr = models.integrate_odometry(rec.prior.robot_mean, rec.odometry[:10])
    np.testing.assert_allclose(est.robot[:, :2], dr[:, :2], atol=0.05)
    assert np.all(est.diagnostics["resampled"] == 0)


# -- compiled kernels against the reference numpy / models.py forms ---------------------------


def test_compiled_cameras_log_likelihood_equals_models():
    rec = tiny()
    p = sample_prior(rec, 3000, np.random.default_rng(6))
    # Some particles behind a camera, to exercise the behind-the-camera branch.
    p[:50, 3] = p[:50, 0] + 0.5
    for k in (0, int(np.flatnonzero(rec.cameras.detected.all(axis=1))[0])):
        if not rec.cameras.detected[k].any():
            continue
        ref = frame_log_likelihood(p, k, rec, "numpy")
        fast = frame_log_likelihood(p, k, rec, "numba")
        np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("walk", [False, True])
def test_compiled_prediction_equals_sample_motion(walk):
    from slacbench.estimators.sir import predict_particles, walk_std

    rec = tiny()
    layout = rec.layout
    p = sample_prior(rec, 2000, np.random.default_rng(7))
    std = walk_std(layout, PRESETS["paper"]) if walk else None
    u = rec.odometry[5]
    ref = predict_particles(p, u, rec.odometry_noise, layout, std, np.random.default_rng(8), "numpy")
    fast = predict_particles(p, u, rec.odometry_noise, layout, std, np.random.default_rng(8), "numba")
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)


def _assert_moments_equal_numpy(p, w, layout):
    """The compiled moments (full and block-diagonal) against the numpy estimate, to 1e-12."""
    from slacbench.estimators import _sir_kernels as kernels
    from slacbench.estimators.sir import angle_mask, block_ends

    mean, cov = kernels.weighted_moments(p, w, angle_mask(layout),
                                         np.full(layout.dim, layout.dim, dtype=np.int64))
    ref_mean = weighted_mean(p, w, layout.angle_indices)
    ref_cov = weighted_covariance(deviations(p, ref_mean, layout.angle_indices), w)
    np.testing.assert_allclose(mean, ref_mean, rtol=0, atol=1e-12)
    np.testing.assert_allclose(cov, ref_cov, rtol=0, atol=1e-12)
    _, blocks = kernels.weighted_moments(p, w, angle_mask(layout), block_ends(layout))
    for k in range(layout.n_cameras):
        sl = layout.camera(k)
        np.testing.assert_allclose(blocks[sl, sl], ref_cov[sl, sl], rtol=0, atol=1e-12)
    assert blocks[0, 5] == 0.0


@pytest.mark.parametrize("cloud", ["prior", "straddling", "wide"])
def test_compiled_moments_equal_numpy_estimate(cloud):
    """Prior draws; a camera yaw straddling +-pi (still one pass); a robot heading over the
    whole circle (the kernel's second pass about the mean)."""
    rec = tiny()
    rng = np.random.default_rng(9)
    p = sample_prior(rec, 5000, rng)
    if cloud != "prior":
        p[:, 5] = models.wrap_angle(3.0 + rng.normal(0.0, 0.4, 5000))
    if cloud == "wide":
        p[:, 2] = rng.uniform(-math.pi, math.pi, 5000)
    w = rng.random(5000)
    _assert_moments_equal_numpy(p, w / w.sum(), rec.layout)


def test_numba_and_numpy_filters_agree():
    rec = tiny().window(0, 12)
    runs = [SIRParticleFilter(SIRConfig(particles_min=500, particles_max=1000, kernel=kernel))
            .run(rec, np.random.default_rng(11)) for kernel in ("numpy", "numba")]
    np.testing.assert_allclose(runs[1].cameras, runs[0].cameras, rtol=0, atol=1e-9)
    np.testing.assert_allclose(runs[1].robot_cov, runs[0].robot_cov, rtol=0, atol=1e-9)


def test_beacons_are_drawn_from_the_range_initializer():
    """With ranges, the beacon part of the initial cloud follows the range-only initializer."""
    from slacbench.estimators.range_init import range_initial_guess

    rec = simulate(load_scenario("beacons-4"), 5)
    guess = range_initial_guess(rec)
    assert guess is not None
    mean, cov = guess
    p = sample_prior(rec, 20_000, np.random.default_rng(2), guess)
    drawn = p[:, rec.layout.beacons].reshape(-1, rec.n_beacons, 2)
    std = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    np.testing.assert_array_less(np.abs(drawn.mean(0) - mean), 5 * std / math.sqrt(20_000) + 1e-9)
    np.testing.assert_allclose(drawn.std(0), std, rtol=0.05)
    off = apply_overrides(SIRConfig(), {"use_range_initializer": "false"})
    assert off.use_range_initializer is False


def test_compiled_angle_helpers_equal_libm_and_models():
    """The kernels' polynomial sin/cos and branchy wrap agree with libm and models.wrap_angle."""
    from slacbench.estimators import _sir_kernels as kernels

    for d in np.linspace(-4.0, 4.0, 4001):
        s, c = kernels._sincos_offset(float(d))
        assert abs(s - math.sin(d)) < 1e-14 and abs(c - math.cos(d)) < 1e-14, d
        ref = 0.3
        s, c = kernels._sincos_near(float(d), ref, math.sin(ref), math.cos(ref))
        assert abs(s - math.sin(d)) < 1e-14 and abs(c - math.cos(d)) < 1e-14, d
    angles = np.concatenate([np.linspace(-25.0, 25.0, 5001), [math.pi, -math.pi, 3 * math.pi]])
    wrapped = np.array([kernels._wrap(float(a)) for a in angles])
    np.testing.assert_allclose(wrapped, models.wrap_angle(angles), rtol=0, atol=1e-14)
    assert np.all((wrapped >= -math.pi) & (wrapped < math.pi))


def test_fused_prediction_and_weighting_equal_the_separate_kernels():
    """One pass that moves and weighs each row gives the bits of predict, then weigh."""
    from slacbench.estimators.sir import predict_and_weigh, predict_particles, walk_std

    rec = tiny()
    layout = rec.layout
    p = sample_prior(rec, 2000, np.random.default_rng(12))
    k = int(np.flatnonzero(rec.cameras.detected.all(axis=1))[0])
    for walk in (None, walk_std(layout, PRESETS["paper"])):
        moved, ll = predict_and_weigh(p, k, rec, walk, np.random.default_rng(13), "numba")
        ref = predict_particles(p, rec.odometry[k], rec.odometry_noise, layout, walk,
                                np.random.default_rng(13), "numba")
        np.testing.assert_array_equal(moved, ref)
        np.testing.assert_array_equal(ll, frame_log_likelihood(ref, k, rec, "numba"))
        numpy_moved, numpy_ll = predict_and_weigh(p, k, rec, walk, np.random.default_rng(13))
        np.testing.assert_allclose(moved, numpy_moved, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ll, numpy_ll, rtol=1e-12, atol=1e-9)


def test_threaded_kernels_give_the_same_bits_on_any_thread_count(monkeypatch):
    """Fixed chunks and chunk-ordered sums: 1 thread and all of them agree bit for bit, in
    the kernels and in a whole filter run."""
    from slacbench.estimators import _sir_kernels as kernels
    from slacbench.estimators.sir import angle_mask, block_ends, predict_and_weigh, walk_std

    monkeypatch.setattr(kernels, "PARALLEL_MIN_ENTRIES", 0)  # thread even these small arrays
    rec = tiny()
    layout = rec.layout
    p = sample_prior(rec, 5000, np.random.default_rng(14))
    k = int(np.flatnonzero(rec.cameras.detected.all(axis=1))[0])
    w = np.random.default_rng(15).random(5000)
    w /= w.sum()
    idx = np.sort(np.random.default_rng(16).integers(0, 5000, 5000))
    outputs = []
    for threads in (1, 0):
        moved, ll = predict_and_weigh(p, k, rec, walk_std(layout, PRESETS["paper"]),
                                      np.random.default_rng(17), "numba", threads)
        mean, cov = kernels.weighted_moments(moved, w, angle_mask(layout), block_ends(layout),
                                             threads)
        run = SIRParticleFilter(SIRConfig(particles_min=500, particles_max=1000,
                                          threads=threads)).run(rec.window(0, 8),
                                                                np.random.default_rng(18))
        outputs.append((moved, ll, mean, cov, kernels.gather(moved, idx, threads), run.cameras,
                        run.cameras_cov))
    for one, many in zip(*outputs, strict=True):
        np.testing.assert_array_equal(one, many)
    np.testing.assert_array_equal(outputs[0][4], outputs[0][0][idx])
