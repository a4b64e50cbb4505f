"""Dead reckoning: integrate odometry from the prior start pose; sensors stay at their priors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slacbench.core.models import motion_jacobians, motion_predict, odometry_covariance
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import EstimatorConfig, OnlineEstimator, Snapshot


@dataclass(frozen=True)
class DeadReckoningConfig(EstimatorConfig):
    """Dead reckoning has no tuning: odometry noise comes from the recording."""

    propagate_covariance: bool = setting(
        True, doc="propagate the pose covariance to first order (else report none)")


@dataclass
class _State:
    pose: np.ndarray
    cov: np.ndarray
    recording: Recording


class DeadReckoningEstimator(OnlineEstimator[DeadReckoningConfig, _State]):
    """Composes each odometry increment onto the pose; propagates covariance to first order."""

    name = "dead-reckoning"
    config_type = DeadReckoningConfig
    #: It reports the cameras' priors, whatever their model.
    camera_dof = (3, 6)

    def initialize(self, recording: Recording, rng: np.random.Generator) -> _State:
        return _State(np.array(recording.prior.robot_mean), np.array(recording.prior.robot_cov),
                      recording)

    def step(self, state: _State, k: int, recording: Recording,
             rng: np.random.Generator) -> _State:
        u = recording.odometry[k]
        pose = motion_predict(state.pose[None], u)[0]
        cov = state.cov
        if self.config.propagate_covariance:
            j_x, j_u = motion_jacobians(state.pose[None], u[None])
            q = odometry_covariance(u, recording.odometry_noise)
            cov = j_x[0] @ cov @ j_x[0].T + j_u[0] @ q @ j_u[0].T
            cov = 0.5 * (cov + cov.T)
        return _State(pose, cov, recording)

    def snapshot(self, state: _State) -> Snapshot:
        p = state.recording.prior
        cams = np.array(p.camera_mean) if state.recording.n_cameras else None
        cams_cov = np.array(p.camera_cov) if state.recording.n_cameras else None
        beacons = np.array(p.beacon_mean) if state.recording.n_beacons else None
        beacons_cov = np.array(p.beacon_cov) if state.recording.n_beacons else None
        cal = (np.array(p.range_calibration_mean)
               if p.range_calibration_mean.shape[0] else None)
        return Snapshot(robot=state.pose.copy(),
                        robot_cov=state.cov.copy() if self.config.propagate_covariance else None,
                        cameras=cams, cameras_cov=cams_cov, beacons=beacons,
                        beacons_cov=beacons_cov, range_calibration=cal)
