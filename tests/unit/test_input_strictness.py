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
    scenario.write_bytes(b"\xef\xbb\xbfname = \"mine\"\n")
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
    (("bound = false", 'bound = false\n[quick]\nseeds = "one"'), ["[quick] seeds", "count"]),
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
