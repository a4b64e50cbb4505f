"""``python -m slacbench.eval.experiments.fault_targets``: the faults' accuracy targets over seeds.

For each scenario, estimator and fault, runs the estimator (with that fault's settings:
:data:`FAULT_SETTINGS`, plus any ``--set ESTIMATOR:key=value``) on the faulted recording and,
where a target compares with it, on the same seed's recording without the fault (same
settings), for every seed; scores each run against the Cramér-Rao bound (which includes the
wheel-scale and clock-offset states when the estimate has them) and prints one row per target:

- people (20 % false detections): the worst camera's closeness to the bound
  (:func:`slacbench.eval.closeness.closeness`: the largest over cameras of the RMS over the
  seeds of its gauge-aligned error / bound, position and yaw -- rotation for 6-DOF cameras);
- bump (10 cm, 5 deg at 20 s): the share of seeds whose bumped camera is back within twice
  its aligned bound for good, and the median number of updates that took; the worst ratio of
  another camera's aligned RMSE to the same camera's without the bump;
- wheels (2 % scale, 1 % wheelbase): the worst camera's aligned RMSE over the seeds against
  the run without the wheel error; the RMS over seeds of the translation / rotation scale error;
- clocks (100 ms offset): the RMS over seeds and cameras of the offset error (ms); the worst
  camera's aligned RMSE against the run without the offset.

Runs that diverge (:mod:`slacbench.eval.divergence`) are counted and left out of the RMSEs, as
everywhere in the harness. ``--json PATH`` writes the rows.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from slacbench.core.errors import InputError
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.registry import create
from slacbench.eval.closeness import closeness
from slacbench.eval.pipeline import run_estimator
from slacbench.eval.score import aggregate

#: The scenario edits of each fault, as the issue states them.
FAULTS: dict[str, dict[str, Any]] = {
    "people": {"people.count": 1, "people.visit_s": 2.0},
    "bump": {"bump.camera": 1, "bump.time_s": 20.0, "bump.translation_m": 0.10,
             "bump.rotation_deg": 5.0},
    "wheels": {"wheels.scale_error": 0.02, "wheels.wheelbase_error": 0.01},
    "clocks": {"clocks.offset_s": 0.1},
}

#: The ``[people] presence`` that gives 20 % false detections (README, Faults, measured over
#: seeds 0-9 with ``datasets/simulator.py: false_detection_rate``).
PEOPLE_PRESENCE = {"paper-3cam": 0.18, "hall-5cam": 0.25}

#: The settings each estimator runs a fault with (README, Faults: what each setting does).
_SMOOTHER = {"gate_chi2": "13.8", "robust": "cauchy"}
_EKF = {"iterations": "5", "gate_chi2": "13.8"}
FAULT_SETTINGS: dict[str, dict[str, dict[str, str]]] = {
    "people": {"gtsam-batch": _SMOOTHER, "gtsam-isam2": _SMOOTHER, "ekf": _EKF,
               "rbpf": {"outlier_probability": "0.2"}, "sir": {"outlier_probability": "0.2"}},
    "bump": {**{s: {**_SMOOTHER, "change_detection": "true"} for s in ("gtsam-batch",
                                                                       "gtsam-isam2")},
             "ekf": {**_EKF, "change_detection": "true"},
             "rbpf": {"change_detection": "true"}, "sir": {"change_detection": "true"}},
    "wheels": {"gtsam-batch": {"calibrate_odometry": "true"},
               "gtsam-isam2": {"calibrate_odometry": "true"},
               "ekf": {**_EKF, "calibrate_odometry": "true"},
               "rbpf": {"calibrate_odometry": "true"}, "sir": {"calibrate_odometry": "true"}},
    "clocks": {"gtsam-batch": {"estimate_time_offset": "true"},
               "gtsam-isam2": {"estimate_time_offset": "true"},
               "ekf": {**_EKF, "estimate_time_offset": "true"},
               "rbpf": {"estimate_time_offset": "true"}, "sir": {"estimate_time_offset": "true"}},
}

#: Targets of the issue: (fault, quantity, limit, how it is compared).
BUMP_RECOVERY_UPDATES = 50
PEOPLE_SMOOTHER_LIMIT = 1.3
PEOPLE_FILTER_LIMIT = 2.0
BUMP_OTHERS_LIMIT = 1.2
WHEELS_CAMERA_LIMIT = 1.1
WHEELS_SCALE_LIMIT = 0.002
CLOCKS_OFFSET_LIMIT_MS = 10.0
CLOCKS_CAMERA_LIMIT = 1.2

SMOOTHERS = ("gtsam-batch", "gtsam-isam2")


@dataclass(frozen=True)
class TargetRow:
    """One measured target: what, the value, the limit, and whether it is met."""

    scenario: str
    estimator: str
    fault: str
    quantity: str
    value: float
    limit: float
    runs: int
    diverged: int

    @property
    def met(self) -> bool:
        return bool(np.isfinite(self.value) and self.value <= self.limit)


def _camera_rmse(agg: Mapping[str, float], k: int) -> tuple[float, float]:
    """Camera k's aligned position and angle RMSE over the seeds (m, deg)."""
    angle = agg.get(f"camera{k}_rot_err_aligned_rms_deg",
                    agg.get(f"camera{k}_yaw_err_aligned_rms_deg", math.nan))
    return agg.get(f"camera{k}_trans_err_aligned_rms_m", math.nan), angle


def _worst_against(fault: Mapping[str, float], clean: Mapping[str, float], n_cameras: int,
                   skip: Sequence[int] = ()) -> float:
    """Largest over cameras (but ``skip``) of the faulted run's aligned RMSE over the clean one's."""
    ratios = []
    for k in range(n_cameras):
        if k in skip:
            continue
        for f, c in zip(_camera_rmse(fault, k), _camera_rmse(clean, k), strict=True):
            if np.isfinite(f) and np.isfinite(c) and c > 0:
                ratios.append(f / c)
    return max(ratios) if ratios else math.nan


def _rows(spec: SourceSpec, estimator: str, overrides: Mapping[str, str],
          seeds: Sequence[int]) -> list[dict[str, float]]:
    out = []
    for seed in seeds:
        rec = spec.load(seed)
        record = run_estimator(create(estimator, dict(overrides)), rec, seed, spec)
        metrics = dict(record.metrics)
        metrics["n_cameras"] = float(rec.n_cameras)
        out.append(metrics)
        ratio = metrics.get("camera_worst_err_aligned_over_bound",
                            metrics.get("camera_trans_err_aligned_over_bound", math.nan))
        print(f"  {spec.label} {estimator} seed {seed}: aligned camera error / bound "
              f"{ratio:.2f}{' (diverged)' if metrics.get('diverged', 0) > 0 else ''}",
              file=sys.stderr, flush=True)
    return out


def _spec(scenario: str, edits: Mapping[str, Any], duration: float | None, label: str
          ) -> SourceSpec:
    edit = dict(edits)
    if duration is not None:
        edit["robot.duration"] = duration
    return SourceSpec(scenario, label=label, scenario_set=tuple(edit.items()))


def measure(scenario: str, estimator: str, fault: str, seeds: Sequence[int],
            extra: Mapping[str, str], duration: float | None = None) -> list[TargetRow]:
    """The target rows of one fault for one estimator on one scenario."""
    edits = dict(FAULTS[fault])
    if fault == "people":
        if scenario not in PEOPLE_PRESENCE:
            raise InputError(f"no [people] presence is known to give 20 % false detections "
                             f"on {scenario!r}; known: {', '.join(PEOPLE_PRESENCE)}")
        edits["people.presence"] = PEOPLE_PRESENCE[scenario]
    overrides = {**FAULT_SETTINGS[fault].get(estimator, {}), **extra}
    faulted = _rows(_spec(scenario, edits, duration, f"{scenario}+{fault}"), estimator,
                    overrides, seeds)
    agg = aggregate(faulted)
    n_cam = int(faulted[0]["n_cameras"])
    runs, div = len(faulted), int(agg["n_diverged"])

    def row(quantity: str, value: float, limit: float) -> TargetRow:
        return TargetRow(scenario, estimator, fault, quantity, value, limit, runs, div)

    if fault == "people":
        limit = PEOPLE_SMOOTHER_LIMIT if estimator in SMOOTHERS else PEOPLE_FILTER_LIMIT
        return [row("worst camera: RMS over seeds of aligned error / bound",
                    closeness(pd.DataFrame(faulted)).worst, limit)]
    clean = aggregate(_rows(_spec(scenario, {}, duration, scenario), estimator, overrides,
                            seeds))
    if fault == "bump":
        bumped = int(edits["bump.camera"])
        updates = np.array([r.get(f"camera{bumped}_recovery_updates_aligned", math.nan)
                            for r in faulted if not r.get("diverged", 0) > 0])
        within = np.isfinite(updates) & (updates <= BUMP_RECOVERY_UPDATES)
        median = float(np.median(updates[np.isfinite(updates)])) if np.isfinite(updates).any() \
            else math.nan
        return [row(f"seeds not recovered within {BUMP_RECOVERY_UPDATES} updates (share)",
                    1.0 - float(within.mean()) if updates.size else math.nan, 0.0),
                row("bumped camera: median updates to recover", median,
                    float(BUMP_RECOVERY_UPDATES)),
                row("other cameras: aligned RMSE / without the bump",
                    _worst_against(agg, clean, n_cam, skip=[bumped]), BUMP_OTHERS_LIMIT)]
    if fault == "wheels":
        return [row("worst camera aligned RMSE / without the wheel error",
                    _worst_against(agg, clean, n_cam), WHEELS_CAMERA_LIMIT),
                row("translation scale error (RMS)", _rms_of(faulted, "odometry_trans_scale_err"),
                    WHEELS_SCALE_LIMIT),
                row("rotation scale error (RMS)", _rms_of(faulted, "odometry_rot_scale_err"),
                    WHEELS_SCALE_LIMIT)]
    return [row("clock offset error, ms (RMS)", _rms_of(faulted, "camera_time_offset_err_ms"),
                CLOCKS_OFFSET_LIMIT_MS),
            row("worst camera aligned RMSE / without the offset",
                _worst_against(agg, clean, n_cam), CLOCKS_CAMERA_LIMIT)]


def _rms_of(rows: Sequence[Mapping[str, float]], key: str) -> float:
    vals = np.array([r.get(key, math.nan) for r in rows if not r.get("diverged", 0) > 0])
    vals = vals[np.isfinite(vals)]
    return float(np.sqrt(np.mean(vals**2))) if vals.size else math.nan


def table(rows: Sequence[TargetRow]) -> str:
    """Markdown table of the measured targets."""
    lines = ["| scenario | estimator | fault | quantity | measured | target | met | diverged |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        value = "all diverged" if r.diverged == r.runs else f"{r.value:.4g}"
        lines.append(f"| {r.scenario} | {r.estimator} | {r.fault} | {r.quantity} "
                     f"| {value} | <= {r.limit:g} | {'yes' if r.met else 'no'} "
                     f"| {r.diverged} of {r.runs} |")
    return "\n".join(lines)


def _parse_sets(values: Sequence[str]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for text in values:
        name, sep, rest = text.partition(":")
        key, eq, value = rest.partition("=")
        if not sep or not eq or not key.strip():
            raise InputError(f"--set must be ESTIMATOR:key=value, got {text!r}")
        out.setdefault(name.strip(), {})[key.strip()] = value.strip()
    return out


def _seeds(text: str) -> list[int]:
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            return list(range(lo, hi + 1))
        return [int(v) for v in text.split(",")]
    except ValueError:
        raise InputError(f"--seeds must be like 0-9 or 0,3,5, got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--scenarios", default="paper-3cam,hall-5cam")
    parser.add_argument("--estimators", default="gtsam-batch,gtsam-isam2,ekf,rbpf,sir")
    parser.add_argument("--faults", default=",".join(FAULTS))
    parser.add_argument("--seeds", default="0-9")
    parser.add_argument("--duration", type=float, default=None,
                        help="drive length (s; default: the scenario's)")
    parser.add_argument("--set", action="append", default=[], metavar="ESTIMATOR:KEY=VALUE")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    try:
        extra = _parse_sets(args.set)
        seeds = _seeds(args.seeds)
        faults = [f.strip() for f in args.faults.split(",") if f.strip()]
        unknown = [f for f in faults if f not in FAULTS]
        if unknown:
            raise InputError(f"--faults: unknown {', '.join(unknown)}; known: "
                             f"{', '.join(FAULTS)}")
        rows: list[TargetRow] = []
        for scenario in args.scenarios.split(","):
            for estimator in args.estimators.split(","):
                for fault in faults:
                    rows.extend(measure(scenario.strip(), estimator.strip(), fault, seeds,
                                        extra.get(estimator.strip(), {}), args.duration))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(table(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump([{**r.__dict__, "met": r.met} for r in rows], fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
