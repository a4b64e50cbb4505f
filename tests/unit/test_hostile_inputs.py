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
