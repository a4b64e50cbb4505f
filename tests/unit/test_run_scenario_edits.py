"""``slac run --scenario section.key=value``: faults and other scenario edits from the command line."""

from __future__ import annotations

import json

import pytest

from slacbench.core.errors import InputError
from slacbench.eval.cli import main
from slacbench.eval.commands.run import parse_scenario_edits


def test_edits_are_read_as_toml_values():
    edits = parse_scenario_edits(["people.count=1", "clocks.offset_s=0.1", "bump.knock=true",
                                  "clocks.offset_s=[0, 0.2]", "robot.path=lawnmower"])
    assert edits == {"people.count": 1, "clocks.offset_s": [0, 0.2], "bump.knock": True,
                     "robot.path": "lawnmower"}
    with pytest.raises(InputError, match="section.key=value"):
        parse_scenario_edits(["count=1"])


def test_a_run_with_a_fault_scores_it(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "tiny-2cam", "-e", "gtsam-batch", "--out", str(out), "--no-plot", "-q",
                 "--scenario", "robot.duration=8", "--scenario", "clocks.offset_s=0.1",
                 "--set", "estimate_time_offset=true"])
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert "camera_time_offset_err_ms" in metrics["metrics"]
    assert "camera_time_offset_err_ms" in capsys.readouterr().out


@pytest.mark.parametrize("edit, message", [
    ("people.cont=1", "has no 'cont'"),
    ("people.count=-1", "[people] count -1 must lie within [0, 200]"),
])
def test_bad_edits_are_one_line_errors(edit, message, tmp_path, capsys):
    code = main(["run", "tiny-2cam", "-e", "ekf", "--out", str(tmp_path / "r"), "-q",
                 "--scenario", edit])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0]
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())
