"""What users hit: a reused --out keeps nothing of the earlier run and a user's own folder is
never replaced; settings that would exhaust memory, a source without cameras to render, a bad
--seed or --set are one line with exit 2; a closed stdout pipe ends quietly."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest

from slacbench.core.recording import save_recording
from slacbench.core.resources import MEMORY_LIMIT_ENV, ResourceError, check_memory
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.datasets.sources import SourceSpec
from slacbench.estimators import registry
from slacbench.eval import run_files
from slacbench.eval.cli import EXIT_BROKEN_PIPE, main
from slacbench.eval.commands import EXIT_INPUT, EXIT_OK
from slacbench.eval.pipeline import run_estimator


def error_lines(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def one_error(capsys, *parts: str) -> str:
    lines = error_lines(capsys)
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert all(p in lines[0] for p in parts), lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def recording_without_truth(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "no-truth"
    rec = simulate(load_scenario("tiny-2cam"), 0)
    save_recording(dataclasses.replace(rec, ground_truth=None), path)
    return path


# -- --out holds one run's files ---------------------------------------------------------------


def test_a_reused_out_keeps_nothing_of_the_earlier_run(tmp_path, capsys, recording_without_truth):
    out = tmp_path / "out"
    opts = ["-e", "dead-reckoning", "--out", str(out), "--no-plot", "--no-bound", "-q"]
    assert main(["run", "tiny-2cam", *opts]) == EXIT_OK
    assert (out / "groundtruth_tum.txt").is_file()
    assert main(["run", str(recording_without_truth), *opts]) == EXIT_OK
    capsys.readouterr()
    assert not (out / "groundtruth_tum.txt").exists()  # the other source's truth is gone
    assert json.loads((out / "metrics.json").read_text())["source"] == str(recording_without_truth)
    assert not [p.name for p in out.iterdir() if p.name.startswith("groundtruth")]
    assert [p.name for p in tmp_path.iterdir()] == ["out"]  # no temporary folder left beside


@pytest.mark.parametrize("kind", ["user-folder", "foreign-run-json", "file"])
def test_an_out_that_is_not_a_run_folder_is_refused_untouched(tmp_path, capsys, kind):
    out = tmp_path / "mine"
    if kind == "file":
        out.write_text("my notes\n")
    else:
        out.mkdir()
        (out / "notes.txt").write_text("my notes\n")
        if kind == "foreign-run-json":
            (out / "run.json").write_text('{"format": "something-else"}\n')
    before = sorted(p.name for p in out.iterdir()) if out.is_dir() else out.read_text()
    assert main(["run", "tiny-2cam", "-e", "dead-reckoning", "--out", str(out), "-q"]) \
        == EXIT_INPUT
    one_error(capsys, "output folder", str(out))
    after = sorted(p.name for p in out.iterdir()) if out.is_dir() else out.read_text()
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["mine"]


def test_an_interrupted_write_leaves_the_earlier_run_whole(tmp_path, monkeypatch):
    spec = SourceSpec.parse("tiny-2cam")
    record = run_estimator(registry.create("dead-reckoning"), spec.load(0), 0, spec,
                           with_bound=False)
    out = tmp_path / "out"
    run_files.write_run_files(record, out, plot=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def broken(*_: object) -> dict:
        raise RuntimeError("disk full")

    monkeypatch.setattr(run_files, "sensors_document", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        run_files.write_run_files(record, out, plot=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_an_empty_folder_is_used(tmp_path):
    (tmp_path / "empty").mkdir()
    assert run_files.check_output_folder(tmp_path / "empty") == (tmp_path / "empty").absolute()


# -- memory limits -----------------------------------------------------------------------------


def test_a_scenario_that_would_exhaust_memory_is_one_line(tmp_path, capsys):
    toml = tmp_path / "long.toml"
    toml.write_text('name = "long"\n[robot]\nduration = 1e9\n')
    assert main(["run", str(toml), "-e", "dead-reckoning", "--out", str(tmp_path / "o")]) \
        == EXIT_INPUT
    one_error(capsys, "scenario 'long'", "5000000001 frames", "needs about", "TiB",
              "limit of 4 GiB", MEMORY_LIMIT_ENV)


def test_a_particle_count_that_would_exhaust_memory_is_one_line(tmp_path, capsys):
    assert main(["run", "tiny-2cam", "-e", "sir", "--set", "particles_min=100000000",
                 "--set", "particles_max=100000000", "--out", str(tmp_path / "o"), "-q"]) \
        == EXIT_INPUT
    one_error(capsys, "sir (", "particles_max=100000000 particles x 9 states", "GiB",
              "limit of 4 GiB")
    assert not (tmp_path / "o").exists()


def test_mcl_particles_are_checked_too(monkeypatch):
    rec = simulate(load_scenario("tiny-2cam"), 0)
    mcl = registry.create("mcl", {"min_particles": "10", "max_particles": "100000000"})
    with pytest.raises(ResourceError, match="max_particles=100000000 particles"):
        mcl.check_resources(rec)
    registry.create("mcl").check_resources(rec)  # the defaults fit


def test_the_limit_comes_from_the_environment(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "64")
    check_memory("a 40 GiB thing", 40 * 1024.0**3)  # fits the raised limit
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "0.001")  # 1 MiB: not even tiny-2cam's frames fit
    assert main(["run", "tiny-2cam", "-e", "dead-reckoning", "--out", str(tmp_path / "o")]) \
        == EXIT_INPUT
    one_error(capsys, "scenario 'tiny-2cam'", "limit of 1.02 MiB")
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "lots")
    with pytest.raises(ResourceError, match=f"{MEMORY_LIMIT_ENV} must be a positive number"):
        check_memory("anything", 1.0)


def test_rendering_checks_the_image_memory(monkeypatch):
    from slacbench.datasets.image_pipeline import check_renderable

    scenario = load_scenario("tiny-2cam")
    check_renderable(scenario)
    huge = dataclasses.replace(scenario, cameras=dataclasses.replace(
        scenario.cameras, width=60_000, height=60_000))
    with pytest.raises(ResourceError, match="2 cameras of 60000 x 60000 px needs about"):
        check_renderable(huge)


# -- one-line messages -------------------------------------------------------------------------


def test_images_of_a_scenario_without_cameras_is_one_line(tmp_path, capsys):
    assert main(["run", "beacons-4+images", "-e", "ekf", "--out", str(tmp_path / "o")]) \
        == EXIT_INPUT
    one_error(capsys, "scenario 'beacons-4' has no cameras to render")


@pytest.mark.parametrize("seed", ["-1", "x"])
@pytest.mark.parametrize("command", ["run", "simulate"])
def test_a_bad_seed_names_the_option(tmp_path, capsys, command, seed):
    args = [command, "tiny-2cam", "--seed", seed, "--out", str(tmp_path / "o")]
    if command == "run":
        args += ["-e", "dead-reckoning"]
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == EXIT_INPUT
    lines = error_lines(capsys)
    assert f"argument --seed: expected a non-negative integer, got '{seed}'" in lines[-1]
    assert not any("Traceback" in ln for ln in lines)


@pytest.mark.parametrize(("setting", "parts"), [
    ("particles_min=abc", ("setting 'particles_min'", "'abc'", "as int")),
    ("cloud_updates=1.5", ("setting 'cloud_updates'", "'1.5'", "list of int")),
    ("cloud_updates=inf", ("setting 'cloud_updates'", "'inf'", "list of int")),
    ("kld_bin_xy=0", ("kld_bin_xy must be > 0, got 0.0",)),
])
def test_a_wrong_type_set_names_the_key_and_type(tmp_path, capsys, setting, parts):
    assert main(["run", "tiny-2cam", "-e", "sir", "--set", setting,
                 "--out", str(tmp_path / "o")]) == EXIT_INPUT
    one_error(capsys, *parts)


def test_an_infinite_cloud_update_in_code_is_a_config_error():
    from slacbench.estimators.base import ConfigError
    from slacbench.estimators.sir import SIRConfig

    with pytest.raises(ConfigError, match=r"cloud_updates must be a tuple of int, got \(inf,\)"):
        SIRConfig(cloud_updates=(float("inf"),))


def test_a_closed_stdout_pipe_ends_quietly():
    proc = subprocess.Popen([sys.executable, "-m", "slacbench.eval.cli", "list"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader is gone before the first line (`slac list | head -0`)
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == EXIT_BROKEN_PIPE
    assert err == ""

