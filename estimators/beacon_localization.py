"""Known-beacon localization: the reference for range-beacon SLAC, as map-based MCL is for cameras.

The beacons' surveyed positions (the recording's ground-truth beacons, e.g. Plaza's ``TL``
table) are taken as known; only the robot pose and the range calibration (scale, offset per
calibration group) are estimated. An extended Kalman filter over
``[x m, y m, yaw rad, scale_1, offset_1 m, ..., scale_g, offset_g m]`` predicts with the odometry
model and updates with every range, one at a time, through the shared range model
(:func:`slacbench.core.models.predict_range` and its Jacobians). A range whose normalized
innovation exceeds ``gate_chi2`` is skipped; the mean normalized innovation squared of the
accepted ones (``range_nis_mean``, about 1 for a consistent filter) is a diagnostic. With
``smooth=True`` a Rauch-Tung-Striebel backward pass turns the filtered trajectory into the
smoothed one.

What it needs from a recording: odometry, ranges, and surveyed beacon positions; without them
:meth:`BeaconLocalizationEstimator.supports` says why it cannot run. It uses no ground truth of
the robot beyond the recording's prior.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from slacbench.core.models import (
    motion_jacobians,
    motion_predict,
    odometry_covariance,
    predict_range,
    range_jacobians,
    wrap_angle,
)
from slacbench.core.recording import Recording
from slacbench.core.settings import setting
from slacbench.estimators.base import (
    Estimate,
    EstimatorConfig,
    OnlineEstimator,
    Snapshot,
    UnsupportedRecordingError,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BeaconLocalizationConfig(EstimatorConfig):
    """Settings of :class:`BeaconLocalizationEstimator`, each declared with its unit, bounds
    and doc."""

    gate_chi2: float = setting(
        16.0, unit="1", low=0, low_open=True,
        doc="reject a range whose squared normalized innovation exceeds this (1 dof)")
    estimate_calibration: bool = setting(
        True, doc="estimate the range scale and offset (else the prior mean, fixed)")
    calibration_process_std: float = setting(
        0.0, unit="1, m", low=0,
        doc="random-walk std per frame on (scale, offset m); 0 for constants")
    smooth: bool = setting(False, doc="run a Rauch-Tung-Striebel pass after filtering")
    sigma_scale: float = setting(1.0, unit="1", low=0, low_open=True,
                                 doc="multiplies the recording's range std")


@dataclass
class _State:
    x: FloatArray
    P: FloatArray
    recording: Recording
    beacons: FloatArray
    accepted: int = 0
    rejected: int = 0
    nis_sum: float = 0.0
    # The last prediction (mean, covariance, transition Jacobian), kept for the smoother.
    x_pred: FloatArray | None = None
    P_pred: FloatArray | None = None
    F: FloatArray | None = None
    # With smooth=True, the state after the previous frame: the chain the backward pass walks.
    previous: _State | None = None


class BeaconLocalizationEstimator(OnlineEstimator[BeaconLocalizationConfig, _State]):
    """EKF localization against surveyed beacons, estimating the range calibration."""

    name = "beacon-localization"
    config_type = BeaconLocalizationConfig
    # The surveyed beacon positions are information the SLAC bound does not have.
    uses = ("odometry", "ranges", "surveyed_beacons")

    def supports(self, recording: Recording) -> str | None:
        reason = super().supports(recording)
        if reason is not None:
            return reason
        if recording.ranges is None or recording.ranges.value.size == 0:
            return "beacon-localization needs range measurements"
        gt = recording.ground_truth
        if gt is None or gt.beacons is None:
            return "beacon-localization needs the beacons' surveyed positions"
        return None

    # -- layout ---------------------------------------------------------------------------------

    def _groups(self, recording: Recording) -> int:
        assert recording.ranges is not None
        return recording.ranges.calibration_groups if self.config.estimate_calibration else 0

    def _calibration(self, state: _State, beacon: int) -> FloatArray:
        rec = state.recording
        groups = self._groups(rec)
        if groups == 0:
            prior = rec.prior.range_calibration_mean
            if prior.shape[0] == 0:
                return np.array([1.0, 0.0])
            return np.array(prior[0 if prior.shape[0] == 1 else beacon])
        g = 0 if groups == 1 else beacon
        return state.x[3 + 2 * g:5 + 2 * g]

    # -- filter ---------------------------------------------------------------------------------

    def initialize(self, recording: Recording, rng: np.random.Generator) -> _State:
        reason = self.supports(recording)
        if reason is not None:
            raise UnsupportedRecordingError(reason)
        groups = self._groups(recording)
        dim = 3 + 2 * groups
        x = np.zeros(dim)
        P = np.zeros((dim, dim))
        x[:3] = recording.prior.robot_mean
        P[:3, :3] = recording.prior.robot_cov
        for g in range(groups):
            sl = slice(3 + 2 * g, 5 + 2 * g)
            x[sl] = recording.prior.range_calibration_mean[g]
            P[sl, sl] = recording.prior.range_calibration_cov[g]
        assert recording.ground_truth is not None and recording.ground_truth.beacons is not None
        state = _State(x, P, recording, np.array(recording.ground_truth.beacons))
        new = self._update(state, 0)
        new.x_pred, new.P_pred, new.F = x.copy(), P.copy(), np.eye(dim)
        return new

    def step(self, state: _State, k: int, recording: Recording,
             rng: np.random.Generator) -> _State:
        u = recording.odometry[k]
        x = state.x.copy()
        dim = x.shape[0]
        j_x, j_u = motion_jacobians(x[None, :3], u[None])
        F = np.eye(dim)
        F[:3, :3] = j_x[0]
        Q = np.zeros((dim, dim))
        Q[:3, :3] = j_u[0] @ odometry_covariance(u, recording.odometry_noise) @ j_u[0].T
        if dim > 3 and self.config.calibration_process_std > 0:
            Q[3:, 3:] = np.eye(dim - 3) * self.config.calibration_process_std**2
        x[:3] = motion_predict(x[None, :3], u)[0]
        P = F @ state.P @ F.T + Q
        P = 0.5 * (P + P.T)
        pred = _State(x, P, recording, state.beacons, state.accepted, state.rejected,
                      state.nis_sum)
        new = self._update(pred, k)
        new.x_pred, new.P_pred, new.F = x, P, F
        new.previous = state if self.config.smooth else None
        return new

    def _update(self, state: _State, k: int) -> _State:
        rm = state.recording.ranges
        assert rm is not None
        x, P = state.x.copy(), state.P.copy()
        accepted, rejected, nis_sum = state.accepted, state.rejected, state.nis_sum
        sigma = rm.sigma * self.config.sigma_scale
        groups = self._groups(state.recording)
        sl = rm.at_frame(k)
        for j, value in zip(rm.beacon[sl].tolist(), rm.value[sl].tolist(), strict=True):
            tmp = _State(x, P, state.recording, state.beacons)
            cal = self._calibration(tmp, j)
            predicted = float(predict_range(x[None, :3], state.beacons[j], cal, rm.antenna)[0])
            j_r, _, j_cal = range_jacobians(x[None, :3], state.beacons[j], cal, rm.antenna)
            H = np.zeros(x.shape[0])
            H[:3] = j_r[0]
            if groups:
                g = 0 if groups == 1 else j
                H[3 + 2 * g:5 + 2 * g] = j_cal[0]
            innov = value - predicted
            S = float(H @ P @ H) + sigma**2
            nis = innov**2 / S
            if nis > self.config.gate_chi2:
                rejected += 1
                continue
            nis_sum += nis
            K = P @ H / S
            x = x + K * innov
            x[2] = float(wrap_angle(x[2]))
            # Joseph form keeps P symmetric positive definite over thousands of updates.
            A = np.eye(x.shape[0]) - np.outer(K, H)
            P = A @ P @ A.T + np.outer(K, K) * sigma**2
            accepted += 1
        return _State(x, 0.5 * (P + P.T), state.recording, state.beacons, accepted, rejected,
                      nis_sum)

    def snapshot(self, state: _State) -> Snapshot:
        rec = state.recording
        groups = self._groups(rec)
        cal: FloatArray | None = None
        if groups:
            cal = state.x[3:].reshape(groups, 2).copy()
        elif rec.prior.range_calibration_mean.shape[0]:
            cal = np.array(rec.prior.range_calibration_mean)
        return Snapshot(robot=state.x[:3].copy(), robot_cov=state.P[:3, :3].copy(),
                        beacons=state.beacons.copy(),
                        beacons_cov=np.zeros((state.beacons.shape[0], 2, 2)),
                        range_calibration=cal,
                        diagnostics={"ranges_accepted": float(state.accepted),
                                     "ranges_rejected": float(state.rejected),
                                     "range_nis_mean": state.nis_sum / max(state.accepted, 1)})

    # -- smoothing ------------------------------------------------------------------------------

    def finalize(self, state: _State, estimate: Estimate, recording: Recording) -> Estimate:
        """With ``smooth``, the Rauch-Tung-Striebel pass: the robot trajectory, its covariance
        and the range calibration become the smoothed ones (diagnostics stay the filter's)."""
        if not self.config.smooth:
            return estimate
        chain: list[_State] = []
        node: _State | None = state
        while node is not None:
            chain.append(node)
            node = node.previous
        history = []
        for st in reversed(chain):
            assert st.x_pred is not None and st.P_pred is not None and st.F is not None
            history.append((st.x_pred, st.P_pred, st.x, st.P, st.F))
        xs, Ps = rts_smooth(history)
        robot = np.stack([x[:3] for x in xs])
        robot_cov = np.stack([P[:3, :3] for P in Ps])
        groups = self._groups(recording)
        calibration = (np.stack([x[3:].reshape(groups, 2) for x in xs]) if groups
                       else estimate.range_calibration)
        return dataclasses.replace(estimate, robot=robot, robot_cov=robot_cov,
                                   range_calibration=calibration)


def rts_smooth(history: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]]
               ) -> tuple[list[FloatArray], list[FloatArray]]:
    """Rauch-Tung-Striebel smoother over per-frame (x_pred, P_pred, x_filt, P_filt, F) tuples,
    where F maps frame k-1's state to frame k's prediction. Returns smoothed means and covs."""
    n = len(history)
    xs = [history[-1][2].copy()]
    Ps = [history[-1][3].copy()]
    for k in range(n - 2, -1, -1):
        _, _, xf, Pf, _ = history[k]
        xp, Pp, _, _, F = history[k + 1]
        # Smoother gain C = Pf F^T Pp^-1, via a solve (Pp is symmetric positive definite).
        C = np.linalg.solve(Pp, F @ Pf).T
        dx = xs[-1] - xp
        dx[2] = float(wrap_angle(dx[2]))
        x = xf + C @ dx
        x[2] = float(wrap_angle(x[2]))
        P = Pf + C @ (Ps[-1] - Pp) @ C.T
        xs.append(x)
        Ps.append(0.5 * (P + P.T))
    return xs[::-1], Ps[::-1]
