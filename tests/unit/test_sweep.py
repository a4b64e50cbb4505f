"""Sweeps: parsing, resume after a kill (and no process left behind), failures recorded, exit
codes, determinism, saved run records, the Dask path."""

from __future__ import annotations

import contextlib
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from slacbench.datasets.sources import SourceError, SourceSpec
from slacbench.eval.commands import EXIT_FAILED, EXIT_OK
from slacbench.eval.orchestration import (
    CODE_VERSION_ENV,
    ExecutorError,
    code_version,
    execute_run,
    make_executor,
    run_sweep,
)
from slacbench.eval.plan import RunSpec, SweepError, load_sweep, parse_sweep
from slacbench.eval.run_record import RunRecord
from slacbench.eval.store import TIMING_COLUMNS, ResultsStore, read_results

ROOT = Path(__file__).resolve().parents[2]

SWEEP = """
name = "unit"
results = "results.sqlite"
seeds = {seeds}

[[study]]
name = "basic"
sources = [{{ source = "tiny-2cam", set = {{ "robot.duration" = {duration} }} }}]
estimators = ["dead-reckoning", "example-constant-velocity"]
bound = false
{extra}
"""


def write_sweep(tmp_path: Path, seeds: int = 3, duration: float = 4.0, extra: str = "") -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP.format(seeds=seeds, duration=duration, extra=extra))
    return path


@pytest.fixture(scope="module")
def pool():
    """One two-process pool for the module: worker start-up is the slow part of a small sweep."""
    with make_executor(workers=2) as ex:
        yield ex


def rows_of(path: Path) -> dict[str, dict]:
    with ResultsStore(path) as store:
        return store.rows()


def comparable(rows: dict[str, dict]) -> dict[str, dict]:
    """Rows without the columns that measure time or where/when the run happened (NaN as
    None, so equal rows compare equal)."""
    drop = set(TIMING_COLUMNS) | {"git_commit", "study"}
    return {k: {c: None if isinstance(v, float) and math.isnan(v) else v
                for c, v in r.items() if c not in drop} for k, r in rows.items()}


def descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (psutil when installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        parents: dict[int, int] = {}
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                text = stat.read_text()
            except OSError:
                continue
            parents[int(stat.parent.name)] = int(text[text.rindex(")") + 2:].split()[1])
        found, frontier = set(), {pid}
        while frontier:
            frontier = {c for c, p in parents.items() if p in frontier} - found
            found |= frontier
        return found
    try:
        return {c.pid for c in psutil.Process(pid).children(recursive=True)}
    except psutil.NoSuchProcess:
        return set()


def running(pid: int) -> bool:
    """True while ``pid`` is a live process (a zombie waiting to be reaped is not)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return text[text.rindex(")") + 2:].split()[0] not in ("Z", "X")


# -- parsing -----------------------------------------------------------------------------------


def test_plan_expands_sources_estimators_grids_and_seeds(tmp_path: Path) -> None:
    plan = parse_sweep({
        "seeds": 2,
        "study": [{"name": "a", "sources": ["tiny-2cam", {"source": "hall-5cam",
                                                          "n_cameras": [2, 3]}],
                   "estimators": ["dead-reckoning", "example-constant-velocity"],
                   "params": {"example-constant-velocity": {"blend": [0.1, 0.3]}}}],
    }, tmp_path)
    runs = plan.runs(["dead-reckoning", "example-constant-velocity"])
    # 3 sources x (1 + 2 param sets) x 2 seeds
    assert len(runs) == 18
    assert len({r.key for r in runs}) == 18
    labels = sorted({r.source.label for r in runs})
    assert labels == ["hall-5cam[2cam]", "hall-5cam[3cam]", "tiny-2cam"]
    assert {r.params_text for r in runs if r.estimator != "dead-reckoning"} == {"blend=0.1",
                                                                                 "blend=0.3"}


def test_star_picks_up_every_registered_estimator_and_dedups_studies(tmp_path: Path) -> None:
    plan = parse_sweep({"study": [{"name": "a", "sources": ["tiny-2cam"]},
                                  {"name": "b", "sources": ["tiny-2cam"], "save_estimates": True,
                                   "exclude": ["x"]}]}, tmp_path)
    runs = plan.runs(["w", "x"])
    assert sorted(r.estimator for r in runs) == ["w", "x"]
    assert next(r for r in runs if r.estimator == "w").save_estimate  # merged: saved by b


@pytest.mark.parametrize("doc, message", [
    ({"study": []}, "at least one"),
    ({"study": [{"name": "a"}]}, "sources"),
    ({"study": [{"name": "a", "sources": ["x"], "seeds": 0}]}, "seed count"),
    ({"study": [{"name": "a", "sources": ["x"], "colour": 1}]}, "unknown key"),
    ({"study": [{"name": "a", "sources": [{"source": "x", "set": {"duration": 1}}]}]},
     "section.field"),
    ({"bogus": 1, "study": [{"name": "a", "sources": ["x"]}]}, "top-level"),
])
def test_malformed_sweeps_raise_one_clear_error(tmp_path: Path, doc: dict, message: str) -> None:
    with pytest.raises(SweepError, match=message):
        parse_sweep(doc, tmp_path)


def test_unknown_estimator_is_named(tmp_path: Path) -> None:
    plan = parse_sweep({"study": [{"name": "a", "sources": ["x"], "estimators": ["nope"]}]},
                       tmp_path)
    with pytest.raises(SweepError, match="nope"):
        plan.runs(["dead-reckoning"])


def test_quick_plan_shrinks_seeds_and_skips_studies(tmp_path: Path) -> None:
    path = write_sweep(tmp_path, seeds=4, extra="""
[[study]]
name = "big"
sources = ["hall-5cam"]

[quick]
seeds = 1
skip = ["big"]
set = { "robot.duration" = 2.0 }
""")
    quick = load_sweep(path).quick_plan()
    runs = quick.runs(["dead-reckoning", "example-constant-velocity"])
    assert {r.seed for r in runs} == {0}
    assert {r.study for r in runs} == {"basic"}
    assert quick.results != load_sweep(path).results
    # the quick override wins over the study's own
    assert dict(runs[0].source.scenario_set)["robot.duration"] == 2.0


def test_a_source_string_and_its_table_are_the_same_run(tmp_path: Path) -> None:
    """``slac run``'s SOURCE syntax means the same spec in a sweep as the table form."""
    plan = parse_sweep({"study": [{"name": "a", "estimators": ["dead-reckoning"], "sources": [
        "tiny-2cam+images", {"source": "tiny-2cam", "detections": "images"}]}]}, tmp_path)
    runs = plan.runs(["dead-reckoning"])
    assert len(runs) == 1  # merged: one key
    assert SourceSpec.parse("tiny-2cam+images") == SourceSpec(
        "tiny-2cam", label="tiny-2cam+images", detections="images")
    with pytest.raises(SweepError, match="detections"):
        parse_sweep({"study": [{"name": "a", "sources": [
            {"source": "tiny-2cam+images", "detections": "ideal"}]}]}, tmp_path)


def test_cli_reports_a_bad_sweep_file_in_one_line(tmp_path: Path, capsys) -> None:
    from slacbench.eval.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[[study]]\nname = 'a'\n")
    assert main(["sweep", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "sources" in err[0]


# -- running -----------------------------------------------------------------------------------


def test_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path: Path, pool) -> None:
    path = write_sweep(tmp_path, seeds=2, extra="""
[study.params.example-constant-velocity]
blend = [0.2, 1.5]
""")
    plan = load_sweep(path)
    runs = plan.runs()
    runs = [r for r in runs if r.estimator in ("dead-reckoning", "example-constant-velocity")]
    summary = run_sweep(runs, plan.results, pool, progress=False)
    assert (summary.ok, summary.failed) == (4, 2)
    rows = rows_of(plan.results)
    failed = [r for r in rows.values() if r["status"] == "failed"]
    assert len(failed) == 2 and all("blend" in r["error"] for r in failed)
    assert all(r["params"] == "blend=1.5" for r in failed)
    ok = [r for r in rows.values() if r["status"] == "ok"]
    assert all(r["robot_ate_m"] >= 0.0 for r in ok)
    df = read_results(plan.results)
    assert len(df) == 6 and df["seed"].dtype.kind == "i"
    # a rerun skips everything (failures included) unless asked to retry them
    again = run_sweep(runs, plan.results, pool, progress=False)
    assert (again.skipped, again.ok + again.failed) == (6, 0)
    retry = run_sweep(runs, plan.results, pool, progress=False, retry_failed=True)
    assert (retry.skipped, retry.failed) == (4, 2)


def test_failures_recorded_earlier_still_fail_the_command(tmp_path: Path, pool, capsys) -> None:
    """`slac sweep` exits 3 while any run of the plan is failed, even one skipped this time."""
    from slacbench.eval.cli import main

    path = write_sweep(tmp_path, seeds=1)
    plan = load_sweep(path)
    first = run_sweep(plan.runs(), plan.results, pool, progress=False)
    assert (first.ok, first.complete) == (2, True)
    with ResultsStore(plan.results) as store:  # as a run that raised leaves it
        key, row = next(iter(store.rows().items()))
        store.add({**row, "status": "failed", "error": "RuntimeError: diverged"})
    args = ["sweep", str(path), "--workers", "1", "--no-progress"]
    assert main(args) == EXIT_FAILED
    captured = capsys.readouterr()
    assert "1 failed run(s) recorded earlier" in captured.out
    assert "1 failed" in captured.err
    # rerunning the failure completes the store
    assert main(args + ["--retry-failed"]) == EXIT_OK
    assert rows_of(plan.results)[key]["status"] == "ok"


def test_saved_run_record_matches_its_row(tmp_path: Path, pool) -> None:
    path = write_sweep(tmp_path, seeds=2, extra="save_estimates = [1]")
    plan = load_sweep(path)
    runs = [r for r in plan.runs() if r.estimator == "dead-reckoning"]
    summary = run_sweep(runs, plan.results, pool, progress=False)
    assert summary.ok == 2
    saved = [r for r in runs if r.save_estimate]
    assert [r.seed for r in saved] == [1]
    with ResultsStore(plan.results) as store:
        rows = store.rows()
        row = rows[saved[0].key]
        record = RunRecord.load(store.artifact_dir / row["artifact"])
        assert (record.estimator, record.seed, record.source) == ("dead-reckoning", 1,
                                                                  saved[0].source)
        assert row["robot_ate_m"] == record.metrics["robot_ate_m"]
        assert record.estimate.robot.shape == (row["n_frames"], 3)
        assert rows[next(r for r in runs if r.seed == 0).key]["artifact"] == ""
        # a row whose saved estimate is not a run record (an older format) is run again
        store.add({**row, "artifact": f"{saved[0].key}.npz"})
    again = run_sweep(runs, plan.results, pool, progress=False)
    assert (again.skipped, again.ok) == (1, 1)
    assert rows_of(plan.results)[saved[0].key]["artifact"] == saved[0].key


def test_same_seed_same_metrics_for_any_worker_count(tmp_path: Path, pool) -> None:
    path = write_sweep(tmp_path, seeds=3)
    plan = load_sweep(path)
    runs = [r for r in plan.runs() if r.estimator in ("dead-reckoning",
                                                       "example-constant-velocity")]
    with make_executor(workers=1) as one:
        run_sweep(runs, tmp_path / "one.sqlite", one, progress=False)
    run_sweep(runs[::-1], tmp_path / "two.sqlite", pool, progress=False)
    tables = [comparable(rows_of(tmp_path / name)) for name in ("one.sqlite", "two.sqlite")]
    assert tables[0] == tables[1]
    assert len(tables[0]) == 6 and all(r["status"] == "ok" for r in tables[0].values())


def test_killed_sweep_keeps_finished_runs_leaves_no_process_and_resumes(tmp_path: Path,
                                                                         pool) -> None:
    """SIGKILL of the sweep process alone: its workers, fork server and resource tracker go
    with it, every finished run stays, and a rerun does exactly the rest."""
    # long enough runs that the kill lands mid-sweep
    path = write_sweep(tmp_path, seeds=3, duration=60.0)
    results = tmp_path / "results.sqlite"
    # the key holds the code version: pinned to this process's, whatever git does meanwhile
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{CODE_VERSION_ENV: code_version()})
    proc = subprocess.Popen(
        [sys.executable, "-m", "slacbench.eval.cli", "sweep", str(path), "--workers", "2",
         "--no-progress"],
        cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)
    children: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            children |= descendants(proc.pid)
            # the pool's two workers, the fork server, the resource tracker
            if len(children) >= 4 and results.exists() and len(rows_of(results)) >= 1:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the sweep ended before the kill"
        proc.send_signal(signal.SIGKILL)  # the sweep process only
        proc.wait(timeout=30)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(running(p) for p in children):
            time.sleep(0.05)
        survivors = [p for p in children if running(p)]
        assert len(children) >= 4 and survivors == []
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # whatever survived a failed assertion
    kept = rows_of(results)
    assert 1 <= len(kept) < 6, "the kill should land mid-sweep"
    assert all(r["status"] == "ok" for r in kept.values())

    plan = load_sweep(path)
    runs = plan.runs()
    runs = [r for r in runs if r.estimator in ("dead-reckoning", "example-constant-velocity")]
    resumed = run_sweep(runs, results, pool, progress=False)  # the dead sweep's claims are void
    assert resumed.skipped == len(kept) and resumed.ok == 6 - len(kept)
    fresh = tmp_path / "fresh.sqlite"
    run_sweep(runs, fresh, pool, progress=False)
    assert comparable(rows_of(results)) == comparable(rows_of(fresh))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def dask_cluster(tmp_path: Path):
    """A real Dask scheduler and two single-threaded workers on 127.0.0.1."""
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    if dask is None:
        pytest.fail("the dask command line (package 'distributed') is required")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = dict(os.environ, PYTHONPATH=str(ROOT), DASK_DISTRIBUTED__WORKER__DAEMON="False")
    log = (tmp_path / "dask.log").open("w")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], env=env, stdout=log, stderr=log,
                              cwd=tmp_path, start_new_session=True)]
    try:
        for i in range(2):
            procs.append(subprocess.Popen(
                [dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                 "--no-dashboard", "--name", f"w{i}", "--local-directory", str(tmp_path / f"w{i}")],
                env=env, stdout=log, stderr=log, cwd=tmp_path, start_new_session=True))
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=90)
        yield address
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        log.close()


def test_dask_cluster_gives_the_local_results(tmp_path: Path, dask_cluster: str, pool) -> None:
    path = write_sweep(tmp_path, seeds=3, extra="""
[study.params.example-constant-velocity]
blend = [0.2, 1.5]
""")
    plan = load_sweep(path)
    runs = [r for r in plan.runs() if r.estimator in ("dead-reckoning",
                                                       "example-constant-velocity")]
    with make_executor(scheduler=dask_cluster) as ex:
        remote = run_sweep(runs, tmp_path / "dask.sqlite", ex, progress=False)
    run_sweep(runs, tmp_path / "local.sqlite", pool, progress=False)
    assert (remote.ok, remote.failed) == (6, 3)
    assert comparable(rows_of(tmp_path / "dask.sqlite")) == \
        comparable(rows_of(tmp_path / "local.sqlite"))


def test_unreachable_scheduler_is_a_clear_error() -> None:
    with pytest.raises(ExecutorError, match="Dask scheduler"), \
            make_executor(scheduler=f"tcp://127.0.0.1:{_free_port()}", timeout=2.0):
        pass


def test_tied_settings_and_windows(tmp_path: Path) -> None:
    plan = parse_sweep({"study": [{
        "name": "a", "estimators": ["sir"],
        "sources": [{"source": "tiny-2cam", "window": [0, 12], "detections": "ideal"}],
        "params": {"sir": {"particles_min+particles_max": [100, 300], "preset": "paper"}}}]},
        tmp_path)
    runs = plan.runs(["sir"])
    assert [r.params for r in runs] == [
        (("particles_min", "100"), ("particles_max", "100"), ("preset", "paper")),
        (("particles_min", "300"), ("particles_max", "300"), ("preset", "paper"))]
    assert runs[0].source.label == "tiny-2cam[0:12]"
    # executed in this process: a window shortens the recording; too long a window fails
    short = RunSpec(SourceSpec("tiny-2cam", window=(0, 12)), "dead-reckoning", (), 0,
                    with_bound=False)
    row = execute_run(short).cells
    assert (row["status"], row["n_frames"]) == ("ok", 12)
    long = RunSpec(SourceSpec("tiny-2cam", window=(0, 5000)), "dead-reckoning", (), 0,
                   with_bound=False)
    row = execute_run(long).cells
    assert row["status"] == "failed" and "exceeds" in row["error"]
    with pytest.raises(SourceError, match="detections"):
        SourceSpec("tiny-2cam", detections="sketches")
    with pytest.raises(SweepError, match=r"\[\[study\]\] 'a': a source table: detections "
                                         "must be one of ideal, images"):
        parse_sweep({"study": [{"name": "a", "sources": [
            {"source": "tiny-2cam", "detections": "sketches"}]}]}, tmp_path)


def test_bound_ratios_only_where_the_bound_applies() -> None:
    """MCL uses a laser the bound does not model: its row carries no bound ratio."""
    source = SourceSpec("paper-3cam", window=(0, 15))
    rows = {name: execute_run(RunSpec(source, name, (), 0)).cells
            for name in ("dead-reckoning", "mcl")}
    assert all(r["status"] == "ok" for r in rows.values()), rows
    ratio = [c for c in rows["dead-reckoning"] if c.endswith("_over_bound")]
    assert ratio and rows["dead-reckoning"]["robot_ate_over_bound"] > 0
    mcl_ratios = {c: v for c, v in rows["mcl"].items() if c.endswith("_over_bound")}
    assert all(math.isnan(v) for v in mcl_ratios.values()), mcl_ratios
