"""A sweep plan is checked before anything runs: each mistake a user made is one line naming
the study and the key (exit 2), and a plan that only fails at run time exits 3 unless
--allow-failures."""

from __future__ import annotations

from pathlib import Path

import pytest

from slacbench.core.recording import load_recording, save_recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_FAILED, EXIT_INPUT, EXIT_OK
from slacbench.eval.plan import SweepError, parse_sweep, validate_runs

ESTIMATORS = ["dead-reckoning", "sir"]


def plan_of(tmp_path: Path, sources: list, params: dict | None = None,
            estimators: list[str] | None = None):
    study = {"name": "s", "sources": sources, "estimators": estimators or ESTIMATORS,
             "params": params or {}}
    return parse_sweep({"name": "v", "results": "r.sqlite", "study": [study]}, tmp_path)


@pytest.mark.parametrize(("sources", "params", "message"), [
    # a grid key that is no setting, and a misspelt tied key
    (["tiny-2cam"], {"sir": {"particle_count": 10}}, "unknown setting 'particle_count'"),
    (["tiny-2cam"], {"sir": {"particles_min+particles_mx": 2000}},
     "unknown setting 'particles_mx'"),
    # a value of the wrong type, and one out of range only in combination
    (["tiny-2cam"], {"sir": {"particles_min": 2.5}}, "setting 'particles_min': cannot read"),
    (["tiny-2cam"], {"sir": {"particles_min": [100, 5000], "particles_max": 3000}},
     "particles_min=5000;particles_max=3000: sir needs 2 <= particles_min <= particles_max"),
    (["tiny-2cam"], {"sir": {"resampler": "bogus"}},
     "setting 'resampler': cannot read 'bogus' as one of multinomial, residual,"),
    # sources
    (["paper-3cm"], None, "source 'paper-3cm': unknown source 'paper-3cm'"),
    ([{"source": "tiny-2cam", "set": {"robot.durration": 3.0}}], None,
     "[robot] has no 'durration'"),
    ([{"source": "tiny-2cam", "set": {"robot.duration": "long"}}], None,
     "robot.duration='long': "),
    # an edit that drives the robot through the room's wall: refused by the plan, not a run
    ([{"source": "tiny-2cam", "set": {"robot.speed": 2.0}}], None,
     "scenario override(s) robot.speed=2.0: [robot] the loop drive leaves the 6 x 5 m room"),
    ([{"source": "tiny-2cam", "set": {"robot.duration": 1e9}}], None,
     "5000000001 frames"),
    ([{"source": "hall-5cam", "n_cameras": [2, 9]}], None, "hall-5cam has 5 cameras, not 9"),
    (["beacons-4+images"], None, "scenario 'beacons-4' has no cameras to render"),
    ([{"source": "tiny-2cam", "window": [0, 5000]}], None,
     "window 0:5000 exceeds the 101 frames of tiny-2cam"),
    ([{"source": "plaza2", "n_cameras": 2}], None, "source 'plaza2' is not a scenario"),
])
def test_each_mistake_is_one_error_naming_it(tmp_path, sources, params, message):
    plan = plan_of(tmp_path, sources, params)
    with pytest.raises(SweepError) as exc:
        plan.validate()
    text = str(exc.value)
    assert "\n" not in text and text.startswith("study 's'") and message in text, text


def test_a_table_value_is_refused_when_the_file_is_read(tmp_path):
    with pytest.raises(SweepError, match=r"params\.sir\.preset: .* not a table"):
        plan_of(tmp_path, ["tiny-2cam"], {"sir": {"preset": {"a": 1}}})


def test_recording_directories_are_loaded_and_their_window_checked(tmp_path):
    rec = tmp_path / "rec"
    save_recording(simulate(load_scenario("tiny-2cam"), 0), rec)
    frames = load_recording(rec).n_frames
    assert len(plan_of(tmp_path, [str(rec)]).validate()) == len(ESTIMATORS)
    with pytest.raises(SweepError, match=f"exceeds the {frames} frames"):
        plan_of(tmp_path, [{"source": str(rec), "window": [0, frames + 1]}]).validate()
    (rec / "arrays.npz").unlink()
    with pytest.raises(SweepError, match="not a recording directory"):
        plan_of(tmp_path, [str(rec)]).validate()


def test_a_valid_plan_validates_to_its_runs(tmp_path):
    plan = plan_of(tmp_path, ["tiny-2cam", {"source": "hall-5cam", "n_cameras": [2, 3]},
                              {"source": "plaza2", "window": [0, 100]}, "tiny-2cam+images"],
                   {"sir": {"particles_min+particles_max": [2000, 3000]}})
    runs = plan.validate()
    assert runs == plan.runs() and len(runs) == 5 * (1 + 2)
    validate_runs(runs)  # the same check for runs from elsewhere (the regression baseline)


def write_sweep(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(f'name = "cli"\nresults = "results/cli.sqlite"\nseeds = 1\n{body}')
    return path


def test_sweep_command_stops_before_the_first_run(tmp_path, capsys):
    path = write_sweep(tmp_path, """
[[study]]
name = "typo"
sources = ["tiny-2cam"]
estimators = ["sir"]
[study.params.sir]
"particles_min+particles_mx" = 2000
""")
    for extra in ([], ["--dry-run"]):
        assert main(["sweep", str(path), "--no-progress", *extra]) == EXIT_INPUT
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and err[0].startswith("error: study 'typo'") \
            and "'particles_mx'" in err[0], err
    assert not (tmp_path / "results").exists()  # nothing ran, nothing was written


def test_failed_runs_exit_3_unless_allowed(tmp_path, capsys):
    # valid settings that fail only when run: a map file that does not exist
    path = write_sweep(tmp_path, """
[[study]]
name = "runtime"
sources = [{ source = "tiny-2cam", set = { "robot.duration" = 4.0 } }]
estimators = ["mcl"]
bound = false
[study.params.mcl]
map_file = "no-such-map.yaml"
""")
    args = ["sweep", str(path), "--workers", "1", "--no-progress"]
    assert main(args) == EXIT_FAILED
    assert "1 failed" in capsys.readouterr().out
    assert main([*args, "--allow-failures"]) == EXIT_OK
    assert "1 failed run(s) recorded earlier" in capsys.readouterr().out
    # the report of that store: rendered either way, exit 3 unless failures are allowed
    report = ["report", str(path), "--render-only", "--no-progress"]
    assert main(report) == EXIT_FAILED
    assert main([*report, "--allow-failures"]) == EXIT_OK


