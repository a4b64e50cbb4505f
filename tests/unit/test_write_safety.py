"""No command loses, mixes or half-writes data (slacbench.core.output): an output is never one
of its inputs; a folder is replaced only by the kind of command that wrote it (a run folder by a
run, a recording by a recording), a file only when it is what the command writes; a full disk
is one `error:` line naming the file, with the earlier output intact and no temporary left.

Each test reproduces a problem a user trial found, and checks the data that was at risk."""

from __future__ import annotations

import errno
import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from slacbench.core import output
from slacbench.core.output import OutputError, check_apart, staged_folder, write_text
from slacbench.core.recording import RECORDING_FOLDER, load_recording, save_recording
from slacbench.datasets.scenario import load_scenario
from slacbench.datasets.simulator import simulate
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_INPUT, EXIT_OK
from slacbench.eval.store import ResultsStore, export_csv, read_results

RUN = ["-e", "dead-reckoning", "--no-plot", "--no-bound", "-q"]


def one_error(capsys: pytest.CaptureFixture[str], *parts: str) -> str:
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert all(p in lines[0] for p in parts), lines[0]
    return lines[0]


def contents(path: Path) -> dict[str, bytes] | bytes:
    """Every file under a folder by relative path with its bytes (a file: its bytes)."""
    if path.is_file():
        return path.read_bytes()
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*"))
            if p.is_file()}


def names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory):
    return simulate(load_scenario("tiny-2cam"), 0)


@pytest.fixture
def rec_dir(tmp_path: Path, recording) -> Path:
    return save_recording(recording, tmp_path / "rec")


def small_store(path: Path, keys: tuple[str, ...] = ("run-a", "run-b")) -> Path:
    with ResultsStore(path, create=True) as store:
        store.add_many([{"key": k, "study": "s", "estimator": "ekf", "seed": i, "status": "ok",
                         "robot_ate_m": 0.1 * (i + 1)} for i, k in enumerate(keys)])
    return path


# -- 1. results export onto its own store, or onto a file it did not write -------------------


def test_results_export_onto_its_own_store_is_refused_and_the_store_intact(tmp_path, capsys):
    store = small_store(tmp_path / "runs.sqlite")
    before = store.read_bytes()
    os.link(store, tmp_path / "hard-link.csv")
    (tmp_path / "sym-link.csv").symlink_to(store)
    for target in (store, tmp_path / "." / "runs.sqlite", tmp_path / "hard-link.csv",
                   tmp_path / "sym-link.csv", Path(f"{store}-wal")):
        assert main(["results", "export", str(store), "--csv", str(target)]) == EXIT_INPUT
        one_error(capsys, str(target))
        assert store.read_bytes() == before
    assert len(read_results(store)) == 2
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_results_export_replaces_only_its_own_earlier_export(tmp_path, capsys):
    store = small_store(tmp_path / "runs.sqlite")
    notes = tmp_path / "notes.csv"
    notes.write_text("my,own\n1,2\n")
    assert main(["results", "export", str(store), "--csv", str(notes)]) == EXIT_INPUT
    one_error(capsys, "notes.csv", "not a slacbench results CSV")
    assert notes.read_text() == "my,own\n1,2\n"
    # a results CSV holding runs this store lacks (another store's export, an old table)
    other = tmp_path / "other.csv"
    export_csv(small_store(tmp_path / "other.sqlite", ("run-z",)), other)
    held = other.read_bytes()
    assert main(["results", "export", str(store), "--csv", str(other)]) == EXIT_INPUT
    one_error(capsys, "other.csv", "1 run(s) that are not in", "slac results import")
    assert other.read_bytes() == held
    (tmp_path / "folder.csv").mkdir()
    assert main(["results", "export", str(store), "--csv", str(tmp_path / "folder.csv")]) \
        == EXIT_INPUT
    one_error(capsys, "folder.csv", "not a regular file")
    # the store's own earlier export is replaced whole
    mine = tmp_path / "mine.csv"
    assert main(["results", "export", str(store), "--csv", str(mine)]) == EXIT_OK
    first = mine.read_bytes()
    assert main(["results", "export", str(store), "--csv", str(mine)]) == EXIT_OK
    assert mine.read_bytes() == first
    capsys.readouterr()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_results_import_refuses_a_csv_that_is_the_store(tmp_path, capsys):
    store = small_store(tmp_path / "runs.sqlite")
    before = store.read_bytes()
    assert main(["results", "import", str(store), "--csv", str(store)]) == EXIT_INPUT
    one_error(capsys, "is the input")
    assert store.read_bytes() == before


# -- 2. one rule for every folder a command writes ---------------------------------------------


def user_folder(path: Path) -> Path:
    path.mkdir()
    (path / "notes.txt").write_text("my notes\n")
    return path


def run_folder(path: Path) -> Path:
    assert main(["run", "tiny-2cam", *RUN, "--out", str(path)]) == EXIT_OK
    return path


@pytest.mark.parametrize("kind", ["user-folder", "run-folder", "recording-plus-notes", "file"])
def test_simulate_replaces_only_an_earlier_recording(tmp_path, capsys, rec_dir, kind):
    out = tmp_path / "out"
    if kind == "user-folder":
        user_folder(out)
    elif kind == "run-folder":
        run_folder(out)
    elif kind == "recording-plus-notes":
        out = rec_dir
        (out / "notes.txt").write_text("my notes\n")
    else:
        out.write_text("my notes\n")
    capsys.readouterr()
    before = contents(out)
    assert main(["simulate", "tiny-2cam", "--out", str(out)]) == EXIT_INPUT
    one_error(capsys, "output folder", str(out))
    assert contents(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_simulate_replaces_an_earlier_recording_whole(tmp_path, capsys, rec_dir):
    assert main(["simulate", "tiny-2cam", "--seed", "3", "--out", str(rec_dir)]) == EXIT_OK
    capsys.readouterr()
    assert names(rec_dir) == ["arrays.npz", "recording.json"]
    assert load_recording(rec_dir).n_frames > 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("command", [
    ["import-bag", "missing.bag", "--out"],
    ["detect", "--simulate", "tiny-2cam", "--recording"],
    ["detect", "--simulate", "tiny-2cam", "--recording", "{tmp}/new", "--frames"],
    ["detect", "--from-csv", "missing.csv", "--odometry", "o.csv", "--rig", "tiny-2cam",
     "--recording"],
    ["run", "tiny-2cam", *RUN, "--out"],
], ids=["import-bag", "detect-recording", "detect-frames", "detect-from-csv", "run"])
@pytest.mark.parametrize("kind", ["user-folder", "other-kind"])
def test_every_folder_writer_refuses_a_folder_it_did_not_write(tmp_path, capsys, rec_dir,
                                                               command, kind):
    """Refused before any work (the bag and the CSV do not even exist), left untouched: a
    user's folder, and a recording for a run (or a run folder for a recording)."""
    if kind == "user-folder":
        out = user_folder(tmp_path / "mine")
    elif command[0] == "run":
        out = rec_dir
    else:
        out = run_folder(tmp_path / "a-run")
    capsys.readouterr()
    before = contents(out)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in command] + [str(out)]
    assert main(argv) == EXIT_INPUT
    one_error(capsys, "output folder", str(out))
    assert contents(out) == before
    assert not (tmp_path / "new").exists()


def test_detect_refuses_a_csv_out_it_did_not_write_before_detecting(tmp_path, capsys):
    notes = tmp_path / "notes.csv"
    notes.write_text("my notes\n")
    assert main(["detect", "missing.avi", "--out", str(notes)]) == EXIT_INPUT
    one_error(capsys, "notes.csv", "not a detections CSV")
    assert notes.read_text() == "my notes\n"


def test_a_folder_of_one_kind_with_a_foreign_file_is_refused(tmp_path, recording):
    out = save_recording(recording, tmp_path / "rec")
    (out / "calibration.yaml").write_text("mine\n")
    with pytest.raises(OutputError, match="calibration.yaml"):
        save_recording(recording, out)
    assert (out / "calibration.yaml").read_text() == "mine\n"


# -- 3. a run's --out is its source, holds it or lies inside it --------------------------------


def test_run_with_its_source_recording_as_out_keeps_the_recording(tmp_path, capsys, rec_dir):
    before = contents(rec_dir)
    for out in (rec_dir, rec_dir / "run1", tmp_path):
        assert main(["run", str(rec_dir), *RUN, "--out", str(out)]) == EXIT_INPUT
        one_error(capsys, str(out))
        assert contents(rec_dir) == before
    assert not (rec_dir / "run1").exists()


def test_run_refuses_a_run_folder_holding_its_source(tmp_path, capsys, recording):
    """The trial's sequence: a recording simulated into a run folder (the old `slac simulate`
    wrote into any folder), then a run from it into the same folder deleted the recording."""
    out = run_folder(tmp_path / "out")
    save_recording(recording, tmp_path / "scratch")
    for name in ("recording.json", "arrays.npz"):
        (out / name).write_bytes((tmp_path / "scratch" / name).read_bytes())
    capsys.readouterr()
    before = contents(out)
    assert main(["run", str(out), *RUN, "--out", str(out)]) == EXIT_INPUT
    one_error(capsys, str(out))
    assert contents(out) == before
    load_recording(out)


def test_check_apart_refuses_same_containing_and_contained_outputs(tmp_path):
    src = tmp_path / "data" / "rec"
    src.mkdir(parents=True)
    (src / "a.toml").write_text("x = 1\n")
    for out, words in ((src, "is the input"), (tmp_path / "data", "contains the input"),
                       (src / "deeper" / "out", "is inside the input")):
        with pytest.raises(OutputError, match=words):
            check_apart(out, [src])
    with pytest.raises(OutputError, match="is the input"):
        check_apart(tmp_path / "data" / "." / "rec" / "a.toml", [src / "a.toml"])
    check_apart(tmp_path / "elsewhere", [src, "paper-3cam", None])  # names are no paths


def test_simulate_refuses_an_out_holding_its_scenario_file(tmp_path, capsys):
    folder = tmp_path / "project"
    folder.mkdir()
    scenario = folder / "room.toml"
    scenario.write_text((Path(load_scenario.__code__.co_filename).parent / "scenarios" /
                         "tiny-2cam.toml").read_text())
    # also refused by the kind rule; the containment is checked all the same
    with pytest.raises(OutputError, match="contains the input"):
        output.check_apart(folder, [str(scenario)])
    assert main(["simulate", str(scenario), "--out", str(folder)]) == EXIT_INPUT
    one_error(capsys, str(folder))
    assert scenario.is_file()


# -- 4. a full disk is one line, the earlier output intact, no temporary left ------------------


def fail_after(monkeypatch: pytest.MonkeyPatch, calls: int) -> None:
    """The disk fills on the ``calls``-th flush of a file to disk (every file slacbench
    writes is flushed before it is renamed into place)."""
    real = os.fsync
    count = [0]

    def fsync(fd: int) -> None:
        count[0] += 1
        if count[0] >= calls:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def no_temporaries(folder: Path) -> None:
    assert not [p for p in folder.rglob(".*")], list(folder.rglob(".*"))


@pytest.mark.parametrize("calls", [1, 3, 6, 9])
def test_a_full_disk_during_a_run_keeps_the_earlier_run(tmp_path, capsys, monkeypatch, rec_dir,
                                                        calls):
    out = run_folder(tmp_path / "out")
    capsys.readouterr()
    before = contents(out)
    fail_after(monkeypatch, calls)
    assert main(["run", str(rec_dir), *RUN, "--out", str(out)]) == EXIT_INPUT
    line = one_error(capsys, str(out) + os.sep, "No space left on device")
    assert ".new-" not in line and ".tmp" not in line  # the file the user knows, not a temporary
    assert contents(out) == before
    no_temporaries(tmp_path)


@pytest.mark.parametrize("calls", [1, 2])
def test_a_full_disk_while_saving_a_recording_keeps_the_earlier_one(tmp_path, capsys,
                                                                     monkeypatch, rec_dir, calls):
    before = contents(rec_dir)
    fail_after(monkeypatch, calls)
    assert main(["simulate", "tiny-2cam", "--seed", "5", "--out", str(rec_dir)]) == EXIT_INPUT
    one_error(capsys, str(rec_dir / ("arrays.npz" if calls == 1 else "recording.json")),
              "No space left on device")
    assert contents(rec_dir) == before
    no_temporaries(tmp_path)


def test_a_full_disk_during_a_results_export_keeps_the_earlier_export(tmp_path, capsys,
                                                                       monkeypatch):
    store = small_store(tmp_path / "runs.sqlite")
    csv_out = tmp_path / "runs.csv"
    export_csv(store, csv_out)
    before = csv_out.read_bytes()
    fail_after(monkeypatch, 1)
    assert main(["results", "export", str(store), "--csv", str(csv_out)]) == EXIT_INPUT
    one_error(capsys, f"{csv_out}: No space left on device")
    assert csv_out.read_bytes() == before
    no_temporaries(tmp_path)


def test_a_failed_write_names_its_file_and_leaves_no_temporary(tmp_path):
    with pytest.raises(OSError) as exc, staged_folder(tmp_path / "rec", RECORDING_FOLDER) as tmp:
        (tmp / "recording.json").write_text('{"format_version": 1}')
        raise OSError(errno.EDQUOT, os.strerror(errno.EDQUOT))  # a write that names no file
    assert exc.value.errno == errno.EDQUOT and exc.value.filename == str(tmp_path / "rec")
    assert names(tmp_path) == []
    (tmp_path / "ro").mkdir()
    os.chmod(tmp_path / "ro", 0o500)
    try:
        if os.access(tmp_path / "ro", os.W_OK):  # root writes anyway
            return
        with pytest.raises(OSError) as exc:
            write_text(tmp_path / "ro" / "x.csv", "a\n")
        assert exc.value.filename == str(tmp_path / "ro" / "x.csv")
    finally:
        os.chmod(tmp_path / "ro", 0o700)


def limited_run(argv: list[str], limit: int, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``slac ARGV`` in a child process whose files may not grow past ``limit`` bytes: a write
    past it fails with EFBIG (SIGXFSZ ignored), as a write to a full disk fails."""
    def limits() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run([sys.executable, "-m", "slacbench.eval.cli", *argv], cwd=cwd,
                          preexec_fn=limits, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("limit", [2_000, 20_000, 60_000])
def test_a_file_size_limit_during_a_run_is_one_line_in_a_child_process(tmp_path, capsys,
                                                                        rec_dir, limit):
    """2 kB: the run record's arrays; 20 kB: an export; 60 kB: the ROS bag, whose SQLite
    storage reports the failed write as its own error (it was a traceback)."""
    out = run_folder(tmp_path / "out")
    capsys.readouterr()
    before = contents(out)
    done = limited_run(["run", str(rec_dir), *RUN, "--out", str(out)], limit, tmp_path)
    assert done.returncode == EXIT_INPUT, done.stderr
    assert "Traceback" not in done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {out}{os.sep}"), lines
    assert contents(out) == before
    assert json.loads((out / "run.json").read_text())["format"] == "slacbench-run"
    no_temporaries(tmp_path)


def test_a_file_size_limit_while_simulating_keeps_the_earlier_recording(tmp_path, rec_dir):
    before = contents(rec_dir)
    done = limited_run(["simulate", "tiny-2cam", "--seed", "7", "--out", str(rec_dir)], 20_000,
                       tmp_path)
    assert done.returncode == EXIT_INPUT, done.stderr
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert lines == [f"error: {rec_dir / 'arrays.npz'}: File too large"]
    assert contents(rec_dir) == before
    no_temporaries(tmp_path)
