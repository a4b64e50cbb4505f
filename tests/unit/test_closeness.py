"""Closeness to the bound: the pooled and worst figures on hand-made rows, the summary of
`slac results summary` and `slac sweep`, and the report's figure columns."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from slacbench.eval.closeness import closeness, closeness_by_group, closeness_lines
from slacbench.eval.commands import EXIT_OK
from slacbench.eval.plan import parse_sweep
from slacbench.eval.report import (
    Column,
    ReportError,
    Section,
    comparison_table,
    matrix_table,
    report_settings,
    with_params,
)
from slacbench.eval.store import ResultsStore, read_results

NAN = math.nan


def run(seed: int, ratios: dict[str, float], estimator: str = "ekf", diverged: float = 0.0,
        status: str = "ok", label: str = "paper-3cam") -> dict:
    """One results row: ``ratios`` maps ``camera{k}_{q}`` to its aligned error / bound."""
    row = {"key": f"{estimator}-{label}-{seed}", "study": "s", "label": label,
           "source": "paper-3cam", "n_cameras": NAN, "scenario_set": "",
           "estimator": estimator, "params": "", "seed": seed, "status": status, "error": "",
           "diverged": diverged}
    row.update({f"{name}_err_aligned_over_bound": v for name, v in ratios.items()})
    return row


def frame(*rows: dict) -> pd.DataFrame:
    return pd.DataFrame(list(rows))


def test_pooled_is_the_rms_over_cameras_quantities_and_seeds_and_worst_the_worst_camera():
    df = frame(run(0, {"camera0_trans": 1.0, "camera0_yaw": 2.0, "camera1_trans": 0.5,
                       "camera1_yaw": 0.5}),
               run(1, {"camera0_trans": 3.0, "camera0_yaw": 0.0, "camera1_trans": 0.5,
                       "camera1_yaw": 1.5}))
    c = closeness(df)
    every = np.array([1.0, 2.0, 0.5, 0.5, 3.0, 0.0, 0.5, 1.5])
    assert c.pooled == pytest.approx(float(np.sqrt(np.mean(every**2))))
    # camera 0's position: sqrt((1 + 9) / 2); its yaw sqrt((4 + 0) / 2); camera 1 below both
    assert c.worst == pytest.approx(math.sqrt(5.0))
    assert (c.worst_camera, c.worst_quantity) == (0, "trans")
    assert (c.cameras, c.seeds, c.diverged) == (2, 2, 0)
    assert c.figure("pooled") == c.pooled and c.figure("worst") == c.worst
    with pytest.raises(ValueError, match="pooled, worst"):
        c.figure("best")


def test_the_worst_camera_is_the_rms_over_seeds_not_the_largest_single_run():
    # camera 1 reads 2.5 once, camera 0 2.0 twice: camera 0 is the worst over the seeds
    df = frame(run(0, {"camera0_trans": 2.0, "camera1_trans": 2.5}),
               run(1, {"camera0_trans": 2.0, "camera1_trans": 0.0}))
    c = closeness(df)
    assert c.worst == pytest.approx(2.0) and c.worst_camera == 0


def test_diverged_runs_are_left_out_of_both_figures_and_counted():
    good = run(0, {"camera0_trans": 1.0, "camera0_yaw": 1.0})
    lost = run(1, {"camera0_trans": 1e6, "camera0_yaw": 1e6}, diverged=1.0)
    failed = run(2, {}, status="failed")
    c = closeness(frame(good, lost, failed))
    assert (c.pooled, c.worst) == (pytest.approx(1.0), pytest.approx(1.0))
    assert (c.seeds, c.diverged) == (1, 1)
    every_lost = closeness(frame(lost))
    assert math.isnan(every_lost.pooled) and math.isnan(every_lost.worst)
    assert (every_lost.seeds, every_lost.diverged) == (0, 1)


def test_six_dof_runs_pool_position_and_rotation_not_yaw():
    six = run(0, {"camera0_trans": 1.0, "camera0_rot": 3.0, "camera0_yaw": 100.0})
    c = closeness(frame(six))
    assert c.pooled == pytest.approx(math.sqrt(5.0))
    assert (c.worst, c.worst_quantity) == (pytest.approx(3.0), "rotation")
    # a planar run beside it in the same frame still pools its yaw (its rot columns are NaN)
    planar = run(1, {"camera0_trans": 1.0, "camera0_yaw": 1.0, "camera0_rot": NAN})
    assert closeness(frame(planar)).pooled == pytest.approx(1.0)
    assert closeness(frame(planar, six)).seeds == 2


def test_a_run_without_a_bound_adds_nothing_and_a_group_without_one_is_not_summarized():
    bounded = run(0, {"camera0_trans": 2.0, "camera0_yaw": 2.0})
    unbounded = run(1, {"camera0_trans": NAN, "camera0_yaw": NAN})
    c = closeness(frame(bounded, unbounded))
    assert (c.pooled, c.seeds) == (pytest.approx(2.0), 1)
    none = closeness(frame(unbounded))
    assert math.isnan(none.pooled) and (none.cameras, none.seeds, none.worst_camera) == (0, 0, -1)
    # a group whose every run diverged is listed, its figures "-"
    lost = run(0, {"camera0_trans": 30.0}, estimator="rbpf", diverged=1.0)
    [(group, c)] = closeness_by_group(frame(lost))
    assert (group["estimator"], c.seeds, c.diverged) == ("rbpf", 0, 1)
    assert closeness_lines(frame(lost))[2].split()[3:] == ["0", "0", "1/1", "-", "-"]
    mcl = run(0, {"camera0_trans": NAN}, estimator="mcl")
    groups = closeness_by_group(frame(bounded, unbounded, mcl))
    assert [g["estimator"] for g, _ in groups] == ["ekf"]
    assert closeness_by_group(frame(mcl)) == [] and closeness_lines(frame(mcl)) == []


def test_groups_are_estimator_by_source_by_params():
    df = frame(run(0, {"camera0_trans": 1.0}), run(1, {"camera0_trans": 3.0}),
               run(0, {"camera0_trans": 2.0}, estimator="gtsam-batch"),
               run(0, {"camera0_trans": 4.0}, label="hall-5cam"))
    got = {(g["estimator"], g["label"]): c.pooled for g, c in closeness_by_group(df)}
    assert got == {("ekf", "paper-3cam"): pytest.approx(math.sqrt(5.0)),
                   ("ekf", "hall-5cam"): pytest.approx(4.0),
                   ("gtsam-batch", "paper-3cam"): pytest.approx(2.0)}


def _store(path: Path, *rows: dict) -> Path:
    with ResultsStore(path, create=True) as store:
        store.add_many(rows)
    return path


def test_results_summary_prints_the_figures_of_a_saved_store(tmp_path: Path, capsys) -> None:
    from slacbench.eval.cli import main

    store = _store(tmp_path / "r.sqlite",
                   run(0, {"camera0_trans": 1.0, "camera0_yaw": 1.0, "camera1_trans": 3.0}),
                   run(1, {"camera0_trans": 1.0, "camera0_yaw": 1.0, "camera1_trans": 1.0}),
                   run(2, {"camera0_trans": 50.0}, diverged=1.0),
                   run(0, {"camera0_trans": NAN}, estimator="mcl"))
    assert main(["results", "summary", str(store)]) == EXIT_OK
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"4 runs in {store}, 4 finished"
    assert out[1].startswith("Closeness to the bound")
    assert out[2].split() == ["estimator", "source", "params", "cameras", "seeds", "diverged",
                              "pooled", "worst"]
    # pooled: RMS of 1, 1, 3, 1, 1, 1; worst: camera 1's position, RMS of 3 and 1
    assert out[3].split() == ["ekf", "paper-3cam", "-", "2", "2", "1/3",
                              f"{math.sqrt(14.0 / 6.0):.2f}",
                              f"{math.sqrt(5.0):.2f}", "(camera", "1", "trans)"]
    assert len(out) == 4  # mcl has no bound: no line


def test_results_summary_of_a_store_without_bounds_says_so(tmp_path: Path, capsys) -> None:
    from slacbench.eval.cli import main

    store = _store(tmp_path / "r.sqlite", run(0, {"camera0_trans": NAN}, estimator="mcl"))
    assert main(["results", "summary", str(store)]) == EXIT_OK
    assert capsys.readouterr().out.splitlines()[-1] == "no run with cameras and a bound"


def test_slac_sweep_prints_the_figures_after_its_summary_line(tmp_path: Path, capsys) -> None:
    from slacbench.eval.cli import main

    sweep = tmp_path / "sweep.toml"
    sweep.write_text("""
name = "closeness"
results = "r.sqlite"
seeds = 1

[[study]]
name = "a"
sources = [{ source = "tiny-2cam", set = { "robot.duration" = 20.0 } }]
estimators = ["ekf", "dead-reckoning"]
""")
    assert main(["sweep", str(sweep), "--workers", "1", "--no-progress"]) == EXIT_OK
    out = capsys.readouterr().out.splitlines()
    at = next(i for i, line in enumerate(out) if line.startswith("2 runs:"))
    assert out[at + 1].startswith("Closeness to the bound")
    groups = closeness_by_group(read_results(tmp_path / "r.sqlite"))
    # dead reckoning keeps its cameras at their priors: it has ratios too
    assert [g["estimator"] for g, _ in groups] == ["dead-reckoning", "ekf"]
    for line, (g, c) in zip(out[at + 3:at + 5], groups, strict=True):
        assert line.split()[:7] == [g["estimator"], "tiny-2cam[robot.duration=20.0]", "-", "2",
                                    "1", "0/1", f"{c.pooled:.2f}"]
    assert out[at + 5].startswith("results:")


def _two_estimators() -> pd.DataFrame:
    rows = [run(s, {"camera0_trans": 1.0 + s, "camera0_yaw": 1.0, "camera1_trans": 0.5,
                    "camera1_yaw": 0.5}, estimator=e, diverged=float(e == "ekf" and s == 2))
            for e in ("ekf", "gtsam-batch") for s in range(3)]
    df = frame(*rows)
    df["robot_ate_m"] = 0.1
    return with_params(df)


def test_a_report_column_may_show_a_figure_per_row() -> None:
    df = _two_estimators()
    cols = [Column("robot_ate_m"), Column(figure="pooled", format=".2f"),
            Column(figure="worst", format=".2f", label="worst")]
    lines = comparison_table(df, cols).splitlines()
    assert lines[0] == "| estimator | runs | diverged | robot_ate_m | pooled / bound | worst |"
    ekf = closeness(df[df["estimator"] == "ekf"])
    gtsam = closeness(df[df["estimator"] == "gtsam-batch"])
    assert lines[2] == f"| `ekf` | 3/3 | 1/3 | 0.100 ± 0.000 | {ekf.pooled:.2f} | {ekf.worst:.2f} |"
    assert lines[3] == "| `ekf` (diverged) | 1/3 | - | 0.100 | - | - |"
    assert lines[4].endswith(f"| {gtsam.pooled:.2f} | {gtsam.worst:.2f} |")
    assert gtsam.worst == pytest.approx(math.sqrt(14.0 / 3.0))  # camera 0 at 1, 2, 3
    assert ekf.worst == pytest.approx(math.sqrt(5.0 / 2.0))  # its diverged seed left out
    # a figure no row has (no bound anywhere) is left out, as a metric missing from the results
    none = df.assign(**{c: NAN for c in df.columns if c.endswith("_over_bound")})
    assert "pooled" not in comparison_table(none, cols).splitlines()[0]


def test_a_matrix_section_may_show_a_figure_per_cell() -> None:
    df = _two_estimators()
    sec = Section(study="s", kind="matrix", rows="label", cols="estimator", figure="worst")
    table = matrix_table(df, sec).splitlines()
    ekf = closeness(df[df["estimator"] == "ekf"])
    assert table[2].startswith(f"| `paper-3cam` | {ekf.worst:.2f} †1/3 |")


def test_figure_settings_are_strict(tmp_path: Path) -> None:
    table = {"study": [{"name": "a", "sources": ["tiny-2cam"], "estimators": ["ekf"]}],
             "report": {"columns": [{"figure": "worst", "format": ".2f"}],
                        "section": [{"study": "a", "kind": "matrix", "figure": "pooled"}]}}
    settings = report_settings(parse_sweep(table, tmp_path))
    assert [(c.figure, c.label) for c in settings.columns] == [("worst", "worst / bound")]
    assert settings.sections[0].figure == "pooled"
    bad = [({"figure": "best"}, "figure 'best' is no closeness figure"),
           ({"metric": "robot_ate_m", "figure": "worst"}, "not both"),
           ({"label": "nothing"}, "metric is required")]
    for column, message in bad:
        table["report"]["columns"] = [column]
        with pytest.raises(ReportError, match=message):
            report_settings(parse_sweep(table, tmp_path))
    table["report"]["columns"] = []
    table["report"]["section"] = [{"study": "a", "kind": "matrix"}]
    with pytest.raises(ReportError, match="'metric' or a 'figure'"):
        report_settings(parse_sweep(table, tmp_path))
