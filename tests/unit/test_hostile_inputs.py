"""What a hostile or careless user of the command line found: each bad input here is one
line ``error: ...`` naming the field or file, with exit code 2, never a traceback, a hang, a
silently ignored value or exit 0 on a wrong input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from slacbench.core.recording import RecordingError, load_recording, save_recording
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_INPUT

#: A short scenario: three seconds of tiny-2cam.
TINY = ["tiny-2cam", "--scenario", "robot.duration=3.0"]


def one_error(capsys, *parts: str) -> str:
    """The one line the command printed on stderr, which names every one of ``parts``."""
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert all(p in lines[0] for p in parts), lines[0]
    assert "Traceback" not in lines[0]
    return lines[0]


@pytest.fixture(scope="module")
def recording_dir(tmp_path_factory) -> Path:
    """A saved three-second tiny-2cam recording (with laser, map and ground truth)."""
    from slacbench.datasets.sources import SourceSpec

    spec = SourceSpec(source="tiny-2cam", scenario_set=(("robot.duration", 3.0),))
    out = tmp_path_factory.mktemp("rec") / "rec"
    save_recording(spec.load(0), out)
    return out


def _copy(recording_dir: Path, tmp_path: Path) -> Path:
    import shutil

    d = tmp_path / "rec"
    shutil.copytree(recording_dir, d)
    return d


def _edit_json(d: Path, edit) -> None:
    meta = json.loads((d / "recording.json").read_text())
    edit(meta)
    (d / "recording.json").write_text(json.dumps(meta))


def _edit_arrays(d: Path, edit) -> None:
    with np.load(d / "arrays.npz") as npz:
        arrays = {k: np.array(npz[k]) for k in npz.files}
    edit(arrays)
    with open(d / "arrays.npz", "wb") as fh:
        np.savez(fh, **arrays)


# -- recording.json: keys and values nothing reads, images no camera has ----------------------


@pytest.mark.parametrize(("edit", "expected"), [
    (lambda m: m.update(bogus=1), "unknown key(s) in the top level: 'bogus'"),
    (lambda m: m["laser"].update(bogus=1), "unknown key(s) in laser: 'bogus'"),
    (lambda m: m["occupancy"].update(bogus=1), "unknown key(s) in occupancy: 'bogus'"),
    (lambda m: m.update(format_version=1.0), "unsupported recording format 1.0"),
    (lambda m: m["cameras"][0].update(width=10**30), "camera 0 image width"),
    (lambda m: m["cameras"][1].update(cx=5000.0), "camera 1 cx 5000 px"),
    (lambda m: m["cameras"][0].update(cy=-1.0), "camera 0 cy -1 px"),
])
def test_a_recording_json_no_camera_or_reader_has_is_refused(recording_dir, tmp_path, edit,
                                                               expected):
    d = _copy(recording_dir, tmp_path)
    _edit_json(d, edit)
    with pytest.raises(RecordingError) as info:
        load_recording(d)
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_an_array_no_field_reads_is_refused(recording_dir, tmp_path):
    d = _copy(recording_dir, tmp_path)
    _edit_arrays(d, lambda a: a.update(bogus=np.zeros(3)))
    with pytest.raises(RecordingError, match="'bogus' belong to no field"):
        load_recording(d)
    # the laser's arrays without the JSON's laser section: dropped without a word before
    d = tmp_path / "nolaser"
    d.mkdir()
    for f in recording_dir.iterdir():
        (d / f.name).write_bytes(f.read_bytes())
    _edit_json(d, lambda m: m.pop("laser"))
    with pytest.raises(RecordingError, match="laser.angles"):
        load_recording(d)


def test_the_recording_as_saved_still_loads(recording_dir):
    rec = load_recording(recording_dir)
    assert rec.n_frames == 16 and rec.laser is not None and rec.occupancy is not None


# -- arrays.npz: odometry no robot reports -----------------------------------------------------


@pytest.mark.parametrize(("row", "column", "value", "expected"), [
    (0, 0, 1.0, "odometry row 0 must be zero"),
    (4, 0, 1e300, "odometry frame 4 moves 1e+300 m"),
    (5, 1, 50.0, "faster than 100 m/s"),
    (4, 2, 1e6, "odometry frame 4 turns 1e+06 rad"),
])
def test_odometry_no_robot_reports_is_refused(recording_dir, tmp_path, capsys, row, column,
                                              value, expected):
    d = _copy(recording_dir, tmp_path)
    _edit_arrays(d, lambda a: a["odometry"].__setitem__((row, column), value))
    with pytest.raises(RecordingError, match="odometry"):
        load_recording(d)
    code = main(["run", str(d), "-e", "dead-reckoning", "--out", str(tmp_path / "out"),
                 "--no-bound", "--no-plot", "-q"])
    assert code == EXIT_INPUT
    one_error(capsys, expected)
    assert not (tmp_path / "out").exists()


# -- slac run: an alignment longer than the source --------------------------


def test_an_alignment_past_the_last_frame_is_refused(recording_dir, tmp_path, capsys):
    code = main(["run", str(recording_dir), "-e", "dead-reckoning", "--out",
                 str(tmp_path / "out"), "--no-bound", "--no-plot", "-q",
                 "--alignment", "se2:99999999999999999999"])
    assert code == EXIT_INPUT
    one_error(capsys, "--alignment se2:99999999999999999999", "16 frames")


# -- slac detect: CSV files and options the chosen mode would ignore ---------------------------


@pytest.fixture(scope="module")
def csv_inputs(recording_dir, tmp_path_factory) -> dict[str, Path]:
    """The detections and odometry CSV of :func:`recording_dir` and its rig (tiny-2cam)."""
    rec = load_recording(recording_dir)
    d = tmp_path_factory.mktemp("csv")
    lines = ["camera,frame,time_s,detected,u_px,v_px,area_px"]
    for k, t in enumerate(rec.timestamps):
        for c in range(rec.n_cameras):
            u, v = rec.cameras.detections[k, c]
            lines.append(f"{c},{k},{t:.6f},1,{u:.3f},{v:.3f},100" if rec.cameras.detected[k, c]
                         else f"{c},{k},{t:.6f},0,,,0")
    (d / "det.csv").write_text("\n".join(lines) + "\n")
    truth = rec.ground_truth.robot
    (d / "odo.csv").write_text("time_s,x_m,y_m,yaw_rad\n" + "".join(
        f"{t:.6f},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}\n" for t, p in zip(rec.timestamps, truth,
                                                                       strict=True)))
    return {"det": d / "det.csv", "odo": d / "odo.csv"}


def _detect(csv_inputs, tmp_path, *extra, det=None, odo=None) -> list[str]:
    return ["detect", "--from-csv", str(det or csv_inputs["det"]), "--odometry",
            str(odo or csv_inputs["odo"]), "--rig", "tiny-2cam", "--recording",
            str(tmp_path / "rec"), *extra]


def test_detect_builds_the_recording_from_good_files(csv_inputs, tmp_path):
    assert main(_detect(csv_inputs, tmp_path)) == 0
    assert load_recording(tmp_path / "rec").n_frames == 16


def test_a_csv_with_a_byte_order_mark_reads(csv_inputs, tmp_path):
    det = tmp_path / "bom.csv"
    det.write_bytes(b"\xef\xbb\xbf" + csv_inputs["det"].read_bytes())
    assert main(_detect(csv_inputs, tmp_path, det=det)) == 0


@pytest.mark.parametrize("which", ["det", "odo"])
@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_a_csv_path_that_is_no_file_is_refused_without_reading(csv_inputs, tmp_path, capsys,
                                                                which, kind):
    import os

    path = tmp_path / "input.csv"
    if kind == "fifo":
        os.mkfifo(path)  # reading it would wait for a writer forever
    elif kind == "folder":
        path.mkdir()
    else:
        path = Path("/dev/zero")  # reading it never ends
    code = main(_detect(csv_inputs, tmp_path / "out", **{which: path}))
    assert code == EXIT_INPUT
    one_error(capsys, str(path))


@pytest.mark.parametrize(("row", "expected"), [
    ("1,0,0.000000,0,221.895,328.935,0", "row 3: a row with detected 0 must leave u_px"),
    ("1,0,0.000000,1,221.895,328.935,1.7", "area_px must be a whole number of pixels"),
])
def test_a_detections_row_read_two_ways_is_refused(csv_inputs, tmp_path, capsys, row,
                                                   expected):
    lines = csv_inputs["det"].read_text().splitlines()
    lines[2] = row
    det = tmp_path / "det.csv"
    det.write_text("\n".join(lines) + "\n")
    assert main(_detect(csv_inputs, tmp_path, det=det)) == EXIT_INPUT
    one_error(capsys, "det.csv", expected)


@pytest.mark.parametrize(("extra", "expected"), [
    (["--fps", "5"], "--fps does not apply to --from-csv"),
    (["--history", "7"], "--history does not apply to --from-csv"),
    (["--out", "never.csv"], "--out does not apply to --from-csv"),
    (["--warmup", "3"], "--warmup does not apply to --from-csv"),
    (["--start", "1e300,0,0"], "start pose (1e+300, 0) m lies outside"),
    (["--start=-1,2,0"], "outside the rig's 6 x 5 m room"),
])
def test_detect_refuses_an_option_it_would_ignore_or_cannot_use(csv_inputs, tmp_path, capsys,
                                                                extra, expected):
    assert main(_detect(csv_inputs, tmp_path, *extra)) == EXIT_INPUT
    one_error(capsys, expected)
    assert not (tmp_path / "rec").exists()


@pytest.mark.parametrize(("args", "expected"), [
    (["--from-csv", "det.csv"], "give --recording DIR"),
    (["--simulate", "tiny-2cam", "--recording", "r", "--odometry", "o.csv"],
     "--odometry does not apply to --simulate"),
    (["--simulate", "tiny-2cam", "--recording", "r", "--out", "d.csv"],
     "--out does not apply to --simulate"),
    (["video.avi", "--out", "d.csv", "--seed", "3"], "--seed does not apply to VIDEO files"),
    (["video.avi", "--out", "d.csv", "--height-offset", "0.02"], "give --recording DIR"),
])
def test_detect_refuses_options_of_another_mode(tmp_path, capsys, monkeypatch, args, expected):
    monkeypatch.chdir(tmp_path)
    assert main(["detect", *args]) == EXIT_INPUT
    one_error(capsys, expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_detect_simulate_takes_a_non_negative_seed(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["detect", "--simulate", "tiny-2cam", "--seed", "-1", "--recording",
              str(tmp_path / "r")])
    assert info.value.code == EXIT_INPUT
    assert "--seed: expected a non-negative integer" in capsys.readouterr().err


# -- results stores and CSVs that are no regular file ------------------------------------------


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_results_import_refuses_a_csv_that_is_no_file(tmp_path, capsys, kind):
    import os

    csv = tmp_path / "in.csv"
    if kind == "fifo":
        os.mkfifo(csv)  # reading it would wait for a writer forever
    else:
        csv = Path("/dev/zero")  # reading it never ends
    code = main(["results", "import", str(tmp_path / "store.sqlite"), "--csv", str(csv)])
    assert code == EXIT_INPUT
    one_error(capsys, str(csv), "not a regular file")
    assert not (tmp_path / "store.sqlite").exists()


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_results_store_that_is_no_file_is_refused(tmp_path, capsys, kind):
    import os

    store = tmp_path / "store.sqlite"
    if kind == "fifo":
        os.mkfifo(store)
    else:
        store = Path("/dev/null")  # not "an empty file to delete and rerun"
    code = main(["results", "export", str(store), "--csv", str(tmp_path / "out.csv")])
    assert code == EXIT_INPUT
    line = one_error(capsys, str(store), "not a regular file")
    assert "delete it" not in line


# -- sweep files: a list naming one thing twice, a study that runs nothing ---------------------

HEAD = 'name = "p"\nresults = "res.sqlite"\nseeds = 1\n'


def _study(sources='[{ source = "tiny-2cam", set = { "robot.duration" = 3.0 } }]',
           estimators='["dead-reckoning"]', extra=""):
    return (f'[[study]]\nname = "a"\nsources = {sources}\nestimators = {estimators}\n'
            f"bound = false\n{extra}\n")


@pytest.mark.parametrize(("study", "expected"), [
    (_study(estimators="[]"), "study 'a' has no estimators"),
    (_study(estimators='["ekf", "dead-reckoning", "ekf"]'), "lists 'ekf' twice"),
    (_study(estimators='["ekf"]', extra='exclude = ["ekf"]'), "exclude leaves no estimator"),
    (_study(sources='["tiny-2cam", "paper-3cam", "tiny-2cam"]'),
     "lists the source 'tiny-2cam' twice"),
    (_study(sources='[{ source = "tiny-2cam", n_cameras = [1, 2, 1] }]'),
     "lists a camera count twice"),
    (_study(estimators='["ekf"]', extra="[study.params.ekf]\niterations = [2, 3, 2]\n"),
     "params.ekf.iterations lists the value 2 twice"),
])
def test_a_sweep_naming_a_run_twice_or_running_nothing_is_refused(tmp_path, capsys, study,
                                                                  expected):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(HEAD + study)
    assert main(["sweep", str(sweep), "--dry-run", "--no-progress"]) == EXIT_INPUT
    one_error(capsys, expected)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.toml"]


def test_a_sweep_naming_each_run_once_plans(tmp_path, capsys):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(HEAD + _study(estimators='["ekf", "dead-reckoning"]',
                                   extra="[study.params.ekf]\niterations = [2, 3]\n"))
    assert main(["sweep", str(sweep), "--dry-run", "--no-progress"]) == 0
    assert "3 runs" in capsys.readouterr().out


# -- slac baseline: an output that is not a baseline -------------------------------------------


@pytest.mark.parametrize("kind", ["folder", "text"])
def test_slac_baseline_refuses_an_output_that_is_no_baseline_before_running(tmp_path, capsys,
                                                                             kind):
    sweep = tmp_path / "subset.toml"
    sweep.write_text(HEAD + _study())
    out = tmp_path / "out"
    if kind == "folder":
        out.mkdir()
    else:
        out.write_text("notes nobody else has\n")
    code = main(["baseline", str(sweep), "--baseline", str(out), "--no-environments",
                 "--no-progress"])
    assert code == EXIT_INPUT
    one_error(capsys, str(out))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "subset.toml"]  # nothing run
    if kind == "text":
        assert out.read_text() == "notes nobody else has\n"


def test_a_baseline_is_saved_whole_over_an_earlier_one(tmp_path):
    from slacbench.eval.regress import Baseline

    path = Baseline(entries=()).save(tmp_path / "baseline.json")
    Baseline(entries=(), commit="abc").save(path)
    assert Baseline.load(path).commit == "abc"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["baseline.json"]
    (tmp_path / "other.json").write_text('{"name": "mine"}\n')
    from slacbench.core.output import OutputError

    with pytest.raises(OutputError, match="not a slacbench baseline"):
        Baseline(entries=()).save(tmp_path / "other.json")
    assert (tmp_path / "other.json").read_text() == '{"name": "mine"}\n'


@pytest.mark.parametrize(("edit", "words"), [
    ("people.count=1000000000", "[people] count"),
    ("bump.translation_m=1e6", "[bump] translation_m"),
    ("bump.dx=-1e6", "[bump] dx"),
    ("bump.dyaw_deg=720", "[bump] dyaw_deg"),
])
def test_a_crowd_or_a_bump_no_site_could_have_is_one_line(tmp_path, capsys, edit, words) -> None:
    """A billion people ran out of memory with a traceback; a camera knocked 1000 km was
    scored as normal."""
    from slacbench.eval.cli import main

    assert main(["run", "tiny-2cam", "-e", "dead-reckoning", "--scenario", edit,
                 "--out", str(tmp_path / "o"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def test_an_empty_scenario_file_is_refused(tmp_path, capsys) -> None:
    from slacbench.eval.cli import main

    for text in ("", 'name = "x"\n'):
        path = tmp_path / "empty.toml"
        path.write_text(text)
        assert main(["simulate", str(path), "--out", str(tmp_path / "o")]) == 2
        assert "has no table" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
