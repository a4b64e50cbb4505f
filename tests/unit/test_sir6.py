"""The SIR particle filter with 6-DOF cameras: the shared 6-DOF pixel likelihood, the folded
pitch, the estimate's shapes and its convergence on a small hand-built recording."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from test_recording6 import LENSES, POINT_HEIGHT, TRUE_CAMERAS, build_recording

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.estimators.sir import (
    SIRConfig,
    SIRParticleFilter,
    fold_pitch,
    frame_log_likelihood,
    pitch_columns,
    walk_std,
    wrap_state,
)

#: The hand-measured prior's 1-sigma on every axis (0.3 m, 0.1 m in height, 5 deg) as the
#: prior mean's offset from the truth: [x, y, z, roll, pitch, yaw] (m, rad).
PRIOR_OFFSET = np.array([0.3, -0.3, 0.1, *np.radians([5.0, -5.0, 5.0])])


def only_cameras(rec: Recording, keep: list[int]) -> Recording:
    """The recording seen by the cameras ``keep`` alone."""
    rig, prior, truth = rec.cameras, rec.prior, rec.ground_truth
    assert rig is not None and truth.cameras is not None
    return dataclasses.replace(
        rec,
        cameras=dataclasses.replace(rig, lenses=tuple(rig.lenses[k] for k in keep),
                                    pixel_cov=rig.pixel_cov[keep],
                                    detections=rig.detections[:, keep],
                                    detected=rig.detected[:, keep]),
        prior=dataclasses.replace(prior, camera_mean=prior.camera_mean[keep],
                                  camera_cov=prior.camera_cov[keep]),
        ground_truth=dataclasses.replace(truth, cameras=truth.cameras[keep]))


@pytest.fixture(scope="module")
def ceiling() -> Recording:
    """The hand-built recording's ceiling camera (pitched 80 deg down, wide barrel lens) alone,
    its prior one sigma off the truth on every axis."""
    rec = build_recording(np.random.default_rng(12), prior_camera_mean=TRUE_CAMERAS + PRIOR_OFFSET)
    return only_cameras(rec, [2])


def camera_errors(cameras: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per camera: position error (m) and geodesic rotation error (rad), cameras ``(n, 6)``."""
    position = np.linalg.norm(cameras[:, :3] - truth[:, :3], axis=1)
    relative = np.swapaxes(models.camera6_rotations(truth), -1, -2) @ models.camera6_rotations(cameras)
    return position, np.linalg.norm(models.so3_log(relative), axis=-1)


def test_cameras6_log_likelihood_is_the_pixel_gaussians_of_project6():
    rng = np.random.default_rng(3)
    # some robots behind the wall camera 0 (at x = -3 m, looking along +x)
    robots = np.column_stack([rng.uniform(-5, 2, 50), rng.uniform(-2, 2, 50), np.zeros(50)])
    cams = TRUE_CAMERAS + rng.normal(0.0, 0.02, (50, 3, 6))
    detections = np.array([[300.0, 200.0], [np.nan, np.nan], [330.0, 250.0]])
    detected = np.array([True, False, True])
    cov = np.stack([np.diag([2.0, 3.0]), np.eye(2), [[2.5, 0.4], [0.4, 1.5]]])
    got = models.cameras6_log_likelihood(robots, cams, detections, detected, LENSES,
                                         POINT_HEIGHT, cov)
    pixels, depth, _ = models.project6(robots, cams, LENSES, POINT_HEIGHT)
    points = np.column_stack([robots[:, :2], np.full(50, POINT_HEIGHT)])[:, None]
    optical = models.camera6_frame(points, cams)
    radius = np.hypot(optical[..., 0] / optical[..., 2], optical[..., 1] / optical[..., 2])
    want = np.zeros(50)
    for k in (0, 2):  # camera 1 saw nothing: it adds nothing
        lens = LENSES[k]
        r = pixels[:, k] - detections[k]
        # behind the camera or beyond the lens's fold radius: an image-sized residual
        unimaged = (depth[:, k] <= models.MIN_DEPTH) | (radius[:, k] > lens.fold_radius())
        r = np.where(unimaged[:, None], [lens.width, lens.height], r)
        if k == 0:
            assert unimaged.any() and not unimaged.all()
        info = np.linalg.inv(cov[k])
        want += (-0.5 * np.einsum("ni,ij,nj->n", r, info, r)
                 - 0.5 * math.log(np.linalg.det(cov[k])) - math.log(2 * math.pi))
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
    # One set of cameras for every particle is the same as that set per particle.
    shared = models.cameras6_log_likelihood(robots, TRUE_CAMERAS, detections, detected, LENSES,
                                            POINT_HEIGHT, cov)
    per_particle = models.cameras6_log_likelihood(robots, np.broadcast_to(TRUE_CAMERAS, (50, 3, 6)),
                                                  detections, detected, LENSES, POINT_HEIGHT, cov)
    np.testing.assert_array_equal(shared, per_particle)
    none = models.cameras6_log_likelihood(robots, cams, detections, np.zeros(3, bool), LENSES,
                                          POINT_HEIGHT, cov)
    np.testing.assert_array_equal(none, np.zeros(50))


def test_frame_log_likelihood_of_6dof_particles_is_the_models_sum(ceiling):
    rng = np.random.default_rng(0)
    layout = ceiling.layout
    particles = np.column_stack([ceiling.ground_truth.robot[5] + rng.normal(0, 0.05, (40, 3)),
                                 ceiling.ground_truth.cameras[0] + rng.normal(0, 0.02, (40, 6))])
    rig = ceiling.cameras
    want = models.cameras6_log_likelihood(particles[:, :3], particles[:, layout.cameras][:, None],
                                          rig.detections[5], rig.detected[5], rig.lenses,
                                          rig.point_height, rig.pixel_cov)
    for kernel in ("numba", "numpy"):
        np.testing.assert_array_equal(frame_log_likelihood(particles, 5, ceiling, kernel), want)


def test_pitch_is_folded_into_the_half_turn_and_roll_and_yaw_are_kept():
    layout = models.StateLayout(n_cameras=2, camera_dim=6)
    assert pitch_columns(layout) == [7, 13]
    assert pitch_columns(models.StateLayout(n_cameras=2)) == []
    rng = np.random.default_rng(1)
    p = rng.normal(0.0, 0.3, (200, layout.dim))
    p[:, 7] = 0.5 * math.pi + rng.normal(0.0, 0.2, 200)  # a camera looking straight down
    p[:, 13] = -0.5 * math.pi - np.abs(rng.normal(0.0, 0.2, 200)) - 2 * math.pi
    folded = wrap_state(p, layout)
    assert np.all(np.abs(folded[:, [7, 13]]) <= 0.5 * math.pi)
    over = p[:, 7] > 0.5 * math.pi
    np.testing.assert_allclose(folded[over, 7], math.pi - p[over, 7])
    np.testing.assert_allclose(folded[:, 13], -math.pi - models.wrap_angle(p[:, 13]))
    keep = [c for c in range(layout.dim) if c not in (7, 13)]
    np.testing.assert_array_equal(folded[:, keep], wrap_state(p[:, :layout.dim], layout)[:, keep])
    # A planar layout has no pitch: its particles are returned as they are.
    planar = models.StateLayout(n_cameras=2)
    q = rng.normal(size=(5, planar.dim))
    assert fold_pitch(q, planar) is q


def test_walk_std_covers_every_6dof_column():
    cfg = SIRConfig(walk_xy=0.01, walk_yaw_deg=0.5, walk_scale=1e-3, walk_offset=0.004)
    layout = models.StateLayout(n_cameras=2, n_beacons=1, range_calibration_groups=1, camera_dim=6)
    deg = math.radians(0.5)
    np.testing.assert_array_equal(walk_std(layout, cfg), [
        0.01, 0.01, 0.01, deg, deg, deg, 0.01, 0.01, 0.01, deg, deg, deg, 0.01, 0.01, 1e-3, 0.004])
    planar = models.StateLayout(n_cameras=2, n_beacons=1, range_calibration_groups=1)
    np.testing.assert_array_equal(walk_std(planar, cfg), [
        0.01, 0.01, deg, 0.01, 0.01, deg, 0.01, 0.01, 1e-3, 0.004])


def test_sir_calibrates_a_ceiling_camera_well_below_its_prior(ceiling):
    sir = SIRParticleFilter(SIRConfig(particles_min=2000, particles_max=2000))
    assert sir.supports(ceiling) is None
    est = sir.run(ceiling, np.random.default_rng(0))
    t = ceiling.n_frames
    assert est.cameras.shape == (t, 1, 6) and est.cameras_cov.shape == (t, 1, 6, 6)
    assert np.all(np.abs(est.cameras[..., 4]) <= 0.5 * math.pi)
    assert np.all(np.linalg.eigvalsh(est.cameras_cov[-1]) >= -1e-15)
    truth = ceiling.ground_truth.cameras
    prior_position, prior_rotation = camera_errors(ceiling.prior.camera_mean, truth)
    position, rotation = camera_errors(est.cameras[-1], truth)
    # 0.44 m and 5.1 deg off before; about 0.04 m and 0.9 deg after (seed 0).
    assert position[0] < 0.2 * prior_position[0], (position, prior_position)
    assert rotation[0] < 0.3 * prior_rotation[0], (np.degrees(rotation), np.degrees(prior_rotation))
    # Same seed, same numbers (on the first frames, to keep the test short).
    first = sir.run(ceiling.window(0, 10), np.random.default_rng(0))
    np.testing.assert_array_equal(first.cameras, est.cameras[:10])
    np.testing.assert_array_equal(first.cameras_cov, est.cameras_cov[:10])


def test_numba_and_numpy_6dof_filters_agree(ceiling):
    short = ceiling.window(0, 12)
    cfg = dict(particles_min=500, particles_max=500, static_noise="random-walk")
    fast = SIRParticleFilter(SIRConfig(**cfg)).run(short, np.random.default_rng(4))
    plain = SIRParticleFilter(SIRConfig(kernel="numpy", **cfg)).run(short, np.random.default_rng(4))
    np.testing.assert_allclose(fast.cameras, plain.cameras, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.robot, plain.robot, rtol=0, atol=1e-9)
