"""The benchmark report: ``reports/README.md`` and PNG figures, rendered from saved results only.

:func:`render_report` reads a sweep's results store and saved run records
(:mod:`slacbench.eval.run_record`) and writes markdown
tables (mean +- std over seeds per estimator) and figures (:mod:`slacbench.eval.plots`). What goes in is
set by the sweep file's ``[report]`` table: a title, the output directory, the metric columns
and a list of sections, each drawing one study::

    [report]
    title = "slacbench report"
    output = "."                          # relative to the sweep file
    columns = [{ metric = "robot_ate_m", label = "ATE (m)", format = ".3f" }]

    [[report.section]]
    study = "comparison"
    kind = "comparison"                   # one table per source, box plots across seeds
    title = "All estimators on the paper's room"

    [[report.section]]
    study = "particles"
    kind = "lines"                        # metric against x, one line per series
    x = "param:particles_max"             # a parameter, or n_cameras
    series = "param:preset"               # a parameter, estimator or label
    panels = ["camera_trans_err_m", "ms_per_update"]
    logy = ["camera_trans_err_m"]         # panels on a log axis (timing always is)
    also = ["particles-large"]            # further studies drawn in the same section

    [[report.section]]
    study = "comparison"
    kind = "paper-figures"                # Fig. 7, 8, 9 from the saved estimates of one seed
    filter = "sir"
    references = ["mcl", "dead-reckoning"]

    [[report.section]]
    study = "six-dof"
    kind = "camera-views"                 # from above and through one camera, one seed
    source = "ceiling-4cam"
    camera = 0
    references = ["gtsam-batch", "ekf"]

    [[report.section]]
    study = "faults"
    kind = "matrix"                       # rows x columns of results, one metric per cell
    rows = "label"                        # a results column: the source label naming the fault
    cols = "estimator"                    # another: estimator, variant or a param:<name>
    order = ["clean", "people", "bumped"] # rows first in this order, the rest sorted
    metric = "camera_worst_err_aligned_over_bound"
    format = ".3g"
    beside = ["camera_recovered_aligned", "robot_recovered"]  # optional 0/1 metrics (or one)
    beside_label = ["camera", "robot"]    # their names in the cells
    beside_format = "mark"                # ✓ / ✗ / k/n✓; or "k/n" in brackets, or a spec

A matrix cell is the metric's mean over the seeds that finished and did not diverge, as in the
comparison tables (:func:`diverged_runs`), then the ``beside`` metrics known in its runs, then
``†k/n`` when k of its n finished runs diverged (left out of the mean); a cell of only diverged
runs is ``†n/n``; a combination without runs is "-". With ``beside_format = "mark"`` a 0/1
metric (a recovery) is ``✓`` when it is 1 in every run that knows it, ``✗`` in none, ``k/n✓``
in k of n, and nothing where no run knows it (a fault that moves no camera), e.g. ``0.95 ✓``,
``22.5 ✗``, ``17.1 ✗ †1/2``. A legend under the table says so.

A column may give a ``figure`` instead of a metric (``{ figure = "worst" }``: ``pooled`` or
``worst``, :mod:`slacbench.eval.closeness`): one number per table row, that closeness figure of
the cameras' gauge-aligned error / bound over the row's seeds that finished and did not diverge
("-" in a diverged row and where no camera has a bound); a matrix section's ``figure`` makes it
its cells' value instead of ``metric``'s mean.

A section's ``title`` and ``text`` may say ``{seeds}`` ("5 seeds"), ``{seed_list}`` ("0, 1, 2")
and ``{duration}`` ("60 s", the recordings' length), filled in from the plan actually rendered
(its quick variant too) and its finished runs. Every section also states the seeds and
recording lengths it shows.

Every table is strict, read through its declaration (:class:`ReportTable`, :class:`Column`,
:class:`Section`; listed in ``docs/reference/sweep-file.md``): an unknown key of ``[report]``,
of a column or of a section is an error listing the valid ones, a value of the wrong type or
out of bounds is one too, as is a metric that is not in the catalogue
(:mod:`slacbench.eval.metric_catalogue`), a format that formats no number, a ``param:<name>``
no grid of the section's studies sets, a ``source`` that is none of their labels, and a seed of
saved estimates the study does not save. A metric column missing from the results (e.g. one an
estimator family does not produce) is left out of the table; runs that failed or could not run
are listed under each table.

The README.md the report writes starts with the line :data:`README_HEAD`; a later report
replaces a README.md (and removes the figures it named that it no longer draws) only when it
starts so, and refuses any other README.md in its output folder. A sweep without a
``[report]`` table gets one comparison section per study, in ``<name>-report/`` beside the
sweep file (:data:`DEFAULT_OUTPUT`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import re
import shutil
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pandas as pd

from slacbench.core.config import read_table
from slacbench.core.errors import InputError
from slacbench.core.settings import Settings, setting
from slacbench.eval import metric_catalogue, plots
from slacbench.eval.closeness import FIGURES, closeness
from slacbench.eval.divergence import DIVERGED_RESIDUAL
from slacbench.eval.plan import SweepError, SweepPlan, name_list
from slacbench.eval.run_record import RunRecord, RunRecordError
from slacbench.eval.store import load_record, read_results, select
from slacbench.eval.topview import plot_topview


class ReportError(InputError):
    """The report's settings are malformed or name a study that does not exist."""


#: Numeric results columns that are no metric of the catalogue but may be drawn.
INFO_METRICS = ("wall_seconds", "duration_s", "n_frames")


def _check_format(spec: str, key: str = "format") -> str:
    """``spec`` when it formats a number (``.3f``, ``.2e``, ``g``), else a ReportError."""
    try:
        format(1.5, spec)
    except (ValueError, TypeError):
        raise ReportError(f"{key} {spec!r} is not a number format (e.g. \".3f\", \".2e\", "
                          "\".3g\")") from None
    return spec


def _check_metric(name: str, key: str) -> str:
    if not (metric_catalogue.is_metric(name) or name in INFO_METRICS):
        raise ReportError(f"{key} {name!r} is not a metric of the catalogue "
                          "(slacbench.eval.metric_catalogue; `slac list` and the README's metric "
                          f"table name them) nor one of {', '.join(INFO_METRICS)}")
    return name


def _check_figure(name: str) -> None:
    if name not in ("", *FIGURES):
        raise ReportError(f"figure {name!r} is no closeness figure; one of {', '.join(FIGURES)}")


def _names(value: Any) -> tuple[str, ...]:
    """A name or a list of names (an empty string is none)."""
    return () if value == "" else name_list(value)


def _columns(tables: Any) -> tuple[Column, ...]:
    """``columns``: a list of column tables, each read through :class:`Column`."""
    if not isinstance(tables, list):
        raise ReportError("columns must be a list of tables")
    cols = []
    for i, c in enumerate(tables):
        metric = c.get("metric") if isinstance(c, dict) else None
        where = f"column {i}" + (f" {metric!r}" if isinstance(metric, str) else "")
        cols.append(read_table(Column, c, where, ReportError))
    return tuple(cols)


def _names_setting(doc: str) -> Any:
    """A field of names, given as a name or a list of names (none by default)."""
    return setting((), convert=_names, type_text="str or array of str", doc=doc)


# ----------------------------------------------------------------------------------------------
# The [report] tables, each declared once (read by read_table, listed in
# docs/reference/sweep-file.md)
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Column(Settings):
    """A column of a table: a metric's mean +- std over seeds (``metric``), or a closeness
    figure of the row's seeds (``figure``: :mod:`slacbench.eval.closeness`); header label,
    format spec, multiplier."""

    settings_error: ClassVar[type[InputError]] = ReportError
    metric: str = setting("", doc="a metric of the catalogue (or wall_seconds, duration_s, "
                                  "n_frames); or give a figure")
    label: str = setting("", doc="its header (default: the metric, or '<figure> / bound')")
    format: str = setting(".3f", doc="its number format (.3f, .2e, .3g)")
    scale: float = setting(1.0, doc="multiplies every value (1000: m as mm)")
    figure: str = setting("",
                          doc="instead of a metric, a closeness figure of the row's seeds: "
                              "pooled (RMS over cameras, quantities and seeds of the aligned "
                              "error / bound) or worst (the largest over cameras of the RMS "
                              "over seeds)")

    def __post_init__(self) -> None:
        if self.label == "" and isinstance(self.metric, str) and isinstance(self.figure, str):
            object.__setattr__(self, "label", self.metric or f"{self.figure} / bound")
        super().__post_init__()

    def _check(self) -> None:
        _check_figure(self.figure)
        if not self.metric and not self.figure:
            raise ReportError("metric is required (or a figure: pooled, worst)")
        if self.metric and self.figure:
            raise ReportError("a column has a metric or a figure (pooled, worst), not both")
        if self.metric:
            _check_metric(self.metric, "metric")
        _check_format(self.format)


#: What a closeness figure is, as the notes and legends under a table say it.
FIGURE_TEXT = {
    "pooled": "closeness to the bound, pooled: the RMS of the cameras' gauge-aligned error / "
              "bound over every camera, position and rotation (yaw for planar cameras) and seed",
    "worst": "closeness to the bound, worst camera: the largest over cameras (position or "
             "rotation) of the RMS over seeds of its gauge-aligned error / bound (with 5 seeds "
             "an efficient estimator's reads 1.3-1.5 by chance)",
}

#: Used when the sweep file's [report] lists no columns: the metric catalogue's report columns.
DEFAULT_COLUMNS: tuple[Column, ...] = tuple(
    Column(c.metric, c.label, c.format) for c in metric_catalogue.report_columns())

SECTION_KINDS = ("comparison", "lines", "paper-figures", "camera-views", "matrix")


@dataclass(frozen=True)
class Section(Settings):
    """A ``[[report.section]]`` table: one study (and those of ``also``) drawn one way."""

    settings_error: ClassVar[type[InputError]] = ReportError
    study: str = setting(doc="the study it draws")
    kind: str = setting("comparison", choices=SECTION_KINDS,
                        doc="tables and box plots, a metric against x, the paper's Fig. 7-9, "
                            "the scene from above and through a camera, or a matrix")
    title: str = setting("", doc="its heading (default: the study); {seeds}, {seed_list} and "
                                 "{duration} are filled in")
    text: str = setting("", doc="a paragraph under the heading, with the same placeholders")
    x: str = setting("n_cameras", doc="lines: the x axis, a results column (n_cameras, "
                                      "param:<name>) or a metric")
    xlabel: str = setting("", doc="lines: the x axis label (default: x)")
    series: str = setting("estimator", doc="lines: one line per value of this results column "
                                           "(estimator, label, param:<name>)")
    panels: tuple[str, ...] = _names_setting("lines: the metrics drawn, a panel each (default: "
                                             "the first column's and ms_per_update)")
    logx: bool = setting(False, doc="lines: x on a log axis")
    group_by: str = setting("label", doc="comparison: a table per value of this results column "
                                         "(empty: one table)")
    filter: str = setting("sir", doc="paper-figures: the particle filter of Fig. 7 and 8")
    references: tuple[str, ...] = _names_setting("paper-figures, camera-views: further "
                                                 "estimators drawn (camera-views: every saved "
                                                 "one if none)")
    seed: int = setting(0, low=0, doc="paper-figures, camera-views: the seed whose saved "
                                      "estimates are drawn")
    source: str = setting("", doc="paper-figures, camera-views: the source label or name drawn "
                                  "(default: the first)")
    box_metrics: tuple[str, ...] = _names_setting("comparison: the columns given box plots "
                                                  "(default: all)")
    logy: tuple[str, ...] = _names_setting("lines: panels on a log axis (timing always is)")
    columns: tuple[Column, ...] = setting((), convert=_columns, type_text="array of tables",
                                          doc="comparison: its own table columns, as [report] "
                                              "columns (default: the report's)")
    also: tuple[str, ...] = _names_setting("further studies whose runs it draws with its own "
                                           "(an estimator swept over a smaller grid)")
    camera: int = setting(0, low=0, doc="camera-views: the camera looked through (0-based)")
    rows: str = setting("label", doc="matrix: the results column giving its rows")
    cols: str = setting("estimator", doc="matrix: the results column giving its columns "
                                         "(estimator, variant, param:<name>)")
    order: tuple[str, ...] = _names_setting("matrix: rows first in this order, the rest sorted")
    metric: str = setting("", doc="matrix: the metric of its cells (it or figure required "
                                  "there)")
    figure: str = setting("",
                          doc="matrix: a closeness figure of each cell's seeds as its value "
                              "instead of a metric's mean: pooled or worst")
    format: str = setting(".2f", doc="matrix: the cells' number format")
    beside: tuple[str, ...] = _names_setting("matrix: metrics shown after a cell's value (0/1 "
                                             "ones such as a recovery)")
    beside_label: tuple[str, ...] = _names_setting("matrix: their names in the cells, one per "
                                                   "beside metric")
    beside_format: str = setting("k/n", doc="matrix: mark (a 0/1 metric as ✓ / ✗ / k/n✓), k/n "
                                            "(runs where it is 1 / runs that know it) or a "
                                            "number format")

    def _check(self) -> None:
        if self.beside_label and len(self.beside_label) != len(self.beside):
            raise ReportError("beside_label needs one label per beside metric")
        _check_figure(self.figure)
        if self.kind == "matrix" and bool(self.metric) == bool(self.figure):
            raise ReportError("a matrix section needs a 'metric' or a 'figure' (pooled, "
                              "worst), not both")
        for key in ("metric", "panels", "box_metrics", "logy", "beside"):
            value = getattr(self, key)
            for name in (value,) if isinstance(value, str) else value:
                if name:
                    _check_metric(name, key)
        _check_format(self.format)
        if self.beside_format not in ("mark", "k/n"):
            _check_format(self.beside_format, "beside_format")


@dataclass(frozen=True)
class ReportTable(Settings):
    """The ``[report]`` table."""

    settings_error: ClassVar[type[InputError]] = ReportError
    title: str = setting("slacbench report", doc="the report's heading")
    output: str = setting(".", doc="its folder, relative to the sweep file (a sweep without "
                                   "[report]: <name>-report/)")
    intro: str = setting("", doc="a paragraph under the heading")
    columns: tuple[Column, ...] = setting(
        (), convert=_columns, type_text="array of tables",
        doc="the tables' metric columns, { metric, label, format, scale } (default: the "
            "catalogue's report columns)")
    section: tuple[dict[str, Any], ...] = setting(
        (), type_text="array of tables",
        doc="what it shows, in order: [[report.section]] tables (default: a comparison per "
            "study)")


@dataclass(frozen=True)
class ReportSettings:
    title: str = "slacbench report"
    output: Path = Path(".")
    intro: str = ""
    columns: tuple[Column, ...] = DEFAULT_COLUMNS
    sections: tuple[Section, ...] = ()


#: Results columns a section may group or draw by besides ``param:<name>``.
GROUP_COLUMNS = ("estimator", "variant", "label", "source", "n_cameras", "seed", "study",
                 "params", "scenario_set")
#: A section kind and the kinds that draw saved run records.
_RECORD_KINDS = ("paper-figures", "camera-views")
#: Where a sweep without a ``[report]`` table has its report: beside the sweep file, in a
#: folder of its own (never over a README.md beside the file).
DEFAULT_OUTPUT = "{name}-report"


def _section(s: Any, i: int, plan: SweepPlan) -> Section:
    """One ``[[report.section]]`` table, read through :class:`Section` and checked against the
    sweep (its studies, their sources, seeds and parameters)."""
    where = f"report section {i}"  # the i-th [[report.section]] table
    sec = read_table(Section, s, where, ReportError)
    names = (sec.study, *sec.also)
    studies = [plan.study(n) for n in names]
    for name, study in zip(names, studies, strict=True):
        if study is None and name not in plan.skipped:
            raise ReportError(f"report section {i} names study {name!r}, which the sweep lacks")
    shown = [st for st in studies if st is not None]
    if shown:  # a study the quick variant skipped is not checked
        _check_section_names(sec, shown, where)
    return sec


def _check_section_names(sec: Section, studies: Sequence[Any], where: str) -> None:
    """The results columns, parameters, source and seed a section names must be its studies'."""
    params = sorted({name for st in studies for _, grid in st.params for key, _ in grid
                     for name in key.split("+")})
    columns = (*GROUP_COLUMNS, *(f"param:{p}" for p in params))
    for key in ("series", "group_by", "rows", "cols"):
        value = getattr(sec, key)
        if value and value not in columns:
            raise ReportError(f"{where} {key}: {value!r} is not a column of its studies' results;"
                              f" valid: {', '.join(columns)}")
    x = sec.x
    if x and x not in columns and not metric_catalogue.is_metric(x):
        raise ReportError(f"{where} x: {x!r} is neither a column of its studies' results "
                          f"({', '.join(columns)}) nor a metric")
    first = studies[0]
    labels = sorted({name for st in studies for src in st.sources
                     for name in (src.label, src.source)})
    if sec.source and sec.source not in labels:
        raise ReportError(f"{where} source: {sec.source!r} is none of its studies' sources "
                          f"or labels: {', '.join(labels)}")
    if sec.kind in _RECORD_KINDS:
        seed = sec.seed
        if seed not in first.save_estimates:
            saved = ", ".join(map(str, first.save_estimates)) or "none (no save_estimates)"
            raise ReportError(f"{where} seed: study {first.name!r} saves no estimate of seed "
                              f"{seed}; its saved seeds: {saved}")


def report_settings(plan: SweepPlan, quick: bool = False) -> ReportSettings:
    """Parse the plan's ``[report]`` table (see the module docstring). A sweep without one
    gets a comparison section per study, written to :data:`DEFAULT_OUTPUT` beside the file."""
    r = dict(plan.report)
    table = read_table(ReportTable, r, "[report]", ReportError)
    if not isinstance(table.section, (list, tuple)):
        raise ReportError("[report] section must be a list of [[report.section]] tables")
    sections = [_section(s, i, plan) for i, s in enumerate(table.section)]
    if not r:
        sections = [Section(study=s.name, kind="comparison") for s in plan.studies]
        sections += [Section(study=name, kind="comparison") for name in plan.skipped]
    default = DEFAULT_OUTPUT.format(name=_slug(plan.name.removesuffix("-quick")) or "sweep")
    out = table.output if r else default
    if quick:
        out = plan.quick.output or str(Path(out) / "quick")
    return ReportSettings(title=table.title, output=(plan.base_dir / out).resolve(),
                          intro=table.intro, columns=table.columns or DEFAULT_COLUMNS,
                          sections=tuple(sections))


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------


def _fmt(x: float, spec: str) -> str:
    # huge values (a diverged filter's NEES) would swamp a fixed-point column
    return format(x, ".3g") if abs(x) >= 1e5 else format(x, spec)


def _cell(values: np.ndarray, col: Column) -> str:
    v = values[np.isfinite(values)] * col.scale
    if v.size == 0:
        return "-"
    mean = float(v.mean())
    text = _fmt(mean, col.format)
    if v.size > 1:
        text += f" ± {_fmt(float(v.std(ddof=1)), col.format)}"
    if v.size < values.size:  # e.g. a convergence update only some seeds reached
        text += f" ({v.size}/{values.size})"
    return text


def with_params(df: Any) -> Any:
    """Add a ``param:<name>`` column for every parameter in the ``params`` text column."""
    out = df.copy()
    parsed = [dict(p.split("=", 1) for p in str(text).split(";") if "=" in p)
              for text in out["params"]]
    for name in sorted({k for d in parsed for k in d}):
        out[f"param:{name}"] = [d.get(name, "") for d in parsed]
    out["variant"] = [r["estimator"] + (f" ({r['params']})" if r["params"] else "")
                      for _, r in out.iterrows()]
    return out


def diverged_runs(df: Any) -> np.ndarray:
    """Boolean mask of the rows whose run diverged (``diverged`` metric 1,
    :mod:`slacbench.eval.divergence`); all False for results without that metric."""
    if "diverged" not in df.columns:
        return np.zeros(len(df), dtype=bool)
    flag = df["diverged"].to_numpy(float)
    return np.isfinite(flag) & (flag > 0)


def divergence_note(df: Any) -> list[str]:
    """The line under a table that has diverged runs (none when it has none)."""
    ok = df[df["status"] == "ok"] if "status" in df else df
    n = int(diverged_runs(ok).sum())
    if n == 0:
        return []
    return [f"*diverged* ({n} run{'s' if n > 1 else ''}): the estimate left the support of its "
            f"data (`diverged`: the upper quartile of its normalized measurement residuals "
            f"above {DIVERGED_RESIDUAL:g} sigmas, "
            "or a NaN estimate). Each estimator's row is over the runs that did not diverge; "
            "the diverged ones are in their own *(diverged)* row, never averaged with them.", ""]


def _figure(runs: Any, name: str) -> float:
    """Closeness figure ``name`` of ``runs`` (finished runs, diverged ones included: they are
    left out there); NaN when no camera has a bound."""
    c = closeness(runs)
    return c.figure(name) if c.seeds else float("nan")


def _column_cell(finished: Any, good: Any, col: Column) -> str:
    """A table cell: the mean +- std of ``col.metric`` over ``good`` (the finished runs that did
    not diverge), or ``col.figure`` of ``finished`` (which leaves the diverged ones out
    itself)."""
    if col.figure:
        value = _figure(finished, col.figure) * col.scale
        return _fmt(value, col.format) if np.isfinite(value) else "-"
    return _cell(_column(good, col.metric), col)


def _has_values(finished: Any, col: Column, rows: str) -> bool:
    """Whether column ``col`` has a value in some finished run (a figure: in some group of
    ``rows``, e.g. a variant)."""
    if col.figure:
        return any(np.isfinite(_figure(part, col.figure))
                   for _, part in finished.groupby(rows)) if rows in finished else False
    return col.metric in finished.columns and \
        bool(np.isfinite(finished[col.metric].to_numpy(float)).any())


def comparison_table(df: Any, columns: Sequence[Column], rows: str = "variant") -> str:
    """Markdown: one row per ``rows`` value, mean +- std over seeds of each column.

    Only finished runs count; ``runs`` gives ok / total. With the ``diverged`` metric in the
    results, ``diverged`` gives diverged / ok, the row's cells are over the runs that did not
    diverge, and the diverged runs get a row of their own below it (with "-" for a closeness
    figure: a diverged run's numbers mean nothing). A ``figure`` column is the closeness figure
    of the row's runs (:mod:`slacbench.eval.closeness`; pool one source: group the table by
    ``label``).
    """
    finished = df[df["status"] == "ok"]
    present = [c for c in columns if _has_values(finished, c, rows)]
    flagged = "diverged" in df.columns
    head = ["estimator", "runs"] + (["diverged"] if flagged else []) + [c.label for c in present]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name in sorted(df[rows].unique()):
        part = df[df[rows] == name]
        ok = part[part["status"] == "ok"]
        if ok.empty:
            continue
        bad = diverged_runs(ok)
        cells = [f"`{name}`", f"{len(ok)}/{len(part)}"]
        if flagged:
            cells.append(f"{int(bad.sum())}/{len(ok)}")
        lines.append("| " + " | ".join(
            cells + [_column_cell(ok, ok[~bad], c) for c in present]) + " |")
        if bad.any():  # a closeness figure of diverged runs means nothing: "-"
            cells = [f"`{name}` (diverged)", f"{int(bad.sum())}/{len(part)}", "-"]
            lines.append("| " + " | ".join(
                cells + [_column_cell(ok[bad], ok[bad], c) if c.metric else "-"
                         for c in present]) + " |")
    return "\n".join(lines)


#: A matrix cell's marks: a 0/1 metric that held in every run, in none; diverged runs.
MARK_YES, MARK_NO, MARK_DIVERGED = "✓", "✗", "†"


def _mark(values: np.ndarray) -> str:
    """A 0/1 metric over a cell's runs as a mark: ✓ all, ✗ none, k/n✓ some; "" when no run
    knows it."""
    v = values[np.isfinite(values)]
    if v.size == 0:
        return ""
    k = int(np.sum(v > 0.5))
    return MARK_YES if k == v.size else MARK_NO if k == 0 else f"{k}/{v.size}{MARK_YES}"


def _beside_text(values: np.ndarray, spec: str, label: str) -> str:
    """One beside metric of a cell, with its label: a mark (``spec`` "mark"), or in brackets
    ``k/n`` (runs where it is 1 / runs where it is known) or its mean in format ``spec``."""
    if spec == "mark":
        mark = _mark(values)
        return f" {mark}{f' {label}' if label else ''}" if mark else ""
    v = values[np.isfinite(values)]
    text = ("-" if v.size == 0 else f"{int(np.sum(v > 0.5))}/{v.size}" if spec == "k/n"
            else _fmt(float(v.mean()), spec))
    return f" ({text} {label})"


def matrix_table(df: Any, sec: Section) -> str:
    """Markdown: one row per value of ``sec.rows`` (those of ``sec.order`` first, in that order),
    one column per value of ``sec.cols``; each cell the mean over the finished, not diverged runs
    of ``sec.metric`` or closeness figure ``sec.figure`` of those runs (format ``sec.format``),
    each of ``sec.beside`` after it (see the module
    docstring), and ``†k/n`` for k diverged of n finished runs; "-" where the combination has no
    finished run."""
    for name in (sec.rows, sec.cols):
        if name not in df.columns:
            raise ReportError(f"matrix section of study {sec.study!r}: {name!r} is not a column "
                              "of the results")
    listed = [r for r in sec.order if r in set(df[sec.rows])]
    row_values = listed + sorted(set(df[sec.rows]) - set(listed))
    col_values = sorted(df[sec.cols].unique())
    head = [sec.rows.removeprefix("param:"), *(f"`{c}`" for c in col_values)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in row_values:
        cells = [f"`{row}`"]
        for col in col_values:
            part = df[(df[sec.rows] == row) & (df[sec.cols] == col)]
            ok = part[part["status"] == "ok"] if "status" in part else part
            bad = diverged_runs(ok)
            good = ok[~bad]
            if ok.empty:
                cells.append("-")
                continue
            diverged = f"{MARK_DIVERGED}{int(bad.sum())}/{len(ok)}"
            if good.empty:
                cells.append(diverged)
                continue
            if sec.figure:
                value = _figure(ok, sec.figure)
                text = _fmt(value, sec.format) if np.isfinite(value) else "-"
            else:
                v = _column(good, sec.metric)
                v = v[np.isfinite(v)]
                text = _fmt(float(v.mean()), sec.format) if v.size else "-"
            labels = sec.beside_label or tuple(f"`{b}`" for b in sec.beside)
            # One beside metric needs no name beside its mark; the legend gives it.
            named = len(sec.beside) > 1 or sec.beside_format != "mark"
            for name, label in zip(sec.beside, labels, strict=True):
                text += _beside_text(_column(good, name), sec.beside_format,
                                     label if named else "")
            if bad.any():
                text += f" {diverged}"
            cells.append(text)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _column(df: Any, name: str) -> np.ndarray:
    """A metric's values over the rows of ``df``; NaN where the results lack the column."""
    return df[name].to_numpy(float) if name in df.columns else np.full(len(df), np.nan)


def matrix_legend(sec: Section) -> str:
    """The line under a matrix table saying what its cells hold."""
    labels = sec.beside_label or sec.beside
    parts = [f"Cells: `{sec.metric}`, the mean over the seeds that finished and did not diverge"
             if sec.metric else f"Cells: {FIGURE_TEXT[sec.figure]}, of the seeds that finished "
             "and did not diverge"]
    if sec.beside and sec.beside_format == "mark":
        what = ", ".join(f"{label} (`{name}`)" if label != name else f"`{name}`"
                         for name, label in zip(sec.beside, labels, strict=True))
        parts.append(f"then {what}: {MARK_YES} in every run that knows it, {MARK_NO} in none, "
                     f"k/n{MARK_YES} in k of n, no mark where no run knows it")
    elif sec.beside:
        what = ", ".join(f"{label} (`{name}`)" for name, label in zip(sec.beside, labels,
                                                                      strict=True))
        kind = ("runs where it is 1 / runs where it is known" if sec.beside_format == "k/n"
                else "its mean")
        parts.append(f"then in brackets {what}: {kind}")
    parts.append(f"{MARK_DIVERGED}k/n: k of the n finished runs diverged (`diverged`) and are "
                 f"left out of the mean; {MARK_DIVERGED}n/n alone: every run diverged; -: no "
                 "finished run (or no value)")
    return "; ".join(parts) + "."


def _matrix(doc: _Doc, sec: Section, rows: Any) -> None:
    doc.add(matrix_table(rows, sec), "", matrix_legend(sec), "")
    bullets = problems(rows)
    if bullets:
        doc.add("Not in the table:", "", *bullets, "")


def problems(df: Any) -> list[str]:
    """Markdown bullets for runs that failed or were declined, grouped by message."""
    out: list[str] = []
    bad = df[df["status"] != "ok"]
    for (est, status, err), part in sorted(bad.groupby(["variant", "status", "error"])):
        seeds = ", ".join(str(s) for s in sorted(part["seed"]))
        labels = ", ".join(sorted(part["label"].unique()))
        what = "cannot run" if status == "unsupported" else "failed"
        out.append(f"- `{est}` {what} on {labels} (seeds {seeds}): {err}")
    return out


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------


@dataclass
class _Doc:
    out: Path
    lines: list[str] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)

    def add(self, *text: str) -> None:
        self.lines.extend(text)

    def figure(self, path: Path | None, caption: str) -> None:
        if path is None:
            return
        self.figures.append(path)
        rel = path.relative_to(self.out)
        alt = caption.replace("[", "(").replace("]", ")")  # brackets would end the alt text
        self.lines += [f"![{alt}]({rel.as_posix()})", "", f"*{caption}*", ""]


def _slug(text: str) -> str:
    return "".join(ch if ch.isalnum() else "-" for ch in text.lower()).strip("-")


def _study_rows(plan: SweepPlan, df: Any, study: str, available: Sequence[str]) -> Any:
    s = plan.study(study)
    if s is None:
        raise ReportError(f"report section names study {study!r}, which the sweep lacks")
    try:
        runs = s.runs(available)
    except SweepError:  # an estimator of the study is no longer registered
        runs = s.runs(sorted(set(available) | set(s.estimators) - {"*"}))
    return with_params(select(df, runs))


def _comparison(doc: _Doc, sec: Section, rows: Any, settings: ReportSettings) -> None:
    columns = sec.columns or settings.columns
    for label in sorted(rows[sec.group_by].unique()) if sec.group_by else [None]:
        part = rows if label is None else rows[rows[sec.group_by] == label]
        if label is not None:
            seeds = sorted(part["seed"].unique())
            doc.add(f"**{label}** — seeds {', '.join(str(s) for s in seeds)}", "")
        doc.add(comparison_table(part, columns), "", *divergence_note(part))
        bullets = problems(part)
        if bullets:
            doc.add("Not in the table:", "", *bullets, "")
        box = [c for c in columns  # a figure is one number per row: no spread to draw
               if c.metric and (not sec.box_metrics or c.metric in sec.box_metrics)]
        ok = part[part["status"] == "ok"]
        diverged = diverged_runs(ok)
        ok = ok[~diverged]
        if ok["seed"].nunique() > 1:
            name = f"{_slug(sec.study)}-{_slug(str(label or 'all'))}-box.png"
            path = plots.box_plots(ok, [(c.metric, c.label) for c in box], doc.out / name,
                                   title=f"{label or sec.study}: spread over seeds",
                                   by="variant",
                                   logy=[c.metric for c in box
                                         if metric_catalogue.is_timing(c.metric)])
            left_out = (f" ({_count(int(diverged.sum()), 'diverged run')} left out)"
                        if diverged.any() else "")
            doc.figure(path, f"{label or sec.study}: spread over {ok['seed'].nunique()} seeds"
                             + left_out)


def _lines(doc: _Doc, sec: Section, rows: Any, settings: ReportSettings) -> None:
    ok = rows[rows["status"] == "ok"].copy()
    diverged = diverged_runs(ok)
    ok = ok[~diverged]  # a line through the mean of good and diverged runs would mislead
    if ok.empty and not diverged.any():
        doc.add("No finished runs yet.", "")
        bullets = problems(rows)
        if bullets:
            doc.add(*bullets, "")
        return
    if sec.x not in ok.columns:
        raise ReportError(f"section {sec.study!r}: no column {sec.x!r} in the results")
    ok[sec.x] = ok[sec.x].astype(float)
    labels = {c.metric: c.label for c in settings.columns}
    first = next(c.metric for c in (*settings.columns, *DEFAULT_COLUMNS) if c.metric)
    panels = [(m, labels.get(m, m)) for m in (sec.panels or (first, "ms_per_update"))]
    logy = [metric_catalogue.is_timing(m) or m in sec.logy for m, _ in panels]
    name = f"{_slug(sec.study)}-lines.png"
    if not ok.empty:
        path = plots.sweep_lines(ok, sec.x, sec.series, panels, doc.out / name,
                                 xlabel=sec.xlabel or sec.x.removeprefix("param:"),
                                 title=sec.title, logx=sec.logx, logy=logy)
        left_out = (f" ({_count(int(diverged.sum()), 'diverged run')} left out)"
                    if diverged.any() else "")
        doc.figure(path, (sec.title or sec.study) + left_out)
    cols = [c for c in settings.columns if c.metric in dict(panels)] or list(settings.columns)
    flagged = "diverged" in rows.columns
    head = [sec.series.removeprefix("param:"), sec.x.removeprefix("param:"), "runs"] + \
        (["diverged"] if flagged else []) + [c.label for c in cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (series, x), part in sorted(rows.assign(**{sec.x: rows[sec.x].replace("", "nan")
                                                   .astype(float)})
                                    .groupby([sec.series, sec.x])):
        finished = part[part["status"] == "ok"]
        bad = diverged_runs(finished)
        good = finished[~bad]
        cells = [f"`{series}`", f"{x:g}", f"{len(finished)}/{len(part)}"]
        if flagged:
            cells.append(f"{int(bad.sum())}/{len(finished)}")
        cells += [_column_cell(finished, good, c) if c.figure or c.metric in good.columns
                  else "-" for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    doc.add(*lines, "", *divergence_note(rows))
    bullets = problems(rows)
    if bullets:
        doc.add("Not shown:", "", *bullets, "")


def _saved_records(doc: _Doc, sec: Section, rows: Any,
                   results: Path) -> tuple[str, dict[str, RunRecord]] | None:
    """The section's source label and the saved estimates of its seed by estimator (one each,
    the first variant), or None (said in the document) when there are none."""
    have = rows[(rows["status"] == "ok") & (rows["artifact"] != "") & (rows["seed"] == sec.seed)]
    if sec.source:  # a label, or the source's name (the quick variant relabels sources)
        have = have[(have["label"] == sec.source) | (have["source"] == sec.source)]
    if have.empty:
        doc.add(f"No saved estimates for seed {sec.seed} yet.", "")
        return None
    label = sec.source or sorted(have["label"].unique())[0]
    have = have[have["label"] == label]
    arts: dict[str, RunRecord] = {}
    unreadable: list[str] = []
    for _, r in have.sort_values("variant").iterrows():
        if r["estimator"] in arts:
            continue
        try:
            arts[r["estimator"]] = load_record(results, r["artifact"])
        except RunRecordError as exc:  # e.g. saved by an older slacbench; a rerun remakes it
            unreadable.append(f"`{r['estimator']}` ({exc})")
    if unreadable:
        doc.add("Saved estimate unreadable, rerun `slac report` to remake it: "
                + "; ".join(unreadable), "")
    return label, arts


def _camera_views(doc: _Doc, sec: Section, rows: Any, results: Path) -> None:
    """The scene of one seed from above and through camera ``sec.camera``, with the saved
    estimates of ``sec.references`` (every saved one when empty)."""
    saved = _saved_records(doc, sec, rows, results)
    if saved is None:
        return
    label, arts = saved
    names = [n for n in sec.references if n in arts] or sorted(arts)
    if not names:
        return
    shown = {n: arts[n] for n in names}
    stem = _slug(f"{sec.study}-{label}")
    scene = shown[names[0]].scene
    top = doc.out / f"{stem}-top.png"
    plot_topview(scene, {n: r.estimate for n, r in shown.items()}, top,
                 title=f"{label}, seed {sec.seed}, from above")
    doc.figure(top, f"{label} (seed {sec.seed}) from above: true, hand-measured and estimated "
                    "cameras (" + ", ".join(f"`{n}`" for n in names) + ")")
    doc.figure(plots.camera_view(shown, doc.out / f"{stem}-camera{sec.camera}.png",
                                 camera=sec.camera),
               f"Through camera {sec.camera} of {label} (seed {sec.seed}): the floor grid and the "
               "robot's true path as the lens images them, and the path through each "
               "estimator's final camera")
    missing = [n for n in sec.references if n not in arts]
    if missing:
        doc.add("Not drawn (no saved estimate): " + ", ".join(f"`{n}`" for n in missing), "")


def _paper_figures(doc: _Doc, sec: Section, rows: Any, results: Path) -> None:
    saved = _saved_records(doc, sec, rows, results)
    if saved is None:
        return
    label, arts = saved
    stem = _slug(f"{sec.study}-{label}")
    main = arts.get(sec.filter)
    if main is not None:
        doc.figure(plots.particle_clouds(main, doc.out / f"{stem}-fig7-clouds.png",
                                         title=f"{sec.filter} particle clouds, {label}, "
                                               f"seed {sec.seed}"),
                   f"Fig. 7: {sec.filter} particles (robot and camera positions) converging "
                   f"on {label}, seed {sec.seed}")
        doc.figure(plots.camera_convergence(main, doc.out / f"{stem}-fig8-camera0.png",
                                            camera=0, title=f"camera 0, {sec.filter}, {label}"),
                   f"Fig. 8: camera 0 error after every update ({sec.filter}), with the "
                   "estimate's and the Cramér-Rao 2-sigma bands")
    else:
        doc.add(f"No saved `{sec.filter}` estimate on {label} yet: Fig. 7 and 8 missing.", "")
    names = [n for n in (sec.filter, *sec.references) if n in arts] or sorted(arts)
    shown = {n: arts[n] for n in names}
    doc.figure(plots.trajectories(shown, doc.out / f"{stem}-fig9-trajectories.png",
                                  title=f"{label}, seed {sec.seed}"),
               f"Fig. 9: trajectories on {label} (seed {sec.seed}): "
               + ", ".join(f"`{n}`" for n in names))
    doc.figure(plots.error_over_time(shown, doc.out / f"{stem}-robot-error.png"),
               "Robot position error over time")
    missing = [n for n in sec.references if n not in arts]
    if missing:
        doc.add("Not drawn (no saved estimate): " + ", ".join(f"`{n}`" for n in missing), "")


#: The first line of every README.md the report writes. A report replaces a README.md (and the
#: figures it names) only when its first line starts so: a folder's own README is never lost.
MARKER = "<!-- written by slac report"
README_HEAD = (f"{MARKER}: the next `slac report` of its sweep replaces this file and the "
               "figures it names -->")
_FIGURE_LINK = re.compile(r"\]\(([^()/\\]+\.png)\)")


def made_by_report(readme: Path) -> bool:
    """True when the file ``readme`` is one the report wrote (its first line is the marker)."""
    try:
        with readme.open("rb") as f:
            head = f.read(len(MARKER.encode()) + 3)
    except OSError:
        return False
    return head.removeprefix(b"\xef\xbb\xbf").startswith(MARKER.encode())


def check_output(settings: ReportSettings) -> None:
    """Refuse an output folder the report may not write: a file, or a folder whose README.md
    the report did not write (:data:`MARKER`). Called before any run, and again before
    rendering."""
    out = settings.output
    if out.exists() and not out.is_dir():
        raise ReportError(f"report output {out} is a file, not a folder ([report] output)")
    readme = out / "README.md"
    if readme.exists() and not made_by_report(readme):
        raise ReportError(f"{readme} was not written by slac report (its first line is not "
                          f"'{MARKER} ... -->'), so the report will not replace it: give "
                          "[report] output a folder of its own, or remove that file")


def _old_figures(readme: Path) -> set[str]:
    """The figures a README.md the report wrote names (PNGs beside it)."""
    if not readme.is_file():
        return set()
    return set(_FIGURE_LINK.findall(readme.read_text(encoding="utf-8", errors="replace")))


def render_report(plan: SweepPlan, results: str | Path, *, quick: bool = False,
                  timing: Mapping[str, float] | None = None, started: float | None = None,
                  available: Sequence[str] | None = None) -> Path:
    """Write README.md and figures into the report's output directory; return the README path.

    timing: seconds spent before rendering, by step (e.g. ``{"sweep": 512.0}``); started:
    ``time.perf_counter()`` when the command began. With either, the report states how long
    the whole command took (rendering included). Everything is drawn into a staging folder
    inside the output directory and moved into place only once the whole report rendered, so
    a report that fails leaves the previous one as it was (no partial figures). Only a README.md
    the report wrote itself is replaced (:func:`check_output`), and of the figures beside it
    only those that README named are removed when the new report no longer draws them.
    """
    t_render = time.perf_counter()
    settings = report_settings(plan, quick)
    check_output(settings)
    results = Path(results)
    df = read_results(results)
    out = settings.output
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".render-", dir=out))
    try:
        with warnings.catch_warnings():
            # NaN metrics of runs that could not compute them are expected: numpy's
            # empty-slice and divide warnings say nothing the tables do not
            warnings.simplefilter("ignore", RuntimeWarning)
            _render(plan, results, df, settings, stage, quick=quick, timing=timing,
                    started=started, available=available, t_render=t_render)
        # figures of sections that no longer exist must not linger
        for name in _old_figures(out / "README.md"):
            if not (stage / name).exists():
                (out / name).unlink(missing_ok=True)
        for png in stage.glob("*.png"):
            os.replace(png, out / png.name)
        os.replace(stage / "README.md", out / "README.md")
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return out / "README.md"


def run_versions(df: Any) -> dict[str, list[str]]:
    """The package versions the saved runs were made with (the store's ``versions`` column):
    per package, every version seen, sorted; a package missing from a run is left out."""
    seen: dict[str, set[str]] = {}
    for text in df.get("versions", []):
        try:
            doc = json.loads(text) if isinstance(text, str) and text else {}
        except ValueError:
            continue
        if isinstance(doc, dict):
            for pkg, v in doc.items():
                if isinstance(v, str) and v != "missing":
                    seen.setdefault(str(pkg), set()).add(v)
    return {pkg: sorted(v) for pkg, v in seen.items()}


def _render(plan: SweepPlan, results: Path, df: Any, settings: ReportSettings, out: Path, *,
            quick: bool, timing: Mapping[str, float] | None, started: float | None,
            available: Sequence[str] | None, t_render: float) -> None:
    """Write README.md and the figures into ``out`` (the staging folder)."""
    if available is None:
        from slacbench.estimators import registry

        available = registry.available()
    doc = _Doc(out)
    doc.add(README_HEAD, f"# {settings.title}", "")
    if quick:
        doc.add(quick_banner(plan), "")
    if settings.intro:
        doc.add(settings.intro.strip(), "")
    ok = int((df["status"] == "ok").sum())
    commits = sorted({c for c in df.get("git_commit", []) if isinstance(c, str) and c})
    doc.add(f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} from "
            f"`{_rel(results, Path.cwd())}` ({len(df)} runs, {ok} finished; code "
            f"{', '.join(f'`{c}`' for c in commits[-3:]) or 'unknown'}). "
            f"Registered estimators: {', '.join(f'`{n}`' for n in available)}. "
            f"Machine: {platform.machine()}, Python {platform.python_version()}.", "")
    versions = run_versions(df)
    if versions:
        doc.add("Package versions of these runs: " + ", ".join(
            f"{pkg} {' / '.join(v)}" for pkg, v in versions.items()) + ".", "")
    timing_at = len(doc.lines)
    for sec in settings.sections:
        if sec.study in plan.skipped:
            doc.add(f"## {sec.title or sec.study}", "", "Skipped in the quick variant.", "")
            continue
        rows = _study_rows(plan, df, sec.study, available)
        extra = [_study_rows(plan, df, name, available) for name in sec.also
                 if name not in plan.skipped]
        if extra:
            rows = pd.concat([rows, *extra], ignore_index=True)
        facts = section_facts(plan, sec, rows)
        # figures and captions carry the title too: its placeholders are filled once, here
        sec = dataclasses.replace(sec, title=fill_facts(sec.title, facts))
        doc.add(f"## {fill_facts(sec.title or sec.study, facts)}", "")
        if sec.text:
            doc.add(fill_facts(sec.text.strip(), facts), "")
        if rows.empty:
            doc.add("No results for this study yet.", "")
            continue
        doc.add(f"Runs shown: {facts['seeds']} ({facts['seed_list']}), recordings of "
                f"{facts['duration']}.", "")
        if sec.kind == "comparison":
            _comparison(doc, sec, rows, settings)
        elif sec.kind == "lines":
            _lines(doc, sec, rows, settings)
        elif sec.kind == "camera-views":
            _camera_views(doc, sec, rows, results)
        elif sec.kind == "matrix":
            _matrix(doc, sec, rows)
        else:
            _paper_figures(doc, sec, rows, results)
    shown = [c for c in settings.columns if c.figure or (
        c.metric in df.columns and np.isfinite(df[c.metric].to_numpy(float)).any())]
    doc.add("## Metrics", "", *_metric_notes(shown), "")
    if timing is not None or started is not None:
        t = dict(timing or {})
        t["render"] = time.perf_counter() - t_render
        total = time.perf_counter() - started if started is not None else sum(t.values())
        compute = float(np.nansum(df.get("wall_seconds", np.zeros(0)).to_numpy(float)))
        parts = ", ".join(f"{k} {v:.0f} s" for k, v in t.items())
        load = f"{os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else "unknown"
        if "sweep" in t:
            command = "`slac report --quick`" if quick else "`make report`"
            what = f"{command} took **{total / 60:.1f} min** ({total:.0f} s: {parts})"
        else:
            what = f"Rendered from saved results in {total:.0f} s (no runs)"
        doc.lines.insert(timing_at, f"{what}, on {os.cpu_count()} cores with load average "
                                    f"{load} at the end; the estimator runs in the table took "
                                    f"{compute / 60:.1f} min of compute in all.\n")
    (out / "README.md").write_text("\n".join(doc.lines).rstrip() + "\n")


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _seconds(values: Sequence[float]) -> str:
    """``[60.0]`` -> ``"60 s"``, ``[20.0, 60.0]`` -> ``"20-60 s"``, ``[]`` -> ``"unknown length"``."""
    if not values:
        return "unknown length"
    lo, hi = min(values), max(values)
    return f"{lo:.0f} s" if round(lo) == round(hi) else f"{lo:.0f}-{hi:.0f} s"


def section_facts(plan: SweepPlan, sec: Section, rows: Any) -> dict[str, str]:
    """What the placeholders of a section say: the seeds it shows of the plan rendered
    (``seeds``: "5 seeds", ``seed_list``: "0, 1, 2, 3, 4"; the paper's figures show one), and
    the length of the recordings its finished runs (of ``rows``, its study's results) read
    (``duration``)."""
    s = plan.study(sec.study)
    seeds = s.seeds if s is not None else ()
    if sec.kind == "paper-figures":
        seeds = tuple(x for x in seeds if x == sec.seed)
        rows = rows[rows["seed"] == sec.seed]
    ok = rows[rows["status"] == "ok"] if "status" in rows else rows
    durations = ok["duration_s"].to_numpy(float) if "duration_s" in ok else np.zeros(0)
    return {"seeds": _count(len(seeds), "seed"),
            "seed_list": ", ".join(str(x) for x in seeds),
            "duration": _seconds([float(d) for d in durations[np.isfinite(durations)]])}


def fill_facts(text: str, facts: Mapping[str, str]) -> str:
    """Replace the ``{name}`` of each fact (only those: other braces stay as written)."""
    for key, value in facts.items():
        text = text.replace("{" + key + "}", value)
    return text


def quick_banner(plan: SweepPlan) -> str:
    """What the quick variant changed, in the numbers of the plan it ran."""
    q = plan.quick
    parts = [f"{_count(q.seeds, 'seed')} per study (its first)"]
    parts += [f"`{k} = {v}` on simulated sources" for k, v in q.set]
    if plan.skipped:
        parts.append("studies skipped: " + ", ".join(f"`{n}`" for n in plan.skipped))
    return ("**Quick variant** (`slac report --quick`): " + "; ".join(parts)
            + ". Numbers are for development only; each section states the seeds and "
            "recording lengths it shows.")


def _rel(path: Path, base: Path) -> str:
    try:
        return path.resolve().relative_to(base.resolve()).as_posix()
    except ValueError:
        return path.as_posix()


def _metric_notes(columns: Sequence[Column]) -> list[str]:
    return [f"- **{c.label}**: " + (f"`{c.metric}`" if c.metric else FIGURE_TEXT[c.figure])
            + (f" x {c.scale:g}" if c.scale != 1 else "") for c in columns] + [
        "- Cells are mean ± sample std over the seeds that finished and did not diverge; "
        "`runs` is finished / planned, `diverged` diverged / finished (`diverged`, "
        "`residual_p75`: see the metric table of the project's README). Timing columns are "
        "wall-clock on the machine above and are never used by `slac regress`."]

