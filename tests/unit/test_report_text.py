"""The report's text states the numbers of the plan it renders: the quick variant's seeds,
recording lengths and skipped studies, not the full report's."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from slacbench.eval.plan import load_sweep
from slacbench.eval.report import Section, fill_facts, quick_banner, section_facts

SWEEP = """
name = "text"
results = "results/text.sqlite"
seeds = 5

[[study]]
name = "comparison"
sources = ["tiny-2cam"]
estimators = ["dead-reckoning"]

[[study]]
name = "particles"
sources = ["tiny-2cam"]
estimators = ["dead-reckoning"]
seeds = 2

[quick]
seeds = 1
skip = ["particles"]
set = { "robot.duration" = 8.0 }
"""


def _rows(seeds: list[int], duration: float) -> pd.DataFrame:
    """Results rows as the report reads them: one finished run per seed, and a failed one."""
    ok = [{"seed": s, "status": "ok", "duration_s": duration} for s in seeds]
    return pd.DataFrame(ok + [{"seed": seeds[0], "status": "failed", "duration_s": float("nan")}])


def test_sections_state_the_seeds_and_lengths_of_the_plan_rendered(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    full = load_sweep(path)
    quick = full.quick_plan()
    sec = Section(study="comparison", kind="comparison",
                  title="All estimators ({seeds}, {duration})",
                  text="seeds {seed_list}; {unknown} stays as written")
    facts = section_facts(full, sec, _rows([0, 1, 2, 3, 4], 20.0))
    assert fill_facts(sec.title, facts) == "All estimators (5 seeds, 20 s)"
    assert fill_facts(sec.text, facts) == "seeds 0, 1, 2, 3, 4; {unknown} stays as written"
    facts = section_facts(quick, sec, _rows([0], 8.0))
    assert fill_facts(sec.title, facts) == "All estimators (1 seed, 8 s)"
    # the paper's figures show one seed; several lengths are given as a range
    figures = Section(study="comparison", kind="paper-figures", seed=1)
    mixed = pd.DataFrame([{"seed": 1, "status": "ok", "duration_s": d} for d in (8.0, 40.0)]
                         + [{"seed": 0, "status": "ok", "duration_s": 90.0}])
    assert section_facts(full, figures, mixed) == {"seeds": "1 seed", "seed_list": "1",
                                                   "duration": "8-40 s"}


def test_quick_banner_names_what_the_quick_variant_ran(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP)
    banner = quick_banner(load_sweep(path).quick_plan())
    assert "1 seed per study" in banner
    assert "`robot.duration = 8.0` on simulated sources" in banner
    assert "studies skipped: `particles`" in banner


def test_a_section_may_name_its_own_columns(tmp_path: Path) -> None:
    import pytest

    from slacbench.eval.plan import parse_sweep
    from slacbench.eval.report import ReportError, report_settings

    table = {"study": [{"name": "a", "sources": ["tiny-2cam"], "estimators": ["dead-reckoning"]}],
             "report": {"section": [{"study": "a", "columns": [
                 {"metric": "robot_mean_err_m", "label": "mean (m)"}]}, {"study": "a"}]}}
    settings = report_settings(parse_sweep(table, tmp_path))
    own, default = settings.sections
    assert [c.metric for c in own.columns] == ["robot_mean_err_m"]
    assert default.columns == ()  # falls back to the report's columns
    table["report"]["section"][0]["columns"] = [{"label": "no metric"}]
    with pytest.raises(ReportError, match="report section 0: column 0: metric is required"):
        report_settings(parse_sweep(table, tmp_path))


def test_the_report_records_the_package_versions_of_its_runs() -> None:
    import json

    import pandas as pd

    from slacbench.eval.report import run_versions

    df = pd.DataFrame({"versions": [json.dumps({"numpy": "2.4.6", "gtsam": "4.3.0"}),
                                    json.dumps({"numpy": "2.4.5", "numba": "missing"}),
                                    None, "not json"]})
    assert run_versions(df) == {"numpy": ["2.4.5", "2.4.6"], "gtsam": ["4.3.0"]}
    assert run_versions(pd.DataFrame({"status": []})) == {}
