"""An example third-party estimator: odometry integrated with a constant-velocity smoother.

It exists to show what a plugin package looks like: one class, one entry point, a frozen
config declared with :func:`slacbench.core.settings.setting`, and nothing imported from
slacbench beyond the public interface, models and settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slacbench.core.models import integrate_odometry
from slacbench.core.settings import setting
from slacbench.estimators.base import Estimate, Estimator, EstimatorConfig


@dataclass(frozen=True)
class ConstantVelocityConfig(EstimatorConfig):
    """Settings of :class:`ConstantVelocityEstimator`. Each field is declared once, with its
    unit, bounds and doc; the base class validates it and ``--set`` reads it from that."""

    blend: float = setting(0.2, unit="1", low=0.0, high=1.0, high_open=True,
                           doc="weight of the previous increment mixed into each odometry "
                           "increment")


class ConstantVelocityEstimator(Estimator[ConstantVelocityConfig]):
    """Smooths odometry increments with an exponential filter, then integrates them."""

    name = "example-constant-velocity"
    config_type = ConstantVelocityConfig

    def run(self, recording, rng: np.random.Generator) -> Estimate:  # type: ignore[override]
        u = np.array(recording.odometry)
        for k in range(2, u.shape[0]):
            u[k] = (1.0 - self.config.blend) * u[k] + self.config.blend * u[k - 1]
        robot = integrate_odometry(recording.prior.robot_mean, u)
        n_frames = recording.n_frames
        cams = None
        if recording.n_cameras:
            cams = np.broadcast_to(recording.prior.camera_mean,
                                   (n_frames, *recording.prior.camera_mean.shape)).copy()
        return Estimate(timestamps=np.array(recording.timestamps), robot=robot,
                        update_seconds=np.zeros(n_frames), cameras=cams)
