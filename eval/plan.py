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

Each table is declared once with :mod:`slacbench.core.settings` (:class:`SweepTable`,
:class:`Study`, :class:`SourceTable`, :class:`QuickSettings`; the ``[report]`` tables in
:mod:`slacbench.eval.report`) and read through :func:`~slacbench.core.config.read_table`: a key
it does not declare is refused listing the valid ones, a value breaking its declaration names
the table and the key, and ``docs/reference/sweep-file.md`` is generated from the same
declarations (:mod:`slacbench.eval.reference`).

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
from typing import Any, ClassVar

from slacbench.core.config import read_table
from slacbench.core.errors import InputError
from slacbench.core.recording import load_recording
from slacbench.core.settings import Settings, setting
from slacbench.core.tomlfile import read_toml
from slacbench.datasets.sources import DETECTION_KINDS, REAL_DATASETS, SourceError, SourceSpec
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


# ----------------------------------------------------------------------------------------------
# Converters: a TOML value given in another form than its field's (declared on the field; a
# ValueError is reported naming the table and the key, a SweepError naming the table)
# ----------------------------------------------------------------------------------------------


def seed_list(value: Any) -> tuple[int, ...]:
    """``seeds``: a count n as the seeds 0..n-1, or a list of distinct seeds as they are."""
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise ValueError(f"a seed count must be >= 1, got {value}")
        if value > MAX_PLAN_RUNS:  # refused before a range of a trillion is listed
            raise ValueError(f"{value:,} seeds are more runs than the {MAX_PLAN_RUNS:,} a plan "
                             "may have")
        return tuple(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and not isinstance(s, bool)
                                                 and 0 <= s <= _MAX_SEED for s in value):
        if len(set(value)) != len(value):
            raise ValueError("lists a seed twice")
        return tuple(value)
    raise ValueError("expected a seed count or a list of non-negative integers (below 2**63), "
                     f"got {value_kind(value)}")


def _save_estimates(value: Any) -> bool | tuple[int, ...]:
    """``save_estimates``: true or false (every seed or none), or seeds as :func:`seed_list`."""
    return value if isinstance(value, bool) else seed_list(value)


def name_list(value: Any) -> tuple[str, ...]:
    """A name or a list of names."""
    if isinstance(value, str):
        return (value,)
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        twice = next((v for i, v in enumerate(value) if v in value[:i]), None)
        if twice is not None:
            raise ValueError(f"lists {twice!r} twice")
        return tuple(value)
    raise ValueError(f"expected a name or a list of names, got {value_kind(value)}")


def _scenario_set(value: Any) -> tuple[tuple[str, Any], ...]:
    if not isinstance(value, dict):
        raise ValueError(f"expected a table of section.field = value, got {value_kind(value)}")
    return tuple(sorted(value.items()))


def _camera_counts(value: Any) -> tuple[int, ...]:
    counts = value if isinstance(value, list) else [value]
    if not all(isinstance(n, int) and not isinstance(n, bool) for n in counts):
        raise ValueError(f"expected a camera count or a list of counts, got {value_kind(value)}")
    if len(set(counts)) != len(counts):
        raise ValueError("lists a camera count twice")
    return tuple(counts)


def _frame_window(value: Any) -> tuple[int, ...]:
    if not (isinstance(value, list) and len(value) == 2
            and all(isinstance(w, int) and not isinstance(w, bool) for w in value)):
        raise ValueError(f"expected [start, stop] frame indices, got {value_kind(value)}")
    return tuple(value)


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


#: A study's parameter grids: per estimator, its axes (setting key, the values to take).
Grids = tuple[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]], ...]


def _grids(value: Any) -> Grids:
    """``params``: ``{estimator: {key: value or list of values}}`` as :data:`Grids`."""
    if not isinstance(value, dict):
        raise SweepError("params must be a table of estimator tables")
    params = []
    for est, grid in value.items():
        if not isinstance(grid, dict):
            raise SweepError(f"params.{est} must be a table")
        entries = []
        for k, v in grid.items():
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise SweepError(f"params.{est}.{k} is an empty list")
            texts = tuple(_param_value(x, f"params.{est}.{k}") for x in vals)
            twice = next((t for i, t in enumerate(texts) if t in texts[:i]), None)
            if twice is not None:
                raise SweepError(f"params.{est}.{k} lists the value {twice} twice")
            entries.append((str(k), texts))
        params.append((str(est), tuple(entries)))
    return tuple(params)


def _sources(value: Any) -> tuple[SourceSpec, ...]:
    """``sources``: a source string, or a list of source strings and source tables."""
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise SweepError("sources must be a non-empty list")
    return tuple(spec for item in value for spec in _source_specs(item))


def _source_specs(item: Any) -> list[SourceSpec]:
    """The specs one entry of ``sources`` stands for (a list of n_cameras gives several)."""
    if isinstance(item, str):
        return [SourceSpec.parse(item)]
    if not isinstance(item, dict):
        raise SweepError("each source is a name or a table with 'source'")
    return read_table(SourceTable, item, "a source table", SweepError).specs()


# ----------------------------------------------------------------------------------------------
# The sweep file's tables, each declared once (key, type, default, bounds, doc): read by
# read_table, listed in docs/reference/sweep-file.md (slacbench.eval.reference)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SourceTable(Settings):
    """A table entry of a study's ``sources``: the fields of a
    :class:`~slacbench.datasets.sources.SourceSpec`."""

    settings_error: ClassVar[type[InputError]] = SweepError
    source: str = setting(doc="a scenario, recording folder, ROS bag or real data set, read like "
                              "slac run's SOURCE")
    label: str = setting("", doc="its name in the results (default: from the source and its "
                                 "edits; [Ncam] is added per camera count)")
    n_cameras: tuple[int, ...] | None = setting(
        None, low=1, convert=_camera_counts, type_text="int or array of int",
        doc="the first this many cameras of a scenario; a list gives one source per count "
            "(default: all)")
    set: tuple[tuple[str, Any], ...] = setting(
        (), convert=_scenario_set, type_text="table",
        doc='edits of a scenario, { "section.field" = value, ... }')
    detections: str | None = setting(None, choices=DETECTION_KINDS, type_text="str",
                                     doc="camera detections of a scenario (default: the "
                                         "source's; ideal, or images for NAME+images)")
    window: tuple[int, ...] | None = setting(
        None, low=0, convert=_frame_window, type_text="array of 2 int",
        doc="[start, stop]: only the frames start to stop - 1")

    def specs(self) -> list[SourceSpec]:
        """The source specs this table stands for, one per listed camera count."""
        named = SourceSpec.parse(self.source)
        detections = self.detections or named.detections
        if named.detections != "ideal" and detections != named.detections:
            raise SweepError(f"source {self.source!r} means detections = "
                             f"{named.detections!r}, its table says {detections!r}")
        window = None if self.window is None else (self.window[0], self.window[1])
        counts = self.n_cameras if self.n_cameras is not None else (None,)
        out = []
        for n in counts:
            label = f"{self.label}[{n}cam]" if self.label and len(counts) > 1 else self.label
            out.append(SourceSpec(named.source, label, n, self.set, detections, window))
        return out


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


@dataclass(frozen=True, kw_only=True)  # sources, required, is listed after the name
class Study(Settings):
    """A ``[[study]]`` table, a block of runs: every source x estimator x parameter combination
    x seed."""

    settings_error: ClassVar[type[InputError]] = SweepError
    name: str = setting("", doc="the study's name, unique in the file (default: study<i>, "
                                "by its position)")
    sources: tuple[SourceSpec, ...] = setting(
        convert=_sources, type_text="str or array of str and tables",
        doc="what it runs on: source strings read like slac run's SOURCE, or source tables")
    estimators: tuple[str, ...] = setting(("*",), convert=name_list, type_text="str or array of str",
                                          doc='the estimators it runs; "*" is every registered '
                                              "one, plugins included")
    exclude: tuple[str, ...] = setting((), convert=name_list, type_text="str or array of str",
                                       doc="estimators it would run that it leaves out")
    seeds: tuple[int, ...] = setting(
        (0,), low=0, high=_MAX_SEED, convert=seed_list, type_text="int or array of int",
        doc="a count n (seeds 0 to n - 1) or a list of seeds (default: the sweep's seeds)")
    params: Grids = setting(
        (), convert=_grids, type_text="table of tables",
        doc="[study.params.<estimator>]: a setting = a value or a list of values (a grid axis); "
            '"a+b" = v sets both')
    save_estimates: tuple[int, ...] = setting(
        (), low=0, convert=_save_estimates, type_text="bool, int or array of int",
        doc="seeds whose run records are saved, for the report's figures (true: every seed)")
    bound: bool = setting(True, doc="compute the Cramer-Rao bound (the error / bound ratios)")

    def __post_init__(self) -> None:
        if isinstance(self.save_estimates, bool):  # true: every seed, false: none
            object.__setattr__(self, "save_estimates", self.seeds if self.save_estimates else ())
        super().__post_init__()

    def _check(self) -> None:
        if not self.name:
            raise SweepError("a study needs a name")
        if not self.sources:
            raise SweepError(f"study {self.name!r} has no sources")
        twice = next((s for i, s in enumerate(self.sources) if s in self.sources[:i]), None)
        if twice is not None:
            raise SweepError(f"study {self.name!r} lists the source {twice.label!r} twice")
        if not self.estimators:
            raise SweepError(f"study {self.name!r} has no estimators")
        if not self.seeds:
            raise SweepError(f"study {self.name!r} has no seeds")
        stray = [x for x in self.save_estimates if x not in self.seeds]
        if stray:
            raise SweepError(f"save_estimates names seed(s) {', '.join(map(str, stray))}, which "
                             f"the study does not run; its seeds: {_seed_text(self.seeds)}")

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
        if not names:
            raise SweepError(f"study {self.name!r}: exclude leaves no estimator to run")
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
                                           save_estimate=seed in self.save_estimates,
                                           with_bound=self.bound))
        return out


@dataclass(frozen=True)
class QuickSettings(Settings):
    """The ``[quick]`` table, how ``--quick`` shrinks a sweep: fewer seeds, skipped studies,
    scenario overrides."""

    settings_error: ClassVar[type[InputError]] = SweepError
    seeds: int = setting(1, low=1, doc="each study's first this many seeds")
    skip: tuple[str, ...] = setting((), convert=name_list, type_text="str or array of str",
                                    doc="studies left out (each a study of the sweep)")
    set: tuple[tuple[str, Any], ...] = setting(
        (), convert=_scenario_set, type_text="table",
        doc='edits of every simulated source, { "section.field" = value, ... }')
    results: str = setting("", doc="its results store, relative to the file (default: the "
                                   "sweep's, -quick added to its name)")
    output: str = setting("", doc="its report's folder, relative to the file (default: quick/ "
                                  "in the report's)")


@dataclass(frozen=True, kw_only=True)  # study, required, is listed after fields with defaults
class SweepTable(Settings):
    """The sweep file's top-level table."""

    settings_error: ClassVar[type[InputError]] = SweepError
    name: str = setting("", doc="the sweep's name (default: the file's name without .toml)")
    description: str = setting("", doc="what the sweep is for, in words")
    results: str = setting("", doc="its results store, relative to the file; {commit} is the "
                                   "git commit (default: results/<name>.sqlite)")
    seeds: tuple[int, ...] = setting(
        (0,), low=0, high=_MAX_SEED, convert=seed_list, type_text="int or array of int",
        doc="the studies' seeds where a study gives none: a count n (0 to n - 1) or a list")
    study: list[dict[str, Any]] = setting(type_text="array of tables",
                                          doc="the studies, at least one [[study]] table")
    quick: dict[str, Any] | None = setting(None, type_text="table",
                                           doc="what --quick changes: the [quick] table")
    report: dict[str, Any] | None = setting(None, type_text="table",
                                            doc="what the report shows: the [report] table")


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
                                                                           q.set))
                if q.set and src.simulated else src
                for src in s.sources)
            seeds = s.seeds[:q.seeds]
            studies.append(dataclasses.replace(
                s, sources=sources, seeds=seeds,
                save_estimates=tuple(x for x in s.save_estimates if x in seeds) or seeds[:1]
                if s.save_estimates else ()))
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


def _study(table: Any, default_seeds: tuple[int, ...], index: int) -> Study:
    """The ``index``-th ``[[study]]`` table; its name defaults to its position and its seeds to
    the sweep's."""
    if not isinstance(table, dict):
        raise SweepError(f"study {index} must be a table")
    name = table.get("name", f"study{index}")
    where = f"[[study]] {name!r}" if isinstance(name, str) else f"[[study]] {index}"
    defaults = {"name": f"study{index}", "seeds": list(default_seeds)}
    return read_table(Study, {**defaults, **table}, where, SweepError)


def _seed_text(seeds: Sequence[int]) -> str:
    return ", ".join(map(str, seeds)) if len(seeds) <= 10 else f"{seeds[0]}-{seeds[-1]}"


def parse_sweep(data: Mapping[str, Any], base_dir: Path, default_name: str = "sweep") -> SweepPlan:
    """A :class:`SweepPlan` from a parsed sweep TOML document."""
    top = read_table(SweepTable, dict(data), "the sweep file's top-level table", SweepError)
    name = top.name or default_name
    if not isinstance(top.study, list) or not top.study:
        raise SweepError("a sweep needs at least one [[study]]")
    studies = tuple(_study(t, top.seeds, i) for i, t in enumerate(top.study))
    names = [s.name for s in studies]
    if len(set(names)) != len(names):
        raise SweepError("study names must be unique")
    quick = _quick({} if top.quick is None else top.quick, names)
    results = _resolve(base_dir, _fill_commit(top.results or f"results/{name}.sqlite"))
    report = {} if top.report is None else top.report
    if not isinstance(report, dict):
        raise SweepError("[report] must be a table")
    return SweepPlan(name=name, studies=studies, results=results, base_dir=base_dir,
                     quick=quick, report=report)


def _quick(q: Any, studies: Sequence[str]) -> QuickSettings:
    """The ``[quick]`` table: a seed count, studies to skip (each one of the sweep's), scenario
    edits and where its results and report go."""
    quick = read_table(QuickSettings, q, "[quick]", SweepError)
    stray = [n for n in quick.skip if n not in studies]
    if stray:
        raise SweepError(f"[quick] skip names {', '.join(map(repr, stray))}, not a study of the "
                         f"sweep; its studies: {', '.join(studies)}")
    return quick


def load_sweep(path: str | Path) -> SweepPlan:
    """Read and validate a sweep TOML file."""
    p = Path(path)
    if not p.is_file():
        raise SweepError(f"no sweep file {str(p)!r}")
    data = read_toml(p, "sweep file", SweepError)
    return parse_sweep(data, p.resolve().parent, default_name=p.stem)


