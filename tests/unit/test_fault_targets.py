"""The faults' target experiment: its comparisons, its table and its command line."""

from __future__ import annotations

import math

import pytest

from slacbench.core.errors import InputError
from slacbench.eval.experiments import fault_targets as ft


def test_the_people_target_is_the_worst_closeness_figure(monkeypatch):
    # camera 1's position: RMS over the two finished seeds of 3.0 and 1.0; the diverged
    # seed's 100 is left out and counted
    runs = [{"n_cameras": 2.0, "diverged": d, "camera0_trans_err_aligned_over_bound": 0.9,
             "camera0_yaw_err_aligned_over_bound": 1.4, "camera1_trans_err_aligned_over_bound": v,
             "camera1_yaw_err_aligned_over_bound": math.nan}
            for v, d in ((3.0, 0.0), (1.0, 0.0), (100.0, 1.0))]
    monkeypatch.setattr(ft, "_rows", lambda *args, **kwargs: runs)
    [row] = ft.measure("paper-3cam", "ekf", "people", [0, 1, 2], {})
    assert row.value == pytest.approx(math.sqrt(5.0))
    assert (row.runs, row.diverged) == (3, 1)


def test_worst_against_compares_each_camera_with_itself():
    fault = {"camera0_trans_err_aligned_rms_m": 0.02, "camera0_yaw_err_aligned_rms_deg": 0.3,
             "camera1_trans_err_aligned_rms_m": 0.5, "camera1_yaw_err_aligned_rms_deg": 5.0}
    clean = {"camera0_trans_err_aligned_rms_m": 0.01, "camera0_yaw_err_aligned_rms_deg": 0.3,
             "camera1_trans_err_aligned_rms_m": 0.01, "camera1_yaw_err_aligned_rms_deg": 0.2}
    assert ft._worst_against(fault, clean, 2, skip=[1]) == pytest.approx(2.0)
    assert ft._worst_against(fault, clean, 2) == pytest.approx(50.0)


def test_a_target_row_is_met_only_with_a_finite_value_within_its_limit():
    row = ft.TargetRow("s", "e", "clocks", "q", 4.0, 10.0, runs=2, diverged=0)
    assert row.met
    assert not ft.TargetRow("s", "e", "clocks", "q", math.nan, 10.0, 2, 2).met
    assert "all diverged" in ft.table([ft.TargetRow("s", "e", "people", "q", math.nan, 1.3,
                                                    2, 2)])


def test_the_clock_target_runs_end_to_end_on_a_short_drive():
    rows = ft.measure("tiny-2cam", "gtsam-batch", "clocks", [0], {}, duration=8.0)
    assert [r.quantity for r in rows] == ["clock offset error, ms (RMS)",
                                          "worst camera aligned RMSE / without the offset"]
    assert rows[0].runs == 1 and math.isfinite(rows[1].value)


@pytest.mark.parametrize("argv, message", [
    (["--set", "gtsam-batch=robust"], "--set must be ESTIMATOR:key=value"),
    (["--seeds", "a-b"], "--seeds must be"),
    (["--faults", "rain"], "unknown rain"),
])
def test_bad_arguments_are_one_line_errors(argv, message, capsys):
    assert ft.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_people_need_a_known_presence():
    with pytest.raises(InputError, match="20 % false detections"):
        ft.measure("tiny-2cam", "gtsam-batch", "people", [0], {}, duration=5.0)
