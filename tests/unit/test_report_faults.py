"""The report's matrix section (the faults table): rows and columns of the results, a metric's
mean over seeds per cell with a second metric beside it, diverged runs counted apart, missing
combinations shown as "-"."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from slacbench.eval.orchestration import make_executor, run_sweep
from slacbench.eval.plan import load_sweep
from slacbench.eval.report import (
    ReportError,
    Section,
    matrix_legend,
    matrix_table,
    render_report,
    report_settings,
)
from slacbench.eval.store import read_results

NAN = math.nan

SWEEP = """
name = "unit-faults"
results = "results/faults.sqlite"
seeds = 1

[[study]]
name = "faults"
sources = [
  { source = "tiny-2cam", label = "clean", set = { "robot.duration" = 4.0 } },
  {source="tiny-2cam", label="wheels", set={"robot.duration"=4.0, "odometry.wheel_scale_error"=0.02}},
]
estimators = ["dead-reckoning", "example-constant-velocity"]
bound = false

[[study]]
name = "faults-dr"
sources = [{ source = "tiny-2cam", label = "all", set = { "robot.duration" = 3.0 } }]
estimators = ["dead-reckoning"]
seeds = [0]
bound = false

[report]
title = "Faults"
output = "out"

[[report.section]]
study = "faults"
also = ["faults-dr"]
kind = "matrix"
title = "Faults table"
rows = "label"
cols = "estimator"
order = ["clean", "all"]
metric = "robot_ate_m"
format = ".4f"
beside = "diverged"
beside_label = "diverged"
"""


def _frame() -> pd.DataFrame:
    rows = [
        # label, estimator, status, worst ratio, recovered, diverged
        ("bumped", "ekf", "ok", 1.0, 1.0, 0.0),
        ("bumped", "ekf", "ok", 2.0, 0.0, 0.0),
        ("bumped", "ekf", "ok", 50.0, NAN, 1.0),  # diverged: counted, never averaged
        ("bumped", "sir", "ok", 3.0, 1.0, 0.0),
        ("bumped", "sir", "failed", NAN, NAN, NAN),
        ("clean", "ekf", "ok", 1.25, NAN, 0.0),
        ("clean", "sir", "ok", 9.0, NAN, 1.0),  # every finished run diverged
        ("people", "sir", "ok", 1.5, NAN, 0.0),  # no ekf run on people: "-"
    ]
    return pd.DataFrame(rows, columns=["label", "estimator", "status",
                                       "camera_worst_err_over_bound", "camera_recovered",
                                       "diverged"])


def _section(**kw: object) -> Section:
    base: dict[str, object] = dict(study="faults", kind="matrix", rows="label", cols="estimator",
                                   metric="camera_worst_err_over_bound", format=".2f",
                                   beside=("camera_recovered",), beside_label=("recovered",))
    return Section(**{**base, **kw})  # type: ignore[arg-type]


def _cells(table: str) -> dict[str, list[str]]:
    lines = table.splitlines()
    return {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in lines[2:]}


def test_matrix_cells_are_means_over_seeds_with_the_second_metric_beside() -> None:
    table = matrix_table(_frame(), _section(order=("clean",)))
    head = table.splitlines()[0]
    assert head == "| label | `ekf` | `sir` |"
    cells = _cells(table)
    assert list(cells) == ["`clean`", "`bumped`", "`people`"]  # the order first, then sorted
    assert cells["`bumped`"] == ["1.50 (1/2 recovered) †1/3", "3.00 (1/1 recovered)"]
    assert cells["`clean`"] == ["1.25 (- recovered)", "†1/1"]
    assert cells["`people`"] == ["-", "1.50 (- recovered)"]


def test_matrix_beside_format_and_bad_sections() -> None:
    cells = _cells(matrix_table(_frame(), _section(beside_format=".1f")))
    assert cells["`bumped`"][0].startswith("1.50 (0.5 recovered)")
    cells = _cells(matrix_table(_frame(), _section(beside=(), beside_label=())))
    assert cells["`bumped`"][1] == "3.00"
    with pytest.raises(ReportError, match="'fault'"):
        matrix_table(_frame(), _section(rows="fault"))


def test_a_matrix_section_needs_a_catalogued_metric(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.replace('metric = "robot_ate_m"', 'metric = "worst"'))
    with pytest.raises(ReportError, match="'worst'"):
        report_settings(load_sweep(path))
    path.write_text(SWEEP.replace('metric = "robot_ate_m"\n', ""))
    with pytest.raises(ReportError, match="needs a 'metric'"):
        report_settings(load_sweep(path))


def test_the_faults_table_of_a_tiny_sweep(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    plan = load_sweep(path)
    with make_executor(workers=1) as ex:
        summary = run_sweep(plan.runs(), plan.results, ex, progress=False)
    assert summary.failed == 0, summary.failures
    text = render_report(plan, plan.results).read_text()
    table = text[text.index("| label |"):].split("\n\n")[0]
    cells = _cells(table)
    assert table.splitlines()[0] == "| label | `dead-reckoning` | `example-constant-velocity` |"
    assert list(cells) == ["`clean`", "`all`", "`wheels`"]
    assert cells["`all`"][1] == "-"  # the example plugin did not run on "all"
    df = read_results(plan.results)
    for label, row in cells.items():
        for est, cell in zip(["dead-reckoning", "example-constant-velocity"], row, strict=True):
            part = df[(df["label"] == label.strip("`")) & (df["estimator"] == est)]
            if part.empty:
                continue
            assert not (part["diverged"].to_numpy(float) > 0).any()
            mean = float(np.mean(part["robot_ate_m"].to_numpy(float)))
            assert cell == f"{mean:.4f} (0/{len(part)} diverged)"


def _fault_frame() -> pd.DataFrame:
    rows = [
        # label, estimator, status, worst aligned ratio, camera recovered, robot recovered,
        # diverged
        ("bumped", "ekf", "ok", 0.9, 1.0, NAN, 0.0),
        ("bumped", "ekf", "ok", 1.0, 1.0, NAN, 0.0),
        ("bumped", "rbpf", "ok", 22.0, 0.0, NAN, 0.0),
        ("bumped", "rbpf", "ok", 23.0, 0.0, NAN, 0.0),
        ("bumped", "sir", "ok", 2.0, 1.0, NAN, 0.0),
        ("bumped", "sir", "ok", 4.0, 0.0, NAN, 0.0),
        ("bumped", "sir", "ok", 80.0, NAN, NAN, 1.0),  # diverged: marked, never averaged
        ("clocks", "ekf", "ok", 1.1, NAN, NAN, 0.0),  # nothing moved: no mark
        ("clocks", "rbpf", "ok", 50.0, NAN, NAN, 1.0),  # every run diverged
        ("kidnapped", "mcl", "ok", NAN, NAN, 1.0, 0.0),  # no cameras: the robot's mark only
        ("kidnapped", "mcl", "ok", NAN, NAN, 0.0, 0.0),
        ("all together", "ekf", "ok", 17.0, 0.0, 1.0, 0.0),
    ]
    return pd.DataFrame(rows, columns=["label", "estimator", "status",
                                       "camera_worst_err_aligned_over_bound",
                                       "camera_recovered_aligned", "robot_recovered",
                                       "diverged"])


def test_matrix_marks_recovery_and_divergence() -> None:
    sec = _section(metric="camera_worst_err_aligned_over_bound", format=".3g",
                   beside=("camera_recovered_aligned",), beside_label=("recovered",),
                   beside_format="mark")
    cells = _cells(matrix_table(_fault_frame(), sec))
    # columns: ekf, mcl, rbpf, sir
    assert cells["`bumped`"] == ["0.95 ✓", "-", "22.5 ✗", "3 1/2✓ †1/3"]
    assert cells["`clocks`"] == ["1.1", "-", "†1/1", "-"]
    assert cells["`kidnapped`"][1] == "-"  # no camera metric and, here, no robot mark asked


def test_matrix_marks_name_each_of_several_recoveries() -> None:
    sec = _section(metric="camera_worst_err_aligned_over_bound", format=".3g",
                   beside=("camera_recovered_aligned", "robot_recovered"),
                   beside_label=("camera", "robot"), beside_format="mark",
                   order=("bumped", "kidnapped", "all together"))
    table = matrix_table(_fault_frame(), sec)
    cells = _cells(table)
    assert list(cells) == ["`bumped`", "`kidnapped`", "`all together`", "`clocks`"]
    assert cells["`bumped`"][0] == "0.95 ✓ camera"
    assert cells["`kidnapped`"][1] == "- 1/2✓ robot"
    assert cells["`all together`"][0] == "17 ✗ camera ✓ robot"
    legend = matrix_legend(sec)
    for part in ("camera (`camera_recovered_aligned`)", "robot (`robot_recovered`)", "✓", "✗",
                 "k/n✓", "†k/n", "left out of the mean", "-: no finished run"):
        assert part in legend, part


def test_matrix_settings_take_one_beside_metric_or_a_list(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.replace('beside = "diverged"\nbeside_label = "diverged"',
                                  'beside = ["camera_recovered_aligned", "robot_recovered"]\n'
                                  'beside_label = ["camera", "robot"]\nbeside_format = "mark"'))
    sec = report_settings(load_sweep(path)).sections[0]
    assert sec.beside == ("camera_recovered_aligned", "robot_recovered")
    assert sec.beside_label == ("camera", "robot") and sec.beside_format == "mark"
    path.write_text(SWEEP)
    assert report_settings(load_sweep(path)).sections[0].beside == ("diverged",)
    path.write_text(SWEEP.replace('beside_label = "diverged"', 'beside_label = ["a", "b"]'))
    with pytest.raises(ReportError, match="one label per beside metric"):
        report_settings(load_sweep(path))
    path.write_text(SWEEP.replace('beside = "diverged"\nbeside_label = "diverged"',
                                  'beside = ["diverged", "recovered"]\nbeside_label = ["a", "b"]'))
    with pytest.raises(ReportError, match="'recovered'"):
        report_settings(load_sweep(path))
