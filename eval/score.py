"""Score one run: a flat ``dict[str, float]`` of named metrics, and the multi-seed summary.

Every metric is a float; a metric that does not apply (no ground truth, no covariance, no
bound, a single camera for an aligned error) is NaN, never a stand-in number. Errors are taken
at the final update unless said otherwise; "aligned" means after the best-fit SE(2) transform
(:mod:`slacbench.eval.trajectory` for the robot over all its positions, :mod:`slacbench.eval.cameras` over all
cameras' or beacons' positions). Bounds come from :mod:`slacbench.eval.bound` (Cramér-Rao, at the truth).

A recording of 6-DOF cameras (``camera_dim`` 6) gets the planar metric set with 3-D position
errors, plus the rotation (geodesic angle), roll and pitch errors of every camera with their
bounds and ratios, and ``nees_cameras6`` (dimension 6) in place of ``nees_cameras``; a planar
recording gets exactly the planar set (the catalogue's camera-model needs say which is which).

A recording that knows a fault (:func:`fault_truths`: ``camera_track`` of a bumped camera,
``odometry_scale`` of lying wheels, ``camera_time_offset`` of disagreeing clocks in its ground
truth, a blob table of people in view, a kidnap: a jump of the true pose the odometry does not
explain) adds the catalogue's fault metrics
(:data:`slacbench.eval.metric_catalogue.FAULT_CATALOGUE`): the worst camera's error / bound,
the bumped cameras' recovery, the kidnapped robot's recovery, and the errors of the estimated
odometry scale and clock offsets (NaN for an estimator that does not estimate them) with their
bounds and ratios (NaN unless the bound has those states:
:class:`slacbench.eval.bound.BoundStates`; :func:`slacbench.eval.pipeline.run_estimator`
scores an estimate against the bound with the states it estimates). With a camera track,
errors over time (convergence, recovery) are against each camera's truth at that frame. A
recording without a fault gets exactly the metrics it got before faults existed.

Every name :func:`score` returns, with its unit, what it needs, its bound and ratio, which
direction is better and its definition, is declared in :mod:`slacbench.eval.metric_catalogue`
(and rendered in the README's metric table); the names of an error's bound and ratio are
looked up there, not derived from the error's name.

:func:`aggregate` summarizes several runs (seeds) of the same estimator and source.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from slacbench.core.errors import InputError
from slacbench.core.models import relative_increments, wrap_angle
from slacbench.eval import cameras as cm
from slacbench.eval import consistency as cs
from slacbench.eval import divergence as dv
from slacbench.eval import metric_catalogue as catalogue
from slacbench.eval import trajectory as tr

if TYPE_CHECKING:
    from slacbench.core.recording import Recording
    from slacbench.estimators.base import Estimate
    from slacbench.eval.bound import CramerRaoBound

FloatArray = NDArray[np.float64]
NAN = float("nan")


class ScoreError(InputError):
    """An estimate that does not fit the recording it is scored against."""


def _rms(values: Iterable[float]) -> float:
    v = np.asarray(list(values), dtype=float)
    return float(np.sqrt(np.mean(v**2))) if v.size else NAN


def _ratio(num: float, den: float) -> float:
    if not (math.isfinite(num) and math.isfinite(den)) or den <= 0:
        return NAN
    return num / den


def bound_key(error_key: str) -> str:
    """Name of the bound belonging to an error metric, e.g. ``camera0_trans_bound_m``."""
    name = catalogue.bound_of(error_key)
    if name is None:
        raise catalogue.MetricCatalogueError(f"metric {error_key!r} has no bound in the catalogue")
    return name


def ratio_key(error_key: str) -> str:
    """Name of the error / bound ratio of an error metric, e.g. ``camera0_trans_err_over_bound``."""
    name = catalogue.ratio_of(error_key)
    if name is None:
        raise catalogue.MetricCatalogueError(f"metric {error_key!r} has no bound in the catalogue")
    return name


def _check_estimate(recording: Recording, estimate: Estimate) -> None:
    t = recording.n_frames
    if np.asarray(estimate.robot).shape != (t, 3):
        raise ScoreError(f"estimate robot has shape {np.asarray(estimate.robot).shape}, "
                         f"the recording needs ({t}, 3)")
    d = recording.camera_dim
    if estimate.cameras is not None and np.asarray(estimate.cameras).shape != (
            t, recording.n_cameras, d):
        raise ScoreError(f"estimate cameras have shape {np.asarray(estimate.cameras).shape}, "
                         f"the recording needs ({t}, {recording.n_cameras}, {d})")
    if estimate.beacons is not None and np.asarray(estimate.beacons).shape != (
            t, recording.n_beacons, 2):
        raise ScoreError(f"estimate beacons have shape {np.asarray(estimate.beacons).shape}, "
                         f"the recording needs ({t}, {recording.n_beacons}, 2)")


def score(
    recording: Recording,
    estimate: Estimate,
    bound: CramerRaoBound | None = None,
    convergence_factor: float = 2.0,
    convergence_trans_m: float | None = None,
    convergence_yaw_deg: float | None = None,
    alignment: tr.Alignment = tr.SE2,
    peak_memory_mb: float = NAN,
    uses: Collection[str] = dv.JUDGED,
) -> dict[str, float]:
    """All metrics of one run; :mod:`slacbench.eval.metric_catalogue` declares every name.

    convergence_factor: threshold as a multiple of each camera's final bound;
    convergence_trans_m / convergence_yaw_deg: absolute thresholds that replace it (the latter
    on the rotation error: a planar camera's yaw, a 6-DOF camera's geodesic angle).
    alignment: how the robot trajectory is aligned for ``robot_*_aligned_*`` (default SE(2),
    least squares; see :class:`slacbench.eval.trajectory.Alignment`). The aligned bound projects
    out the SE(2) gauge only, so ``robot_ate_aligned_over_bound`` is NaN under any other one.
    peak_memory_mb: the run's measured peak memory (MB, :mod:`slacbench.eval.memory`), which
    the estimate does not carry; NaN when not measured. uses: the measurement kinds the
    estimator uses (``Estimator.uses``): only their residuals are judged for ``diverged``
    (:mod:`slacbench.eval.divergence`); by default cameras and ranges.
    """
    if not (math.isfinite(convergence_factor) and convergence_factor > 0):
        raise ScoreError("convergence_factor must be positive")
    _check_estimate(recording, estimate)
    out: dict[str, float] = {}
    gt = recording.ground_truth
    out.update(_robot_metrics(estimate, gt.robot if gt is not None else None, bound, alignment))
    out.update(_camera_metrics(recording, estimate, gt.cameras if gt is not None else None, bound,
                               convergence_factor, convergence_trans_m, convergence_yaw_deg))
    if recording.n_cameras:
        rot_kind = "yaw" if recording.camera_dim == 3 else "rot"
        for aligned, key in (("", "camera_worst_err_over_bound"),
                             ("_aligned", "camera_worst_err_aligned_over_bound")):
            out[key] = worst_ratio([out.get(f"camera{k}_{q}_err{aligned}_over_bound", NAN)
                                    for k in range(recording.n_cameras)
                                    for q in ("trans", rot_kind)])
    faults = fault_truths(recording)
    if faults:
        out.update(_fault_metrics(recording, estimate, bound, convergence_factor, faults))
    out.update(_beacon_metrics(recording, estimate, gt.beacons if gt is not None else None, bound))
    out.update(_calibration_metrics(recording, estimate,
                                    gt.range_calibration if gt is not None else None, bound))
    residual = dv.residual_p75(recording, estimate, uses)
    out["residual_p75"] = residual
    out["diverged"] = float(dv.diverged(residual, estimate))
    out.update(_timing(recording, estimate))
    out["peak_memory_mb"] = float(peak_memory_mb)
    return out


def _robot_metrics(estimate: Estimate, truth: FloatArray | None,
                   bound: CramerRaoBound | None, alignment: tr.Alignment) -> dict[str, float]:
    keys = ("robot_ate_m", "robot_ate_aligned_m", "robot_heading_rmse_deg",
            "robot_heading_rmse_aligned_deg")
    out = dict.fromkeys(keys, NAN)
    out["robot_final_err_m"] = NAN
    out["robot_mean_err_m"] = NAN
    out["nees_robot"] = NAN
    est = np.asarray(estimate.robot, dtype=float)
    if truth is not None and np.all(np.isfinite(est)):
        out["robot_ate_m"] = tr.ate(est, truth)
        out["robot_ate_aligned_m"] = tr.ate(est, truth, alignment)
        out["robot_heading_rmse_deg"] = math.degrees(tr.heading_rmse(est, truth))
        out["robot_heading_rmse_aligned_deg"] = math.degrees(tr.heading_rmse(est, truth, alignment))
        out["robot_final_err_m"] = float(np.hypot(*(est[-1, :2] - truth[-1, :2])))
        out["robot_mean_err_m"] = tr.mean_position_error(est, truth)
        out["nees_robot"] = cs.mean_nees(cs.robot_nees(est, estimate.robot_cov, truth))
    bounds = {"robot_ate_bound_m": NAN, "robot_ate_bound_aligned_m": NAN,
              "robot_heading_bound_deg": NAN, "robot_ate_filter_bound_m": NAN}
    if bound is not None:
        bounds["robot_ate_bound_m"] = bound.robot_ate_m
        bounds["robot_ate_bound_aligned_m"] = bound.robot_ate_aligned_m
        bounds["robot_heading_bound_deg"] = math.degrees(bound.robot_heading_rad)
        f = bound.robot_filter_cov
        bounds["robot_ate_filter_bound_m"] = float(np.sqrt(np.mean(f[:, 0, 0] + f[:, 1, 1])))
    out.update(bounds)
    for key in ("robot_ate_m", "robot_ate_aligned_m", "robot_heading_rmse_deg"):
        out[ratio_key(key)] = _ratio(out[key], bounds[bound_key(key)])
    if alignment != tr.SE2:
        out[ratio_key("robot_ate_aligned_m")] = NAN
    out["robot_ate_over_filter_bound"] = _ratio(out["robot_ate_m"],
                                                bounds["robot_ate_filter_bound_m"])
    return out


#: Camera error kinds (``camera{k}_<kind>``) of every recording with cameras.
_CAMERA_KINDS = ("trans_err_m", "yaw_err_deg", "trans_err_aligned_m", "yaw_err_aligned_deg")
#: Further kinds of a recording of 6-DOF cameras.
_CAMERA6_KINDS = ("rot_err_deg", "roll_err_deg", "pitch_err_deg", "rot_err_aligned_deg",
                  "roll_err_aligned_deg", "pitch_err_aligned_deg")


def _camera_errors(cams: FloatArray, truth: FloatArray, camera_dim: int) -> dict[str, FloatArray]:
    """Final errors ``(n,)`` of each kind of :data:`_CAMERA_KINDS` (and :data:`_CAMERA6_KINDS`)."""
    if camera_dim == 3:
        e = cm.camera_errors(cams, truth)
        return {"trans_err_m": e.trans_m, "yaw_err_deg": e.yaw_deg,
                "trans_err_aligned_m": e.trans_aligned_m, "yaw_err_aligned_deg": e.yaw_aligned_deg}
    e6 = cm.camera6_errors(cams, truth)
    return {"trans_err_m": e6.trans_m, "yaw_err_deg": e6.yaw_deg,
            "trans_err_aligned_m": e6.trans_aligned_m, "yaw_err_aligned_deg": e6.yaw_aligned_deg,
            "rot_err_deg": e6.rot_deg, "roll_err_deg": e6.roll_deg, "pitch_err_deg": e6.pitch_deg,
            "rot_err_aligned_deg": e6.rot_aligned_deg, "roll_err_aligned_deg": e6.roll_aligned_deg,
            "pitch_err_aligned_deg": e6.pitch_aligned_deg}


def _camera_bounds(bound: CramerRaoBound, camera_dim: int) -> dict[str, FloatArray]:
    """Each camera's bound ``(n,)`` of each error kind, in the error's unit."""
    out = {"trans_err_m": bound.camera_trans_m, "yaw_err_deg": bound.camera_yaw_deg,
           "trans_err_aligned_m": bound.camera_trans_aligned_m,
           "yaw_err_aligned_deg": bound.camera_yaw_aligned_deg}
    if camera_dim == 6:
        out |= {"rot_err_deg": bound.camera_rot_deg, "roll_err_deg": bound.camera_roll_deg,
                "pitch_err_deg": bound.camera_pitch_deg,
                "rot_err_aligned_deg": bound.camera_rot_aligned_deg,
                "roll_err_aligned_deg": bound.camera_roll_aligned_deg,
                "pitch_err_aligned_deg": bound.camera_pitch_aligned_deg}
    return out


def _camera_metrics(
    recording: Recording, estimate: Estimate, truth: FloatArray | None,
    bound: CramerRaoBound | None, factor: float, abs_trans: float | None,
    abs_yaw: float | None,
) -> dict[str, float]:
    n = recording.n_cameras
    dim = recording.camera_dim
    kinds = _CAMERA_KINDS + (_CAMERA6_KINDS if dim == 6 else ())
    nees_key = "nees_cameras" if dim == 3 else "nees_cameras6"
    err: dict[str, FloatArray] = {k: np.full(n, np.nan) for k in kinds}
    out: dict[str, float] = {nees_key: NAN, "convergence_update": NAN,
                             "convergence_time_s": NAN, "convergence_update_aligned": NAN}
    cams = None if estimate.cameras is None else np.asarray(estimate.cameras, dtype=float)
    usable = n > 0 and truth is not None and cams is not None and bool(np.all(np.isfinite(cams)))
    if usable:
        assert cams is not None and truth is not None
        err = _camera_errors(cams[-1], truth, dim)
        cov = None if estimate.cameras_cov is None else np.asarray(estimate.cameras_cov)[-1]
        nees = cs.camera_nees if dim == 3 else cs.camera6_nees
        out[nees_key] = cs.mean_nees(nees(cams[-1], cov, truth))
    bnd: dict[str, FloatArray] = {k: np.full(n, np.nan) for k in kinds}
    if bound is not None and n:
        bnd = _camera_bounds(bound, dim)
    for kind in kinds:
        for k in range(n):
            key = f"camera{k}_{kind}"
            out[key] = float(err[kind][k])
            out[bound_key(key)] = float(bnd[kind][k])
            out[ratio_key(key)] = _ratio(out[key], out[bound_key(key)])
        key = f"camera_{kind}"
        out[key] = _rms(err[kind]) if n else NAN
        out[bound_key(key)] = _rms(bnd[kind]) if n else NAN
        out[ratio_key(key)] = _ratio(out[key], out[bound_key(key)])
    if usable:
        assert cams is not None and truth is not None
        out.update(_convergence(recording, cams, truth, bound, factor, abs_trans, abs_yaw))
    return out


def _truth_over_time(recording: Recording, truth: FloatArray) -> FloatArray:
    """Every camera's truth at every frame ``(T, n, d)``: the camera track where known (a camera
    that moved), else the final truth ``(n, d)`` at every frame."""
    gt = recording.ground_truth
    if gt is not None and gt.camera_track is not None:
        return np.asarray(gt.camera_track, dtype=float)
    return np.broadcast_to(truth, (recording.n_frames, *truth.shape))


def _convergence(recording: Recording, cams: FloatArray, truth: FloatArray,
                 bound: CramerRaoBound | None, factor: float, abs_trans: float | None,
                 abs_rot: float | None) -> dict[str, float]:
    """Convergence on every camera's position and rotation errors (yaw for planar cameras,
    the geodesic angle for 6-DOF ones: :func:`slacbench.eval.cameras.errors_over_time`)."""
    n = truth.shape[0]
    out = {"convergence_update": NAN, "convergence_time_s": NAN,
           "convergence_update_aligned": NAN}
    planar = recording.camera_dim == 3
    track = _truth_over_time(recording, truth)
    trans, rot = cm.errors_over_time(cams, track)
    assert rot is not None
    thr_t = (np.full(n, abs_trans) if abs_trans is not None
             else factor * bound.camera_trans_m if bound is not None else None)
    thr_r = (np.full(n, abs_rot) if abs_rot is not None
             else None if bound is None
             else factor * (bound.camera_yaw_deg if planar else bound.camera_rot_deg))
    if thr_t is not None and thr_r is not None:
        k = cm.convergence_update(np.concatenate([trans, rot], axis=1), np.r_[thr_t, thr_r])
        if k is not None:
            out["convergence_update"] = float(k)
            out["convergence_time_s"] = float(recording.timestamps[k] - recording.timestamps[0])
    if bound is not None and n >= 2:
        trans_a, rot_a = cm.errors_over_time(cams, track, aligned=True)
        assert rot_a is not None
        rot_bound = bound.camera_yaw_aligned_deg if planar else bound.camera_rot_aligned_deg
        k = cm.convergence_update(np.concatenate([trans_a, rot_a], axis=1),
                                  np.r_[factor * bound.camera_trans_aligned_m, factor * rot_bound])
        if k is not None:
            out["convergence_update_aligned"] = float(k)
    return out


def fault_truths(recording: Recording) -> frozenset[catalogue.Need]:
    """The faults the recording knows of (keys of
    :data:`slacbench.eval.metric_catalogue.FAULT_TRUTH_NEEDS`): the ground truth's camera
    track, odometry scale and clock offsets, a blob table (people in view: the detection may
    not be the robot) and a kidnap (:func:`kidnap_frames`); empty for a still, clean world."""
    gt = recording.ground_truth
    if gt is None:
        return frozenset()
    truths: tuple[tuple[catalogue.Need, object], ...] = (
        ("camera track", gt.camera_track), ("odometry scale truth", gt.odometry_scale),
        ("clock offset truth", gt.camera_time_offset))
    found = {need for need, value in truths if value is not None}
    if recording.cameras is not None and recording.cameras.blobs is not None:
        found.add("blob table")
    if kidnap_frames(recording).size:
        found.add("kidnap")
    return frozenset(found)


#: A kidnap: in one frame the true pose moves further than the odometry says by at least this
#: (m) and :data:`KIDNAP_STEPS` of the robot's median true step, or turns by this (rad). Far
#: beyond any wheel error or slip (a slip loses at most the frame's own step) and beyond the
#: odometry glitches of real data (Plaza1: up to 1.1 m against a median step of 0.2 m).
KIDNAP_JUMP_M = 0.5
KIDNAP_STEPS = 10.0
KIDNAP_JUMP_RAD = math.radians(45.0)
#: A kidnapped robot has recovered when its position error is back at or below this (m).
ROBOT_RECOVERY_M = 0.5


def kidnap_frames(recording: Recording) -> NDArray[np.int_]:
    """Frames ``(K,)`` at which the true robot pose jumps where the odometry does not (a robot
    carried away): the true increment into the frame differs from the measured one by more
    than :data:`KIDNAP_JUMP_M` and :data:`KIDNAP_STEPS` median true steps in position, or by
    more than :data:`KIDNAP_JUMP_RAD` in heading; empty without a ground-truth trajectory."""
    gt = recording.ground_truth
    if gt is None or gt.robot is None or recording.n_frames < 2:
        return np.zeros(0, dtype=int)
    true_step = relative_increments(np.asarray(gt.robot, dtype=float))
    diff = true_step - np.asarray(recording.odometry, dtype=float)
    typical = float(np.median(np.hypot(true_step[1:, 0], true_step[1:, 1])))
    jump = ((np.hypot(diff[:, 0], diff[:, 1]) > max(KIDNAP_JUMP_M, KIDNAP_STEPS * typical))
            | (np.abs(wrap_angle(diff[:, 2])) > KIDNAP_JUMP_RAD))
    return np.flatnonzero(jump)


def _fault_metrics(recording: Recording, estimate: Estimate, bound: CramerRaoBound | None,
                   factor: float, faults: Collection[catalogue.Need]) -> dict[str, float]:
    """The fault metrics (:data:`slacbench.eval.metric_catalogue.FAULT_CATALOGUE`) of a recording
    holding the fault truths ``faults``."""
    out: dict[str, float] = {}
    gt = recording.ground_truth
    assert gt is not None
    n = recording.n_cameras
    if "camera track" in faults and n:
        assert gt.camera_track is not None
        out.update(_recovery(recording, estimate, np.asarray(gt.camera_track, dtype=float), bound,
                             factor))
    if "odometry scale truth" in faults:
        assert gt.odometry_scale is not None
        err = np.full(2, np.nan)
        if estimate.odometry_scale is not None:
            err = np.asarray(estimate.odometry_scale, dtype=float)[-1] - gt.odometry_scale
        # NaN unless the bound has the scale states (a bound without them knows the scale).
        std = np.full(2, np.nan) if bound is None else bound.odometry_scale_std
        for i, key in enumerate(("odometry_trans_scale_err", "odometry_rot_scale_err")):
            out[key] = float(err[i])
            out[bound_key(key)] = float(std[i])
            out[ratio_key(key)] = _ratio(abs(out[key]), out[bound_key(key)])
    if "clock offset truth" in faults and n:
        assert gt.camera_time_offset is not None
        err_ms = np.full(n, np.nan)
        if estimate.camera_time_offset is not None:
            err_ms = 1000.0 * (np.asarray(estimate.camera_time_offset, dtype=float)[-1]
                               - gt.camera_time_offset)
        std_ms = np.full(n, np.nan) if bound is None else 1000.0 * bound.camera_time_offset_std
        for k in range(n):
            key = f"camera{k}_time_offset_err_ms"
            out[key] = float(err_ms[k])
            out[bound_key(key)] = float(std_ms[k])
            out[ratio_key(key)] = _ratio(abs(out[key]), out[bound_key(key)])
        key = "camera_time_offset_err_ms"
        out[key] = _rms(err_ms)
        out[bound_key(key)] = _rms(std_ms)
        out[ratio_key(key)] = _ratio(out[key], out[bound_key(key)])
    if "kidnap" in faults:
        out.update(_robot_recovery(recording, estimate))
    return out


def _robot_recovery(recording: Recording, estimate: Estimate) -> dict[str, float]:
    """Updates from the last kidnap until the robot's position error stays at or below
    :data:`ROBOT_RECOVERY_M` (the bound is no threshold here: it was linearized as if the
    odometry had measured the jump), and whether it got there."""
    gt = recording.ground_truth
    assert gt is not None and gt.robot is not None
    b = int(kidnap_frames(recording)[-1])
    est = np.asarray(estimate.robot, dtype=float)
    err = np.hypot(*(est[b:, :2] - np.asarray(gt.robot, dtype=float)[b:, :2]).T)
    back = cm.convergence_update(err[:, None], ROBOT_RECOVERY_M)  # NaN errors count as lost
    return {"robot_recovery_updates": NAN if back is None else float(back),
            "robot_recovered": 0.0 if back is None else 1.0}


def worst_ratio(ratios: Iterable[float]) -> float:
    """The largest finite error / bound ratio; NaN when none is finite."""
    r = np.asarray(list(ratios), dtype=float)
    r = r[np.isfinite(r)]
    return float(r.max()) if r.size else NAN


def bump_frames(track: FloatArray) -> NDArray[np.int_]:
    """Each camera's bump frame ``(n,)``: the last frame b where its true pose ``track``
    ``(T, n, d)`` differs from frame b - 1 (the pose it then keeps); -1 for a camera that never
    moved."""
    moved = np.any(track[1:] != track[:-1], axis=2)  # (T-1, n): frame t+1 differs from t
    out = np.full(track.shape[1], -1, dtype=int)
    for k in range(track.shape[1]):
        changes = np.flatnonzero(moved[:, k])
        if changes.size:
            out[k] = int(changes[-1] + 1)
    return out


def _recovery(recording: Recording, estimate: Estimate, track: FloatArray,
              bound: CramerRaoBound | None, factor: float) -> dict[str, float]:
    """Recovery of the bumped cameras: updates from the bump until the position and rotation
    errors against the truth at each frame stay within ``factor`` times the final bound; the
    ``_aligned`` ones with each update's cameras aligned and the aligned bound (the unaligned
    bound is mostly the priors' gauge, often wider than the bump itself)."""
    n = recording.n_cameras
    bumps = bump_frames(track)
    cams = None if estimate.cameras is None else np.asarray(estimate.cameras, dtype=float)
    out: dict[str, float] = {}
    planar = recording.camera_dim == 3
    for aligned in (False, True):
        suffix = "_aligned" if aligned else ""
        updates = np.full(n, np.nan)
        recovered = np.full(n, np.nan)
        if cams is not None and bound is not None and (n >= 2 or not aligned):
            # a camera estimate that went NaN or infinite has lost the camera: not recovered
            recovered[bumps >= 0] = 0.0
            if bool(np.all(np.isfinite(cams))):
                trans, rot = cm.errors_over_time(cams, track, aligned=aligned)
                assert rot is not None
                if aligned:
                    thr_t = bound.camera_trans_aligned_m
                    thr_r = bound.camera_yaw_aligned_deg if planar else bound.camera_rot_aligned_deg
                else:
                    thr_t = bound.camera_trans_m
                    thr_r = bound.camera_yaw_deg if planar else bound.camera_rot_deg
                for c in np.flatnonzero(bumps >= 0):
                    b = int(bumps[c])
                    after = np.stack([trans[b:, c], rot[b:, c]], axis=1)
                    back = cm.convergence_update(after, factor * np.r_[thr_t[c], thr_r[c]])
                    if back is not None:
                        updates[c] = float(back)
                        recovered[c] = 1.0
        for k in range(n):
            out[f"camera{k}_recovery_updates{suffix}"] = float(updates[k])
            out[f"camera{k}_recovered{suffix}"] = float(recovered[k])
        bumped = bumps >= 0
        out[f"camera_recovery_updates{suffix}"] = (
            float(updates[bumped].max())
            if bumped.any() and np.all(np.isfinite(updates[bumped])) else NAN)
        out[f"camera_recovered{suffix}"] = (
            float(np.all(recovered[bumped] == 1.0))
            if bumped.any() and np.all(np.isfinite(recovered[bumped])) else NAN)
    return out


def _beacon_metrics(recording: Recording, estimate: Estimate, truth: FloatArray | None,
                    bound: CramerRaoBound | None) -> dict[str, float]:
    m = recording.n_beacons
    if m == 0:
        return {}
    kinds = ("trans_err_m", "trans_err_aligned_m")
    err: dict[str, FloatArray] = {k: np.full(m, np.nan) for k in kinds}
    out: dict[str, float] = {"nees_beacons": NAN}
    est = None if estimate.beacons is None else np.asarray(estimate.beacons, dtype=float)
    if truth is not None and est is not None and np.all(np.isfinite(est[-1])):
        e = cm.beacon_errors(est[-1], truth)
        err = {"trans_err_m": e.trans_m, "trans_err_aligned_m": e.trans_aligned_m}
        cov = None if estimate.beacons_cov is None else np.asarray(estimate.beacons_cov)[-1]
        out["nees_beacons"] = cs.mean_nees(cs.beacon_nees(est[-1], cov, truth))
    bnd: dict[str, FloatArray] = {k: np.full(m, np.nan) for k in kinds}
    if bound is not None:
        bnd = {"trans_err_m": bound.beacon_trans_m,
               "trans_err_aligned_m": bound.beacon_trans_aligned_m}
    for kind in kinds:
        for k in range(m):
            key = f"beacon{k}_{kind}"
            out[key] = float(err[kind][k])
            out[bound_key(key)] = float(bnd[kind][k])
            out[ratio_key(key)] = _ratio(out[key], out[bound_key(key)])
        key = f"beacon_{kind}"
        out[key] = _rms(err[kind])
        out[bound_key(key)] = _rms(bnd[kind])
        out[ratio_key(key)] = _ratio(out[key], out[bound_key(key)])
    return out


def _calibration_metrics(recording: Recording, estimate: Estimate, truth: FloatArray | None,
                         bound: CramerRaoBound | None) -> dict[str, float]:
    groups = recording.prior.range_calibration_mean.shape[0]
    out: dict[str, float] = {}
    est = (None if estimate.range_calibration is None
           else np.asarray(estimate.range_calibration, dtype=float)[-1])
    for g in range(groups):
        for i, key in enumerate((f"calibration{g}_scale_err", f"calibration{g}_offset_err_m")):
            value = NAN
            if truth is not None and est is not None and est.shape[0] == groups:
                value = float(abs(est[g, i] - truth[g, i]))
            b = NAN
            if bound is not None and bound.calibration_cov.shape[0] == groups:
                b = float(np.sqrt(bound.calibration_cov[g, i, i]))
            out[key] = value
            out[bound_key(key)] = b
            out[ratio_key(key)] = _ratio(value, b)
    return out


def _timing(recording: Recording, estimate: Estimate) -> dict[str, float]:
    sec = np.asarray(estimate.update_seconds, dtype=float)
    total = float(sec.sum())
    duration = float(recording.timestamps[-1] - recording.timestamps[0])
    return {"ms_per_update": float(1000.0 * np.median(sec)) if sec.size else NAN,
            "slowest_update_ms": float(1000.0 * sec.max()) if sec.size else NAN,
            "realtime_factor": duration / total if total > 0 else NAN}


# ----------------------------------------------------------------------------------------------
# Several seeds
# ----------------------------------------------------------------------------------------------


def aggregate(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Summary of several runs (e.g. seeds) of one estimator on one source.

    For every metric key: ``<key>_mean`` and ``<key>_median`` over the runs where it is finite.
    For every final error that has a bound in the catalogue and its ratio in the rows (e.g.
    ``camera0_trans_err_m``): ``camera0_trans_err_rms_m`` = sqrt(mean over runs of error^2)
    and ``camera0_trans_err_rms_over_bound`` = that / sqrt(mean over runs of bound^2) (names
    from :func:`slacbench.eval.metric_catalogue.seed_rms_of`) -- the "RMSE over the
    seeds of the final error / bound" of the targets (the bound differs slightly between
    seeds because the detection pattern does). Runs where either value is NaN are left out
    of that pair. ``n_runs`` counts the rows. Values may be floats or numeric strings (as in
    a results CSV); non-numeric columns are ignored.

    A diverged run (``diverged`` 1, :mod:`slacbench.eval.divergence`) is never averaged with
    the others: every statistic is over the runs that did not diverge, and ``n_diverged``
    counts those left out (``diverged_mean`` is over all runs: the share that diverged).
    """
    diverged = [r for r in rows if _as_float(r.get("diverged")) > 0]
    out: dict[str, float] = {"n_runs": float(len(rows)), "n_diverged": float(len(diverged))}
    share = (float(np.mean([_as_float(r.get("diverged")) > 0 for r in rows]))
             if any("diverged" in r for r in rows) else None)
    rows = [r for r in rows if not _as_float(r.get("diverged")) > 0]
    keys: list[str] = []
    for r in rows:
        keys.extend(k for k in r if k not in keys)
    # Results tables also carry text columns (status, config); only numeric ones are summarized.
    keys = [k for k in keys if all(_is_number(r[k]) for r in rows if r.get(k) is not None)]
    for key in keys:
        vals = np.array([_as_float(r.get(key)) for r in rows], dtype=float)
        finite = vals[np.isfinite(vals)]
        out[f"{key}_mean"] = float(finite.mean()) if finite.size else NAN
        out[f"{key}_median"] = float(np.median(finite)) if finite.size else NAN
    for key in keys:
        spec = catalogue.find(key)
        if spec is None or spec.bound is None or ratio_key(key) not in keys:
            continue
        err = np.array([_as_float(r.get(key)) for r in rows], dtype=float)
        bnd = np.array([_as_float(r.get(bound_key(key))) for r in rows], dtype=float)
        ok = np.isfinite(err) & np.isfinite(bnd)
        rms = float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else NAN
        rms_bound = float(np.sqrt(np.mean(bnd[ok] ** 2))) if ok.any() else NAN
        names = catalogue.seed_rms_of(key)
        assert names is not None  # every error with a bound has them
        rms_name, rms_ratio_name = names
        out[rms_name] = rms
        out[rms_ratio_name] = _ratio(rms, rms_bound)
    if share is not None:
        out["diverged_mean"] = share
    return out


def _is_number(v: object) -> bool:
    if isinstance(v, bool):
        return False
    try:
        float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False
    return True


def _as_float(v: object) -> float:
    if v is None:
        return NAN
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return NAN
