"""Accuracy regression: rerun a fixed, small set of runs and compare with a committed baseline.

The subset is a sweep file (``reports/regress.toml``): short recordings, fixed seeds, every
registered estimator. ``make baseline`` (:func:`make_baseline`) runs it and writes
``reports/baseline.json``: per estimator x source x parameter set, each accuracy metric per seed,
its mean and a tolerance. ``slac regress`` (:func:`check_regression`) reruns exactly the runs the
baseline lists and fails when a metric got worse by more than its tolerance or a baseline run of
an installed estimator now fails or is missing; it notes what got better, which registered
estimators have no baseline yet, and which baselined estimators are not installed (a plugin the
baseline was made with, such as the test-only example plugin: its entries are not compared, so
the check passes on a plain ``pip install``).

Only numbers another machine reproduces are compared:

- a run that **diverged** (:mod:`slacbench.eval.divergence`) is compared by its flag alone: the
  share of diverged seeds may not grow. Its other metrics are chaotic (a NEES of 1e30 changes
  with the CPU, the BLAS kernel or a patch release) and are never averaged with a good run's:
  every continuous metric is compared over the seeds that diverged neither in the baseline nor
  now;
- **tolerances come from measured spread**: ``make baseline`` reruns the subset under other
  numeric environments (:data:`DEFAULT_ENVIRONMENTS`: numba compiled for a generic x86-64 CPU,
  OpenBLAS forced to another kernel, and any other interpreter given, such as a virtualenv with
  the newest releases) and records, per metric, the largest difference from the reference run
  (``spread``). The tolerance is ``max(SPREAD_MARGIN * spread, floor)``, the floor being the
  metric rule's (:data:`DEFAULT_RULES`: a few per cent, so an estimator made 10 % worse fails).
  A metric whose spread leaves no room to see a 10 % change is not compared and is listed as
  not reproducible in the file;
- timing and memory metrics are never compared: they depend on the machine, not on the code.
"""

from __future__ import annotations

import fnmatch
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from slacbench.core.errors import InputError
from slacbench.core.output import FileKind, write_text
from slacbench.datasets.sources import SourceError, SourceSpec
from slacbench.eval import metric_catalogue
from slacbench.eval.orchestration import git_commit, run_sweep
from slacbench.eval.plan import RunSpec, SweepPlan
from slacbench.eval.store import ID_COLUMNS, INFO_COLUMNS, ResultsStore

BASELINE_FORMAT = 2

#: A tolerance is at least this many times the largest difference measured between numeric
#: environments (a few environments sample the machines a user may have; others differ more).
SPREAD_MARGIN = 10.0
#: The smallest relative worsening the gate must see: a metric whose tolerance, sized from its
#: spread, would exceed half of it is not compared (the number is not reproducible).
DETECTABLE_CHANGE = 0.10


class RegressionError(InputError):
    """A baseline file is missing or malformed."""


Direction = Literal["lower", "higher", "ideal"]


@dataclass(frozen=True)
class MetricRule:
    """How a metric whose name matches ``pattern`` (fnmatch) is compared.

    better: ``lower`` (errors), ``higher`` (fractions of success) or ``ideal`` (statistics
    with a target value, such as NEES whose mean is the state dimension for a consistent
    estimator: worse means farther from ``ideal`` on a log scale).
    The floor of the tolerance is max(relative * |baseline|, absolute), for ``ideal`` the
    log-ratio ``absolute``; the measured spread may raise it (module docstring). An infinite
    ``absolute`` means the metric is not compared.
    """

    pattern: str
    better: Direction = "lower"
    relative: float = 0.03
    absolute: float = 1e-4
    ideal: float = 1.0

    def __post_init__(self) -> None:
        if self.better not in ("lower", "higher", "ideal"):
            raise RegressionError(f"metric rule better must be lower/higher/ideal, got {self.better!r}")
        if self.relative < 0 or self.absolute < 0:
            raise RegressionError("metric tolerances must be non-negative")

    def floor(self, value: float) -> float:
        """The tolerance of a metric whose baseline is ``value`` before any spread."""
        if self.better == "ideal" or not math.isfinite(value):
            return self.absolute
        return max(self.relative * abs(value), self.absolute)


#: Tolerance floors, first match wins: 3 % of the value (a 10 % worse estimator fails with a
#: threefold margin) above an absolute floor near the metric's resolution. Which metrics are
#: compared and which direction is better come from the metric catalogue (rule_for); these
#: patterns also serve metrics a plugin adds.
_SKIP = math.inf
DEFAULT_RULES: tuple[MetricRule, ...] = (
    # a run that diverges where it did not is a regression whatever the other metrics say:
    # the share of diverged seeds may not grow at all
    MetricRule("diverged", "lower", 0.0, 0.0),
    # the update index is the convergence measure; its time only restates it in seconds
    MetricRule("convergence_time_s", absolute=_SKIP),
    # NEES: a log-ratio away from the state dimension (0.03: 3 %)
    MetricRule("nees_beacons", "ideal", 0.0, 0.03, ideal=2.0),
    MetricRule("nees_*", "ideal", 0.0, 0.03, ideal=3.0),
    # an update index: one update is its resolution
    MetricRule("convergence_update*", "lower", 0.03, 1.0),
    MetricRule("*_over_bound", "lower", 0.03, 1e-3),
    MetricRule("*_over_filter_bound", "lower", 0.03, 1e-3),
    MetricRule("*_deg", "lower", 0.03, 1e-3),
    MetricRule("*", "lower", 0.03, 1e-4),
)

_NOT_METRICS = set(ID_COLUMNS) | set(INFO_COLUMNS) | {"duration_s", "n_frames"}
DIVERGED = "diverged"


def rule_for(name: str, rules: Sequence[MetricRule] = DEFAULT_RULES) -> MetricRule | None:
    """The rule comparing metric ``name``, or None when it is not compared.

    Catalogued bounds (a property of the recording), timings (of the machine) and per-camera
    and per-beacon metrics (summarized by the overall RMS ones; calibration groups have none,
    so theirs are compared) are not compared; a catalogued metric's direction and ideal value
    are the catalogue's.
    """
    if name in _NOT_METRICS:
        return None
    spec = metric_catalogue.find(name)
    if spec is not None and (spec.better is None or metric_catalogue.is_machine_dependent(name)
                             or spec.index in ("k", "j")):
        return None
    for rule in rules:
        if fnmatch.fnmatchcase(name, rule.pattern):
            if math.isinf(rule.absolute):
                return None
            if spec is None or spec.better is None:
                return rule
            return replace(rule, better=spec.better,
                           ideal=spec.ideal if spec.ideal is not None else rule.ideal)
    return None


@dataclass(frozen=True)
class BaselineEntry:
    """One estimator x source x parameter set over ``seeds``.

    metrics: each metric's mean over the seeds that did not diverge (``diverged``: the share of
    ``seeds`` that did); per_seed: the values behind those means, by seed (compared over the
    seeds that diverge neither here nor in the run compared with); spreads: the largest
    difference between numeric environments, in the tolerance's units; unreproducible: metrics
    left out because their spread hides a 10 % change, with that spread.
    """

    estimator: str
    source: SourceSpec
    params: tuple[tuple[str, str], ...]
    seeds: tuple[int, ...]
    metrics: Mapping[str, float]
    tolerances: Mapping[str, float]
    better: Mapping[str, Direction]
    status: str = "ok"
    error: str = ""
    ideals: Mapping[str, float] = field(default_factory=dict)
    per_seed: Mapping[str, Mapping[int, float]] = field(default_factory=dict)
    diverged_seeds: tuple[int, ...] = ()
    spreads: Mapping[str, float] = field(default_factory=dict)
    unreproducible: Mapping[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        p = ";".join(f"{k}={v}" for k, v in self.params)
        return f"{self.estimator}{f' ({p})' if p else ''} on {self.source.label}"

    @property
    def group(self) -> tuple[SourceSpec, str, tuple[tuple[str, str], ...]]:
        return (self.source, self.estimator, self.params)

    def runs(self) -> list[RunSpec]:
        return [RunSpec(self.source, self.estimator, self.params, s, study="regress")
                for s in self.seeds]

    def to_json(self) -> dict[str, Any]:
        def metric(k: str, v: float) -> dict[str, Any]:
            d: dict[str, Any] = {"value": _json_float(v),
                                 "tolerance": _json_float(self.tolerances[k]),
                                 "better": self.better[k]}
            if k in self.ideals:
                d["ideal"] = self.ideals[k]
            if k in self.spreads:
                d["spread"] = _json_float(self.spreads[k])
            if k in self.per_seed:
                d["per_seed"] = {str(s): _json_float(x) for s, x in sorted(self.per_seed[k].items())}
            return d

        return {
            "estimator": self.estimator, **self.source.to_dict(),
            "params": dict(self.params),
            "seeds": list(self.seeds), "diverged_seeds": list(self.diverged_seeds),
            "status": self.status, "error": self.error,
            "metrics": {k: metric(k, v) for k, v in sorted(self.metrics.items())},
            "unreproducible": {k: _json_float(v) for k, v in sorted(self.unreproducible.items())},
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> BaselineEntry:
        try:
            src = SourceSpec.from_dict(d)
            ms = d["metrics"]
            metrics = {k: _float(v["value"]) for k, v in ms.items()}
            tol = {k: _float(v["tolerance"]) for k, v in ms.items()}
            better = {k: v.get("better", "lower") for k, v in ms.items()}
            ideals = {k: _float(v["ideal"]) for k, v in ms.items() if "ideal" in v}
            spreads = {k: _float(v["spread"]) for k, v in ms.items() if "spread" in v}
            per_seed = {k: {int(s): _float(x) for s, x in v["per_seed"].items()}
                        for k, v in ms.items() if "per_seed" in v}
            if any(b not in ("lower", "higher", "ideal") for b in better.values()):
                raise ValueError("'better' must be lower, higher or ideal")
            return cls(str(d["estimator"]), src, tuple((str(k), str(v)) for k, v in
                                                       dict(d.get("params", {})).items()),
                       tuple(int(s) for s in d["seeds"]), metrics, tol, better,
                       str(d.get("status", "ok")), str(d.get("error", "")), ideals, per_seed,
                       tuple(int(s) for s in d.get("diverged_seeds", ())), spreads,
                       {k: _float(v) for k, v in dict(d.get("unreproducible", {})).items()})
        except (KeyError, TypeError, ValueError, AttributeError, SourceError) as exc:
            raise RegressionError(f"malformed baseline entry: {exc!r}") from None


def _json_float(v: float) -> float | str:
    return v if math.isfinite(v) else str(v)


def _float(v: Any) -> float:
    return float(v)


def _is_baseline(path: Path) -> bool:
    """Whether an existing file is a baseline a ``slac baseline`` wrote: a JSON object with
    ``format`` and ``entries`` (any other file is not replaced by one)."""
    try:
        if path.stat().st_size > _BASELINE_MAX_BYTES:
            return False
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and "format" in doc and "entries" in doc


#: Larger than any baseline: a bigger file is not read to see whether it is one.
_BASELINE_MAX_BYTES = 64 << 20
#: What ``slac baseline`` may replace: a baseline file (or nothing).
BASELINE_FILE = FileKind("slacbench baseline (a JSON object with format and entries)",
                         _is_baseline)


@dataclass(frozen=True)
class Baseline:
    entries: tuple[BaselineEntry, ...]
    created: str = ""
    commit: str = ""
    sweep: str = ""
    #: the numeric environments the spreads were measured in, besides the reference run
    environments: tuple[str, ...] = ()

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        doc = {"format": BASELINE_FORMAT, "created": self.created, "git_commit": self.commit,
               "sweep": self.sweep, "environments": list(self.environments),
               "note": "written by `make baseline`; compared by `slac regress`",
               "entries": [e.to_json() for e in self.entries]}
        # whole or not at all, over nothing but an earlier baseline (a full disk names p)
        return write_text(p, json.dumps(doc, indent=1, sort_keys=False) + "\n",
                          kind=BASELINE_FILE)

    @classmethod
    def load(cls, path: str | Path) -> Baseline:
        p = Path(path)
        if not p.is_file():
            raise RegressionError(_missing_baseline(p))
        try:
            doc = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RegressionError(f"cannot read baseline {p}: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
            found = doc.get("format") if isinstance(doc, dict) else None
            raise RegressionError(f"baseline {p} has format {found!r}, this slacbench reads "
                                  f"format {BASELINE_FORMAT}; rewrite it with `make baseline`")
        entries = doc.get("entries", [])
        if not isinstance(entries, list):
            raise RegressionError(f"baseline {p}: 'entries' must be a list")
        return cls(tuple(BaselineEntry.from_json(e) for e in entries),
                   str(doc.get("created", "")), str(doc.get("git_commit", "")),
                   str(doc.get("sweep", "")),
                   tuple(str(n) for n in doc.get("environments", ())))


def _missing_baseline(p: Path) -> str:
    """Why there is no baseline at ``p``: a relative path is looked up in the current folder,
    so outside the repository the committed file is simply not there."""
    where = os.path.abspath(p)
    if p.is_absolute():
        return f"no baseline file {where}"
    subset = Path.cwd() / "reports" / "regress.toml"
    if subset.is_file():  # a checkout without its baseline
        return f"no baseline file {where}; `make baseline` writes it from {subset.name}"
    return (f"no baseline file {where} (the default {str(p)!r} is relative to the current "
            f"folder {os.getcwd()}); run `slac regress` from the repository root or pass "
            "--baseline PATH")


# ----------------------------------------------------------------------------------------------
# Running the subset
# ----------------------------------------------------------------------------------------------


def _group_key(run: RunSpec) -> tuple[SourceSpec, str, tuple[tuple[str, str], ...]]:
    return (run.source, run.estimator, run.params)


def _run_rows(runs: Sequence[RunSpec], executor: Executor, progress: bool) -> dict[str, dict[str, Any]]:
    with tempfile.TemporaryDirectory(prefix="slac-regress-") as tmp:
        results = Path(tmp) / "results.sqlite"
        run_sweep(runs, results, executor, progress=progress)
        with ResultsStore(results) as store:
            return store.rows()


def _diverged(row: Mapping[str, Any]) -> bool:
    return _cell(row.get(DIVERGED)) > 0


def summarize(runs: Sequence[RunSpec], rows: Mapping[str, Mapping[str, Any]],
              rules: Sequence[MetricRule] = DEFAULT_RULES) -> list[BaselineEntry]:
    """Per estimator x source x params: each metric per seed and its mean over the seeds that
    did not diverge (``diverged``: the share that did, over every seed), with its tolerance
    floor (:meth:`MetricRule.floor`)."""
    groups: dict[Any, list[RunSpec]] = {}
    for r in runs:
        groups.setdefault(_group_key(r), []).append(r)
    out = []
    for (src, est, params), members in groups.items():
        members = sorted(members, key=lambda r: r.seed)
        seeds = tuple(r.seed for r in members)
        member_rows = [rows.get(r.key, {}) for r in members]
        bad = [row for row in member_rows if row.get("status") != "ok"]
        if bad:
            status = "unsupported" if all(row.get("status") == "unsupported" for row in bad) \
                else "failed"
            err = next((row.get("error", "") for row in bad), "") or "run missing"
            out.append(BaselineEntry(est, src, params, seeds, {}, {}, {}, status, err))
            continue
        diverged = tuple(r.seed for r, row in zip(members, member_rows, strict=True)
                         if _diverged(row))
        names = sorted({k for row in member_rows for k in row if rule_for(k, rules)})
        metrics: dict[str, float] = {}
        tols: dict[str, float] = {}
        better: dict[str, Direction] = {}
        ideals: dict[str, float] = {}
        per_seed: dict[str, dict[int, float]] = {}
        for name in names:
            rule = rule_for(name, rules)
            assert rule is not None
            kept = [(r.seed, _cell(row.get(name))) for r, row in zip(members, member_rows, strict=True)
                    if name == DIVERGED or r.seed not in diverged]
            vals = np.array([v for _, v in kept])
            if not vals.size or not np.any(np.isfinite(vals)):
                continue  # the metric does not apply here, or every seed diverged
            value = float(np.mean(vals)) if np.all(np.isfinite(vals)) else float("nan")
            metrics[name] = value
            per_seed[name] = dict(kept)
            better[name] = rule.better
            if rule.better == "ideal":
                ideals[name] = rule.ideal
            tols[name] = rule.floor(value)
        out.append(BaselineEntry(est, src, params, seeds, metrics, tols, better, ideals=ideals,
                                 per_seed=per_seed, diverged_seeds=diverged))
    return out


def _cell(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


# ----------------------------------------------------------------------------------------------
# Numeric environments: the spread that sizes each tolerance
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Environment:
    """A numeric environment the subset is rerun in: environment variables set for a child
    process of ``python`` (default: this interpreter)."""

    name: str
    variables: Mapping[str, str] = field(default_factory=dict)
    python: str = ""

    @classmethod
    def parse(cls, text: str) -> Environment:
        """``NAME=VAR=VALUE[,VAR=VALUE...]`` or ``NAME=@/path/to/python`` (another interpreter
        with slacbench installed, such as a virtualenv of the newest releases)."""
        name, sep, rest = text.partition("=")
        if not sep or not name.strip() or not rest.strip():
            raise RegressionError(f"environment {text!r}: expected NAME=VAR=VALUE[,VAR=VALUE] "
                                  "or NAME=@PYTHON")
        if rest.startswith("@"):
            python = rest[1:]
            if not os.access(python, os.X_OK):
                raise RegressionError(f"environment {name!r}: {python!r} is not an executable")
            return cls(name.strip(), {}, python)
        pairs = {}
        for item in rest.split(","):
            var, eq, value = item.partition("=")
            if not eq or not var.strip():
                raise RegressionError(f"environment {name!r}: {item!r} is not VAR=VALUE")
            pairs[var.strip()] = value.strip()
        return cls(name.strip(), pairs)


#: The environments ``make baseline`` measures besides the reference run: numba's kernels
#: compiled for a generic x86-64 CPU (no AVX) and OpenBLAS on its oldest x86-64 kernel. Both
#: change rounding where the code's numbers depend on vector width or BLAS.
DEFAULT_ENVIRONMENTS: tuple[Environment, ...] = (
    Environment("numba-generic-cpu", {"NUMBA_CPU_NAME": "generic"}),
    Environment("openblas-prescott", {"OPENBLAS_CORETYPE": "Prescott"}),
)


def rows_in_environment(sweep_file: str | Path, env: Environment, workers: int,
                        code: str) -> dict[str, dict[str, Any]]:
    """The store rows of ``slac sweep SWEEP_FILE`` run in a child process under ``env``, with
    the run keys of code version ``code`` (the parent's, so its rows match)."""
    from slacbench.eval.orchestration import CODE_VERSION_ENV

    with tempfile.TemporaryDirectory(prefix="slac-baseline-") as tmp:
        results = Path(tmp) / "results.sqlite"
        cmd = [env.python or sys.executable, "-m", "slacbench.eval.cli", "sweep", str(sweep_file),
               "--results", str(results), "--no-progress", "--allow-failures",
               "--workers", str(workers)]
        child = {**os.environ, **env.variables, CODE_VERSION_ENV: code}
        done = subprocess.run(cmd, env=child, capture_output=True, text=True)
        if done.returncode != 0 or not results.is_file():
            tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
            raise RegressionError(f"environment {env.name!r}: the sweep failed ({tail})")
        with ResultsStore(results) as store:
            return store.rows()


def _seed_mean(values: Mapping[int, float], seeds: Sequence[int]) -> float:
    vals = [values[s] for s in seeds if s in values]
    return float(np.mean(vals)) if vals else math.nan


def _distance(a: float, b: float, direction: Direction) -> float:
    """How far apart two values of a metric are, in its tolerance's units."""
    if direction == "ideal":
        return abs(math.log(b / a)) if a > 0 and b > 0 else (0.0 if a == b else math.inf)
    return abs(b - a)


def with_spreads(reference: Sequence[BaselineEntry],
                 others: Mapping[str, Sequence[BaselineEntry]],
                 rules: Sequence[MetricRule] = DEFAULT_RULES) -> list[BaselineEntry]:
    """The reference entries with each metric's spread over the other environments and its
    tolerance ``max(SPREAD_MARGIN * spread, floor)``; a metric whose tolerance would hide a
    :data:`DETECTABLE_CHANGE` is moved to ``unreproducible`` (so is ``diverged`` when an
    environment flags other seeds: the flag itself is not reproducible there)."""
    out = []
    for ref in reference:
        if ref.status != "ok":
            out.append(ref)
            continue
        spreads = dict.fromkeys(ref.metrics, 0.0)
        for entries in others.values():
            other = next((e for e in entries if e.group == ref.group), None)
            if other is None or other.status != "ok":
                continue
            for name in ref.metrics:
                if name == DIVERGED:
                    if set(other.diverged_seeds) != set(ref.diverged_seeds):
                        spreads[name] = math.inf
                    continue
                seeds = [s for s in ref.per_seed.get(name, {}) if s in other.per_seed.get(name, {})]
                a = _seed_mean(ref.per_seed.get(name, {}), seeds)
                b = _seed_mean(other.per_seed.get(name, {}), seeds)
                if math.isfinite(a) and not math.isnan(b):  # an infinite b: an infinite spread
                    spreads[name] = max(spreads[name], _distance(a, b, ref.better[name]))
        metrics, tols, unrepro = dict(ref.metrics), {}, {}
        for name, value in ref.metrics.items():
            rule = rule_for(name, rules) or MetricRule(name, ref.better[name])
            floor = rule.floor(value)
            tol = max(SPREAD_MARGIN * spreads[name], floor)
            if name == DIVERGED:  # the environments disagree on which seeds diverge
                hidden = math.isinf(spreads[name])
            else:
                limit = (math.log1p(DETECTABLE_CHANGE) if ref.better[name] == "ideal"
                         else DETECTABLE_CHANGE * abs(value))
                hidden = tol > floor and tol > 0.5 * limit
            if hidden:
                unrepro[name] = spreads[name]
                del metrics[name]
                continue
            tols[name] = tol
        keep = set(metrics)
        out.append(replace(ref, metrics=metrics, tolerances=tols,
                           better={k: v for k, v in ref.better.items() if k in keep},
                           ideals={k: v for k, v in ref.ideals.items() if k in keep},
                           per_seed={k: v for k, v in ref.per_seed.items() if k in keep},
                           spreads={k: v for k, v in spreads.items() if k in keep},
                           unreproducible=unrepro))
    return out


def make_baseline(plan: SweepPlan, executor: Executor, *, available: Sequence[str] | None = None,
                  progress: bool = True, rules: Sequence[MetricRule] = DEFAULT_RULES,
                  sweep_name: str = "", sweep_file: str | Path | None = None,
                  environments: Sequence[Environment] = (), workers: int = 2) -> Baseline:
    """Run the regression subset and return the baseline it defines (not yet saved).

    With ``sweep_file`` (the file ``plan`` was read from) and ``environments``, the subset is
    rerun in each environment (:func:`rows_in_environment`) and the tolerances sized from the
    spread (:func:`with_spreads`)."""
    from slacbench.eval.orchestration import code_version

    runs = plan.runs(available)
    rows = _run_rows(runs, executor, progress)
    entries = summarize(runs, rows, rules)
    names: list[str] = []
    if environments:
        if sweep_file is None:
            raise RegressionError("measuring numeric environments needs the subset's sweep file")
        others = {}
        for env in environments:
            if progress:
                print(f"rerunning the subset in environment {env.name}", file=sys.stderr)
            others[env.name] = summarize(runs, rows_in_environment(sweep_file, env, workers,
                                                                   code_version()), rules)
        names = list(others)
        entries = with_spreads(entries, others, rules)
    return Baseline(tuple(entries), created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    commit=git_commit(), sweep=sweep_name, environments=tuple(names))


# ----------------------------------------------------------------------------------------------
# Comparing
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Change:
    """One metric of one baseline entry that moved beyond its tolerance (or a run problem)."""

    entry: str
    metric: str
    baseline: float
    current: float
    tolerance: float
    kind: Literal["worse", "better", "failed", "missing", "new"]
    detail: str = ""


@dataclass
class RegressionReport:
    worse: list[Change] = field(default_factory=list)
    better: list[Change] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    compared: int = 0
    entries: int = 0
    seconds: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.worse

    def text(self) -> str:
        lines = []
        if self.worse:
            lines.append(f"REGRESSION: {len(self.worse)} problem(s)")
            lines.append(_table(self.worse))
        if self.better:
            lines.append(f"improved beyond tolerance ({len(self.better)}; consider "
                         "`make baseline`):")
            lines.append(_table(self.better))
        lines.extend(f"note: {n}" for n in self.notes)
        lines.append(f"{'FAIL' if self.worse else 'ok'}: {self.compared} metrics of "
                     f"{self.entries} baseline entries compared in {self.seconds:.1f} s")
        return "\n".join(lines)


def _fmt(v: float) -> str:
    return "-" if not math.isfinite(v) and math.isnan(v) else f"{v:.4g}"


def _table(changes: Sequence[Change]) -> str:
    head = ("entry", "metric", "baseline", "now", "tolerance", "what")
    body = [(c.entry, c.metric, _fmt(c.baseline), _fmt(c.current), _fmt(c.tolerance),
             c.detail or c.kind) for c in changes]
    widths = [max(len(str(r[i])) for r in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    return "\n".join([fmt.format(*head), fmt.format(*("-" * w for w in widths)),
                      *(fmt.format(*r) for r in body)])


def _paired(base: BaselineEntry, cur: BaselineEntry, name: str) -> tuple[float, float]:
    """The baseline's and the current mean of ``name`` over the seeds that diverged in neither
    (the stored means when the baseline has no per-seed values)."""
    b_seeds, c_seeds = base.per_seed.get(name), cur.per_seed.get(name)
    if name == DIVERGED or not b_seeds:
        return base.metrics[name], cur.metrics.get(name, math.nan)
    seeds = [s for s in b_seeds if s not in cur.diverged_seeds]
    if not seeds:
        return math.nan, math.nan  # every seed diverges now: the flag says so
    b = _seed_mean(b_seeds, seeds)
    if c_seeds is None or not all(s in c_seeds for s in seeds):
        return b, math.nan
    return b, _seed_mean(c_seeds, seeds)


def compare(baseline: Baseline, current: Sequence[BaselineEntry],
            available: Sequence[str]) -> RegressionReport:
    """Compare fresh summaries with the baseline entry by entry, metric by metric.

    available: the registered estimators. Entries of any other estimator are not installed
    here (a plugin the baseline was made with): a note, not a failure.
    """
    report = RegressionReport(entries=len(baseline.entries))
    now = {e.group: e for e in current}
    not_installed: dict[str, int] = {}
    for base in baseline.entries:
        if base.estimator not in available:
            not_installed[base.estimator] = not_installed.get(base.estimator, 0) + 1
            continue
        if base.status != "ok":
            report.notes.append(f"{base.name} was {base.status} in the baseline; not compared")
            continue
        cur = now.get(base.group)
        if cur is None:
            report.worse.append(Change(base.name, "-", math.nan, math.nan, math.nan, "missing",
                                       "its runs were not run"))
            continue
        if cur.status != "ok":
            report.worse.append(Change(base.name, "-", math.nan, math.nan, math.nan, "failed",
                                       f"{cur.status}: {cur.error}"[:160]))
            continue
        recovered = sorted(set(base.diverged_seeds) - set(cur.diverged_seeds))
        if recovered:
            report.notes.append(f"{base.name}: seed(s) {', '.join(map(str, recovered))} "
                                "diverged in the baseline and do not now")
        for name in base.metrics:
            tol = base.tolerances[name]
            direction = base.better[name]
            b, c = _paired(base, cur, name)
            if math.isnan(b) and math.isnan(c):
                continue  # every seed diverges now: compared by the divergence flag alone
            report.compared += 1
            if not math.isfinite(b):
                continue
            if not math.isfinite(c):
                report.worse.append(Change(base.name, name, b, c, tol, "worse",
                                           "was finite, now NaN/inf or absent"))
                continue
            delta = _worsening(b, c, direction, base.ideals.get(name, 1.0))
            if delta > tol:
                report.worse.append(Change(base.name, name, b, c, tol, "worse"))
            elif delta < -tol:
                report.better.append(Change(base.name, name, b, c, tol, "better"))
    for name, count in sorted(not_installed.items()):
        report.notes.append(f"{name} is not installed: its {count} baseline "
                            f"entr{'y' if count == 1 else 'ies'} not compared")
    baselined = {e.estimator for e in baseline.entries}
    new = [n for n in available if n not in baselined]
    if new:
        report.notes.append(f"no baseline yet for {', '.join(new)} (run `make baseline`)")
    return report


def _worsening(base: float, cur: float, direction: Direction, ideal: float = 1.0) -> float:
    """How much worse ``cur`` is than ``base`` (negative: better), in the rule's units."""
    if direction == "lower":
        return cur - base
    if direction == "higher":
        return base - cur
    if base <= 0 or cur <= 0:
        return math.inf if cur <= 0 < base else 0.0
    return abs(math.log(cur / ideal)) - abs(math.log(base / ideal))


def check_regression(baseline: Baseline, executor: Executor, *,
                     available: Sequence[str] | None = None,
                     progress: bool = True) -> RegressionReport:
    """Rerun every baseline entry's runs and compare (see :func:`compare`)."""
    if available is None:
        from slacbench.estimators import registry

        available = registry.available()
    t0 = time.perf_counter()
    entries = [e for e in baseline.entries if e.status == "ok" and e.estimator in available]
    runs = [r for e in entries for r in e.runs()]
    rows = _run_rows(runs, executor, progress) if runs else {}
    current = summarize(runs, rows, _rules_of(baseline))
    report = compare(baseline, current, available)
    report.notes.extend(_unflagged_divergences(entries, rows))
    report.seconds = time.perf_counter() - t0
    return report


def _unflagged_divergences(entries: Sequence[BaselineEntry],
                           rows: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Notes for runs that diverge now in entries whose baseline does not compare ``diverged``
    (made before the metric existed, or where the flag was not reproducible)."""
    notes = []
    for e in entries:
        if DIVERGED in e.metrics:
            continue
        seeds = [r.seed for r in e.runs() if _diverged(rows.get(r.key, {}))]
        if seeds:
            why = ("the flag was not reproducible across numeric environments"
                   if DIVERGED in e.unreproducible else "the baseline predates the flag")
            notes.append(f"{e.name}: seed(s) {', '.join(map(str, seeds))} diverged; not "
                         f"compared ({why})")
    return notes


def _rules_of(baseline: Baseline) -> tuple[MetricRule, ...]:
    """Rules that keep exactly the baseline's metrics (their tolerances come from the file);
    ``diverged`` is always summarized, since it decides which seeds the others compare."""
    names = {n for e in baseline.entries for n in e.metrics} | {DIVERGED}
    return tuple(MetricRule(n) for n in sorted(names))
