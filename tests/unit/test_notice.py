"""Slow steps say what they do: a notice after a delay, none for a quick step."""

from __future__ import annotations

import io
import time
from pathlib import Path

import pytest

from slacbench.core.notice import SlowStepNotice, announce_if_slow


def test_a_slow_step_is_announced_a_quick_one_is_not() -> None:
    out = io.StringIO()
    with announce_if_slow("doing the slow thing ...", out, after=0.05) as notice:
        time.sleep(0.3)
    assert out.getvalue() == "doing the slow thing ...\n" and notice.printed
    quick = io.StringIO()
    with announce_if_slow("never", quick, after=5.0) as notice:
        pass
    time.sleep(0.05)
    assert quick.getvalue() == "" and not notice.printed
    silent = SlowStepNotice("quiet", io.StringIO(), after=float("inf")).start()
    silent.cancel()
    assert not silent.printed


def test_slac_run_says_what_a_slow_first_update_does(tmp_path: Path, capsys,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """The first update of a numba estimator names the compilation (a first run after an
    install spends about 40 s there); loading the source is announced too."""
    import slacbench.eval.commands.run as run_command
    from slacbench.eval.cli import main

    monkeypatch.setattr(run_command, "SLOW_STEP_S", 0.0)
    assert main(["run", "tiny-2cam", "--estimator", "sir", "--set", "particles_min=300",
                 "--set", "particles_max=300", "--scenario", "robot.duration=2.0",
                 "--out", str(tmp_path / "run"), "--no-plot", "--no-bound"]) == 0
    err = capsys.readouterr().err
    assert "loading tiny-2cam" in err
    assert "sir: first update running (the first run after installing compiles" in err


def test_a_scenario_edit_nested_too_deeply_is_one_line(tmp_path: Path, capsys) -> None:
    from slacbench.eval.cli import main

    assert main(["run", "tiny-2cam", "--estimator", "ekf", "--scenario",
                 "robot.speed=" + "[" * 100_000, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: --scenario robot.speed: the value is nested too deeply"


def test_every_command_prints_a_warning_as_one_line(capsys) -> None:
    """cli.main wraps every command: a warning is `warning: text (Category)`, no source line."""
    import warnings

    from slacbench.eval.cli import one_line_warnings

    with one_line_warnings():
        warnings.warn("something odd\nacross lines", RuntimeWarning, stacklevel=1)
    err = capsys.readouterr().err
    assert err == "warning: something odd across lines (RuntimeWarning)\n"
