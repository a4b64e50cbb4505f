"""Sweep plans: the sweep TOML file parsed into studies and runs (no running, no results).

A sweep file holds one or more studies; each expands to runs (:class:`RunSpec`: one estimator
with one set of parameter overrides on one source spec with one seed). Running them is
:mod:`slacbench.eval.orchestration`'s job, storing their results :mod:`slacbench.eval.store`'s.

Sweep file format::

    name = "default"
    results = "results/{commit}.sqlite"  # relative to the sweep file; {commit}: git HEAD
    seeds = 5                            # default for studies: a count (0..4) or a list

    [[study]]
    name = "comparison"
    sources = ["paper-3cam", "tiny-2cam+images",
               { source = "hall-5cam", n_cameras = [2, 3, 4, 5] },
               { source = "tiny-2cam", label = "tiny-short", set = { "robot.duration" = 10.0 } },
               { source = "plaza2", window = [0, 1500] },
               { source = "paper-3cam", detections = "images" }]
    estimators = "*"                     # every registered estimator (the default), or a list
    exclude = []
    seeds = [0, 1, 2]
    save_estimates = [0]                 # seeds whose run records are saved (true = all)
    bound = true                         # compute the Cramer-Rao bound (error / bound ratios)

    [study.params.sir]                   # grid: every combination of the listed values
    preset = ["paper", "default"]
    "particles_min+particles_max" = [2000, 10000]   # "+" ties settings to one value
    cloud_updates = "0,10,40"            # a tuple value is a string (a list is a grid)

    [quick]                              # what --quick changes, for development
    seeds = 1
    skip = ["particles"]
    set = { "robot.duration" = 20.0 }
    results = "quick/results.sqlite"

A source string is read like ``slac run``'s SOURCE (:meth:`SourceSpec.parse`); a source table
gives a :class:`~slacbench.datasets.sources.SourceSpec`'s fields.

Before anything runs, :meth:`SweepPlan.validate` (or :func:`validate_runs` for runs from
elsewhere) checks every run without running it: each estimator with each parameter set builds
its config through the registry (unknown or misspelt keys, values of the wrong type or out of
range), each scenario source builds its scenario with its ``set`` edits and camera count (and
fits the memory limit; image detections need cameras), each recording directory loads, each
real data set is known, and each window fits its source. The first problem is one
:class:`SweepError` naming the study, the source or estimator and the key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.util
import itertools
import json
import math
import sys
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from slacbench.core.errors import InputError
from slacbench.core.recording import load_recording
from slacbench.core.tomlfile import read_toml
from slacbench.datasets.sources import REAL_DATASETS, SourceError, SourceSpec
from slacbench.eval.orchestration import code_version, git_commit


class SweepError(InputError):
    """A sweep file is malformed, or names something that does not exist."""


#: The most runs one plan may have. A plan is counted (sources x estimator settings x seeds per
#: study) before its runs are listed, and a larger one is refused: at a second a run it would
#: take more than a day on a whole cluster, and a typo (``seeds = 1000000000000``) would
#: otherwise list runs forever.
MAX_PLAN_RUNS = 100_000

#: Seeds are stored as SQLite integers (signed 64 bit).
_MAX_SEED = 2**63 - 1

#: Seconds of planning after which the plan says on stderr what it is doing, and how often.
PLANNING_NOTICE_S = 2.0


def check_keys(table: Mapping[str, Any], valid: Sequence[str], where: str,
               error: type[InputError] = SweepError) -> None:
    """Refuse keys of the TOML table ``where`` that are not in ``valid``: ``error`` in one line
    naming them and listing the valid ones (the sweep file's and its report's tables)."""
    unknown = set(table) - set(valid)
    if unknown:
        # a quoted TOML key may hold a line break: such keys are shown escaped, on one line
        names = sorted(k if k.isprintable() else repr(k) for k in unknown)
        raise error(f"unknown key(s) in {where}: {', '.join(names)}; valid: "
                    f"{', '.join(valid)}")


def _text(value: Any, where: str) -> str:
    if not isinstance(value, str):
        raise SweepError(f"{where} must be a string, not {value_kind(value)}")
    return value


def _flag(value: Any, where: str) -> bool:
    if not isinstance(value, bool):
        raise SweepError(f"{where} must be true or false, not {value_kind(value)}")
    return value


def value_kind(value: Any) -> str:
    """What a TOML value is, for a message (never Python's type names)."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return f"the number {value!r}"
    if isinstance(value, str):
        return f"the string {value[:40]!r}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return "a date or time"


@dataclass(frozen=True)
class RunSpec:
    """One run: an estimator with parameter overrides (``key=value`` strings) on a source."""

    source: SourceSpec
    estimator: str
    params: tuple[tuple[str, str], ...]
    seed: int
    study: str = ""
    save_estimate: bool = False
    with_bound: bool = True

    @property
    def key(self) -> str:
        """Stable identity of the run: source, estimator, overrides, seed and the code version
        (:func:`~slacbench.eval.orchestration.code_version`; study, saving and bound flags
        excluded)."""
        ident: dict[str, Any] = {"source": self.source.source, "n_cameras": self.source.n_cameras,
                 "set": [list(kv) for kv in self.source.scenario_set],
                 "estimator": self.estimator, "params": [list(kv) for kv in self.params],
                 "seed": self.seed, "code": code_version()}
        # only set when used, which keeps the keys of older tables valid
        if self.source.detections != "ideal":
            ident["detections"] = self.source.detections
        if self.source.window is not None:
            ident["window"] = list(self.source.window)
        return hashlib.sha1(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:16]

    @property
    def params_text(self) -> str:
        """Overrides as ``k=v;k=v`` (empty for the defaults), the form the table stores."""
        return ";".join(f"{k}={v}" for k, v in self.params)

    def id_row(self) -> dict[str, str]:
        return {
            "key": self.key, "study": self.study, "label": self.source.label,
            "source": self.source.source,
            "n_cameras": "" if self.source.n_cameras is None else str(self.source.n_cameras),
            "scenario_set": ";".join(f"{k}={v}" for k, v in self.source.scenario_set),
            "estimator": self.estimator, "params": self.params_text, "seed": str(self.seed),
        }


@dataclass(frozen=True)
class Study:
    """A block of runs: every source x estimator x parameter combination x seed."""

    name: str
    sources: tuple[SourceSpec, ...]
    estimators: tuple[str, ...] = ("*",)
    exclude: tuple[str, ...] = ()
    seeds: tuple[int, ...] = (0,)
    params: tuple[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]], ...] = ()
    save_seeds: tuple[int, ...] = ()
    bound: bool = True

    def __post_init__(self) -> None:
        if not self.name:
            raise SweepError("a study needs a name")
        if not self.sources:
            raise SweepError(f"study {self.name!r} has no sources")
        if not self.seeds:
            raise SweepError(f"study {self.name!r} has no seeds")

    def estimator_names(self, available: Sequence[str]) -> list[str]:
        """Estimators this study runs, given the registered names ("*" expands to all)."""
        listed: list[str] = []
        for name in self.estimators:
            for n in (available if name == "*" else [name]):
                if n not in listed:
                    listed.append(n)
        stray = [n for n in self.exclude if n not in listed]
        if stray:
            raise SweepError(f"study {self.name!r}: exclude names {', '.join(map(repr, stray))}, "
                             f"which the study does not run; it runs: "
                             f"{', '.join(listed) or 'none'}")
        names = [n for n in listed if n not in self.exclude]
        unknown = [n for n in names if n not in available]
        if unknown:
            raise SweepError(f"study {self.name!r}: unknown estimator(s) {', '.join(unknown)}; "
                             f"registered: {', '.join(available) or 'none'}")
        for est, _ in self.params:
            if est not in names:
                raise SweepError(f"study {self.name!r} sets params for {est!r}, which it does "
                                 "not run")
        return names

    def param_sets(self, estimator: str) -> list[tuple[tuple[str, str], ...]]:
        """Every combination of this estimator's grid values (one empty set if none)."""
        grid = dict(self.params).get(estimator, ())
        if not grid:
            return [()]
        keys = [k for k, _ in grid]
        out = []
        for combo in itertools.product(*(vals for _, vals in grid)):
            # a key "a+b" sets several settings to one value (e.g. a fixed particle count)
            out.append(tuple((name, value) for key, value in zip(keys, combo, strict=True)
                             for name in key.split("+")))
        return out

    def run_count(self, available: Sequence[str]) -> int:
        """How many runs :meth:`runs` gives, counted without listing them."""
        settings = sum(math.prod(len(vals) for _, vals in dict(self.params).get(est, ()))
                       for est in self.estimator_names(available))
        return len(self.sources) * settings * len(self.seeds)

    def runs(self, available: Sequence[str]) -> list[RunSpec]:
        out = []
        for src in self.sources:
            for est in self.estimator_names(available):
                for params in self.param_sets(est):
                    for seed in self.seeds:
                        out.append(RunSpec(src, est, params, seed, study=self.name,
                                           save_estimate=seed in self.save_seeds,
                                           with_bound=self.bound))
        return out


@dataclass(frozen=True)
class QuickSettings:
    """How ``--quick`` shrinks a sweep: fewer seeds, skipped studies, scenario overrides."""

    seeds: int = 1
    skip: tuple[str, ...] = ()
    scenario_set: tuple[tuple[str, Any], ...] = ()
    results: str = ""
    output: str = ""


@dataclass(frozen=True)
class SweepPlan:
    """A parsed sweep file. ``results`` is the default results store (absolute)."""

    name: str
    studies: tuple[Study, ...]
    results: Path
    base_dir: Path
    quick: QuickSettings = field(default_factory=QuickSettings)
    report: Mapping[str, Any] = field(default_factory=dict)
    #: Studies a quick variant dropped (the report says so instead of failing).
    skipped: tuple[str, ...] = ()

    def study(self, name: str) -> Study | None:
        return next((s for s in self.studies if s.name == name), None)

    def runs(self, available: Sequence[str] | None = None) -> list[RunSpec]:
        """All runs, duplicates across studies merged (saved if any study saves it)."""
        if available is None:
            from slacbench.estimators import registry

            available = registry.available()
        self.check_size(available)
        merged: dict[str, RunSpec] = {}
        for study in self.studies:
            for run in study.runs(available):
                prev = merged.get(run.key)
                if prev is None:
                    merged[run.key] = run
                elif run.save_estimate and not prev.save_estimate:
                    merged[run.key] = dataclasses.replace(prev, save_estimate=True)
        return list(merged.values())

    def run_count(self, available: Sequence[str]) -> int:
        """How many runs the studies give (before duplicates across studies are merged),
        counted without listing them."""
        return sum(s.run_count(available) for s in self.studies)

    def check_size(self, available: Sequence[str]) -> None:
        """Refuse a plan of more than :data:`MAX_PLAN_RUNS` runs, naming its largest study."""
        counts = {s.name: s.run_count(available) for s in self.studies}
        total = sum(counts.values())
        if total <= MAX_PLAN_RUNS:
            return
        big = max(self.studies, key=lambda s: counts[s.name])
        settings = counts[big.name] // (len(big.sources) * len(big.seeds))
        raise SweepError(
            f"sweep {self.name!r} plans {total:,} runs, more than the {MAX_PLAN_RUNS:,} a plan "
            f"may have; study {big.name!r} alone has {counts[big.name]:,} ("
            f"{_count(len(big.sources), 'source')} x {_count(settings, 'estimator setting')} "
            f"x {_count(len(big.seeds), 'seed')})")

    def validate(self, available: Sequence[str] | None = None,
                 notice: Callable[[str], None] | None = None) -> list[RunSpec]:
        """:meth:`runs`, each checked to be able to start (:func:`validate_runs`); raises
        :class:`SweepError` naming the first bad study, source, estimator or key.

        notice: where a line saying what the planning is doing goes when it takes more than
        :data:`PLANNING_NOTICE_S` (default: stderr).
        """
        with _planning_notices(f"planning sweep {self.name!r}", notice) as doing:
            doing("counting and listing its runs")
            runs = self.runs(available)
            validate_runs(runs, doing)
        return runs

    def quick_plan(self) -> SweepPlan:
        """The plan ``--quick`` runs: first seeds only, skipped studies dropped, overrides set."""
        q = self.quick
        studies = []
        for s in self.studies:
            if s.name in q.skip:
                continue
            sources = tuple(
                dataclasses.replace(src, label="", scenario_set=_merge_set(src.scenario_set,
                                                                           q.scenario_set))
                if q.scenario_set and src.simulated else src
                for src in s.sources)
            seeds = s.seeds[:q.seeds]
            studies.append(dataclasses.replace(
                s, sources=sources, seeds=seeds,
                save_seeds=tuple(x for x in s.save_seeds if x in seeds) or seeds[:1]
                if s.save_seeds else ()))
        results = (_resolve(self.base_dir, _fill_commit(q.results)) if q.results
                   else self.results.with_name(self.results.stem + "-quick" + self.results.suffix))
        return dataclasses.replace(self, name=self.name + "-quick", studies=tuple(studies),
                                   results=results,
                                   skipped=tuple(s.name for s in self.studies if s.name in q.skip))


def _count(n: int, what: str) -> str:
    return f"{n:,} {what}" + ("" if n == 1 else "s")


@contextmanager
def _planning_notices(what: str, notice: Callable[[str], None] | None
                      ) -> Iterator[Callable[[str], None]]:
    """Yield ``doing(step)``, to be called as planning moves on; while the planning lasts
    longer than :data:`PLANNING_NOTICE_S`, a line ``<what>: <step>`` goes to ``notice`` (stderr
    by default) then, and every 5 times that after, from a timer thread (so one slow step,
    a scenario that takes long to build, is said too)."""
    say = notice or (lambda line: print(line, file=sys.stderr, flush=True))
    step = [""]
    stop = threading.Event()

    def watch() -> None:
        wait = PLANNING_NOTICE_S
        while not stop.wait(wait):
            say(f"{what}: {step[0]}")
            wait = 5 * PLANNING_NOTICE_S

    timer = threading.Thread(target=watch, daemon=True, name="slacbench-planning")
    timer.start()
    try:
        yield lambda text: step.__setitem__(0, text)
    finally:
        stop.set()
        timer.join()


def validate_runs(runs: Sequence[RunSpec], doing: Callable[[str], None] | None = None) -> None:
    """Check that every run can start, running nothing (module docstring): each estimator
    config builds from its parameters, each source resolves. Raises :class:`SweepError` (one
    line naming the study and what is wrong). doing: told each step (a source or estimator
    setting being checked)."""
    from slacbench.estimators import registry

    configs: set[tuple[str, tuple[tuple[str, str], ...]]] = set()
    sources: set[SourceSpec] = set()
    n_sources = len({r.source for r in runs})
    n_configs = len({(r.estimator, r.params) for r in runs})
    for run in runs:
        if run.source not in sources:
            sources.add(run.source)
            if doing is not None:
                doing(f"checking source {run.source.label!r} ({len(sources)} of {n_sources})")
            try:
                check_source(run.source)
            except InputError as exc:
                raise SweepError(f"study {run.study!r}, source {run.source.label!r}: "
                                 f"{_one_line(exc)}") from None
        if (run.estimator, run.params) not in configs:
            configs.add((run.estimator, run.params))
            if doing is not None:
                doing(f"checking estimator {run.estimator!r} settings ({len(configs)} of "
                      f"{n_configs})")
            try:
                registry.create(run.estimator, dict(run.params))
            except InputError as exc:
                with_params = f" with {run.params_text}" if run.params else ""
                raise SweepError(f"study {run.study!r}, estimator {run.estimator!r}"
                                 f"{with_params}: {_one_line(exc)}") from None


def check_source(spec: SourceSpec) -> None:
    """Raise an :class:`InputError` when ``spec`` cannot give a recording, without simulating
    or loading a real data set: a scenario with its edits and camera count must build (and
    fit the memory limit; rendering needs cameras), a recording directory must load, a real
    data set must be installed, a ROS bag must hold cameras, and the frame window must fit."""
    from slacbench.datasets.rosbag_import import discover_topics, is_bag

    if spec.simulated or spec.edits_scenario:
        scenario = spec.scenario()  # also refuses edits of a recording or data set
        if spec.detections == "images":
            from slacbench.datasets.image_pipeline import check_renderable

            check_renderable(scenario)
        frames = scenario.robot.n_frames
        if spec.window is not None and spec.window[1] > frames:
            raise SourceError(f"window {spec.window[0]}:{spec.window[1]} exceeds the {frames} "
                              f"frames of {spec.source}")
    elif spec.source in REAL_DATASETS:
        module = REAL_DATASETS[spec.source].split(":")[0]
        if importlib.util.find_spec(module) is None:
            raise SourceError(f"real data set {spec.source!r} is not available: no module "
                              f"{module}")
    elif is_bag(spec.source):
        discover_topics(spec.source)  # readable, and holds cameras to import
    else:
        spec.cut(load_recording(spec.source))


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _merge_set(a: tuple[tuple[str, Any], ...], b: tuple[tuple[str, Any], ...]
               ) -> tuple[tuple[str, Any], ...]:
    d = dict(a)
    d.update(b)
    return tuple(sorted(d.items()))


def _fill_commit(path: str) -> str:
    """``{commit}`` in a results path becomes the checkout's HEAD, so new code starts a new
    table (uncommitted changes do not; rerun with a fresh table when they matter)."""
    return path.replace("{commit}", git_commit() or "no-git") if "{commit}" in path else path


def _resolve(base: Path, path: str) -> Path:
    if "\0" in path:  # no file system takes it (Path.resolve raises ValueError)
        raise SweepError(f"path {path!r} holds a NUL character")
    p = Path(path)
    return p if p.is_absolute() else (base / p).resolve()


def _param_value(v: Any, where: str) -> str:
    """A grid value as the ``key=value`` string the estimator's config reads."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return ",".join(_param_value(x, where) for x in v)
    if isinstance(v, (int, float, str)):
        return str(v)
    kind = "a table" if isinstance(v, dict) else f"a {type(v).__name__}"
    raise SweepError(f"{where}: a setting's value is a number, string or boolean (a list is "
                     f"a grid axis), not {kind}")


def _seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, bool):
        raise SweepError(f"{where}: seeds must be a count or a list of integers")
    if isinstance(value, int):
        if value < 1:
            raise SweepError(f"{where}: seed count must be >= 1")
        if value > MAX_PLAN_RUNS:  # refused before a range of a trillion is listed
            raise SweepError(f"{where}: seeds = {value:,} is more runs than the "
                             f"{MAX_PLAN_RUNS:,} a plan may have")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool)
                                                 and 0 <= s <= _MAX_SEED for s in value):
        if len(set(value)) != len(value):
            raise SweepError(f"{where}: seeds lists a seed twice")
        return tuple(value)
    raise SweepError(f"{where}: seeds must be a count or a list of non-negative integers "
                     "(below 2**63)")


def _scenario_set(value: Any, where: str) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, dict):
        raise SweepError(f"{where}: 'set' must be a table of section.field = value")
    return tuple(sorted(value.items()))


def _sources(value: Any, where: str) -> tuple[SourceSpec, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise SweepError(f"{where}: sources must be a non-empty list")
    try:
        return tuple(spec for item in value for spec in _source_specs(item, where))
    except SourceError as exc:
        raise SweepError(f"{where}: {exc}") from None


def _source_specs(item: Any, where: str) -> list[SourceSpec]:
    """The specs one entry of ``sources`` stands for (a list of n_cameras gives several)."""
    if isinstance(item, str):
        return [SourceSpec.parse(item)]
    if not isinstance(item, dict) or "source" not in item:
        raise SweepError(f"{where}: each source is a name or a table with 'source'")
    check_keys(item, _SOURCE_KEYS, f"a source table of {where}")
    named = SourceSpec.parse(_text(item["source"], f"{where}: source"))
    detections = _text(item.get("detections", named.detections), f"{where}: detections")
    if named.detections != "ideal" and detections != named.detections:
        raise SweepError(f"{where}: source {item['source']!r} means detections = "
                         f"{named.detections!r}, its table says {detections!r}")
    window = item.get("window")
    if window is not None and (not isinstance(window, list) or len(window) != 2
                               or not all(isinstance(w, int) for w in window)):
        raise SweepError(f"{where}: window must be [start, stop] frame indices")
    sset = _scenario_set(item.get("set", {}), where)
    counts = item.get("n_cameras")
    count_list = counts if isinstance(counts, list) else [counts]
    out = []
    for n in count_list:
        if n is not None and (not isinstance(n, int) or isinstance(n, bool)):
            raise SweepError(f"{where}: n_cameras must be integers")
        label = _text(item.get("label", ""), f"{where}: label")
        if label and len(count_list) > 1:
            label = f"{label}[{n}cam]"
        out.append(SourceSpec(named.source, label, n, sset, detections,
                              None if window is None else (window[0], window[1])))
    return out


def _names(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise SweepError(f"{where} must be a name or a list of names")


_SOURCE_KEYS = ("source", "label", "n_cameras", "set", "detections", "window")
_STUDY_KEYS = ("name", "sources", "estimators", "exclude", "seeds", "params", "save_estimates",
               "bound")
_TOP_KEYS = ("name", "description", "results", "seeds", "study", "quick", "report")
_QUICK_KEYS = ("seeds", "skip", "set", "results", "output")


def _study(table: Any, default_seeds: tuple[int, ...], index: int) -> Study:
    if not isinstance(table, dict):
        raise SweepError(f"study {index} must be a table")
    name = _text(table.get("name", f"study{index}"), f"the name of study {index}")
    where = f"study {name!r}"
    check_keys(table, _STUDY_KEYS, f"[[study]] {name!r}")
    seeds = _seeds(table["seeds"], where) if "seeds" in table else default_seeds
    save = table.get("save_estimates", False)
    if save is True:
        save_seeds = seeds
    elif save is False:
        save_seeds = ()
    else:
        save_seeds = _seeds(save, f"{where} save_estimates")
        stray = [x for x in save_seeds if x not in seeds]
        if stray:
            raise SweepError(f"{where}: save_estimates names seed(s) "
                             f"{', '.join(map(str, stray))}, which the study does not run; "
                             f"its seeds: {_seed_text(seeds)}")
    params_raw = table.get("params", {})
    if not isinstance(params_raw, dict):
        raise SweepError(f"{where}: params must be a table of estimator tables")
    params = []
    for est, grid in params_raw.items():
        if not isinstance(grid, dict):
            raise SweepError(f"{where}: params.{est} must be a table")
        entries = []
        for k, v in grid.items():
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise SweepError(f"{where}: params.{est}.{k} is an empty list")
            entries.append((str(k), tuple(_param_value(x, f"{where}: params.{est}.{k}")
                                          for x in vals)))
        params.append((str(est), tuple(entries)))
    return Study(name=name, sources=_sources(table.get("sources"), where),
                 estimators=_names(table.get("estimators", "*"), f"{where} estimators"),
                 exclude=_names(table.get("exclude", []), f"{where} exclude"),
                 seeds=seeds, params=tuple(params), save_seeds=save_seeds,
                 bound=_flag(table.get("bound", True), f"{where}: bound"))


def _seed_text(seeds: Sequence[int]) -> str:
    return ", ".join(map(str, seeds)) if len(seeds) <= 10 else f"{seeds[0]}-{seeds[-1]}"


def parse_sweep(data: Mapping[str, Any], base_dir: Path, default_name: str = "sweep") -> SweepPlan:
    """A :class:`SweepPlan` from a parsed sweep TOML document."""
    check_keys(data, _TOP_KEYS, "the sweep file's top-level table")
    name = _text(data.get("name", default_name), "the sweep's name")
    _text(data.get("description", ""), "the sweep's description")
    seeds = _seeds(data.get("seeds", 1), "sweep")
    raw_studies = data.get("study", [])
    if not isinstance(raw_studies, list) or not raw_studies:
        raise SweepError("a sweep needs at least one [[study]]")
    studies = tuple(_study(t, seeds, i) for i, t in enumerate(raw_studies))
    names = [s.name for s in studies]
    if len(set(names)) != len(names):
        raise SweepError("study names must be unique")
    quick = _quick(data.get("quick", {}), names)
    results = _resolve(base_dir, _fill_commit(_text(data.get("results", f"results/{name}.sqlite"),
                                                    "the sweep's results")))
    report = data.get("report", {})
    if not isinstance(report, dict):
        raise SweepError("[report] must be a table")
    return SweepPlan(name=name, studies=studies, results=results, base_dir=base_dir,
                     quick=quick, report=report)


def _quick(q: Any, studies: Sequence[str]) -> QuickSettings:
    """The ``[quick]`` table: a seed count, studies to skip (each one of the sweep's), scenario
    edits and where its results and report go."""
    if not isinstance(q, dict):
        raise SweepError("[quick] must be a table")
    check_keys(q, _QUICK_KEYS, "[quick]")
    seeds = q.get("seeds", 1)
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise SweepError(f"[quick] seeds must be a count >= 1, not {value_kind(seeds)}")
    skip = _names(q.get("skip", []), "[quick] skip")
    stray = [n for n in skip if n not in studies]
    if stray:
        raise SweepError(f"[quick] skip names {', '.join(map(repr, stray))}, not a study of the "
                         f"sweep; its studies: {', '.join(studies)}")
    return QuickSettings(seeds=seeds, skip=skip,
                         scenario_set=_scenario_set(q.get("set", {}), "[quick]"),
                         results=_text(q.get("results", ""), "[quick] results"),
                         output=_text(q.get("output", ""), "[quick] output"))


def load_sweep(path: str | Path) -> SweepPlan:
    """Read and validate a sweep TOML file."""
    p = Path(path)
    if not p.is_file():
        raise SweepError(f"no sweep file {str(p)!r}")
    data = read_toml(p, "sweep file", SweepError)
    return parse_sweep(data, p.resolve().parent, default_name=p.stem)


