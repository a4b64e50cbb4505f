"""The metric catalogue: every metric :func:`slacbench.eval.score.score` returns, declared once.

Each :class:`MetricSpec` gives a metric's name (a pattern for per-sensor metrics: ``{k}`` camera
index, ``{j}`` beacon index, ``{g}`` range-calibration group), its unit, what it needs to be
finite, its Cramér-Rao bound and error / bound ratio where one exists, which direction is
better, and a one-line definition. :data:`CATALOGUE` holds the metrics of every recording;
:data:`FAULT_CATALOGUE` those only a recording whose ground truth knows a fault reports (a
bumped camera's track, the true odometry scale or clock offsets). The scorer, the report's
default columns and the metric table of the README all read these tables; a test checks that
``score()`` returns exactly the catalogued names and that the README's table is the one
:func:`render_markdown` gives.

Rewrite the README's table after changing the catalogue (from the repository root)::

    python -m slacbench.eval.metric_catalogue --write-readme
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from slacbench.core.errors import InputError
from slacbench.eval.divergence import DIVERGED_RESIDUAL

#: m: metres; deg: degrees; 1: dimensionless; s: seconds; ms: milliseconds; update: an update
#: index; MB: megabytes (2^20 bytes).
Unit = Literal["m", "deg", "1", "s", "ms", "update", "MB"]
#: As ``slacbench.eval.regress`` compares: ``ideal`` means closer to :attr:`MetricSpec.ideal`.
Better = Literal["lower", "higher", "ideal"]
#: error: estimate against truth; bound: Cramér-Rao bound (a property of the recording, not of
#: the estimator); ratio: error / bound; divergence: the estimate against its own measurements
#: (:mod:`slacbench.eval.divergence`); timing: wall clock and memory: resident memory (both
#: properties of the machine as much as of the code).
Kind = Literal["error", "bound", "ratio", "consistency", "convergence", "divergence", "timing",
               "memory"]
Group = Literal["robot", "cameras", "convergence", "beacons", "calibration", "consistency",
                "divergence", "timing", "memory", "faults"]
Need = Literal["truth", "cameras", "beacons", "calibration", "covariance", "bound", "two sensors",
               "measurements", "planar cameras", "6-DOF cameras", "fault truth", "camera track",
               "odometry scale truth", "clock offset truth", "blob table", "kidnap",
               "odometry scale", "clock offsets"]

#: What each :data:`Need` means; without it the metric is NaN.
NEEDS: Mapping[Need, str] = {
    "truth": "the recording's ground truth",
    "cameras": "a recording with cameras and an estimator that estimates them",
    "beacons": "a recording with range beacons and an estimator that estimates them",
    "calibration": "range-calibration groups and an estimator that estimates them",
    "covariance": "the estimator's covariances",
    "bound": "the Cramér-Rao bound (not computed for estimators that use information it does "
             "not model)",
    "two sensors": "at least two cameras (beacons) to align",
    "measurements": "detections (ranges) of cameras (beacons) the estimator uses and estimates",
    "planar cameras": "a recording of planar cameras ``[x, y, yaw]`` (camera_dim 3); a 6-DOF "
                      "recording does not report the metric",
    "6-DOF cameras": "a recording of 6-DOF cameras ``[x, y, z, roll, pitch, yaw]`` (camera_dim "
                     "6); a planar recording does not report the metric",
    "fault truth": "a recording that knows a fault (any of camera track, odometry scale truth, "
                   "clock offset truth, blob table, kidnap); a recording without one does not "
                   "report the metric",
    "camera track": "the ground truth's ``camera_track`` (every camera's pose at every frame, "
                    "as a bumped camera has); a recording without it does not report the metric",
    "odometry scale truth": "the ground truth's ``odometry_scale``; a recording without it does "
                            "not report the metric",
    "clock offset truth": "the ground truth's ``camera_time_offset``; a recording without it "
                          "does not report the metric",
    "blob table": "cameras reporting every blob their detector found (``CameraRig.blobs``, as "
                  "people in view give: the detection may not be the robot); a recording "
                  "without it does not report the metric",
    "kidnap": "a kidnapped robot: a frame where the true pose moves further than the "
              "odometry's increment by more than 0.5 m and ten median steps, or turns by more "
              "than 45 deg (``score.kidnap_frames``); a recording without one does not report "
              "the metric",
    "odometry scale": "an estimator that estimates the odometry scale (``Estimate.odometry_scale``)",
    "clock offsets": "an estimator that estimates the cameras' clock offsets "
                     "(``Estimate.camera_time_offset``)",
}

#: The needs naming a kind of fault a recording knows of, by what in the recording says so
#: (:func:`slacbench.eval.score.fault_truths` reads them): a metric needing one exists only for
#: recordings that have it (absent, not NaN, without). ``fault truth`` is any of them.
FAULT_TRUTH_NEEDS: Mapping[Need, str] = {
    "camera track": "GroundTruth.camera_track",
    "odometry scale truth": "GroundTruth.odometry_scale",
    "clock offset truth": "GroundTruth.camera_time_offset",
    "blob table": "CameraRig.blobs",
    "kidnap": "a jump of GroundTruth.robot that the odometry does not explain",
}

#: The needs naming a camera model, by the ``camera_dim`` that model has: a metric needing one
#: exists only for recordings of that model (it is absent, not NaN, for the other).
CAMERA_MODEL_NEEDS: Mapping[Need, int] = {"planar cameras": 3, "6-DOF cameras": 6}

#: Placeholders of per-sensor patterns and what they count.
INDEX_PLACEHOLDERS: Mapping[str, str] = {"k": "camera", "j": "beacon", "g": "calibration group"}

#: Ends every ratio name; the error's name is ``<stem><unit suffix>`` with the same stem.
RATIO_SUFFIX = "_over_bound"
#: How the unit of an error that has a bound ends its name (``camera0_trans_err_m``).
UNIT_SUFFIX: Mapping[Unit, str] = {"m": "_m", "deg": "_deg", "1": "", "ms": "_ms"}


class MetricCatalogueError(InputError):
    """A name that is not a catalogued metric."""


@dataclass(frozen=True)
class MetricSpec:
    """One catalogued metric (or, with a placeholder, one per camera / beacon / group).

    better is None for bounds: they depend on the recording, not on the estimator. ideal is
    the target value of a metric whose better is ``ideal`` (the NEES of a consistent estimator
    is the state dimension). bound and ratio are the patterns of this error's bound and of
    error / bound, with the same placeholder.
    """

    name: str
    unit: Unit
    group: Group
    kind: Kind
    definition: str
    needs: tuple[Need, ...] = ()
    better: Better | None = "lower"
    ideal: float | None = None
    bound: str | None = None
    ratio: str | None = None

    @property
    def index(self) -> str | None:
        """The placeholder of a per-sensor pattern (``k``, ``j`` or ``g``), else None."""
        found = _PLACEHOLDER.findall(self.name)
        return found[0] if found else None

    def named(self, **index: int) -> str:
        """The concrete name, e.g. ``named(k=1)`` of ``camera{k}_trans_err_m``."""
        return self.name.format(**index) if self.index else self.name

    def reported_for(self, camera_dim: int) -> bool:
        """True when a recording of cameras of this ``camera_dim`` (3 planar, 6 for 6-DOF) has
        the metric: it needs no camera model or that one (:data:`CAMERA_MODEL_NEEDS`)."""
        models = {CAMERA_MODEL_NEEDS[n] for n in self.needs if n in CAMERA_MODEL_NEEDS}
        return not models or camera_dim in models

    def reported_with(self, camera_dim: int, faults: Collection[Need]) -> bool:
        """True when a recording of this ``camera_dim`` whose ground truth holds the fault
        truths ``faults`` (keys of :data:`FAULT_TRUTH_NEEDS`) has the metric."""
        if not self.reported_for(camera_dim):
            return False
        if "fault truth" in self.needs and not faults:
            return False
        return all(n in faults for n in self.needs if n in FAULT_TRUTH_NEEDS)


@dataclass(frozen=True)
class ReportColumn:
    """A column of the report's tables when the sweep file lists none: metric, label, format."""

    metric: str
    label: str
    format: str = ".3f"


_PLACEHOLDER = re.compile(r"\{([a-z])\}")


def _with_bound(name: str, bound: str, ratio: str, unit: Unit, group: Group, needs: tuple[Need, ...],
                definition: str, bound_definition: str) -> tuple[MetricSpec, MetricSpec, MetricSpec]:
    """An error, its bound and its ratio: the three always come together (for the same camera
    models)."""
    models = tuple(n for n in needs if n in CAMERA_MODEL_NEEDS)
    return (
        MetricSpec(name, unit, group, "error", definition, needs, bound=bound, ratio=ratio),
        MetricSpec(bound, unit, group, "bound", bound_definition, ("bound", *models), better=None),
        MetricSpec(ratio, "1", group, "ratio", f"``{name}`` / ``{bound}``", (*needs, "bound")),
    )


_CAMERA: tuple[Need, ...] = ("truth", "cameras")
_CAMERA_ALIGNED: tuple[Need, ...] = ("truth", "cameras", "two sensors")
_CAMERA6: tuple[Need, ...] = ("truth", "cameras", "6-DOF cameras")
_CAMERA6_ALIGNED: tuple[Need, ...] = ("truth", "cameras", "two sensors", "6-DOF cameras")
_BEACON: tuple[Need, ...] = ("truth", "beacons")
_BEACON_ALIGNED: tuple[Need, ...] = ("truth", "beacons", "two sensors")
_CALIBRATION: tuple[Need, ...] = ("truth", "calibration")

#: Every metric, in the order of the README's table. Errors are final (after the last update)
#: unless said otherwise; "aligned" means after the best-fit SE(2) transform (no scale) of the
#: whole robot trajectory, or of all cameras' (beacons') positions, onto the truth.
CATALOGUE: tuple[MetricSpec, ...] = (
    # robot
    *_with_bound("robot_ate_m", "robot_ate_bound_m", "robot_ate_over_bound", "m", "robot", ("truth",),
                 "robot position RMSE over all frames",
                 "sqrt(mean over frames of the trace of the smoothing bound's position block)"),
    *_with_bound("robot_ate_aligned_m", "robot_ate_bound_aligned_m", "robot_ate_aligned_over_bound",
                 "m", "robot", ("truth",), "robot position RMSE after aligning the trajectory",
                 "the smoothing bound with the linearized alignment projected out"),
    *_with_bound("robot_heading_rmse_deg", "robot_heading_bound_deg", "robot_heading_rmse_over_bound",
                 "deg", "robot", ("truth",), "robot heading RMSE over all frames",
                 "sqrt(mean over frames of the smoothing bound's heading variance)"),
    MetricSpec("robot_heading_rmse_aligned_deg", "deg", "robot", "error",
               "robot heading RMSE after aligning the trajectory", ("truth",)),
    MetricSpec("robot_final_err_m", "m", "robot", "error",
               "robot position error at the last frame", ("truth",)),
    MetricSpec("robot_mean_err_m", "m", "robot", "error",
               "mean robot position error over all frames, unaligned (the measure published "
               "range-only results report)", ("truth",)),
    MetricSpec("robot_ate_filter_bound_m", "m", "robot", "bound",
               "sqrt(mean over frames k of the trace of the position block of the filtering bound, "
               "which uses frames 0..k for pose k)", ("bound",), better=None),
    MetricSpec("robot_ate_over_filter_bound", "1", "robot", "ratio",
               "``robot_ate_m`` / ``robot_ate_filter_bound_m``", ("truth", "bound")),
    # cameras
    *_with_bound("camera{k}_trans_err_m", "camera{k}_trans_bound_m", "camera{k}_trans_err_over_bound",
                 "m", "cameras", _CAMERA, "position error of camera k (in x, y; in x, y, z for a "
                 "6-DOF camera)",
                 "sqrt(var_x + var_y) of camera k's bound (sqrt(var_x + var_y + var_z) for a 6-DOF "
                 "camera)"),
    *_with_bound("camera{k}_yaw_err_deg", "camera{k}_yaw_bound_deg", "camera{k}_yaw_err_over_bound",
                 "deg", "cameras", _CAMERA, "yaw error of camera k",
                 "yaw standard deviation of camera k's bound"),
    *_with_bound("camera{k}_trans_err_aligned_m", "camera{k}_trans_bound_aligned_m",
                 "camera{k}_trans_err_aligned_over_bound", "m", "cameras", _CAMERA_ALIGNED,
                 "position error of camera k after aligning all cameras (the SE(2) fit of their x, "
                 "y applied to x, y and yaw; z, roll and pitch unchanged)",
                 "sqrt(var_x + var_y) of camera k's gauge-aligned bound (sqrt(var_x + var_y + "
                 "var_z) for a 6-DOF camera)"),
    *_with_bound("camera{k}_yaw_err_aligned_deg", "camera{k}_yaw_bound_aligned_deg",
                 "camera{k}_yaw_err_aligned_over_bound", "deg", "cameras", _CAMERA_ALIGNED,
                 "yaw error of camera k after aligning all cameras",
                 "yaw standard deviation of camera k's gauge-aligned bound"),
    *_with_bound("camera_trans_err_m", "camera_trans_bound_m", "camera_trans_err_over_bound", "m",
                 "cameras", _CAMERA, "RMS over the cameras of ``camera{k}_trans_err_m``",
                 "RMS over the cameras of ``camera{k}_trans_bound_m``"),
    *_with_bound("camera_yaw_err_deg", "camera_yaw_bound_deg", "camera_yaw_err_over_bound", "deg",
                 "cameras", _CAMERA, "RMS over the cameras of ``camera{k}_yaw_err_deg``",
                 "RMS over the cameras of ``camera{k}_yaw_bound_deg``"),
    *_with_bound("camera_trans_err_aligned_m", "camera_trans_bound_aligned_m",
                 "camera_trans_err_aligned_over_bound", "m", "cameras", _CAMERA_ALIGNED,
                 "RMS over the cameras of ``camera{k}_trans_err_aligned_m``",
                 "RMS over the cameras of ``camera{k}_trans_bound_aligned_m``"),
    *_with_bound("camera_yaw_err_aligned_deg", "camera_yaw_bound_aligned_deg",
                 "camera_yaw_err_aligned_over_bound", "deg", "cameras", _CAMERA_ALIGNED,
                 "RMS over the cameras of ``camera{k}_yaw_err_aligned_deg``",
                 "RMS over the cameras of ``camera{k}_yaw_bound_aligned_deg``"),
    # cameras: rotation of 6-DOF cameras
    *_with_bound("camera{k}_rot_err_deg", "camera{k}_rot_bound_deg", "camera{k}_rot_err_over_bound",
                 "deg", "cameras", _CAMERA6,
                 "rotation error of camera k: the geodesic angle of R_est^T R_true",
                 "sqrt of the trace of the covariance of the rotation tangent w = W d[roll, pitch, "
                 "yaw] (W the Euler-rate matrix) in camera k's bound"),
    *_with_bound("camera{k}_roll_err_deg", "camera{k}_roll_bound_deg", "camera{k}_roll_err_over_bound",
                 "deg", "cameras", _CAMERA6, "roll error of camera k (wrapped)",
                 "roll standard deviation of camera k's bound"),
    *_with_bound("camera{k}_pitch_err_deg", "camera{k}_pitch_bound_deg",
                 "camera{k}_pitch_err_over_bound", "deg", "cameras", _CAMERA6,
                 "pitch error of camera k (wrapped)", "pitch standard deviation of camera k's bound"),
    *_with_bound("camera{k}_rot_err_aligned_deg", "camera{k}_rot_bound_aligned_deg",
                 "camera{k}_rot_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "``camera{k}_rot_err_deg`` after aligning all cameras",
                 "``camera{k}_rot_bound_deg`` of camera k's gauge-aligned bound"),
    *_with_bound("camera{k}_roll_err_aligned_deg", "camera{k}_roll_bound_aligned_deg",
                 "camera{k}_roll_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "roll error of camera k after aligning all cameras (the same as unaligned: the "
                 "gauge leaves roll alone)",
                 "roll standard deviation of camera k's gauge-aligned bound"),
    *_with_bound("camera{k}_pitch_err_aligned_deg", "camera{k}_pitch_bound_aligned_deg",
                 "camera{k}_pitch_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "pitch error of camera k after aligning all cameras (the same as unaligned: the "
                 "gauge leaves pitch alone)",
                 "pitch standard deviation of camera k's gauge-aligned bound"),
    *_with_bound("camera_rot_err_deg", "camera_rot_bound_deg", "camera_rot_err_over_bound", "deg",
                 "cameras", _CAMERA6, "RMS over the cameras of ``camera{k}_rot_err_deg``",
                 "RMS over the cameras of ``camera{k}_rot_bound_deg``"),
    *_with_bound("camera_roll_err_deg", "camera_roll_bound_deg", "camera_roll_err_over_bound", "deg",
                 "cameras", _CAMERA6, "RMS over the cameras of ``camera{k}_roll_err_deg``",
                 "RMS over the cameras of ``camera{k}_roll_bound_deg``"),
    *_with_bound("camera_pitch_err_deg", "camera_pitch_bound_deg", "camera_pitch_err_over_bound",
                 "deg", "cameras", _CAMERA6, "RMS over the cameras of ``camera{k}_pitch_err_deg``",
                 "RMS over the cameras of ``camera{k}_pitch_bound_deg``"),
    *_with_bound("camera_rot_err_aligned_deg", "camera_rot_bound_aligned_deg",
                 "camera_rot_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "RMS over the cameras of ``camera{k}_rot_err_aligned_deg``",
                 "RMS over the cameras of ``camera{k}_rot_bound_aligned_deg``"),
    *_with_bound("camera_roll_err_aligned_deg", "camera_roll_bound_aligned_deg",
                 "camera_roll_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "RMS over the cameras of ``camera{k}_roll_err_aligned_deg``",
                 "RMS over the cameras of ``camera{k}_roll_bound_aligned_deg``"),
    *_with_bound("camera_pitch_err_aligned_deg", "camera_pitch_bound_aligned_deg",
                 "camera_pitch_err_aligned_over_bound", "deg", "cameras", _CAMERA6_ALIGNED,
                 "RMS over the cameras of ``camera{k}_pitch_err_aligned_deg``",
                 "RMS over the cameras of ``camera{k}_pitch_bound_aligned_deg``"),
    MetricSpec("camera_worst_err_over_bound", "1", "cameras", "ratio",
               "the worst camera's error / bound: the largest over the cameras of "
               "``camera{k}_trans_err_over_bound`` and ``camera{k}_yaw_err_over_bound`` (planar) "
               "or ``camera{k}_rot_err_over_bound`` (6-DOF); the faults table's cell",
               ("truth", "cameras", "bound")),
    MetricSpec("camera_worst_err_aligned_over_bound", "1", "cameras", "ratio",
               "``camera_worst_err_over_bound`` of the aligned ratios "
               "(``camera{k}_trans_err_aligned_over_bound`` with the aligned yaw or rotation one)",
               ("truth", "cameras", "bound", "two sensors")),
    # convergence
    MetricSpec("convergence_update", "update", "convergence", "convergence",
               "first update after which every camera's position and rotation errors (the yaw "
               "error of a planar camera, the geodesic angle of a 6-DOF one) stay at or below "
               "twice that camera's final bound (or absolute thresholds passed to ``score``); NaN if never",
               ("truth", "cameras", "bound")),
    MetricSpec("convergence_time_s", "s", "convergence", "convergence",
               "``convergence_update`` as time since the first frame", ("truth", "cameras", "bound")),
    MetricSpec("convergence_update_aligned", "update", "convergence", "convergence",
               "``convergence_update`` with aligned errors against twice the aligned bounds",
               ("truth", "cameras", "bound", "two sensors")),
    # beacons
    *_with_bound("beacon{j}_trans_err_m", "beacon{j}_trans_bound_m", "beacon{j}_trans_err_over_bound",
                 "m", "beacons", _BEACON, "position error of beacon j",
                 "sqrt(var_x + var_y) of beacon j's bound"),
    *_with_bound("beacon{j}_trans_err_aligned_m", "beacon{j}_trans_bound_aligned_m",
                 "beacon{j}_trans_err_aligned_over_bound", "m", "beacons", _BEACON_ALIGNED,
                 "position error of beacon j after aligning all beacons",
                 "sqrt(var_x + var_y) of beacon j's gauge-aligned bound"),
    *_with_bound("beacon_trans_err_m", "beacon_trans_bound_m", "beacon_trans_err_over_bound", "m",
                 "beacons", _BEACON, "RMS over the beacons of ``beacon{j}_trans_err_m``",
                 "RMS over the beacons of ``beacon{j}_trans_bound_m``"),
    *_with_bound("beacon_trans_err_aligned_m", "beacon_trans_bound_aligned_m",
                 "beacon_trans_err_aligned_over_bound", "m", "beacons", _BEACON_ALIGNED,
                 "RMS over the beacons of ``beacon{j}_trans_err_aligned_m``",
                 "RMS over the beacons of ``beacon{j}_trans_bound_aligned_m``"),
    # range calibration
    *_with_bound("calibration{g}_scale_err", "calibration{g}_scale_bound",
                 "calibration{g}_scale_err_over_bound", "1", "calibration", _CALIBRATION,
                 "absolute error of group g's range scale factor",
                 "standard deviation of group g's scale in the bound"),
    *_with_bound("calibration{g}_offset_err_m", "calibration{g}_offset_bound_m",
                 "calibration{g}_offset_err_over_bound", "m", "calibration", _CALIBRATION,
                 "absolute error of group g's range offset",
                 "standard deviation of group g's offset in the bound"),
    # consistency
    MetricSpec("nees_robot", "1", "consistency", "consistency",
               "mean over frames of the robot pose NEES", ("truth", "covariance"),
               better="ideal", ideal=3.0),
    MetricSpec("nees_cameras", "1", "consistency", "consistency",
               "mean over cameras of the final camera NEES over [x, y, yaw] (yaw wrapped)",
               ("truth", "cameras", "covariance", "planar cameras"), better="ideal", ideal=3.0),
    MetricSpec("nees_cameras6", "1", "consistency", "consistency",
               "mean over cameras of the final 6-DOF camera NEES over [x, y, z, roll, pitch, yaw] "
               "(angles wrapped), against the estimator's covariance over that vector",
               ("truth", "cameras", "covariance", "6-DOF cameras"), better="ideal", ideal=6.0),
    MetricSpec("nees_beacons", "1", "consistency", "consistency",
               "mean over beacons of the final beacon NEES", ("truth", "beacons", "covariance"),
               better="ideal", ideal=2.0),
    # divergence
    MetricSpec("residual_p75", "1", "divergence", "divergence",
               "75th percentile over every detection and range of the run of the normalized "
               "residual of "
               "the final sensor estimates with the robot pose estimated at its frame: the "
               "Mahalanobis norm of the robot's projection through the camera minus the detected "
               "pixel under the pixel covariance (behind the camera: the image size), or "
               "|predicted - measured range| / range sigma; about 1.7 for a consistent estimate",
               ("measurements",)),
    MetricSpec("diverged", "1", "divergence", "divergence",
               "1 when the estimate left the support of its data: ``residual_p75`` above "
               f"{DIVERGED_RESIDUAL:g} sigmas, or a NaN or infinite estimate; else 0 (tables and "
               "sweep summaries count diverged runs apart from the others)"),
    # timing
    MetricSpec("ms_per_update", "ms", "timing", "timing", "median wall time of one update"),
    MetricSpec("slowest_update_ms", "ms", "timing", "timing",
               "wall time of the slowest update (an online estimator's worst latency)"),
    MetricSpec("realtime_factor", "1", "timing", "timing",
               "recording duration (last minus first timestamp) / total update wall time",
               better="higher"),
    # memory
    MetricSpec("peak_memory_mb", "MB", "memory", "memory",
               "peak increase of the process's resident memory during the estimator's run "
               "over its resident memory at the start (sampled from /proc/self/statm and the "
               "kernel's high-water mark)"),
)

_TRACK: tuple[Need, ...] = ("truth", "cameras", "bound", "camera track")
_SCALE: tuple[Need, ...] = ("truth", "odometry scale", "odometry scale truth")
_OFFSET: tuple[Need, ...] = ("truth", "cameras", "clock offsets", "clock offset truth")


def _signed_with_bound(name: str, bound: str, unit: Unit, needs: tuple[Need, ...],
                       definition: str, bound_definition: str
                       ) -> tuple[MetricSpec, MetricSpec, MetricSpec]:
    """A signed error (ideal 0), its bound and the ratio of its magnitude to the bound (the
    names follow :data:`RATIO_SUFFIX` and :data:`UNIT_SUFFIX` as every error's do)."""
    ratio = name.removesuffix(UNIT_SUFFIX[unit]) + RATIO_SUFFIX
    return (
        MetricSpec(name, unit, "faults", "error", definition, needs, better="ideal", ideal=0.0,
                   bound=bound, ratio=ratio),
        MetricSpec(bound, unit, "faults", "bound", bound_definition,
                   ("bound", *needs[1:]), better=None),
        MetricSpec(ratio, "1", "faults", "ratio", f"the magnitude of ``{name}`` / ``{bound}``",
                   (*needs, "bound")),
    )


#: The metrics of recordings whose ground truth knows a fault (:data:`FAULT_TRUTH_NEEDS`),
#: after :data:`CATALOGUE` in the README's table. A recording without that truth does not
#: report them, so its metric set is exactly the :data:`CATALOGUE` one.
FAULT_CATALOGUE: tuple[MetricSpec, ...] = (
    MetricSpec("camera{k}_recovery_updates", "update", "faults", "convergence",
               "for a camera whose true pose jumps (a bump at frame b, the last change of "
               "``camera_track``): the updates from b until its position and rotation errors "
               "(yaw for a planar camera, the geodesic angle for a 6-DOF one) against its truth "
               "at each frame are back within twice its final bound (camera k's entries of the "
               "bound's camera covariance; ``score``'s convergence_factor) and stay there; NaN "
               "when it never recovers or did not move", _TRACK),
    MetricSpec("camera{k}_recovered", "1", "faults", "convergence",
               "1 when camera k's true pose jumps and ``camera{k}_recovery_updates`` is finite, "
               "0 when it never recovers; NaN when it did not move", _TRACK, better="higher"),
    MetricSpec("camera_recovery_updates", "update", "faults", "convergence",
               "the largest ``camera{k}_recovery_updates`` over the cameras that moved; NaN when "
               "one never recovers or none moved", _TRACK),
    MetricSpec("camera_recovered", "1", "faults", "convergence",
               "1 when every camera that moved recovered (``camera{k}_recovered``), else 0; NaN "
               "when none moved", _TRACK, better="higher"),
    MetricSpec("camera{k}_recovery_updates_aligned", "update", "faults", "convergence",
               "``camera{k}_recovery_updates`` with each update's cameras aligned onto their truth "
               "at that frame and twice the aligned bound (the unaligned bound is mostly the "
               "priors' gauge, often wider than the bump)", (*_TRACK, "two sensors")),
    MetricSpec("camera{k}_recovered_aligned", "1", "faults", "convergence",
               "``camera{k}_recovered`` of ``camera{k}_recovery_updates_aligned``",
               (*_TRACK, "two sensors"), better="higher"),
    MetricSpec("camera_recovery_updates_aligned", "update", "faults", "convergence",
               "the largest ``camera{k}_recovery_updates_aligned`` over the cameras that moved; "
               "NaN when one never recovers or none moved", (*_TRACK, "two sensors")),
    MetricSpec("camera_recovered_aligned", "1", "faults", "convergence",
               "1 when every camera that moved recovered (``camera{k}_recovered_aligned``), else "
               "0; NaN when none moved", (*_TRACK, "two sensors"), better="higher"),
    *_signed_with_bound(
        "odometry_trans_scale_err", "odometry_trans_scale_bound", "1", _SCALE,
        "final estimated minus true odometry translation scale (measured / true distance), as "
        "a fraction (0.002 is 0.2 %)",
        "standard deviation of the translation scale in the bound with the odometry scale "
        "states (the bound of a run whose estimate has ``odometry_scale``)"),
    *_signed_with_bound(
        "odometry_rot_scale_err", "odometry_rot_scale_bound", "1", _SCALE,
        "final estimated minus true odometry rotation scale (measured / true turn), as a "
        "fraction",
        "standard deviation of the rotation scale in the bound with the odometry scale states"),
    *_signed_with_bound(
        "camera{k}_time_offset_err_ms", "camera{k}_time_offset_bound_ms", "ms", _OFFSET,
        "final estimated minus true clock offset of camera k (camera minus odometry clock)",
        "standard deviation of camera k's clock offset in the bound with the clock offset "
        "states (the bound of a run whose estimate has ``camera_time_offset``)"),
    MetricSpec("camera_time_offset_err_ms", "ms", "faults", "error",
               "RMS over the cameras of ``camera{k}_time_offset_err_ms``", _OFFSET,
               bound="camera_time_offset_bound_ms", ratio="camera_time_offset_err_over_bound"),
    MetricSpec("camera_time_offset_bound_ms", "ms", "faults", "bound",
               "RMS over the cameras of ``camera{k}_time_offset_bound_ms``",
               ("bound", *_OFFSET[1:]), better=None),
    MetricSpec("camera_time_offset_err_over_bound", "1", "faults", "ratio",
               "``camera_time_offset_err_ms`` / ``camera_time_offset_bound_ms``",
               (*_OFFSET, "bound")),
    MetricSpec("robot_recovery_updates", "update", "faults", "convergence",
               "for a kidnapped robot (its last kidnap at frame b): the updates from b until "
               "its position error is back at or below 0.5 m and stays there; NaN when it "
               "never recovers", ("truth", "kidnap")),
    MetricSpec("robot_recovered", "1", "faults", "convergence",
               "1 when the kidnapped robot recovered (``robot_recovery_updates`` finite), else "
               "0", ("truth", "kidnap"), better="higher"),
)

#: Every catalogued metric: :data:`CATALOGUE` then :data:`FAULT_CATALOGUE`.
ALL_METRICS: tuple[MetricSpec, ...] = CATALOGUE + FAULT_CATALOGUE

#: The report's table columns when its sweep file lists none, in this order.
REPORT_COLUMNS: tuple[ReportColumn, ...] = (
    ReportColumn("robot_ate_m", "robot ATE (m)", ".3f"),
    ReportColumn("camera_trans_err_m", "camera err. (m)", ".3f"),
    ReportColumn("camera_yaw_err_deg", "camera yaw err. (deg)", ".2f"),
    ReportColumn("camera_trans_err_aligned_m", "camera err. aligned (m)", ".3f"),
    ReportColumn("camera_trans_err_over_bound", "camera err. / bound", ".2f"),
    ReportColumn("camera_trans_err_aligned_over_bound", "aligned err. / bound", ".2f"),
    ReportColumn("convergence_update", "converged at update", ".0f"),
    ReportColumn("nees_robot", "robot NEES (3)", ".2f"),
    ReportColumn("nees_cameras", "camera NEES (3)", ".2f"),
    ReportColumn("ms_per_update", "ms / update", ".2f"),
    ReportColumn("realtime_factor", "x real time", ".1f"),
)


# ----------------------------------------------------------------------------------------------
# Lookup
# ----------------------------------------------------------------------------------------------


def _pattern_regex(pattern: str) -> re.Pattern[str]:
    parts = _PLACEHOLDER.split(pattern)
    # split alternates literal text and placeholder letters
    body = "".join(re.escape(p) if i % 2 == 0 else rf"(?P<{p}>\d+)" for i, p in enumerate(parts))
    return re.compile(body)


_EXACT: Mapping[str, MetricSpec] = {s.name: s for s in ALL_METRICS if s.index is None}
_PATTERNS: tuple[tuple[re.Pattern[str], MetricSpec], ...] = tuple(
    (_pattern_regex(s.name), s) for s in ALL_METRICS if s.index is not None)


@functools.lru_cache(maxsize=4096)
def _resolve(name: str) -> tuple[MetricSpec, tuple[tuple[str, int], ...]] | None:
    if name in _EXACT:
        return _EXACT[name], ()
    for regex, spec in _PATTERNS:
        m = regex.fullmatch(name)
        if m:
            return spec, tuple((k, int(v)) for k, v in m.groupdict().items())
    return None


def find(name: str) -> MetricSpec | None:
    """The spec of a concrete metric name (``camera2_yaw_err_deg``) or pattern, None if unknown."""
    resolved = _resolve(name)
    if resolved is not None:
        return resolved[0]
    return next((s for s in ALL_METRICS if s.name == name), None)


def metric(name: str) -> MetricSpec:
    """The spec of a concrete metric name or pattern; :class:`MetricCatalogueError` if unknown."""
    spec = find(name)
    if spec is None:
        raise MetricCatalogueError(f"{name!r} is not a metric of the catalogue "
                                   "(slacbench.eval.metric_catalogue)")
    return spec


def is_metric(name: str) -> bool:
    """True when ``name`` is a catalogued metric (results tables also hold ids and parameters)."""
    return find(name) is not None


def unit_of(name: str) -> Unit:
    """Unit of a metric: m, deg, 1 (dimensionless), s, ms or update (an update index)."""
    return metric(name).unit


def _index_of(name: str) -> dict[str, int]:
    resolved = _resolve(name)
    return dict(resolved[1]) if resolved is not None else {}


def bound_of(name: str) -> str | None:
    """Concrete name of an error's bound (``camera0_trans_bound_m``), None if it has none."""
    spec = metric(name)
    return None if spec.bound is None else spec.bound.format(**_index_of(name))


def ratio_of(name: str) -> str | None:
    """Concrete name of an error's error / bound ratio, None if it has no bound."""
    spec = metric(name)
    return None if spec.ratio is None else spec.ratio.format(**_index_of(name))


def seed_rms_of(name: str) -> tuple[str, str] | None:
    """Names of an error's RMS over several runs and of that RMS / the RMS bound.

    ``camera0_trans_err_m`` gives ``camera0_trans_err_rms_m`` and
    ``camera0_trans_err_rms_over_bound``; None for a metric without a bound.
    """
    ratio = ratio_of(name)
    if ratio is None:
        return None
    stem = ratio.removesuffix(RATIO_SUFFIX)
    return f"{stem}_rms{UNIT_SUFFIX[metric(name).unit]}", f"{stem}_rms{RATIO_SUFFIX}"


def names_for(n_cameras: int, n_beacons: int, n_groups: int, camera_dim: int = 3,
              faults: Collection[Need] = ()) -> tuple[str, ...]:
    """Every concrete metric name of a recording with these numbers of sensors and groups,
    cameras of this ``camera_dim`` (3 planar, 6 for 6-DOF) and a ground truth holding these
    fault truths (keys of :data:`FAULT_TRUTH_NEEDS`; none: exactly the :data:`CATALOGUE`)."""
    counts = {"k": n_cameras, "j": n_beacons, "g": n_groups}
    out: list[str] = []
    for spec in ALL_METRICS:
        if not spec.reported_with(camera_dim, faults):
            continue
        index = spec.index
        if index is None:
            out.append(spec.name)
        else:
            out.extend(spec.named(**{index: i}) for i in range(counts[index]))
    return tuple(out)


def report_columns() -> tuple[ReportColumn, ...]:
    """The report's default columns (:data:`REPORT_COLUMNS`), each a catalogued metric."""
    for col in REPORT_COLUMNS:
        metric(col.metric)
    return REPORT_COLUMNS


def is_timing(name: str) -> bool:
    """True for a catalogued wall-clock metric (machine-dependent, spread over decades)."""
    spec = find(name)
    return spec is not None and spec.kind == "timing"


def is_machine_dependent(name: str) -> bool:
    """True for a catalogued metric of the machine as much as of the code: wall clock and
    resident memory (they differ between identical runs; the regression never compares them)."""
    spec = find(name)
    return spec is not None and spec.kind in ("timing", "memory")


def of_kind(kinds: Iterable[Kind]) -> tuple[MetricSpec, ...]:
    """The catalogued metrics of the given kinds, in catalogue order."""
    wanted = set(kinds)
    return tuple(s for s in ALL_METRICS if s.kind in wanted)


# ----------------------------------------------------------------------------------------------
# The README's table
# ----------------------------------------------------------------------------------------------

REGENERATE = "python -m slacbench.eval.metric_catalogue --write-readme"
README_BEGIN = f"<!-- metrics:begin (generated: {REGENERATE}) -->"
README_END = "<!-- metrics:end -->"


def _md(text: str) -> str:
    return text.replace("``", "`").replace("|", "\\|")


def _better_text(spec: MetricSpec) -> str:
    if spec.better == "ideal":
        return f"near {spec.ideal:g}"
    return spec.better or "-"


def render_markdown() -> str:
    """The README's metric table: one row per metric, its bound and ratio in the same row."""
    folded = {name for s in ALL_METRICS for name in (s.bound, s.ratio) if name}
    head = ("metric", "unit", "needs", "better", "bound", "error / bound", "definition")
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for spec in ALL_METRICS:
        if spec.name in folded:
            continue
        definition = spec.definition
        if spec.bound is not None:
            definition += f"; bound: {metric(spec.bound).definition}"
        cells = (f"`{spec.name}`", spec.unit, ", ".join(spec.needs) or "-", _better_text(spec),
                 f"`{spec.bound}`" if spec.bound else "-", f"`{spec.ratio}`" if spec.ratio else "-",
                 _md(definition))
        lines.append("| " + " | ".join(cells) + " |")
    needs = "; ".join(f"*{k}*: {_md(v)}" for k, v in NEEDS.items())
    placeholders = ", ".join(f"`{{{k}}}` {v}" for k, v in INDEX_PLACEHOLDERS.items())
    shown = ", ".join(f"`{c.metric}`" for c in REPORT_COLUMNS)
    return "\n".join([
        *lines, "",
        f"Per-sensor names carry an index: {placeholders}, from 0. Units: 1 is dimensionless, "
        "update an update index. *better*: which direction is an improvement; bounds "
        "have none (they depend on the recording, not on the estimator). Without what a metric "
        f"*needs* it is NaN, except a camera model or a fault truth it needs, without which it is "
        f"not reported at all: {needs}.", "",
        f"The report's default columns: {shown}.",
    ])


def readme_block() -> str:
    """:func:`render_markdown` between the README's marker comments."""
    return f"{README_BEGIN}\n{render_markdown()}\n{README_END}"


def readme_table(readme_text: str) -> str | None:
    """The block between the README's markers (markers included), None if they are missing."""
    start = readme_text.find(README_BEGIN)
    end = readme_text.find(README_END, start)
    if start < 0 or end < 0:
        return None
    return readme_text[start:end + len(README_END)]


def with_table(readme_text: str) -> str:
    """The README text with its metric block replaced by the current one."""
    old = readme_table(readme_text)
    if old is None:
        raise MetricCatalogueError(f"the README lacks the markers {README_BEGIN!r} ... {README_END!r}")
    return readme_text.replace(old, readme_block(), 1)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the metric table, or rewrite / check the README's copy of it."""
    parser = argparse.ArgumentParser(prog="python -m slacbench.eval.metric_catalogue",
                                     description="The metric catalogue as a markdown table.")
    parser.add_argument("--readme", type=Path, default=Path("README.md"),
                        help="README with the marker comments (default: ./README.md)")
    action = parser.add_mutually_exclusive_group()
    action.add_argument("--write-readme", action="store_true", help="rewrite the README's table")
    action.add_argument("--check", action="store_true",
                        help="exit 1 if the README's table differs from the catalogue")
    args = parser.parse_args(argv)
    if not (args.write_readme or args.check):
        print(render_markdown())
        return 0
    text = args.readme.read_text()
    new = with_table(text)
    if args.check:
        if new != text:
            print(f"{args.readme}: metric table is out of date; run `{REGENERATE}`", file=sys.stderr)
            return 1
        return 0
    if new != text:
        args.readme.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
