"""The report: rendered from a small sweep's saved results, the paper's figures from run
records, and the exit code of `slac report`."""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from synthetic_runs import synthetic_record

from slacbench.eval import plots
from slacbench.eval.commands import EXIT_FAILED, EXIT_OK
from slacbench.eval.orchestration import make_executor, run_sweep
from slacbench.eval.plan import load_sweep
from slacbench.eval.report import (
    Column,
    ReportError,
    comparison_table,
    render_report,
    report_settings,
    with_params,
)
from slacbench.eval.store import ResultsStore, read_results

SWEEP = """
name = "unit-report"
results = "results/unit.sqlite"
seeds = 2

[[study]]
name = "comparison"
sources = [{ source = "tiny-2cam", set = { "robot.duration" = 6.0 } }]
estimators = ["dead-reckoning", "example-constant-velocity"]
save_estimates = [0]
bound = false

[[study]]
name = "cameras"
sources = [{ source = "tiny-2cam", n_cameras = [1, 2], set = { "robot.duration" = 6.0 } }]
estimators = ["example-constant-velocity"]
seeds = [0]
bound = false

[study.params.example-constant-velocity]
blend = [0.1, 0.4]

[[study]]
name = "cameras-dr"
sources = [{ source = "tiny-2cam", n_cameras = [1, 2], set = { "robot.duration" = 6.0 } }]
estimators = ["dead-reckoning"]
seeds = [0]
bound = false

[report]
title = "Unit report"
output = "out"
columns = [
  { metric = "robot_ate_m", label = "ATE (m)", format = ".3f" },
  { metric = "beacon_trans_err_m", label = "absent" },
  { metric = "ms_per_update", label = "ms / update", format = ".3f" },
]

[[report.section]]
study = "comparison"
kind = "comparison"
title = "Comparison"

[[report.section]]
study = "cameras"
kind = "lines"
x = "n_cameras"
series = "param:blend"
panels = ["robot_ate_m", "ms_per_update"]
title = "Against the number of cameras"

[[report.section]]
study = "comparison"
kind = "paper-figures"
filter = "example-constant-velocity"
references = ["dead-reckoning", "mcl"]
title = "Figures"
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("report")
    path = root / "sweep.toml"
    path.write_text(SWEEP)
    plan = load_sweep(path)
    with make_executor(workers=2) as ex:
        summary = run_sweep(plan.runs(), plan.results, ex, progress=False)
    assert summary.failed == 0, summary.failures
    return plan


def test_report_has_tables_figures_and_timing(swept) -> None:
    readme = render_report(swept, swept.results, timing={"sweep": 12.0}, started=None)
    text = readme.read_text()
    assert text.splitlines()[1] == "# Unit report"  # after the line marking it the report's
    assert "`make report` took" in text
    import numpy

    assert f"numpy {numpy.__version__}" in text  # the versions its runs were made with
    # comparison table: both estimators, 2/2 runs, the absent metric left out
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert any("`dead-reckoning`" in r and "2/2" in r for r in rows)
    assert "absent" not in text
    # every referenced figure exists and is a PNG
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert figures
    for rel in figures:
        data = (readme.parent / rel).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert any("fig9" in f for f in figures) and any("lines" in f for f in figures)
    assert any("box" in f for f in figures)
    assert "Not drawn (no saved estimate): `mcl`" in text
    # the lines section tabulates each blend value at each camera count
    assert text.count("| `0.1` |") == 2 and text.count("| `0.4` |") == 2


def test_report_matches_the_table_it_was_rendered_from(swept) -> None:
    df = with_params(read_results(swept.results))
    comp = df[df["label"].str.startswith("tiny-2cam[robot")]
    table = comparison_table(comp[comp["estimator"] == "dead-reckoning"],
                             [Column("robot_ate_m", "ATE")])
    ate = comp.loc[comp["estimator"] == "dead-reckoning", "robot_ate_m"].to_numpy(float)
    assert f"{ate.mean():.3f} ± {ate.std(ddof=1):.3f}" in table


def test_unknown_study_in_a_section_is_an_error(swept, tmp_path: Path) -> None:
    bad = dataclasses.replace(swept, report={**swept.report, "section": [
        {"study": "nope", "kind": "comparison"}]})
    with pytest.raises(ReportError, match="nope"):
        render_report(bad, swept.results)
    with pytest.raises(ReportError, match="kind"):
        render_report(dataclasses.replace(swept, report={"section": [
            {"study": "comparison", "kind": "pie"}]}), swept.results)


def test_paper_figures_draw_from_run_records(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    record = synthetic_record(rng)
    for path in (plots.particle_clouds(record, tmp_path / "f7.png"),
                 plots.camera_convergence(record, tmp_path / "f8.png"),
                 plots.trajectories({"a": record, "b": record}, tmp_path / "f9.png"),
                 plots.error_over_time({"a": record}, tmp_path / "err.png")):
        assert path is not None and path.stat().st_size > 5000
    # without what a figure needs, it is skipped rather than drawn empty
    bare = synthetic_record(rng, with_clouds=False)
    assert plots.particle_clouds(bare, tmp_path / "none.png") is None
    no_cameras = dataclasses.replace(bare, estimate=dataclasses.replace(bare.estimate,
                                                                        cameras=None))
    assert plots.camera_convergence(no_cameras, tmp_path / "none.png") is None
    assert not (tmp_path / "none.png").exists()


def test_cli_renders_from_saved_results(swept, capsys) -> None:
    from slacbench.eval.cli import main

    sweep_file = swept.base_dir / "sweep.toml"
    assert main(["report", str(sweep_file), "--render-only"]) == 0
    assert "report:" in capsys.readouterr().out
    assert (swept.base_dir / "out" / "README.md").is_file()
    assert main(["report", str(swept.base_dir / "missing.toml")]) == 2


def test_report_exits_failed_but_renders_when_runs_failed(swept, tmp_path: Path, capsys) -> None:
    """A failed run recorded in the table makes `slac report` exit 3 after rendering."""
    from slacbench.eval.cli import main

    root = tmp_path / "copy"
    shutil.copytree(swept.base_dir, root)
    plan = load_sweep(root / "sweep.toml")
    with ResultsStore(plan.results) as store:
        key, row = next(iter(store.rows().items()))
        store.add({**row, "status": "failed", "error": "RuntimeError: diverged"})
    readme = root / "out" / "README.md"
    readme.unlink()
    assert main(["report", str(root / "sweep.toml"), "--render-only"]) == EXIT_FAILED
    assert "RuntimeError: diverged" in readme.read_text()
    assert "1 failed" in capsys.readouterr().err
    with ResultsStore(plan.results) as store:
        store.add({**row, "status": "ok", "error": ""})
    assert main(["report", str(root / "sweep.toml"), "--render-only"]) == EXIT_OK


def test_unreadable_saved_estimate_is_named_in_the_report(swept, tmp_path: Path) -> None:
    root = tmp_path / "copy"
    shutil.copytree(swept.base_dir, root)
    plan = load_sweep(root / "sweep.toml")
    with ResultsStore(plan.results) as store:
        saved = [r for r in store.rows().values() if r["artifact"]]
        assert saved
        for row in saved:  # as an older slacbench left them
            (store.artifact_dir / row["artifact"] / "run.json").write_text('{"format": "old"}')
    text = render_report(plan, plan.results).read_text()
    assert "Saved estimate unreadable" in text and "not a slacbench run record" in text


def test_a_report_that_fails_leaves_the_previous_one_whole(swept, tmp_path: Path,
                                                          monkeypatch) -> None:
    """Figures are drawn into a staging folder: a failure halfway (after the box and line
    plots) moves nothing into place and leaves no stray file."""
    root = tmp_path / "copy"
    shutil.copytree(swept.base_dir, root)
    plan = load_sweep(root / "sweep.toml")
    out = render_report(plan, plan.results).parent
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert any(name.endswith("-box.png") for name in before)

    def broken(*args, **kwargs):
        raise RuntimeError("drawing failed")

    monkeypatch.setattr(plots, "trajectories", broken)
    with pytest.raises(RuntimeError, match="drawing failed"):
        render_report(plan, plan.results)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_lines_section_also_draws_further_studies(swept) -> None:
    lines = {"study": "cameras", "also": ["cameras-dr"], "kind": "lines", "x": "n_cameras",
             "series": "estimator", "panels": ["robot_ate_m"], "title": "Joined ({duration})"}
    joined = dataclasses.replace(swept, report={**swept.report, "section": [lines]})
    text = render_report(joined, swept.results).read_text()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert any("`example-constant-velocity`" in r for r in rows)
    assert any("`dead-reckoning`" in r for r in rows)  # from the study named in `also`
    assert "{duration}" not in text and "*Joined (6 s)*" in text  # the caption is filled too
    bad = dataclasses.replace(swept, report={**swept.report, "section": [
        {**lines, "also": ["nope"]}]})
    with pytest.raises(ReportError, match="'nope'"):
        report_settings(bad)


def test_render_only_refuses_a_store_of_another_code_version(swept, capsys, monkeypatch) -> None:
    from slacbench.eval import plan as plan_module
    from slacbench.eval.cli import main

    readme = swept.base_dir / "out" / "README.md"
    main(["report", str(swept.base_dir / "sweep.toml"), "--render-only"])
    before = readme.read_text()
    monkeypatch.setattr(plan_module, "code_version", lambda: "another-version")
    capsys.readouterr()
    assert main(["report", str(swept.base_dir / "sweep.toml"), "--render-only"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none of its" in err and "SLACBENCH_CODE_VERSION" in err
    assert readme.read_text() == before  # the report already rendered stays as it was


SIX_DOF_SWEEP = """
name = "unit-six-dof"
results = "results/six.sqlite"
seeds = [0]

[[study]]
name = "six-dof"
sources = [{ source = "ceiling-4cam", set = { "robot.duration" = 8.0 } }]
estimators = ["dead-reckoning"]
save_estimates = [0]
bound = false

[report]
output = "out"

[[report.section]]
study = "six-dof"
kind = "camera-views"
camera = 3
references = ["dead-reckoning", "gtsam-batch"]
title = "Ceiling cameras"
"""


def test_a_camera_views_section_draws_the_scene_from_above_and_through_a_camera(
        tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SIX_DOF_SWEEP)
    plan = load_sweep(path)
    with make_executor(workers=1) as ex:
        summary = run_sweep(plan.runs(), plan.results, ex, progress=False)
    assert summary.failed == 0, summary.failures
    text = render_report(plan, plan.results).read_text()
    figures = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert any(f.endswith("-top.png") for f in figures)
    assert any(f.endswith("-camera3.png") for f in figures)
    assert "Not drawn (no saved estimate): `gtsam-batch`" in text
