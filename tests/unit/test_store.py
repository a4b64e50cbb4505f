"""The results store: two sweeps at once on one store, typed cells, refusal of damaged files,
claims of dead processes, CSV export and import."""

from __future__ import annotations

import csv
import io
import os
import re
import socket
import sqlite3
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from slacbench.datasets.sources import SourceSpec
from slacbench.eval.cli import main
from slacbench.eval.commands import EXIT_INPUT, EXIT_OK
from slacbench.eval.orchestration import CODE_VERSION_ENV, code_version, run_sweep
from slacbench.eval.plan import RunSpec, load_sweep
from slacbench.eval.store import (
    TEXT_COLUMNS,
    ResultsError,
    ResultsStore,
    export_csv,
    import_csv,
    read_results,
)

ROOT = Path(__file__).resolve().parents[2]

SWEEP = """
name = "{name}"
results = "../shared.sqlite"
seeds = {seeds}

[[study]]
name = "basic"
sources = [{{ source = "tiny-2cam", set = {{ "robot.duration" = 6.0 }} }}]
estimators = ["dead-reckoning", "example-constant-velocity"]
save_estimates = {save}
bound = false
"""


def sweep_file(root: Path, name: str, seeds: list[int]) -> Path:
    folder = root / name
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "sweep.toml"
    # seed 1's record is saved (a seed the study does not run cannot be)
    path.write_text(SWEEP.format(name=name, seeds=seeds, save="[1]" if 1 in seeds else "false"))
    return path


def sweep_together(paths: list[Path]) -> list[subprocess.CompletedProcess[str]]:
    """Run ``slac sweep`` on each file, all at once; their outputs once all have ended."""
    # the key holds the code version: pinned to this process's, whatever git does meanwhile
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{CODE_VERSION_ENV: code_version()})
    procs = [subprocess.Popen([sys.executable, "-m", "slacbench.eval.cli", "sweep", str(p),
                               "--workers", "1", "--no-progress"], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
             for p in paths]
    out = []
    for p in procs:
        stdout, stderr = p.communicate(timeout=120)
        out.append(subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr))
    return out


def ran(result: subprocess.CompletedProcess[str]) -> int:
    """How many runs a sweep's summary line says it ran itself."""
    m = re.search(r"(\d+) ok, (\d+) failed, (\d+) unsupported", result.stdout)
    assert m, result.stdout + result.stderr
    return sum(int(g) for g in m.groups())


def all_runs(root: Path, seeds: list[int]) -> list[RunSpec]:
    return load_sweep(sweep_file(root, "all", seeds)).runs()


@pytest.mark.parametrize("seeds_a, seeds_b", [([0, 1], [2, 3]), ([0, 1, 2], [1, 2, 3])],
                         ids=["disjoint", "overlapping"])
def test_two_sweeps_on_one_store_keep_every_run_once(tmp_path: Path, seeds_a, seeds_b) -> None:
    results = sweep_together([sweep_file(tmp_path, "a", seeds_a),
                              sweep_file(tmp_path, "b", seeds_b)])
    assert [r.returncode for r in results] == [EXIT_OK, EXIT_OK], [r.stderr for r in results]
    runs = all_runs(tmp_path, sorted(set(seeds_a) | set(seeds_b)))
    assert len(runs) == 8
    # nothing run twice: the two sweeps together ran each run exactly once
    assert sum(ran(r) for r in results) == 8
    store_path = tmp_path / "shared.sqlite"
    with ResultsStore(store_path) as store:
        rows = store.rows()
        assert sorted(rows) == sorted(r.key for r in runs)
        assert all(row["status"] == "ok" for row in rows.values())
        assert store.tally(runs).complete
        saved = [r for r in runs if r.save_estimate]
        assert saved and all(store.has_record(rows[r.key]["artifact"]) for r in saved)
    db = sqlite3.connect(store_path)
    assert db.execute("SELECT count(*) FROM claims").fetchone() == (0,)
    db.close()
    with ThreadPoolExecutor(1) as ex:  # would run anything not done; nothing is
        again = run_sweep(runs, store_path, ex, progress=False)
    assert (again.skipped, again.ok + again.failed + again.unsupported) == (8, 0)


def small_store(tmp_path: Path) -> Path:
    """A store with four finished runs (one saved record), made in this process."""
    plan = load_sweep(sweep_file(tmp_path, "small", [0, 1]))
    with ThreadPoolExecutor(1) as ex:
        summary = run_sweep(plan.runs(), plan.results, ex, progress=False)
    assert summary.ok == 4
    return plan.results


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return small_store(tmp_path_factory.mktemp("store"))


def one_line_error(capsys: pytest.CaptureFixture[str], *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:"), err
    assert all(w in err[0] for w in words), err[0]
    return err[0]


def test_damaged_store_files_are_refused_in_one_line(store_path: Path, tmp_path: Path,
                                                     capsys) -> None:
    data = store_path.read_bytes()
    cases = {"truncated.sqlite": data[: len(data) // 2], "garbage.sqlite": b"\x00\x17" * 3000,
             "empty.sqlite": b"",
             "tail-cut.sqlite": data[: len(data) - 100]}
    for name, content in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        assert main(["results", "export", str(path), "--csv", str(tmp_path / "x.csv")]) == \
            EXIT_INPUT, name
        one_line_error(capsys, str(path))
        with pytest.raises(ResultsError):
            read_results(path)
    assert not (tmp_path / "x.csv").exists()
    other = tmp_path / "other.sqlite"  # an SQLite file, but not a store
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.close()
    assert main(["results", "export", str(other), "--csv", str(tmp_path / "x.csv")]) == EXIT_INPUT
    one_line_error(capsys, "not a slacbench results store")
    # a sweep refuses to write into a damaged store: nothing runs
    sweep = sweep_file(tmp_path, "onto-damaged", [0])
    (tmp_path / "shared.sqlite").write_bytes(data[: len(data) // 2])
    assert main(["sweep", str(sweep), "--workers", "1", "--no-progress"]) == EXIT_INPUT
    one_line_error(capsys, "shared.sqlite")


def test_a_csv_path_is_refused_with_the_way_to_convert_it(tmp_path: Path, capsys) -> None:
    sweep = sweep_file(tmp_path, "csv", [0])
    sweep.write_text(sweep.read_text().replace("../shared.sqlite", "results.csv"))
    assert main(["sweep", str(sweep), "--workers", "1", "--no-progress"]) == EXIT_INPUT
    one_line_error(capsys, "results.csv", "slac results import")
    assert not (sweep.parent / "results.csv").exists()


def test_cells_are_typed_and_keys_unique(store_path: Path, tmp_path: Path) -> None:
    path = tmp_path / "copy.sqlite"
    path.write_bytes(store_path.read_bytes())
    with ResultsStore(path) as store:
        key, row = next(iter(store.rows().items()))
        assert isinstance(row["robot_ate_m"], float) and isinstance(row["seed"], int)
        before = store.rows()
        with pytest.raises(ResultsError, match="metric 'robot_ate_m' is not a number"):
            store.add({**row, "robot_ate_m": "0.1 m"})
        with pytest.raises(ResultsError, match="status"):
            store.add({**row, "status": "done"})
        with pytest.raises(ResultsError, match="seed"):
            store.add({**row, "seed": "one"})
        assert store.rows() == before  # nothing written
        store.add({**row, "robot_ate_m": 0.5})  # the same key again replaces its row
        after = store.rows()
        assert len(after) == len(before) and after[key]["robot_ate_m"] == 0.5
    db = sqlite3.connect(path)
    with pytest.raises(sqlite3.IntegrityError):  # the schema itself refuses both
        db.execute("INSERT INTO metrics VALUES (?, 'x', 'not a number')", (key,))
    with pytest.raises(sqlite3.IntegrityError):
        db.execute("INSERT INTO runs SELECT * FROM runs WHERE key = ?", (key,))
    db.close()


def test_export_round_trip(store_path: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "export.csv"
    assert main(["results", "export", str(store_path), "--csv", str(out)]) == EXIT_OK
    assert "4 runs" in capsys.readouterr().out
    df = read_results(store_path)
    assert len(df) == 4 and df["seed"].dtype.kind == "i"
    assert np.isfinite(df["robot_ate_m"]).all()
    floats = [c for c in df.columns if c not in TEXT_COLUMNS and c != "seed"]
    back = pd.read_csv(out, dtype=dict.fromkeys(TEXT_COLUMNS, str), keep_default_na=False,
                       na_values=dict.fromkeys(floats, [""]))
    pd.testing.assert_frame_equal(back, df, check_exact=True)
    # and into a new store, whose table is the same
    again = tmp_path / "again.sqlite"
    assert main(["results", "import", str(again), "--csv", str(out)]) == EXIT_OK
    pd.testing.assert_frame_equal(read_results(again), df, check_exact=True)
    # importing the same runs twice would duplicate them: refused, nothing added
    with pytest.raises(ResultsError, match="already in"):
        import_csv(out, again)
    assert len(read_results(again)) == 4


def csv_text(rows: list[list[str]]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)
    return buf.getvalue()


def test_malformed_csv_is_refused_on_import(store_path: Path, tmp_path: Path, capsys) -> None:
    good = tmp_path / "good.csv"
    export_csv(store_path, good)
    with good.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    col, status = header.index("robot_ate_m"), header.index("status")
    whole = csv_text(rows)
    non_numeric = [list(r) for r in rows]
    non_numeric[2][col] = "abc"
    cases = {
        "truncated": (whole[: len(whole) - len(csv_text(rows[-1:])) // 2], "line 5"),
        "duplicated": (csv_text(rows + rows[1:2]), "repeats line 2"),
        "non-numeric": (csv_text(non_numeric), "line 3: run"),
        "missing-column": (csv_text([r[:status] + r[status + 1:] for r in rows]),
                           "missing column(s) status"),
    }
    for name, (text, message) in cases.items():
        src = tmp_path / f"{name}.csv"
        src.write_text(text)
        store = tmp_path / f"{name}.sqlite"
        assert main(["results", "import", str(store), "--csv", str(src)]) == EXIT_INPUT, name
        one_line_error(capsys, message)
        assert not store.exists() or read_results(store).empty, name


def test_claims_of_dead_processes_are_void(tmp_path: Path) -> None:
    spec = RunSpec(SourceSpec("tiny-2cam"), "dead-reckoning", (), 0)
    other = RunSpec(SourceSpec("tiny-2cam"), "dead-reckoning", (), 1)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    host = socket.gethostname()
    with ResultsStore(tmp_path / "claims.sqlite", create=True) as store:
        db = sqlite3.connect(store.path)
        with db:
            db.execute("INSERT INTO claims VALUES (?, ?, '')",
                       (spec.key, f"{host}/{int(dead.stdout)}/1"))
            # the parent of this process is alive: its claim holds
            start = Path(f"/proc/{os.getppid()}/stat").read_text()
            start = start[start.rindex(")") + 2:].split()[19]
            db.execute("INSERT INTO claims VALUES (?, ?, '')",
                       (other.key, f"{host}/{os.getppid()}/{start}"))
        db.close()
        mine, busy = store.claim([spec, other])
        assert [r.key for r in mine] == [spec.key] and [r.key for r in busy] == [other.key]
        assert store.held_elsewhere(other) and not store.held_elsewhere(spec)
        store.release()
        assert not store.held_elsewhere(spec)


def test_the_code_version_is_part_of_the_key(monkeypatch) -> None:
    from slacbench.eval import plan

    spec = RunSpec(SourceSpec("tiny-2cam"), "dead-reckoning", (), 0)
    keys = set()
    for version in ("abc123", "def456"):
        monkeypatch.setattr(plan, "code_version", lambda v=version: v)
        keys.add(spec.key)
    assert len(keys) == 2
    # and $SLACBENCH_CODE_VERSION names it in a new process
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{CODE_VERSION_ENV: "abc123"})
    out = subprocess.run([sys.executable, "-c", "from slacbench.eval.orchestration import "
                          "code_version; print(code_version())"], env=env, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "abc123"
