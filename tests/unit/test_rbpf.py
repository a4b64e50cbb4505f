"""The Rao-Blackwellized particle filter ``rbpf``: convergence on a small scenario against ground
truth and the Cramér-Rao bound, copy-on-write sensor storage, determinism by seed."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import ConfigError, apply_overrides
from slacbench.estimators.rbpf import (
    GaussianPool,
    RaoBlackwellizedParticleFilter,
    RBPFConfig,
    camera_measurement,
    inverse_and_logdet,
    iterated_update,
    mixture_moments,
)
from slacbench.estimators.testing import camera_recording, range_recording


@cache
def _tiny() -> Recording:
    return SourceSpec("tiny-2cam").load(3)


def test_converges_on_tiny_2cam_within_the_bound() -> None:
    from slacbench.eval.pipeline import run_estimator

    rec = _tiny()
    est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=200))
    record = run_estimator(est, rec, 3, SourceSpec("tiny-2cam"))
    m = record.metrics
    prior_err = np.hypot(*(rec.prior.camera_mean[:, :2] - rec.ground_truth.cameras[:, :2]).T)
    # From a prior off by tens of cm to within the bound's reach, converged early and stayed.
    assert m["camera_trans_err_m"] < 0.3 * float(np.sqrt(np.mean(prior_err**2)))
    assert m["camera_trans_err_over_bound"] < 1.5
    assert m["camera_yaw_err_over_bound"] < 1.5
    assert m["convergence_update"] <= 20
    assert 0.5 < m["nees_cameras"] < 9.0  # 3 degrees of freedom: honest covariances
    assert m["robot_ate_m"] < 0.15


def test_same_seed_same_estimate_other_seed_differs() -> None:
    rec = camera_recording()
    est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=40))
    a = est.run(rec, np.random.default_rng(5))
    b = est.run(rec, np.random.default_rng(5))
    c = est.run(rec, np.random.default_rng(6))
    assert np.array_equal(a.robot, b.robot) and np.array_equal(a.cameras_cov, b.cameras_cov)
    assert not np.array_equal(a.robot, c.robot)


def test_resampling_copies_indices_not_camera_gaussians() -> None:
    rec = camera_recording()
    est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=30, resample_threshold=1.0))
    rng = np.random.default_rng(1)
    state = est.initialize(rec, rng)
    for k in range(1, 25):
        state = est.step(state, k, rec, rng)
        assert state.resampled or state.used == 0
    pool, table = state.pools["cameras"], state.tables["cameras"]
    # Descendants of one parent share its slots; the pool holds each live Gaussian once.
    assert np.unique(table).size < table.size
    assert pool.live == np.unique(table).size
    assert np.array_equal(np.bincount(table.ravel(), minlength=pool.refs.size), pool.refs)
    # Live slots are bounded by what particles reference, not by the updates made so far.
    assert pool.means.shape[0] <= 4 * (table.size + rec.n_cameras)


def test_one_particles_update_leaves_anothers_camera_alone() -> None:
    rec = camera_recording()
    est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=20, resample_threshold=1.0))
    rng = np.random.default_rng(2)
    state = est.initialize(rec, rng)
    k = next(k for k in range(1, rec.n_frames) if rec.cameras.detected[k].any())
    for j in range(1, k):
        state = est.step(state, j, rec, rng)
    # Make particles 0 and 1 share every slot, as resampling does, then update only particle 0.
    table = state.tables["cameras"]
    table[1] = table[0]
    state.pools["cameras"].recount([table])
    cam = int(np.flatnonzero(rec.cameras.detected[k])[0])
    pool = state.pools["cameras"]
    shared = int(table[1, cam])
    before_mean, before_cov = pool.means[shared].copy(), pool.covs[shared].copy()
    meas = camera_measurement(rec, k, cam)
    new_mean, new_cov, applies = iterated_update(state.poses[:1], pool.means[table[:1, cam]],
                                                 pool.covs[table[:1, cam]], meas, 3)
    assert applies.all()
    pool.release(table[:1, cam])
    table[0, cam] = pool.add(new_mean, new_cov)[0]
    assert table[0, cam] != shared and table[1, cam] == shared
    assert np.array_equal(pool.means[shared], before_mean)
    assert np.array_equal(pool.covs[shared], before_cov)
    assert pool.refs[shared] >= 1 and pool.refs[table[0, cam]] == 1
    # The update moved particle 0's camera toward the detection.
    before_px, _, _ = models.project(state.poses[:1], before_mean, rec.cameras.intrinsics[cam],
                                     rec.cameras.heights[cam])
    after_px, _, _ = models.project(state.poses[:1], new_mean[0], rec.cameras.intrinsics[cam],
                                    rec.cameras.heights[cam])
    z = rec.cameras.detections[k, cam]
    assert np.linalg.norm(after_px[0] - z) < np.linalg.norm(before_px[0] - z)


def test_pool_reclaims_free_slots_and_grows() -> None:
    pool = GaussianPool(3, 2)
    a = pool.add(np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1)))
    b = pool.add(np.ones((3, 3)), np.tile(np.eye(3), (3, 1, 1)))  # grows
    assert pool.live == 5 and len(set(a) | set(b)) == 5
    capacity = pool.refs.size
    pool.release(np.array([a[0], b[1]]))
    assert pool.live == 3
    c = pool.add(np.full((2, 3), 7.0), np.tile(np.eye(3), (2, 1, 1)))
    assert set(c) == {a[0], b[1]} and pool.refs.size == capacity  # reused, not grown
    assert np.all(pool.means[c] == 7.0) and np.all(pool.means[b[0]] == 1.0)


def test_beacon_block_runs_and_refuses_no_sensors() -> None:
    rec = range_recording()
    est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=40)).run(
        rec, np.random.default_rng(0))
    assert est.beacons is not None and est.range_calibration is not None
    assert np.all(np.isfinite(est.beacons_cov))
    bare = dataclasses.replace(rec, ranges=None, prior=dataclasses.replace(
        rec.prior, beacon_mean=np.zeros((0, 2)), beacon_cov=np.zeros((0, 2, 2)),
        range_calibration_mean=np.zeros((0, 2)), range_calibration_cov=np.zeros((0, 2, 2))),
        ground_truth=None)
    reason = RaoBlackwellizedParticleFilter().supports(bare)
    assert reason is not None and "\n" not in reason


def test_config_is_validated_and_has_presets() -> None:
    with pytest.raises(ConfigError, match="particles"):
        RBPFConfig(particles=0)
    with pytest.raises(ConfigError, match="resampler"):
        RBPFConfig(resampler="bogus")
    fast = apply_overrides(RBPFConfig(), {"preset": "fast", "particles": "70"})
    assert fast.particles == 70 and fast.iterations == RBPFConfig.presets()["fast"].iterations


def test_mixture_moments_are_the_weighted_mean_and_spread() -> None:
    rng = np.random.default_rng(4)
    means = rng.normal(size=(6, 3))
    means[:, 2] = models.wrap_angle(3.0 + 0.1 * means[:, 2])  # yaws straddling +-pi
    a = rng.normal(size=(6, 3, 3))
    covs = a @ np.swapaxes(a, 1, 2) + np.eye(3)
    table = np.array([[0, 5], [1, 5], [1, 5], [2, 5]])  # camera 1: one shared slot
    w = np.array([0.1, 0.2, 0.3, 0.4])
    mean, cov = mixture_moments(means, covs, table, w, (2,))
    m = means[table[:, 0]]
    yaw = np.arctan2(w @ np.sin(m[:, 2]), w @ np.cos(m[:, 2]))
    assert np.allclose(mean[0, :2], w @ m[:, :2]) and np.isclose(mean[0, 2], yaw)
    dev = m - mean[0]
    dev[:, 2] = models.wrap_angle(dev[:, 2])
    want = np.einsum("n,nij->ij", w, covs[table[:, 0]]) + np.einsum("n,ni,nj->ij", w, dev, dev)
    assert np.allclose(cov[0], want)
    assert np.array_equal(mean[1], means[5]) and np.array_equal(cov[1], covs[5])


@pytest.mark.parametrize("d", [2, 3, 5])
def test_small_inverses_match_numpy(d: int) -> None:
    a = np.random.default_rng(d).normal(size=(7, d, d))
    spd = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(d)
    inv, logdet = inverse_and_logdet(spd)
    assert np.allclose(inv, np.linalg.inv(spd), rtol=1e-9, atol=1e-9)
    assert np.allclose(logdet, np.linalg.slogdet(spd)[1], rtol=1e-12, atol=1e-12)


def test_gate_keeps_a_wild_detection_out_of_the_cameras() -> None:
    rec = camera_recording()
    rig = rec.cameras
    k = next(k for k in range(15, rec.n_frames) if rig.detected[k, 0])
    det = np.array(rig.detections)
    det[k, 0] = (5.0, 5.0)  # a corner of the image, far from where the robot is
    wild = dataclasses.replace(rec, cameras=dataclasses.replace(rig, detections=det))

    def final_camera(recording: Recording, gate: float) -> np.ndarray:
        est = RaoBlackwellizedParticleFilter(RBPFConfig(particles=60, gate_probability=gate))
        return est.run(recording.window(0, k + 1), np.random.default_rng(3)).cameras[-1, 0]

    clean = final_camera(rec, 0.9997)
    gated = final_camera(wild, 0.9997)
    ungated = final_camera(wild, 1.0)
    moved_gated = np.hypot(*(gated - clean)[:2])
    moved_ungated = np.hypot(*(ungated - clean)[:2])
    assert moved_gated < 0.01 < moved_ungated
