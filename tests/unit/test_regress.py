"""Accuracy regression: a baseline reproduces itself, a degraded estimator fails ``slac regress``,
an estimator that is not installed is only noted."""

from __future__ import annotations

import importlib
import json
import math
import sys
from pathlib import Path

import pytest

from slacbench.datasets.sources import SourceSpec
from slacbench.eval.commands import EXIT_FAILED, EXIT_OK
from slacbench.eval.orchestration import make_executor
from slacbench.eval.plan import parse_sweep
from slacbench.eval.regress import (
    BASELINE_FORMAT,
    DEFAULT_ENVIRONMENTS,
    DETECTABLE_CHANGE,
    SPREAD_MARGIN,
    Baseline,
    BaselineEntry,
    Environment,
    MetricRule,
    RegressionError,
    check_regression,
    compare,
    make_baseline,
    rule_for,
    summarize,
    with_spreads,
)

ROOT = Path(__file__).resolve().parents[2]

PLUGIN = '''
"""Odometry integration, installed only for this test; BIAS degrades it."""
import numpy as np
from slacbench.estimators.base import Estimate, Estimator, EstimatorConfig
from slacbench.core.models import integrate_odometry

BIAS = {bias!r}


class FragileOdometry(Estimator):
    name = "fragile-odometry"
    config_type = EstimatorConfig

    def run(self, recording, rng):
        u = np.array(recording.odometry)
        u[1:, 0] *= 1.0 + BIAS
        robot = integrate_odometry(recording.prior.robot_mean, u)
        cams = np.broadcast_to(recording.prior.camera_mean,
                               (recording.n_frames, recording.n_cameras, 3)).copy()
        return Estimate(timestamps=np.array(recording.timestamps), robot=robot,
                        update_seconds=np.zeros(recording.n_frames), cameras=cams)
'''


def install_plugin(root: Path, bias: float) -> None:
    """A plugin package on sys.path with its entry point (spawned workers inherit sys.path)."""
    (root / "fragile_odometry.py").write_text(PLUGIN.format(bias=bias))
    info = root / "fragile_odometry-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fragile-odometry\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[slacbench.estimators]\nfragile-odometry = fragile_odometry:FragileOdometry\n")
    importlib.invalidate_caches()
    sys.modules.pop("fragile_odometry", None)


def subset(tmp_path: Path):
    return parse_sweep({
        "seeds": [0, 1],
        "study": [{"name": "regress",
                   "sources": [{"source": "tiny-2cam", "set": {"robot.duration": 5.0}}],
                   "estimators": ["dead-reckoning", "fragile-odometry"], "bound": False}],
    }, tmp_path)


@pytest.fixture
def plugin_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    root = tmp_path / "plugin"
    root.mkdir()
    install_plugin(root, 0.0)
    monkeypatch.syspath_prepend(str(root))
    yield root
    sys.modules.pop("fragile_odometry", None)


def test_baseline_reproduces_and_degraded_estimator_fails(tmp_path: Path, plugin_dir: Path,
                                                          capsys) -> None:
    from slacbench.eval.cli import main

    with make_executor(workers=2) as ex:
        baseline = make_baseline(subset(tmp_path), ex, progress=False)
        path = baseline.save(tmp_path / "baseline.json")
        loaded = Baseline.load(path)
        assert {e.estimator for e in loaded.entries} == {"dead-reckoning", "fragile-odometry"}
        assert all(e.status == "ok" and e.metrics for e in loaded.entries)
        assert loaded.entries[0].seeds == (0, 1)
        same = check_regression(loaded, ex, progress=False)
    assert same.passed and same.compared > 0 and not same.better

    install_plugin(plugin_dir, 0.25)  # odometry now reads 25 % long: the robot error grows
    assert main(["regress", "--baseline", str(path), "--workers", "1", "--no-progress"]) == EXIT_FAILED
    out = capsys.readouterr().out
    assert "REGRESSION" in out and "fragile-odometry on tiny-2cam" in out
    assert "robot_ate_m" in out
    assert "dead-reckoning" not in out.split("FAIL")[0].split("REGRESSION")[1]


def test_compare_notes_improvements_new_estimators_and_missing_ones() -> None:
    src = SourceSpec("tiny-2cam")
    base = Baseline((
        BaselineEntry("a", src, (), (0,), {"err_m": 1.0, "nees_robot": 3.0},
                      {"err_m": 0.1, "nees_robot": 0.35}, {"err_m": "lower", "nees_robot": "ideal"},
                      ideals={"nees_robot": 3.0}),
        BaselineEntry("gone", src, (), (0,), {"err_m": 1.0}, {"err_m": 0.1}, {"err_m": "lower"}),
    ))
    now = [BaselineEntry("a", src, (), (0,), {"err_m": 0.5, "nees_robot": 9.0}, {}, {})]
    report = compare(base, now, ["a", "new"])
    assert not report.passed
    worse = {(c.entry.split()[0], c.metric, c.kind) for c in report.worse}
    assert worse == {("a", "nees_robot", "worse")}
    assert [(c.metric, c.kind) for c in report.better] == [("err_m", "better")]
    assert any("new" in n for n in report.notes)
    assert any("gone is not installed" in n for n in report.notes)
    text = report.text()
    assert "REGRESSION" in text and "improved" in text and "FAIL" in text


def test_installed_estimator_without_its_runs_fails_one_not_installed_is_a_note() -> None:
    src = SourceSpec("tiny-2cam")
    entry = {"metrics": {"e_m": 1.0}, "tolerances": {"e_m": 0.1}, "better": {"e_m": "lower"}}
    base = Baseline((BaselineEntry("here", src, (), (0,), **entry),
                     BaselineEntry("plugin-not-installed", src, (), (0,), **entry)))
    report = compare(base, [], ["here"])
    assert [(c.entry, c.kind) for c in report.worse] == [("here on tiny-2cam", "missing")]
    assert any("plugin-not-installed is not installed" in n for n in report.notes)
    assert compare(base, [BaselineEntry("here", src, (), (0,), {"e_m": 1.0}, {}, {})],
                   ["here"]).passed


def test_committed_baseline_passes_without_the_example_plugin(capsys) -> None:
    """A plain `pip install -e .` lacks tests/plugin_example: its baseline entries are noted.

    The committed baseline, cut to the example plugin's entries and dead reckoning's (cheap to
    rerun), is checked as if the plugin were not installed.
    """
    full = Baseline.load(ROOT / "reports" / "baseline.json")
    plugin = "example-constant-velocity"
    kept = tuple(e for e in full.entries if e.estimator in (plugin, "dead-reckoning"))
    assert {e.estimator for e in kept} == {plugin, "dead-reckoning"}
    from slacbench.estimators import registry

    installed = [n for n in registry.available() if n != plugin]
    with make_executor(workers=2) as ex:
        report = check_regression(Baseline(kept), ex, available=installed, progress=False)
    assert report.passed, report.text()
    assert report.compared > 0
    assert any(n.startswith(f"{plugin} is not installed") for n in report.notes)


def test_regress_command_passes_on_a_baseline_of_estimators_not_installed(tmp_path: Path,
                                                                          capsys) -> None:
    from slacbench.eval.cli import main

    src = SourceSpec("tiny-2cam")
    path = Baseline((BaselineEntry("no-such-plugin", src, (), (0, 1), {"robot_ate_m": 0.1},
                                   {"robot_ate_m": 0.01}, {"robot_ate_m": "lower"}),)).save(
        tmp_path / "baseline.json")
    assert main(["regress", "--baseline", str(path), "--workers", "1",
                 "--no-progress"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "no-such-plugin is not installed: its 1 baseline entry not compared" in out


def test_nan_where_the_baseline_was_finite_is_a_regression() -> None:
    src = SourceSpec("tiny-2cam")
    base = Baseline((BaselineEntry("a", src, (), (0,), {"e": 1.0}, {"e": 0.1}, {"e": "lower"}),))
    now = [BaselineEntry("a", src, (), (0,), {"e": math.nan}, {}, {})]
    assert not compare(base, now, ["a"]).passed


def test_rules_skip_timing_and_pick_directions() -> None:
    assert rule_for("ms_per_update") is None
    assert rule_for("wall_seconds") is None
    nees = rule_for("nees_robot")
    assert nees is not None and (nees.better, nees.ideal) == ("ideal", 3.0)
    assert rule_for("robot_ate_m").better == "lower"
    assert rule_for("camera_trans_err_over_bound").better == "lower"
    for skipped in ("camera1_trans_err_m", "robot_ate_bound_m", "camera_yaw_bound_aligned_deg",
                    "calibration0_scale_bound", "convergence_time_s"):
        assert rule_for(skipped) is None, skipped
    with pytest.raises(ValueError):
        MetricRule("x", "sideways")  # type: ignore[arg-type]


def test_malformed_baseline_files(tmp_path: Path) -> None:
    with pytest.raises(RegressionError, match="no baseline file .*none.json$"):
        Baseline.load(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": 99}))
    with pytest.raises(RegressionError, match="format 99.*make baseline"):
        Baseline.load(bad)
    bad.write_text(json.dumps({"format": BASELINE_FORMAT, "entries": [{"estimator": "a"}]}))
    with pytest.raises(RegressionError, match="malformed"):
        Baseline.load(bad)
    bad.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(RegressionError, match="cannot read baseline"):
        Baseline.load(bad)


def test_regress_outside_the_repository_says_where_it_looked(tmp_path: Path, capsys,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """The default baseline path is relative: elsewhere the message names the folder it looked
    in and the way out, not `make baseline` (the committed file exists in the repository)."""
    from slacbench.eval.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["regress", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(tmp_path / "reports" / "baseline.json") in err and "--baseline" in err
    assert "make baseline" not in err
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "regress.toml").write_text("")  # a checkout without its baseline
    assert main(["regress", "--no-progress"]) == 2
    assert "make baseline" in capsys.readouterr().err


def test_baseline_entry_keeps_the_whole_source_spec(tmp_path: Path) -> None:
    """A windowed, modified source comes back from the file as the same runs (same keys)."""
    src = SourceSpec("paper-3cam", n_cameras=2, scenario_set=(("robot.duration", 20.0),),
                     detections="images", window=(5, 40))
    entry = BaselineEntry("sir", src, (("particles_max", "2000"),), (0, 3), {"e_m": 0.5},
                          {"e_m": 0.05}, {"e_m": "lower"})
    path = Baseline((entry,)).save(tmp_path / "b.json")
    back = Baseline.load(path).entries[0]
    assert back.source == src
    assert [r.key for r in back.runs()] == [r.key for r in entry.runs()]
    plain = BaselineEntry("sir", SourceSpec("tiny-2cam"), (), (0,), {}, {}, {})
    assert Baseline.load(Baseline((plain,)).save(tmp_path / "p.json")).entries[0].source \
        == plain.source


# ----------------------------------------------------------------------------------------------
# Reproducible numbers: diverged runs by their flag, tolerances from measured spread
# ----------------------------------------------------------------------------------------------


def _rows(values: dict[int, dict[str, float]]) -> tuple[list, dict]:
    """Runs of one entry and their store rows: ``{seed: {metric: value}}``."""
    from slacbench.eval.plan import RunSpec

    runs = [RunSpec(SourceSpec("tiny-2cam"), "sir", (), seed, study="regress") for seed in values]
    rows = {r.key: {"status": "ok", **values[r.seed]} for r in runs}
    return runs, rows


def test_a_diverged_seed_is_compared_by_its_flag_alone() -> None:
    """A diverged run's NEES (1e30) changes with the machine: never averaged, never compared."""
    base_runs, base_rows = _rows({0: {"diverged": 1.0, "nees_cameras": 2e30, "robot_ate_m": 0.45},
                                  1: {"diverged": 0.0, "nees_cameras": 3.1, "robot_ate_m": 0.20}})
    (entry,) = summarize(base_runs, base_rows)
    assert entry.diverged_seeds == (0,)
    assert entry.metrics["nees_cameras"] == 3.1 and entry.metrics["robot_ate_m"] == 0.20
    assert entry.metrics["diverged"] == 0.5
    assert set(entry.per_seed["robot_ate_m"]) == {1}
    base = Baseline((entry,))

    # the same, but the diverged seed's numbers are other chaotic ones: passes
    runs, rows = _rows({0: {"diverged": 1.0, "nees_cameras": 4e29, "robot_ate_m": 3.0},
                        1: {"diverged": 0.0, "nees_cameras": 3.1, "robot_ate_m": 0.20}})
    assert compare(base, summarize(runs, rows), ["sir"]).passed

    # seed 1 diverges now too: a regression by the flag, its other metrics are not compared
    runs, rows = _rows({0: {"diverged": 1.0, "nees_cameras": 4e29, "robot_ate_m": 3.0},
                        1: {"diverged": 1.0, "nees_cameras": 1e9, "robot_ate_m": 9.0}})
    report = compare(base, summarize(runs, rows), ["sir"])
    assert [(c.metric, c.kind) for c in report.worse] == [("diverged", "worse")]

    # seed 0 recovers: noted, and the comparison stays on seed 1
    runs, rows = _rows({0: {"diverged": 0.0, "nees_cameras": 3.0, "robot_ate_m": 0.1},
                        1: {"diverged": 0.0, "nees_cameras": 3.1, "robot_ate_m": 0.20}})
    report = compare(base, summarize(runs, rows), ["sir"])
    assert not report.worse
    assert any("seed(s) 0 diverged in the baseline and do not now" in n for n in report.notes)


def test_tolerances_come_from_the_measured_spread() -> None:
    runs, rows = _rows({0: {"diverged": 0.0, "robot_ate_m": 0.100, "camera_yaw_err_deg": 0.500},
                        1: {"diverged": 0.0, "robot_ate_m": 0.300, "camera_yaw_err_deg": 0.700}})
    ref = summarize(runs, rows)
    # an environment that moves the ATE by 1e-5 m and the yaw error by 0.02 deg (3.3 %)
    runs2, rows2 = _rows({0: {"diverged": 0.0, "robot_ate_m": 0.10001, "camera_yaw_err_deg": 0.52},
                          1: {"diverged": 0.0, "robot_ate_m": 0.30001, "camera_yaw_err_deg": 0.72}})
    (entry,) = with_spreads(ref, {"other": summarize(runs2, rows2)})
    assert entry.spreads["robot_ate_m"] == pytest.approx(1e-5)
    # the floor (3 % of 0.2 m) is above 10 x the spread
    assert entry.tolerances["robot_ate_m"] == pytest.approx(0.03 * 0.2)
    # 10 x 0.02 deg would hide a 10 % change of 0.6 deg: not reproducible, not compared
    assert "camera_yaw_err_deg" not in entry.metrics
    assert entry.unreproducible["camera_yaw_err_deg"] == pytest.approx(0.02)
    # an environment where another seed diverges: the flag is not reproducible either
    runs3, rows3 = _rows({0: {"diverged": 1.0, "robot_ate_m": 0.1}, 1: {"diverged": 0.0,
                                                                         "robot_ate_m": 0.3}})
    (flaky,) = with_spreads(ref, {"other": summarize(runs3, rows3)})
    assert "diverged" in flaky.unreproducible and "diverged" not in flaky.metrics
    back = Baseline.load(Baseline((entry,), environments=("other",)).save(
        Path(__import__("tempfile").mkdtemp()) / "b.json"))
    assert back.entries[0] == entry and back.environments == ("other",)


def _worse_by(entry: BaselineEntry, factor: float) -> BaselineEntry:
    """``entry`` with every compared metric made ``factor`` worse, seed by seed."""
    def worse(name: str, v: float) -> float:
        if name == "diverged":
            return v
        b = entry.better[name]
        if b == "lower":
            return v * (1 + factor)
        if b == "higher":
            return v * (1 - factor)
        ideal = entry.ideals.get(name, 1.0)
        return v * (1 + factor) if v >= ideal else v / (1 + factor)

    per_seed = {k: {s: worse(k, v) for s, v in seeds.items()} for k, seeds in entry.per_seed.items()}
    metrics = {k: worse(k, v) for k, v in entry.metrics.items()}
    from dataclasses import replace

    return replace(entry, metrics=metrics, per_seed=per_seed)


def test_committed_baseline_sees_every_estimator_made_ten_percent_worse() -> None:
    """Every compared metric of the committed baseline fails when 10 % worse (unless it is at
    its absolute floor, near zero), and every entry fails; unchanged, all pass."""
    base = Baseline.load(ROOT / "reports" / "baseline.json")
    assert base.environments, "the tolerances were sized from measured spread"
    names = [e.estimator for e in base.entries]
    same = compare(base, list(base.entries), names)
    assert same.passed and not same.better
    report = compare(base, [_worse_by(e, DETECTABLE_CHANGE) for e in base.entries], names)
    failed = {(c.entry, c.metric) for c in report.worse}
    for e in base.entries:
        if e.status != "ok":
            continue
        assert any(entry == e.name for entry, _ in failed), e.name
        for name, tol in e.tolerances.items():
            rule = rule_for(name)
            at_floor = rule is not None and math.isclose(tol, rule.absolute)
            if name != "diverged" and not at_floor:
                assert (e.name, name) in failed, (e.name, name)
                # the measured spread is far inside the tolerance
                assert SPREAD_MARGIN * e.spreads.get(name, 0.0) <= tol + 1e-15


def test_environment_specs_parse_and_refuse() -> None:
    env = Environment.parse("generic=NUMBA_CPU_NAME=generic,OPENBLAS_CORETYPE=Prescott")
    assert env.variables == {"NUMBA_CPU_NAME": "generic", "OPENBLAS_CORETYPE": "Prescott"}
    assert Environment.parse(f"this=@{sys.executable}").python == sys.executable
    for bad in ("nothing", "x=", "x=@/no/such/python", "x=A"):
        with pytest.raises(RegressionError):
            Environment.parse(bad)
    assert {e.name for e in DEFAULT_ENVIRONMENTS} == {"numba-generic-cpu", "openblas-prescott"}


def test_gate_passes_in_another_numeric_environment_and_fails_ten_percent_worse(
        tmp_path: Path) -> None:
    """A baseline whose tolerances were measured under other numeric environments passes when
    rerun in one of them (a child process with numba for a generic CPU and OpenBLAS's Prescott
    kernel), and fails when the same runs are made 10 % worse."""
    import subprocess

    sweep = tmp_path / "subset.toml"
    sweep.write_text(
        'seeds = [0, 1]\n[[study]]\nname = "regress"\nestimators = ["gtsam-batch", "ekf"]\n'
        'sources = [{ source = "tiny-2cam", set = { "robot.duration" = 8.0 } }]\n')
    from slacbench.eval.plan import load_sweep

    env = Environment("generic", {"NUMBA_CPU_NAME": "generic", "OPENBLAS_CORETYPE": "Prescott"})
    with make_executor(workers=2) as ex:
        baseline = make_baseline(load_sweep(sweep), ex, progress=False, sweep_file=sweep,
                                 environments=[env])
    path = baseline.save(tmp_path / "baseline.json")
    assert all(e.spreads for e in baseline.entries)
    child = subprocess.run([sys.executable, "-m", "slacbench.eval.cli", "regress", "--baseline",
                            str(path), "--no-progress", "--workers", "1"],
                           env={**__import__("os").environ, **env.variables},
                           capture_output=True, text=True)
    assert child.returncode == EXIT_OK, child.stdout + child.stderr
    names = [e.estimator for e in baseline.entries]
    report = compare(baseline, [_worse_by(e, DETECTABLE_CHANGE) for e in baseline.entries], names)
    assert {c.entry for c in report.worse} == {e.name for e in baseline.entries}
