"""The fault settings every camera estimator shares, declared once.

A site presents its faults unannounced: people whose blobs look like the robot's, a camera
knocked out of place, camera clocks that disagree with the odometry's, wheels that are not the
size the odometry assumes. :class:`FaultSettings` declares the settings that handle them, with
one validation and the same ``--set`` names in every estimator whose config inherits it
(``ekf``, ``gtsam-batch``, ``gtsam-isam2``, ``rbpf``, ``sir``). What each estimator does with a
setting (how it re-opens a moved camera, how it weighs a blob) is its own and is said in its
config's docstring; a plugin's config may inherit these settings too.
"""

from __future__ import annotations

from dataclasses import dataclass

from slacbench.core.settings import setting
from slacbench.estimators.base import ConfigError, EstimatorConfig


@dataclass(frozen=True)
class FaultSettings(EstimatorConfig):
    """Association among blobs, change detection of a moved camera, wheel and clock states."""

    associate: bool = setting(
        True, doc="where the rig has a blob table, tell the robot's blob from the others by "
        "its predicted pixel (each estimator's way: nearest blob, or every blob weighed)")
    change_detection: bool = setting(
        False, doc="re-open a camera with change_count of its last change_window detections "
        "above change_chi2 (it has moved)")
    change_window: int = setting(
        10, low=1, high=1000, doc="detections per camera change detection looks at")
    change_count: int = setting(
        6, low=1, doc="outliers among the window that mean the camera moved, <= change_window")
    change_chi2: float = setting(
        13.8, unit="1", low=0, low_open=True,
        doc="normalized innovation squared (2 dof) above which a detection is an outlier")
    calibrate_odometry: bool = setting(
        False, doc="estimate the wheels' scale [s_t, s_r], prior N(1, odometry_scale_std^2) "
        "from the recording")
    estimate_time_offset: bool = setting(
        False, doc="estimate each camera's clock offset (s, camera minus odometry), prior "
        "N(0, camera_time_offset_std^2) from the recording")

    def _check(self) -> None:
        if self.change_count > self.change_window:
            raise ConfigError(f"change_count must be <= change_window ({self.change_window}), "
                              f"got {self.change_count}")
