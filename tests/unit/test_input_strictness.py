"""What a user trial found in the sweep and report inputs: every bad input is one line
``error: ...`` with exit 2 (never a traceback, a hang or a silently ignored key), a report
never replaces a README it did not write, and an unreadable saved estimate is remade."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from slacbench.core.errors import InputError
from slacbench.core.tomlfile import read_toml
from slacbench.datasets.scenario import ScenarioError, load_scenario
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_INPUT
from slacbench.eval.orchestration import ExecutorError, check_scheduler_address
from slacbench.eval.plan import MAX_PLAN_RUNS, SweepError, load_sweep, parse_sweep

SWEEP = """
name = "strict"
results = "results.sqlite"
seeds = 1

[[study]]
name = "a"
sources = [{ source = "tiny-2cam", set = { "robot.duration" = 4.0 } }]
estimators = ["dead-reckoning"]
bound = false
"""


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def one_error(capsys, *parts: str) -> str:
    """The one line the command printed on stderr, which names every one of ``parts``."""
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert all(p in lines[0] for p in parts), lines[0]
    for raw in ("Traceback", "object is not iterable", "Invalid statement", "/tmp/tmp"):
        assert raw not in lines[0]
    return lines[0]


# -- 1. one TOML reader: binary, BOM, nesting, syntax ------------------------------------------


def test_a_toml_file_with_a_byte_order_mark_loads(tmp_path: Path) -> None:
    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeff".encode() + SWEEP.encode())
    assert read_toml(path, "sweep file")["name"] == "strict"
    assert load_sweep(path).name == "strict"
    scenario = tmp_path / "scenario.toml"
    scenario.write_bytes(b"\xef\xbb\xbfname = \"mine\"\n[robot]\nduration = 5.0\n")
    assert load_scenario(str(scenario)).name == "mine"


@pytest.mark.parametrize("content, why", [
    (b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR", "not a text file"),
    (b"name = \"caf\xe9\"\n", "not UTF-8 text"),
    (b"a = " + b"[" * 100_000, "nested too deeply"),
    (b"[study\nname = 1", "invalid TOML"),
])
def test_a_file_that_is_no_toml_text_is_one_line(tmp_path: Path, capsys, content: bytes,
                                                  why: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(SweepError, match=why):
        load_sweep(path)
    with pytest.raises(ScenarioError, match=why):
        load_scenario(str(path))
    for command in (["sweep", str(path), "--dry-run"], ["report", str(path), "--render-only"],
                    ["simulate", str(path), "--out", str(tmp_path / "out")]):
        assert main(command) == EXIT_INPUT
        one_error(capsys, "bad.toml", why)


def test_every_toml_file_reader_is_the_one_in_core() -> None:
    root = Path(__file__).resolve().parents[2]
    users = sorted(p.relative_to(root).as_posix()
                   for folder in ("slacbench", "datasets", "estimators", "eval")
                   for p in (root / folder).rglob("*.py") if "import tomllib" in p.read_text())
    # slac run reads one --scenario value as TOML text, not a file
    assert users == ["eval/commands/run.py", "slacbench/core/tomlfile.py"]


# -- 1. the scheduler's address ----------------------------------------------------------------


@pytest.mark.parametrize("address", ["notanaddress", "tcp://host:99999", "tcp://:",
                                     "http://host:8786", ""])
def test_a_malformed_scheduler_address_is_one_line(tmp_path: Path, capsys, address: str) -> None:
    with pytest.raises(ExecutorError, match="--scheduler"):
        check_scheduler_address(address)
    path = write(tmp_path, SWEEP)
    for command in ("sweep", "report"):
        assert main([command, str(path), "--scheduler", address]) == EXIT_INPUT
        one_error(capsys, "--scheduler", "tcp://")


def test_a_scheduler_address_of_the_usual_forms_is_accepted() -> None:
    for address in ("tcp://10.0.0.5:8786", "10.0.0.5:8786", "tls://[::1]:8786"):
        assert check_scheduler_address(address) == address


# -- 2. a plan too large to finish is refused before it is listed ------------------------------


def test_a_huge_seed_count_is_refused_at_once(tmp_path: Path, capsys) -> None:
    path = write(tmp_path, SWEEP.replace("seeds = 1", "seeds = 1000000000000"))
    t0 = time.perf_counter()
    for command in (["sweep", str(path), "--dry-run"], ["sweep", str(path)],
                    ["report", str(path)], ["report", str(path), "--render-only"]):
        assert main(command) == EXIT_INPUT
        one_error(capsys, "1,000,000,000,000", f"{MAX_PLAN_RUNS:,}")
    assert time.perf_counter() - t0 < 10


def test_a_grid_too_large_is_counted_not_listed(tmp_path: Path, capsys) -> None:
    axes = "\n".join(f"k{i} = [{', '.join(str(v) for v in range(10))}]" for i in range(8))
    path = write(tmp_path, SWEEP.replace('estimators = ["dead-reckoning"]',
                                         'estimators = ["sir"]')
                 + f"\n[study.params.sir]\n{axes}\n")
    t0 = time.perf_counter()
    assert main(["sweep", str(path), "--dry-run"]) == EXIT_INPUT
    line = one_error(capsys, "100,000,000 runs", f"{MAX_PLAN_RUNS:,}", "study 'a'",
                     "100,000,000 estimator settings")
    assert "1 source x" in line
    assert time.perf_counter() - t0 < 10


def test_planning_that_takes_long_says_what_it_is_doing(tmp_path: Path, monkeypatch) -> None:
    from slacbench.eval import plan as plan_module

    monkeypatch.setattr(plan_module, "PLANNING_NOTICE_S", 0.05)
    slow = plan_module.check_source

    def check_slowly(spec):
        time.sleep(0.3)
        return slow(spec)

    monkeypatch.setattr(plan_module, "check_source", check_slowly)
    said: list[str] = []
    load_sweep(write(tmp_path, SWEEP)).validate(notice=said.append)
    assert said and said[0].startswith("planning sweep 'strict': checking source")


# -- 3. every table of the sweep file is strict ------------------------------------------------


@pytest.mark.parametrize("edit, parts", [
    (("[[study]]", 'colour = 1\n[[study]]'), ["colour", "top-level", "valid: name"]),
    (("bound = false", "bound = false\nseed = 3"), ["seed", "[[study]] 'a'", "valid: name"]),
    (('set = { "robot.duration" = 4.0 }', 'labl = "x"'), ["labl", "source table",
                                                          "valid: source, label"]),
    (("bound = false", 'bound = "false"'), ["bound", "true or false"]),
    (("bound = false", 'exclude = ["sri"]'), ["exclude", "'sri'", "it runs: dead-reckoning"]),
    (("bound = false", "save_estimates = [3]"), ["save_estimates", "seed(s) 3", "its seeds: 0"]),
    (("seeds = 1", "seeds = 1\n[quick]\nseed = 1"), ["seed", "[quick]", "valid: seeds"]),
    (("bound = false", 'bound = false\n[quick]\nskip = ["b"]'), ["skip", "'b'", "studies: a"]),
    (("bound = false", 'bound = false\n[quick]\nseeds = "one"'), ["[quick]: seeds", "an integer"]),
    (('results = "results.sqlite"', "results = 3"), ["results", "string"]),
])
def test_every_sweep_table_refuses_what_it_does_not_know(tmp_path: Path, capsys,
                                                         edit: tuple[str, str],
                                                         parts: list[str]) -> None:
    path = write(tmp_path, SWEEP.replace(*edit, 1))
    assert main(["sweep", str(path), "--dry-run"]) == EXIT_INPUT
    one_error(capsys, *parts)


def test_exclude_of_a_star_study_names_a_registered_estimator(tmp_path: Path) -> None:
    plan = parse_sweep({"study": [{"name": "a", "sources": ["tiny-2cam"],
                                   "exclude": ["example-constant-velocty"]}]}, tmp_path)
    with pytest.raises(SweepError, match="exclude names 'example-constant-velocty'"):
        plan.runs(["dead-reckoning", "example-constant-velocity"])
    assert isinstance(SweepError("x"), InputError)


# -- 3. the [report] table is as strict ---------------------------------------------------------

REPORT = """
[report]
output = "out"
columns = [{ metric = "robot_ate_m", label = "ATE (m)", format = ".3f" }]

[[report.section]]
study = "a"
kind = "lines"
x = "n_cameras"
series = "estimator"
panels = ["robot_ate_m"]
"""


@pytest.mark.parametrize("edit, parts", [
    (('output = "out"', 'output = "out"\ntitel = "x"'), ["titel", "[report]", "valid: title"]),
    (('format = ".3f" }', 'fromat = ".3f" }'), ["fromat", "column 0", "valid: metric, label"]),
    (('format = ".3f"', 'format = ".3q"'), ["'.3q'", "not a number format", "robot_ate_m"]),
    (('format = ".3f"', "format = 3"), ["format", "must be a string, got 3"]),
    (('metric = "robot_ate_m"', 'metric = "ate_m"'), ["'ate_m'", "not a metric"]),
    (('panels = ["robot_ate_m"]', 'panels = ["camera_pos_rmse_m"]'),
     ["panels", "'camera_pos_rmse_m'", "not a metric"]),
    (('panels = ["robot_ate_m"]', "panels = 5"), ["panels", "a name or a list of names"]),
    (('kind = "lines"', 'kind = "lines"\nlogx = "yes"'), ["logx", "true or false"]),
    (('kind = "lines"', 'kind = "lines"\nstudie = "a"'), ["studie", "report section 0",
                                                          "valid: study, kind"]),
    (('series = "estimator"', 'series = "param:blnd"'), ["series", "'param:blnd'",
                                                        "valid: estimator"]),
    (('kind = "lines"', 'kind = "camera-views"\nsource = "tiny"'), ["source", "'tiny'"]),
    (('kind = "lines"', 'kind = "paper-figures"'), ["seed", "saves no estimate of seed 0"]),
])
def test_every_report_table_refuses_what_it_does_not_know(tmp_path: Path, capsys,
                                                          edit: tuple[str, str],
                                                          parts: list[str]) -> None:
    path = write(tmp_path, SWEEP + REPORT.replace(*edit, 1))
    for command in (["report", str(path), "--render-only"], ["sweep", str(path), "--dry-run"]):
        assert main(command) == EXIT_INPUT
        one_error(capsys, *parts)
    assert not (tmp_path / "results.sqlite").exists() and not (tmp_path / "out").exists()


def test_every_metric_of_the_report_docstring_example_is_catalogued() -> None:
    import tomllib

    from slacbench.eval import metric_catalogue, report

    doc = report.__doc__ or ""
    example = doc[doc.index("::\n") + 3:doc.index("\nA matrix cell")]
    table = tomllib.loads("\n".join(line[4:] for line in example.splitlines()))["report"]
    names = [c["metric"] for c in table["columns"]]
    for section in table["section"]:
        for key in ("panels", "logy", "box_metrics", "beside"):
            names += section.get(key, [])
        names += [section["metric"]] if "metric" in section else []
    assert len(names) >= 6
    assert [n for n in names if not metric_catalogue.is_metric(n)] == []


# -- 4. the report replaces only what it wrote -------------------------------------------------

HAND_WRITTEN = "# My sweeps\n\nNotes I wrote by hand.\n"


def test_a_report_leaves_a_hand_written_readme_beside_the_sweep_alone(tmp_path: Path,
                                                                     capsys) -> None:
    from slacbench.eval.report import README_HEAD

    (tmp_path / "README.md").write_text(HAND_WRITTEN)
    (tmp_path / "photo.png").write_bytes(b"\x89PNG mine")
    path = write(tmp_path, SWEEP.replace("seeds = 1", "seeds = 2"))
    # no [report] table: a comparison per study, in a folder of its own beside the file
    assert main(["report", str(path), "--workers", "1", "--no-progress"]) == 0
    capsys.readouterr()
    readme = tmp_path / "strict-report" / "README.md"
    text = readme.read_text()
    assert text.splitlines()[0] == README_HEAD and "## a" in text and "dead-reckoning" in text
    assert (tmp_path / "README.md").read_text() == HAND_WRITTEN
    assert (tmp_path / "photo.png").read_bytes() == b"\x89PNG mine"
    # again: its own README is replaced, the figures it named kept or remade
    figures = sorted(p.name for p in readme.parent.glob("*.png"))
    assert figures
    assert main(["report", str(path), "--render-only"]) == 0
    assert sorted(p.name for p in readme.parent.glob("*.png")) == figures

    # a [report] table writing beside the file: refused before anything runs
    beside = write(tmp_path, SWEEP.replace('"results.sqlite"', '"other.sqlite"')
                   + '\n[report]\noutput = "."\n', "beside.toml")
    capsys.readouterr()
    assert main(["report", str(beside), "--workers", "1"]) == EXIT_INPUT
    one_error(capsys, "README.md", "not written by slac report", "[report] output")
    assert not (tmp_path / "other.sqlite").exists()
    assert (tmp_path / "README.md").read_text() == HAND_WRITTEN
    assert (tmp_path / "photo.png").read_bytes() == b"\x89PNG mine"


def test_the_committed_report_is_one_the_report_may_replace() -> None:
    from slacbench.eval.plan import load_sweep as load
    from slacbench.eval.report import check_output, made_by_report, report_settings

    root = Path(__file__).resolve().parents[2]
    assert made_by_report(root / "reports" / "README.md")
    settings = report_settings(load(root / "reports" / "default.toml"))
    assert settings.output == (root / "reports").resolve()
    check_output(settings)


# -- 5. an unreadable saved estimate is remade by the next report ------------------------------


def test_an_unreadable_saved_estimate_is_run_again_and_drawn(tmp_path: Path, capsys) -> None:
    from slacbench.eval.run_record import RunRecord
    from slacbench.eval.store import ResultsStore

    path = write(tmp_path, SWEEP.replace("bound = false", "bound = false\nsave_estimates = [0]")
                 + '\n[report]\noutput = "out"\n\n[[report.section]]\nstudy = "a"\n'
                   'kind = "paper-figures"\nfilter = "dead-reckoning"\n')
    command = ["report", str(path), "--workers", "1", "--no-progress"]
    assert main(command) == 0
    readme = tmp_path / "out" / "README.md"
    figure = next(readme.parent.glob("*fig9*.png"))
    with ResultsStore(tmp_path / "results.sqlite") as store:
        (row,) = store.rows().values()
        record = store.artifact_dir / row["artifact"]
    (record / "run.npz").write_bytes(b"not the arrays")
    figure.unlink()
    capsys.readouterr()
    assert main(["report", str(path), "--render-only"]) == 0
    assert "Saved estimate unreadable" in readme.read_text()
    assert main(command) == 0
    assert "1 runs: 0 already done, 1 ok" in capsys.readouterr().out
    assert RunRecord.load(record).estimator == "dead-reckoning"
    assert "Saved estimate unreadable" not in readme.read_text() and figure.is_file()


# -- 6. warnings are one line ------------------------------------------------------------------


def test_a_warning_during_a_command_is_one_line(tmp_path: Path, capsys, monkeypatch) -> None:
    import warnings

    from slacbench.eval.commands import sweep as sweep_command

    def warn_and_run(args):
        warnings.warn("something\nspread over lines", UserWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(sweep_command, "run", warn_and_run)
    assert main(["sweep", str(write(tmp_path, SWEEP)), "--dry-run"]) == 0
    err = capsys.readouterr().err
    assert err == "warning: something spread over lines (UserWarning)\n"
