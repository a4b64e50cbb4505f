"""How close an estimator gets to the Cramér-Rao bound over seeds: two figures of its cameras'
gauge-aligned error / bound ratios, computed from the results store's rows.

The ratios pooled are each camera's ``camera{k}_trans_err_aligned_over_bound`` (position) and
its rotation ratio: ``camera{k}_yaw_err_aligned_over_bound`` for a planar camera,
``camera{k}_rot_err_aligned_over_bound`` (the geodesic angle) for a 6-DOF one (a run is 6-DOF
when it reports any ``camera{k}_rot_*`` metric; planar recordings report none).

- **pooled**: the RMS of error / bound over every camera, both quantities and every seed: how
  close to the bound the estimator gets (1 for an efficient estimator);
- **worst**: the largest over cameras and quantities of the RMS over seeds of that camera's
  error / bound: whether a camera is lost. With 5 seeds an efficient estimator's worst camera
  reads 1.3-1.5 by chance (the largest of several chi-like draws).

Only finished runs count (``status`` ok, when the rows have a status). Diverged runs
(``diverged`` 1, :mod:`slacbench.eval.divergence`) are left out of both figures and counted
apart: a diverged run's numbers mean nothing. A ratio that is NaN (a run without a bound, an
estimator that gets no ratios) is left out; a group with none has NaN figures.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from slacbench.eval.score import worst_ratio

#: A camera's gauge-aligned ratio column: camera index, quantity.
_RATIO = re.compile(r"^camera(\d+)_(trans|yaw|rot)_err_aligned_over_bound$")
#: Any per-camera 6-DOF rotation metric (planar recordings report none).
_SIX_DOF = re.compile(r"^camera\d+_rot_")
#: What the results columns of one group are: the run identity without its seed.
GROUP_COLUMNS = ("estimator", "label", "source", "n_cameras", "scenario_set", "params")
#: The figures' names, as report columns and summary headers use them.
FIGURES = ("pooled", "worst")


@dataclass(frozen=True)
class Closeness:
    """The two figures of one group of runs and what they pooled.

    pooled: RMS over cameras, quantities and seeds of the aligned error / bound; worst: the
    largest over cameras and quantities of the RMS over seeds; worst_camera: that camera's
    index (-1 when there is none); worst_quantity: ``trans`` or ``rotation``; cameras:
    cameras with at least one finite ratio; seeds: runs pooled (finished, not diverged, with
    a finite ratio); diverged: finished runs left out because they diverged.
    """

    pooled: float
    worst: float
    worst_camera: int
    worst_quantity: str
    cameras: int
    seeds: int
    diverged: int

    def figure(self, name: str) -> float:
        """``pooled`` or ``worst`` by name."""
        if name not in FIGURES:
            raise ValueError(f"unknown closeness figure {name!r}; known: {', '.join(FIGURES)}")
        return float(getattr(self, name))


def diverged_mask(rows: Any) -> np.ndarray:
    """Boolean mask of the rows whose run diverged (``diverged`` > 0); all False without it."""
    if "diverged" not in rows.columns:
        return np.zeros(len(rows), dtype=bool)
    flag = rows["diverged"].to_numpy(float)
    return np.isfinite(flag) & (flag > 0)


def _finished(rows: Any) -> Any:
    return rows[rows["status"] == "ok"] if "status" in rows.columns else rows


def _six_dof(rows: Any) -> np.ndarray:
    """Per row: True when the run reports a 6-DOF rotation metric."""
    cols = [c for c in rows.columns if _SIX_DOF.match(c)]
    if not cols:
        return np.zeros(len(rows), dtype=bool)
    return np.isfinite(rows[cols].to_numpy(float)).any(axis=1)


def _long(rows: Any) -> list[tuple[int, int, str, float]]:
    """Every finite ratio of ``rows`` as (row position, camera, quantity, value), quantity
    ``trans`` or ``rotation`` (a planar run's yaw, a 6-DOF run's geodesic angle)."""
    six = _six_dof(rows)
    out = []
    for col in rows.columns:
        m = _RATIO.match(col)
        if m is None:
            continue
        k, q = int(m.group(1)), m.group(2)
        values = rows[col].to_numpy(float)
        use = np.ones(len(rows), dtype=bool) if q == "trans" else (six if q == "rot" else ~six)
        for i in np.flatnonzero(use & np.isfinite(values)):
            out.append((int(i), k, "trans" if q == "trans" else "rotation", float(values[i])))
    return out


def closeness(rows: Any) -> Closeness:
    """The pooled and worst figures (module docstring) of ``rows``: a DataFrame of the results
    store (:func:`slacbench.eval.store.read_results`) holding the runs of one estimator x
    source x parameter set over seeds. Rows that did not finish are ignored; diverged ones are
    left out and counted in ``diverged``."""
    done = _finished(rows)
    bad = diverged_mask(done)
    long = _long(done[~bad])
    if not long:
        return Closeness(math.nan, math.nan, -1, "", 0, 0, int(bad.sum()))
    ratios: dict[tuple[int, str], list[float]] = {}
    for _, k, q, v in long:
        ratios.setdefault((k, q), []).append(v)
    per = {key: float(np.sqrt(np.mean(np.square(v)))) for key, v in sorted(ratios.items())}
    worst = worst_ratio(per.values())
    camera, quantity = next(key for key, v in per.items() if v == worst)
    every = np.array([v for *_, v in long])
    return Closeness(pooled=float(np.sqrt(np.mean(every**2))), worst=worst,
                     worst_camera=camera, worst_quantity=quantity,
                     cameras=len({k for k, _ in ratios}), seeds=len({i for i, *_ in long}),
                     diverged=int(bad.sum()))


def closeness_by_group(df: Any, by: Sequence[str] = GROUP_COLUMNS
                       ) -> list[tuple[dict[str, Any], Closeness]]:
    """:func:`closeness` of every group of ``df`` (by default estimator x source x parameter
    set: the run identity without the seed) that has cameras with a bound (a finite ratio in a
    finished run, diverged ones included: a group whose every run diverged is listed with NaN
    figures), sorted by the group's values."""
    keys = [c for c in by if c in df.columns]
    if df.empty:
        return []
    out = []
    groups = df.groupby(keys, sort=True, dropna=False) if keys else [((), df)]
    for values, part in groups:
        values = values if isinstance(values, tuple) else (values,)
        if _long(_finished(part)):
            out.append((dict(zip(keys, values, strict=True)), closeness(part)))
    return out


#: The line above a closeness table: what its figures are.
TABLE_HEAD = ("Closeness to the bound (cameras' gauge-aligned error / bound; pooled: RMS over "
              "cameras, position and rotation, and seeds; worst: the largest over cameras of "
              "the RMS over seeds; diverged runs left out):")


def _number(x: float) -> str:
    return f"{x:.2f}" if math.isfinite(x) else "-"


def closeness_lines(df: Any) -> list[str]:
    """A plain-text table of :func:`closeness_by_group` of ``df``, one line per estimator x
    source x parameter set with cameras and a bound; no lines when there is none."""
    groups = closeness_by_group(df)
    if not groups:
        return []
    head = ("estimator", "source", "params", "cameras", "seeds", "diverged", "pooled", "worst")
    rows = [head]
    for g, c in groups:
        where = f" (camera {c.worst_camera} {c.worst_quantity})" if c.worst_camera >= 0 else ""
        rows.append((str(g.get("estimator", "")), str(g.get("label", "")),
                     str(g.get("params", "")) or "-", str(c.cameras), str(c.seeds),
                     f"{c.diverged}/{c.seeds + c.diverged}", _number(c.pooled),
                     _number(c.worst) + where))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head) - 1)]
    return [TABLE_HEAD] + ["  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths,
                                                                            strict=False))
                           + "  " + r[-1] for r in rows]
