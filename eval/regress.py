"""Accuracy regression: rerun a fixed, small set of runs and compare with a committed baseline.

The subset is a sweep file (``reports/regress.toml``): short recordings, fixed seeds, every
registered estimator. ``make baseline`` (:func:`make_baseline`) runs it and writes
``reports/baseline.json``: per estimator x source x parameter set, the mean of each accuracy
metric over the seeds and a tolerance. ``slac regress`` (:func:`check_regression`) reruns exactly
the runs the baseline lists and fails when a metric got worse by more than its tolerance or
a baseline run of an installed estimator now fails or is missing; it notes what got better,
which registered estimators have no baseline yet, and which baselined estimators are not
installed (a plugin the baseline was made with, such as the test-only example plugin: its
entries are not compared, so the check passes on a plain ``pip install``).

Timing and memory metrics are never compared: they depend on the machine, not on the code's
accuracy. A baseline entry that holds ``diverged`` (the share of its seeds whose estimate
diverged, :mod:`slacbench.eval.divergence`) fails the check as soon as that share grows: a newly
diverged run is a regression even when its errors happen to stay within their tolerances. A
baseline made before that metric existed does not compare it (metrics absent from the baseline
never are); the check then notes the runs that diverge now.
"""

from __future__ import annotations

import fnmatch
import json
import math
import tempfile
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from slacbench.core.errors import InputError
from slacbench.datasets.sources import SourceError, SourceSpec
from slacbench.eval import metric_catalogue
from slacbench.eval.orchestration import git_commit, run_sweep
from slacbench.eval.plan import RunSpec, SweepPlan
from slacbench.eval.store import ID_COLUMNS, INFO_COLUMNS, ResultsStore

BASELINE_FORMAT = 1


class RegressionError(InputError):
    """A baseline file is missing or malformed."""


Direction = Literal["lower", "higher", "ideal"]


@dataclass(frozen=True)
class MetricRule:
    """How a metric whose name matches ``pattern`` (fnmatch) is compared.

    better: ``lower`` (errors), ``higher`` (fractions of success) or ``ideal`` (statistics
    with a target value, such as NEES whose mean is the state dimension for a consistent
    estimator: worse means farther from ``ideal`` on a log scale).
    tolerance = max(relative * |baseline|, absolute); for ``ideal`` it is a log-ratio.
    An infinite ``absolute`` means the metric is not compared.
    """

    pattern: str
    better: Direction = "lower"
    relative: float = 0.10
    absolute: float = 1e-3
    ideal: float = 1.0

    def __post_init__(self) -> None:
        if self.better not in ("lower", "higher", "ideal"):
            raise RegressionError(f"metric rule better must be lower/higher/ideal, got {self.better!r}")
        if self.relative < 0 or self.absolute < 0:
            raise RegressionError("metric tolerances must be non-negative")


#: Tolerances, first match wins. Which metrics are compared and which direction is better
#: come from the metric catalogue (rule_for); these patterns also serve metrics a plugin adds.
_SKIP = math.inf
DEFAULT_RULES: tuple[MetricRule, ...] = (
    # a run that diverges where it did not is a regression whatever the other metrics say:
    # the share of diverged seeds may not grow at all
    MetricRule("diverged", "lower", 0.0, 0.0),
    MetricRule("*_over_bound", "lower", 0.15, 0.05),
    MetricRule("*_over_filter_bound", "lower", 0.15, 0.05),
    # the update index is the convergence measure; its time only restates it in seconds
    MetricRule("convergence_time_s", absolute=_SKIP),
    MetricRule("nees_beacons", "ideal", 0.0, 0.35, ideal=2.0),
    MetricRule("nees_*", "ideal", 0.0, 0.35, ideal=3.0),
    MetricRule("convergence_update*", "lower", 0.20, 3.0),
    MetricRule("*_deg", "lower", 0.15, 0.25),
    MetricRule("*", "lower", 0.15, 0.01),
)

_NOT_METRICS = set(ID_COLUMNS) | set(INFO_COLUMNS) | {"duration_s", "n_frames"}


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
    """One estimator x source x parameter set: mean metrics over ``seeds``."""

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

    @property
    def name(self) -> str:
        p = ";".join(f"{k}={v}" for k, v in self.params)
        return f"{self.estimator}{f' ({p})' if p else ''} on {self.source.label}"

    def runs(self) -> list[RunSpec]:
        return [RunSpec(self.source, self.estimator, self.params, s, study="regress")
                for s in self.seeds]

    def to_json(self) -> dict[str, Any]:
        return {
            "estimator": self.estimator, **self.source.to_dict(),
            "params": dict(self.params),
            "seeds": list(self.seeds), "status": self.status, "error": self.error,
            "metrics": {k: {"value": _json_float(v), "tolerance": _json_float(self.tolerances[k]),
                            "better": self.better[k],
                            **({"ideal": self.ideals[k]} if k in self.ideals else {})}
                        for k, v in sorted(self.metrics.items())},
        }

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> BaselineEntry:
        try:
            src = SourceSpec.from_dict(d)
            metrics = {k: _float(v["value"]) for k, v in d["metrics"].items()}
            tol = {k: _float(v["tolerance"]) for k, v in d["metrics"].items()}
            better = {k: v.get("better", "lower") for k, v in d["metrics"].items()}
            ideals = {k: _float(v["ideal"]) for k, v in d["metrics"].items() if "ideal" in v}
            if any(b not in ("lower", "higher", "ideal") for b in better.values()):
                raise ValueError("'better' must be lower, higher or ideal")
            return cls(str(d["estimator"]), src, tuple((str(k), str(v)) for k, v in
                                                       dict(d.get("params", {})).items()),
                       tuple(int(s) for s in d["seeds"]), metrics, tol, better,
                       str(d.get("status", "ok")), str(d.get("error", "")), ideals)
        except (KeyError, TypeError, ValueError, AttributeError, SourceError) as exc:
            raise RegressionError(f"malformed baseline entry: {exc!r}") from None


def _json_float(v: float) -> float | str:
    return v if math.isfinite(v) else str(v)


def _float(v: Any) -> float:
    return float(v)


@dataclass(frozen=True)
class Baseline:
    entries: tuple[BaselineEntry, ...]
    created: str = ""
    commit: str = ""
    sweep: str = ""

    def save(self, path: str | Path) -> Path:
        p = Path(path)
        doc = {"format": BASELINE_FORMAT, "created": self.created, "git_commit": self.commit,
               "sweep": self.sweep,
               "note": "written by `make baseline`; compared by `slac regress`",
               "entries": [e.to_json() for e in self.entries]}
        p.parent.mkdir(parents=True, exist_ok=True)
        tmp = p.with_name(p.name + ".tmp")
        tmp.write_text(json.dumps(doc, indent=1, sort_keys=False) + "\n")
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> Baseline:
        p = Path(path)
        if not p.is_file():
            raise RegressionError(f"no baseline {str(p)!r}; create it with `make baseline`")
        try:
            doc = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RegressionError(f"cannot read baseline {p}: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT:
            raise RegressionError(f"baseline {p} has an unsupported format")
        return cls(tuple(BaselineEntry.from_json(e) for e in doc.get("entries", [])),
                   str(doc.get("created", "")), str(doc.get("git_commit", "")),
                   str(doc.get("sweep", "")))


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


def summarize(runs: Sequence[RunSpec], rows: Mapping[str, Mapping[str, Any]],
              rules: Sequence[MetricRule] = DEFAULT_RULES) -> list[BaselineEntry]:
    """Mean metric over seeds per estimator x source x params, with each metric's tolerance."""
    groups: dict[Any, list[RunSpec]] = {}
    for r in runs:
        groups.setdefault(_group_key(r), []).append(r)
    out = []
    for (src, est, params), members in groups.items():
        seeds = tuple(sorted(r.seed for r in members))
        member_rows = [rows.get(r.key, {}) for r in members]
        bad = [row for row in member_rows if row.get("status") != "ok"]
        if bad:
            status = "unsupported" if all(row.get("status") == "unsupported" for row in bad) \
                else "failed"
            err = next((row.get("error", "") for row in bad), "") or "run missing"
            out.append(BaselineEntry(est, src, params, seeds, {}, {}, {}, status, err))
            continue
        names = sorted({k for row in member_rows for k in row if rule_for(k, rules)})
        metrics: dict[str, float] = {}
        tols: dict[str, float] = {}
        better: dict[str, Direction] = {}
        ideals: dict[str, float] = {}
        for name in names:
            vals = np.array([_cell(row.get(name, "")) for row in member_rows])
            value = float(np.mean(vals)) if np.all(np.isfinite(vals)) else float("nan")
            if not np.any(np.isfinite(vals)):
                continue  # the metric does not apply to this estimator / source
            rule = rule_for(name, rules)
            assert rule is not None
            metrics[name] = value
            better[name] = rule.better
            if rule.better == "ideal":
                ideals[name] = rule.ideal
            tols[name] = (rule.absolute if rule.better == "ideal"
                          else max(rule.relative * abs(value), rule.absolute)
                          if math.isfinite(value) else rule.absolute)
        out.append(BaselineEntry(est, src, params, seeds, metrics, tols, better, ideals=ideals))
    return out


def _cell(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


def make_baseline(plan: SweepPlan, executor: Executor, *, available: Sequence[str] | None = None,
                  progress: bool = True, rules: Sequence[MetricRule] = DEFAULT_RULES,
                  sweep_name: str = "") -> Baseline:
    """Run the regression subset and return the baseline it defines (not yet saved)."""
    runs = plan.runs(available)
    rows = _run_rows(runs, executor, progress)
    return Baseline(tuple(summarize(runs, rows, rules)),
                    created=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                    commit=git_commit(), sweep=sweep_name)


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


def compare(baseline: Baseline, current: Sequence[BaselineEntry],
            available: Sequence[str]) -> RegressionReport:
    """Compare fresh summaries with the baseline entry by entry, metric by metric.

    available: the registered estimators. Entries of any other estimator are not installed
    here (a plugin the baseline was made with): a note, not a failure.
    """
    report = RegressionReport(entries=len(baseline.entries))
    now = {(e.source, e.estimator, e.params): e for e in current}
    not_installed: dict[str, int] = {}
    for base in baseline.entries:
        if base.estimator not in available:
            not_installed[base.estimator] = not_installed.get(base.estimator, 0) + 1
            continue
        if base.status != "ok":
            report.notes.append(f"{base.name} was {base.status} in the baseline; not compared")
            continue
        cur = now.get((base.source, base.estimator, base.params))
        if cur is None:
            report.worse.append(Change(base.name, "-", math.nan, math.nan, math.nan, "missing",
                                       "its runs were not run"))
            continue
        if cur.status != "ok":
            report.worse.append(Change(base.name, "-", math.nan, math.nan, math.nan, "failed",
                                       f"{cur.status}: {cur.error}"[:160]))
            continue
        for name, b in base.metrics.items():
            tol = base.tolerances[name]
            direction = base.better[name]
            c = cur.metrics.get(name, math.nan)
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
    """Notes for runs that diverge now in entries whose baseline has no ``diverged`` to
    compare (made before the metric existed)."""
    notes = []
    for e in entries:
        if "diverged" in e.metrics:
            continue
        seeds = [r.seed for r in e.runs() if _cell(rows.get(r.key, {}).get("diverged")) > 0]
        if seeds:
            notes.append(f"{e.name}: seed(s) {', '.join(map(str, seeds))} diverged; the "
                         "baseline predates the divergence flag, so it is not compared "
                         "(`make baseline` records it)")
    return notes


def _rules_of(baseline: Baseline) -> tuple[MetricRule, ...]:
    """Rules that keep exactly the baseline's metrics (their tolerances come from the file)."""
    names = {n for e in baseline.entries for n in e.metrics}
    return tuple(MetricRule(n) for n in sorted(names))
