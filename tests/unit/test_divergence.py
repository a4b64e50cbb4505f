"""Divergence: the residual statistic of an estimate against its own measurements, the
``diverged`` flag it sets (fed a deliberately diverged estimate), and how tables, sweep
summaries, ``slac run`` and ``slac regress`` keep diverged runs apart from good ones."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from functools import cache

import numpy as np
import pandas as pd
import pytest

from slacbench.core import models
from slacbench.core.recording import Recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators.base import Estimate
from slacbench.eval import divergence as dv
from slacbench.eval.commands.run import divergence_warning
from slacbench.eval.orchestration import SweepSummary
from slacbench.eval.regress import Baseline, BaselineEntry, _unflagged_divergences, compare
from slacbench.eval.report import Column, comparison_table, divergence_note
from slacbench.eval.score import aggregate, score
from slacbench.eval.store import Tally


@cache
def _recording(name: str, duration: float = 20.0) -> Recording:
    sc = load_scenario(name)
    return simulate(replace(sc, robot=replace(sc.robot, duration=duration)), seed=3)


def _truth_estimate(rec: Recording) -> Estimate:
    """The ground truth as an estimate: what a perfect estimator reports."""
    gt = rec.ground_truth
    assert gt is not None
    t = rec.n_frames

    def per_frame(a: np.ndarray | None) -> np.ndarray | None:
        return None if a is None or a.size == 0 else np.broadcast_to(a, (t, *a.shape)).copy()

    return Estimate(timestamps=rec.timestamps, robot=np.array(gt.robot),
                    update_seconds=np.full(t, 1e-3),
                    cameras=per_frame(gt.cameras) if rec.n_cameras else None,
                    beacons=per_frame(gt.beacons) if rec.n_beacons else None,
                    range_calibration=per_frame(gt.range_calibration))


def _diverged_cameras(est: Estimate) -> Estimate:
    """Every camera 4 m away and turned by 40 deg: a run that lost its map."""
    assert est.cameras is not None
    cams = est.cameras.copy()
    cams[..., :2] += [4.0, -3.0]
    cams[..., 2] = models.wrap_angle(cams[..., 2] + np.radians(40.0))
    return replace(est, cameras=cams)


def test_a_consistent_estimate_has_residuals_of_about_one_sigma() -> None:
    for name in ("tiny-2cam", "beacons-4"):
        rec = _recording(name)
        est = _truth_estimate(rec)
        r = dv.residual_p75(rec, est)
        # the truth's residuals are the noise itself: chi(2) for pixels, chi(1) for ranges
        # (beacons-4's ranges read 5 % long, which the true calibration explains)
        expected = 1.67 if rec.n_cameras else 1.15
        assert r == pytest.approx(expected, rel=0.2), name
        assert not dv.diverged(r, est)


def test_a_deliberately_diverged_estimate_is_flagged_in_the_metrics() -> None:
    rec = _recording("tiny-2cam")
    good = score(rec, _truth_estimate(rec))
    bad = score(rec, _diverged_cameras(_truth_estimate(rec)))
    assert good["diverged"] == 0.0 and good["residual_p75"] < 3.0
    assert bad["diverged"] == 1.0 and bad["residual_p75"] > 10 * dv.DIVERGED_RESIDUAL
    # the errors are still reported; it is the tables that keep the run apart
    assert bad["camera_trans_err_m"] == pytest.approx(5.0, abs=0.01)


def test_beacons_that_left_their_ranges_are_flagged() -> None:
    rec = _recording("beacons-4")
    est = _truth_estimate(rec)
    assert est.beacons is not None
    moved = replace(est, beacons=est.beacons + [6.0, 0.0])
    assert score(rec, moved)["diverged"] == 1.0
    # only ranges: the statistic of the true beacons is the range noise's
    assert dv.range_residuals(rec, est).shape == (rec.ranges.value.size,)  # type: ignore[union-attr]


def test_a_nan_estimate_is_diverged_and_a_judged_nothing_is_not() -> None:
    rec = _recording("tiny-2cam")
    est = _truth_estimate(rec)
    robot = est.robot.copy()
    robot[-5:] = np.nan
    lost = replace(est, robot=robot)
    metrics = score(rec, lost)
    assert metrics["diverged"] == 1.0 and math.isnan(metrics["residual_p75"])
    assert "NaN" in divergence_warning(metrics)
    # dead reckoning leaves the cameras at their priors without using them: nothing to judge
    priors = replace(est, cameras=np.broadcast_to(rec.prior.camera_mean,
                                                  est.cameras.shape).copy())  # type: ignore[union-attr]
    m = score(rec, priors, uses=("odometry",))
    assert math.isnan(m["residual_p75"]) and m["diverged"] == 0.0


def test_the_residual_is_the_mahalanobis_norm_of_the_shared_projection() -> None:
    rec = _recording("tiny-2cam")
    rig = rec.cameras
    assert rig is not None
    est = _diverged_cameras(_truth_estimate(rec))
    assert est.cameras is not None
    got = dv.camera_residuals(rec, est)
    want = []
    for i in range(rig.n):
        info = np.linalg.inv(rig.pixel_cov[i])
        for k in np.flatnonzero(rig.detected[:, i]):
            px, depth, _ = models.project(est.robot[k:k + 1], est.cameras[-1, i],
                                          rig.intrinsics[i], rig.heights[i])
            r = px[0] - rig.detections[k, i]
            if depth[0] <= models.MIN_DEPTH:  # behind the camera: the image's size
                r = np.array([rig.intrinsics[i].width, rig.intrinsics[i].height], float)
            want.append(math.sqrt(r @ info @ r))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def _table() -> pd.DataFrame:
    rows = [{"variant": "ekf", "status": "ok", "seed": s, "robot_ate_m": ate, "diverged": d}
            for s, (ate, d) in enumerate([(0.1, 0.0), (0.3, 0.0), (9.0, 1.0)])]
    rows.append({"variant": "ekf", "status": "failed", "seed": 3, "robot_ate_m": np.nan,
                 "diverged": np.nan})
    return pd.DataFrame(rows)


def test_tables_show_diverged_runs_apart_and_never_average_them() -> None:
    df = _table()
    text = comparison_table(df, [Column("robot_ate_m", "ATE (m)", ".2f")])
    lines = text.splitlines()
    assert lines[0] == "| estimator | runs | diverged | ATE (m) |"
    assert lines[2] == "| `ekf` | 3/4 | 1/3 | 0.20 ± 0.14 |"  # the two good runs only
    assert lines[3] == "| `ekf` (diverged) | 1/4 | - | 9.00 |"
    assert "never averaged" in divergence_note(df)[0]
    assert divergence_note(df[df["diverged"] != 1.0]) == []


def test_seed_summaries_leave_diverged_runs_out_and_count_them() -> None:
    rows = [{"robot_ate_m": 0.1, "diverged": 0.0}, {"robot_ate_m": 0.3, "diverged": 0.0},
            {"robot_ate_m": 9.0, "diverged": 1.0}]
    agg = aggregate(rows)
    assert agg["n_runs"] == 3 and agg["n_diverged"] == 1
    assert agg["robot_ate_m_mean"] == pytest.approx(0.2)
    assert agg["diverged_mean"] == pytest.approx(1 / 3)


def test_sweep_summaries_count_diverged_runs() -> None:
    tally = Tally(ok=4, failed=0, unsupported=1, missing=0, diverged=2)
    assert "4 ok (2 diverged)" in tally.line() and tally.complete
    with pytest.raises(ValueError):
        Tally(ok=1, diverged=2)
    summary = SweepSummary(total=5, skipped=0, ok=3, failed=0, unsupported=1, lost=0,
                           seconds=1.0, failures=(), plan=tally,
                           divergences=("ekf on hall seed 0: residual 12 sigmas",))
    line = summary.line()
    assert "3 ok (1 diverged)" in line and "1 diverged run(s) recorded earlier" in line


def test_a_newly_diverged_run_is_a_regression() -> None:
    src = SourceSpec("tiny-2cam")

    def entry(diverged: float, ate: float) -> BaselineEntry:
        return BaselineEntry("ekf", src, (), (0, 1), {"diverged": diverged, "robot_ate_m": ate},
                             {"diverged": 0.0, "robot_ate_m": 0.05},
                             {"diverged": "lower", "robot_ate_m": "lower"})

    base = Baseline((entry(0.0, 0.30),))
    # the errors stay within their tolerance; one seed of two diverging fails the check
    report = compare(base, [entry(0.5, 0.31)], available=["ekf"])
    assert not report.passed and [c.metric for c in report.worse] == ["diverged"]
    assert compare(base, [entry(0.0, 0.31)], available=["ekf"]).passed
    # a baseline made before the flag does not compare it, and says what diverges now
    old = replace(base.entries[0], metrics={"robot_ate_m": 0.3})
    rows = {r.key: {"diverged": float(r.seed == 1)} for r in old.runs()}
    notes = _unflagged_divergences([old], rows)
    assert len(notes) == 1 and "seed(s) 1 diverged" in notes[0]


def test_a_sweep_records_a_diverged_run_as_ok_and_counts_it(tmp_path) -> None:
    from concurrent.futures import Future

    from slacbench.eval.orchestration import RunOutcome, _record
    from slacbench.eval.plan import RunSpec
    from slacbench.eval.store import ResultsStore

    spec = RunSpec(SourceSpec("tiny-2cam"), "ekf", (), 0, study="unit")
    done: Future[RunOutcome] = Future()
    done.set_result(RunOutcome({"status": "ok", "robot_ate_m": 4.0, "diverged": 1.0,
                                "residual_p75": 12.5}))
    failures: list[str] = []
    divergences: list[str] = []
    with ResultsStore(tmp_path / "r.sqlite", create=True) as store:
        assert _record(store, spec, done, "abc", failures, divergences) == "ok"
        assert store.tally([spec]) == Tally(ok=1, diverged=1)
    assert failures == []
    assert divergences == ["ekf on tiny-2cam seed 0: normalized residuals' upper quartile 12.5 "
                           "sigmas > 6 (residual_p75)"]


def test_slac_run_warns_in_one_line_when_the_estimate_diverged(tmp_path, monkeypatch,
                                                               capsys) -> None:
    from slacbench.estimators import registry
    from slacbench.estimators.dead_reckoning import DeadReckoningEstimator
    from slacbench.eval.cli import main

    class ClaimsCameras(DeadReckoningEstimator):
        """Dead reckoning that claims its (hand-measured) cameras fit the detections."""

        uses = ("odometry", "cameras")

    monkeypatch.setattr(registry, "create", lambda name, settings: ClaimsCameras())
    code = main(["run", "tiny-2cam", "-e", "claims-cameras", "--out", str(tmp_path / "out"),
                 "--no-bound", "--no-plot", "-q"])
    out, err = capsys.readouterr()
    assert code == 0
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "diverged" in warnings[0] and "residual_p75" in warnings[0]
    assert re.search(r"^  diverged\s+1$", out, re.M)
