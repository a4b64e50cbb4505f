"""The metric catalogue: its names are consistent, resolve uniquely, agree with the report's
columns and the regression's directions, and the README's metric table is rendered from it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from slacbench.core.errors import InputError
from slacbench.eval import metric_catalogue as mc

README = Path(__file__).resolve().parents[2] / "README.md"


def test_names_are_unique_and_every_bound_and_ratio_is_catalogued() -> None:
    names = [s.name for s in mc.CATALOGUE]
    assert len(names) == len(set(names))
    for spec in mc.CATALOGUE:
        assert (spec.bound is None) == (spec.ratio is None), spec.name
        if spec.bound is None or spec.ratio is None:
            continue
        bound, ratio = mc.metric(spec.bound), mc.metric(spec.ratio)
        assert spec.kind == "error" and bound.kind == "bound" and ratio.kind == "ratio"
        assert bound.unit == spec.unit and ratio.unit == "1"
        assert bound.index == ratio.index == spec.index, spec.name
        assert bound.better is None and ratio.better == "lower"


def test_error_names_end_in_their_unit_and_ratios_share_their_stem() -> None:
    # aggregate() names the RMS over seeds from this convention
    for spec in mc.CATALOGUE:
        if spec.ratio is None:
            continue
        assert spec.ratio.endswith(mc.RATIO_SUFFIX), spec.ratio
        stem = spec.ratio.removesuffix(mc.RATIO_SUFFIX)
        assert spec.name == stem + mc.UNIT_SUFFIX[spec.unit], spec.name


def test_directions_needs_and_placeholders_are_declared() -> None:
    for spec in mc.CATALOGUE:
        assert spec.definition and not spec.definition.endswith("."), spec.name
        assert set(spec.needs) <= set(mc.NEEDS), spec.name
        assert (spec.better == "ideal") == (spec.ideal is not None), spec.name
        assert (spec.better is None) == (spec.kind == "bound"), spec.name
        assert set(re.findall(r"\{(\w+)\}", spec.name)) <= set(mc.INDEX_PLACEHOLDERS), spec.name
        # wall clock, memory and the divergence flag exist for every run
        if spec.kind not in ("timing", "memory") and spec.name != "diverged":
            assert spec.needs, spec.name


def test_every_concrete_name_resolves_to_exactly_one_spec() -> None:
    names = mc.names_for(n_cameras=12, n_beacons=3, n_groups=2)
    assert len(names) == len(set(names))
    for name in names:
        matching = [s for s in mc.CATALOGUE
                    if re.fullmatch(re.sub(r"\\\{\w\\\}", r"\\d+", re.escape(s.name)), name)]
        assert len(matching) == 1, (name, [s.name for s in matching])
        assert mc.metric(name) is matching[0]


def test_lookups_of_per_sensor_and_overall_names() -> None:
    spec = mc.metric("camera12_yaw_err_aligned_deg")
    assert spec.name == "camera{k}_yaw_err_aligned_deg" and spec.index == "k"
    assert mc.unit_of("camera12_yaw_err_aligned_deg") == "deg"
    assert mc.bound_of("camera12_yaw_err_aligned_deg") == "camera12_yaw_bound_aligned_deg"
    assert mc.ratio_of("camera12_yaw_err_aligned_deg") == "camera12_yaw_err_aligned_over_bound"
    assert mc.metric("camera_trans_err_m").index is None
    assert mc.bound_of("beacon3_trans_err_m") == "beacon3_trans_bound_m"
    assert mc.bound_of("robot_heading_rmse_deg") == "robot_heading_bound_deg"
    assert mc.bound_of("robot_ate_aligned_m") == "robot_ate_bound_aligned_m"
    assert mc.bound_of("robot_heading_rmse_aligned_deg") is None
    assert mc.seed_rms_of("calibration1_scale_err") == ("calibration1_scale_err_rms",
                                                        "calibration1_scale_err_rms_over_bound")
    assert mc.seed_rms_of("camera0_trans_err_m") == ("camera0_trans_err_rms_m",
                                                     "camera0_trans_err_rms_over_bound")
    assert mc.seed_rms_of("nees_robot") is None
    assert mc.unit_of("convergence_update") == "update" and mc.unit_of("ms_per_update") == "ms"
    assert mc.metric("nees_beacons").ideal == 2.0
    assert mc.metric("realtime_factor").better == "higher"
    assert mc.is_timing("ms_per_update") and not mc.is_timing("robot_ate_m")
    assert not mc.is_timing("param:particles_max")
    # the pattern itself is a valid name to look up
    assert mc.metric("beacon{j}_trans_err_m") is mc.metric("beacon0_trans_err_m")
    for unknown in ("camera_trans_err", "cameraX_trans_err_m", "camera-1_trans_err_m", "seed"):
        assert mc.find(unknown) is None and not mc.is_metric(unknown)
    with pytest.raises(mc.MetricCatalogueError, match="not a metric"):
        mc.unit_of("camera_trans_err")
    assert issubclass(mc.MetricCatalogueError, InputError)


def test_report_default_columns_are_catalogued_and_used_by_the_report() -> None:
    from slacbench.eval.report import DEFAULT_COLUMNS

    for col in mc.REPORT_COLUMNS:
        spec = mc.metric(col.metric)
        assert spec.index is None, col.metric  # a default column must exist for every recording
    assert [(c.metric, c.label, c.format) for c in DEFAULT_COLUMNS] == [
        (c.metric, c.label, c.format) for c in mc.report_columns()]


def test_directions_agree_with_the_regression_rules() -> None:
    # slac regress still infers directions from name patterns; they must not contradict the
    # catalogue for any metric it compares
    from slacbench.eval.regress import rule_for

    compared = 0
    for name in mc.names_for(n_cameras=2, n_beacons=2, n_groups=1):
        rule = rule_for(name)
        if rule is None:
            continue
        compared += 1
        spec = mc.metric(name)
        assert rule.better == spec.better, name
        if spec.better == "ideal":
            assert rule.ideal == spec.ideal, name
    assert compared > 10


def test_readme_table_is_the_catalogue() -> None:
    text = README.read_text()
    block = mc.readme_table(text)
    assert block is not None, f"README.md lacks the markers {mc.README_BEGIN!r} ... {mc.README_END!r}"
    assert block == mc.readme_block(), (
        f"README.md's metric table differs from slacbench.eval.metric_catalogue; regenerate it "
        f"from the repository root with `{mc.REGENERATE}`")


def test_rendered_table_names_every_metric() -> None:
    table = mc.render_markdown()
    for spec in mc.CATALOGUE:
        assert f"`{spec.name}`" in table, spec.name
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    assert all(line.count(" | ") == 6 for line in rows)  # no stray pipes from definitions


def test_command_writes_and_checks_a_readme(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{mc.README_BEGIN}\nstale\n{mc.README_END}\n\nafter\n")
    assert mc.main(["--check", "--readme", str(readme)]) == 1
    assert mc.REGENERATE in capsys.readouterr().err
    assert mc.main(["--write-readme", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\n") and text.endswith("\n\nafter\n") and "stale" not in text
    assert mc.main(["--check", "--readme", str(readme)]) == 0
    assert mc.main([]) == 0 and "`robot_ate_m`" in capsys.readouterr().out
    readme.write_text("no markers\n")
    with pytest.raises(mc.MetricCatalogueError, match="markers"):
        mc.main(["--write-readme", "--readme", str(readme)])
