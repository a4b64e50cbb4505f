"""Figures of the report, drawn from saved results only (the results table and saved estimates).

Every function takes DataFrames of the results table or run records
(:class:`~slacbench.eval.run_record.RunRecord`, as :func:`slacbench.eval.store.load_record`
reads them), writes one PNG and returns its path (None when the inputs lack what the figure
needs); none computes a metric or runs an estimator. The ``*_figure`` functions return the
matplotlib figure instead, for callers (and tests) that inspect it. Cameras are numbered from 0,
as in the metric names and ``cameras.json``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from slacbench.core.models import project6  # noqa: E402
from slacbench.eval.run_record import RunRecord, Scene  # noqa: E402
from slacbench.eval.topview import legend_beside, number_sensors  # noqa: E402

_DPI = 110

#: Marker of a value at or below zero drawn at a log axis' floor.
FLOOR_MARKER = "v"


def _save(fig: Figure | None, path: str | Path) -> Path | None:
    """Write ``fig`` (laid out by its constrained layout) as a PNG; None for no figure."""
    if fig is None:
        return None
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=_DPI)
    plt.close(fig)
    return p


def log_floor(values: np.ndarray) -> float | None:
    """Where a log axis draws values <= 0: a decade below the smallest positive finite value.

    None when no value is positive (the axis then stays linear).
    """
    v = np.asarray(values, dtype=float)
    positive = v[np.isfinite(v) & (v > 0)]
    if positive.size == 0:
        return None
    return float(10.0 ** (math.floor(math.log10(float(positive.min()))) - 1))


def _floor_note(floor: float) -> str:
    """The legend label of the floor marker."""
    return f"value 0, drawn at {floor:g}"


def _colors() -> list[str]:
    return list(plt.rcParams["axes.prop_cycle"].by_key()["color"])


def box_plots_figure(df: Any, metrics: Sequence[tuple[str, str]], title: str = "",
                     by: str = "estimator", logy: Sequence[str] = ()) -> Figure | None:
    """One box plot panel per metric (column, axis label): the spread over seeds per ``by``.

    Metrics named in ``logy`` get a log axis; their values <= 0 (an estimator whose updates
    take under the timer's resolution) are drawn at :func:`log_floor` with
    :data:`FLOOR_MARKER`, and the axis label says so. None when no metric has a finite value.
    """
    panels = [(m, lab) for m, lab in metrics
              if m in df.columns and np.isfinite(df[m].to_numpy(float)).any()]
    if not panels:
        return None
    cols = min(3, len(panels))
    rows = math.ceil(len(panels) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows + 0.8), squeeze=False,
                             layout="constrained")
    groups = sorted(df[by].unique())
    for ax, (metric, label) in zip(axes.flat, panels, strict=False):
        values = df[metric].to_numpy(float)
        floor = log_floor(values) if metric in logy else None
        data: list[np.ndarray] = []
        names: list[str] = []
        at_floor: list[int] = []  # box positions (1-based) with a value at the floor
        for g in groups:
            v = df.loc[df[by] == g, metric].to_numpy(float)
            v = v[np.isfinite(v)]
            if v.size:
                if floor is not None:
                    if np.any(v <= 0):
                        at_floor.append(len(data) + 1)
                    v = np.maximum(v, floor)
                data.append(v)
                names.append(g)
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right", fontsize=8)
        if floor is not None:
            ax.set_yscale("log")
            if at_floor:
                ax.plot(at_floor, [floor] * len(at_floor), FLOOR_MARKER, color="C3", mfc="none",
                        ms=8, ls="none", label=_floor_note(floor))
                ax.legend(fontsize=7, loc="best")
            label += " (log)"
        elif metric.endswith("_m") or "ate" in metric:
            ax.set_ylim(bottom=0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    for ax in list(axes.flat)[len(panels):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return fig


def box_plots(df: Any, metrics: Sequence[tuple[str, str]], path: str | Path,
              title: str = "", by: str = "estimator", logy: Sequence[str] = ()) -> Path | None:
    """:func:`box_plots_figure` saved at ``path``; None when no metric has a finite value."""
    return _save(box_plots_figure(df, metrics, title, by, logy), path)


def sweep_lines_figure(df: Any, x: str, series: str, panels: Sequence[tuple[str, str]],
                       xlabel: str, title: str = "", logx: bool = False,
                       logy: Sequence[bool] = ()) -> Figure | None:
    """Mean +- std over seeds of each panel metric against ``x``, one line per ``series``.

    On a log y axis (``logy[i]`` for panel i, when the metric has a positive value) a mean <= 0
    (e.g. a batch smoother's 0 ms updates) is drawn at :func:`log_floor` with
    :data:`FLOOR_MARKER`, and the panel's legend says so.
    """
    panels = [(m, lab) for m, lab in panels if m in df.columns]
    if not panels or df.empty:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 3.9), squeeze=False,
                             layout="constrained")
    for i, (ax, (metric, label)) in enumerate(zip(axes.flat, panels, strict=True)):
        values = df[metric].to_numpy(float)
        floor = log_floor(values) if i < len(logy) and logy[i] else None
        clipped = False
        for c, (name, part) in zip(_colors() * 4, sorted(df.groupby(series)), strict=False):
            stats = part.groupby(x)[metric].agg(["mean", "std", "count"]).sort_index()
            stats = stats[np.isfinite(stats["mean"].to_numpy(float))]
            if stats.empty:
                continue
            xs = stats.index.to_numpy(float)
            mean = stats["mean"].to_numpy(float)
            std = stats["std"].fillna(0.0).to_numpy(float)
            if floor is None:
                ax.errorbar(xs, mean, yerr=std, marker="o", capsize=3, color=c, label=str(name))
                continue
            low = mean <= 0
            clipped = clipped or bool(low.any())
            shown = np.maximum(mean, floor)
            # the lower bar stops at the floor: a log axis has no room below it
            yerr = np.stack([np.minimum(std, shown - floor), std])
            ax.errorbar(xs, shown, yerr=yerr, marker="o", capsize=3, color=c, label=str(name),
                        markevery=[bool(v) for v in ~low])
            if low.any():
                ax.plot(xs[low], shown[low], FLOOR_MARKER, color=c, mfc="none", ms=9,
                        ls="none")
        if logx:
            ax.set_xscale("log")
        if floor is not None:
            ax.set_yscale("log")
            label += " (log)"
            if clipped:
                ax.legend(handles=[Line2D([], [], ls="none", marker=FLOOR_MARKER, mfc="none",
                                          color="0.3", ms=8, label=_floor_note(floor))],
                          fontsize=7, loc="best")
        xs_all = df[x].to_numpy(float)
        if np.all(np.mod(xs_all[np.isfinite(xs_all)], 1.0) == 0) and not logx:
            ax.set_xticks(np.unique(xs_all[np.isfinite(xs_all)]))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    seen: dict[str, Any] = {}
    for ax in axes.flat:  # a series without a value in one panel still has its entry
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(name, handle)
    # one legend for the series, beside the panels (a floor note may own a panel's legend)
    fig.legend(list(seen.values()), list(seen), loc="outside right upper", fontsize=8)
    if title:
        fig.suptitle(title)
    return fig


def sweep_lines(df: Any, x: str, series: str, panels: Sequence[tuple[str, str]],
                path: str | Path, xlabel: str, title: str = "", logx: bool = False,
                logy: Sequence[bool] = ()) -> Path | None:
    """:func:`sweep_lines_figure` saved at ``path``."""
    return _save(sweep_lines_figure(df, x, series, panels, xlabel, title, logx, logy), path)


def _room(ax: Any, scene: Scene) -> None:
    if scene.map_image is not None and scene.map_extent is not None:
        ax.imshow(scene.map_image, cmap="Greys", origin="lower", extent=tuple(scene.map_extent),
                  alpha=0.55)
    elif scene.room is not None:
        w, d = scene.room
        ax.plot([0, w, w, 0, 0], [0, 0, d, d, 0], "k-", lw=1.0, alpha=0.6)


def _camera_marks(ax: Any, poses: np.ndarray, color: str, label: str | None, marker: str,
                  reach: float = 0.6) -> None:
    for k, (x, y, yaw) in enumerate(poses):
        ax.plot([x], [y], marker, color=color, ms=8, mfc="none" if marker != "*" else color,
                label=label if k == 0 else None)
        ax.plot([x, x + reach * math.cos(yaw)], [y, y + reach * math.sin(yaw)], "-", color=color,
                lw=1.0)


def particle_clouds_figure(record: RunRecord, title: str = "") -> Figure | None:
    """The paper's Fig. 7: robot and camera positions of the kept particle clouds.

    Needs the estimate's diagnostics ``clouds`` ``(C, S, D)`` (state rows: robot 3, then
    cameras 3 each) and ``cloud_updates`` ``(C,)``. Each panel is titled with the update the
    cloud was kept at (the run's last update says so); updates the config asked for
    (``cloud_updates``) that the run never reached are named in the figure.
    """
    clouds = record.estimate.diagnostics.get("clouds")
    updates = record.estimate.diagnostics.get("cloud_updates")
    if clouds is None or updates is None or clouds.ndim != 3 or clouds.shape[0] == 0:
        return None
    scene = record.scene
    truth_cameras = scene.truth_cameras
    n_cam = truth_cameras.shape[0] if truth_cameras is not None else 0
    n_updates = record.estimate.timestamps.shape[0]
    c = clouds.shape[0]
    fig, axes = plt.subplots(1, c, figsize=(4.4 * c, 4.3), squeeze=False, sharex=True,
                             sharey=True, layout="constrained")
    colors = _colors()
    cam_colors = [colors[(j + 1) % len(colors)] for j in range(n_cam)]
    for i, ax in enumerate(axes.flat):
        cloud = clouds[i]
        k = int(updates[i])
        _room(ax, scene)
        ax.plot(cloud[:, 0], cloud[:, 1], ".", ms=1.0, color="0.35", alpha=0.4)
        for j in range(n_cam):
            base = 3 + 3 * j
            ax.plot(cloud[:, base], cloud[:, base + 1], ".", ms=1.0, alpha=0.4,
                    color=cam_colors[j])
        if truth_cameras is not None:
            _camera_marks(ax, truth_cameras, "k", None, "*")
        if scene.truth_robot is not None and k < scene.truth_robot.shape[0]:
            tx, ty = scene.truth_robot[k, :2]
            ax.plot([tx], [ty], "kx", ms=9, mew=2)
        ax.set_title(f"update {k}" + (" (the last)" if k == n_updates - 1 else ""))
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (m)")
    axes.flat[0].set_ylabel("y (m)")
    # legend markers at a readable size (the clouds' own dots are tiny)
    handles = [Line2D([], [], ls="none", marker="o", ms=5, color="0.35", label="robot")]
    handles += [Line2D([], [], ls="none", marker="o", ms=5, color=cam_colors[j],
                       label=f"camera {j}") for j in range(n_cam)]
    handles += [Line2D([], [], ls="none", marker="*", ms=8, color="k", label="true cameras"),
                Line2D([], [], ls="none", marker="x", ms=7, mew=2, color="k",
                       label="true robot")]
    # below the panels' x labels: the constrained layout makes room for an "outside" legend
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize=8,
               frameon=False)
    asked = _requested_updates(record)
    unreached = [u for u in asked if u >= n_updates]
    note = (f"update {', '.join(str(u) for u in unreached)} asked for, not reached: the run "
            f"has updates 0-{n_updates - 1}") if unreached else ""
    if title or note:
        fig.suptitle("\n".join(t for t in (title, note) if t))
    return fig


def _requested_updates(record: RunRecord) -> tuple[int, ...]:
    """The config's ``cloud_updates`` (a tuple, or its text form ``"0,10,40"``), else ()."""
    value = record.config.get("cloud_updates", ())
    parts = value.split(",") if isinstance(value, str) else value
    try:
        return tuple(int(p) for p in parts if str(p).strip())
    except (TypeError, ValueError):  # a config without a readable list: nothing to name
        return ()


def particle_clouds(record: RunRecord, path: str | Path, title: str = "") -> Path | None:
    """:func:`particle_clouds_figure` saved at ``path``; None without clouds."""
    return _save(particle_clouds_figure(record, title), path)


def camera_convergence_figure(record: RunRecord, camera: int = 0,
                              title: str = "") -> Figure | None:
    """The paper's Fig. 8: camera ``camera``'s (0-based) x, y, yaw error after every update.

    Draws the estimate's own 2-sigma band (``cameras_cov``) and the Cramer-Rao 2-sigma band
    (the bound's camera std after every update, else its final one) around zero when present.
    """
    cams = record.estimate.cameras
    truth = record.scene.truth_cameras
    if cams is None or truth is None:
        return None
    if cams.ndim != 3 or camera >= cams.shape[1]:
        return None
    t = np.arange(cams.shape[0])
    err = cams[:, camera, :] - truth[camera][None, :]
    err[:, 2] = (err[:, 2] + math.pi) % (2 * math.pi) - math.pi
    scale = np.array([1.0, 1.0, 180.0 / math.pi])
    labels = tuple(f"camera {camera} {what}"
                   for what in ("x error (m)", "y error (m)", "yaw error (deg)"))
    bound = _bound_std(record, cams.shape[0], cams.shape[1])
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 6.8), sharex=True, layout="constrained")
    for d, ax in enumerate(axes):
        ax.plot(t, err[:, d] * scale[d], "-", color="C0", lw=1.3, label="estimate - truth")
        if record.estimate.cameras_cov is not None:
            sd = np.sqrt(np.maximum(record.estimate.cameras_cov[:, camera, d, d], 0.0)) * scale[d]
            ax.fill_between(t, -2 * sd, 2 * sd, color="C0", alpha=0.15,
                            label="estimate's 2 sigma")
        if bound is not None:
            sd = bound[:, camera, d] * scale[d]
            ax.fill_between(t, -2 * sd, 2 * sd, color="C3", alpha=0.18,
                            label="Cramér-Rao 2 sigma")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(labels[d])
        ax.grid(alpha=0.3)
        lim = np.nanpercentile(np.abs(err[:, d] * scale[d]), 99) * 1.3 + 1e-9
        ax.set_ylim(-lim, lim)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("update")
    if title:
        fig.suptitle(title)
    return fig


def camera_convergence(record: RunRecord, path: str | Path, camera: int = 0,
                       title: str = "") -> Path | None:
    """:func:`camera_convergence_figure` saved at ``path``; None without camera estimates."""
    return _save(camera_convergence_figure(record, camera, title), path)


def _bound_std(record: RunRecord, n_frames: int, n_cam: int) -> np.ndarray | None:
    """The bound's camera std as ``(T, n, 3)``: after every update, else the final one."""
    bound = record.bound
    if bound is None:
        return None
    if bound.camera_per_update.shape == (n_frames, n_cam, 3):
        return bound.camera_per_update
    if bound.camera.shape == (n_cam, 3):
        return np.broadcast_to(bound.camera, (n_frames, n_cam, 3))
    return None


def trajectories_figure(records: Mapping[str, RunRecord], title: str = "") -> Figure | None:
    """The paper's Fig. 9: ground truth and each named run's trajectory on the map.

    The legend sits beside the map, the cameras are numbered as in the metrics.
    """
    if not records:
        return None
    first = next(iter(records.values())).scene
    fig, ax = plt.subplots(figsize=(9.6, 6.4), layout="constrained")
    _room(ax, first)
    if first.truth_robot is not None:
        gt = first.truth_robot
        ax.plot(gt[:, 0], gt[:, 1], "k-", lw=2.2, label="ground truth")
    for c, (name, record) in zip(_colors() * 3, records.items(), strict=False):
        robot = record.estimate.robot
        ax.plot(robot[:, 0], robot[:, 1], "-", lw=1.2, color=c, label=name)
    if first.truth_cameras is not None and first.truth_cameras.size:
        _camera_marks(ax, first.truth_cameras, "k", "true cameras", "*")
        number_sensors(ax, first.truth_cameras, "camera")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    legend_beside(ax)
    ax.grid(alpha=0.25)
    if title:
        ax.set_title(title)
    return fig


def trajectories(records: Mapping[str, RunRecord], path: str | Path,
                 title: str = "") -> Path | None:
    """:func:`trajectories_figure` saved at ``path``; None without records."""
    return _save(trajectories_figure(records, title), path)


def error_over_time_figure(records: Mapping[str, RunRecord], title: str = "") -> Figure | None:
    """Robot position error (m) against time (s) for each named run with ground truth."""
    series = {n: r for n, r in records.items() if r.scene.truth_robot is not None}
    if not series:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 3.4), layout="constrained")
    for c, (name, record) in zip(_colors() * 3, series.items(), strict=False):
        truth = record.scene.truth_robot
        assert truth is not None  # kept by the filter above
        e = np.linalg.norm(record.estimate.robot[:, :2] - truth[:, :2], axis=1)
        t = record.estimate.timestamps
        ax.plot(t - t[0], e, color=c, lw=1.1, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def error_over_time(records: Mapping[str, RunRecord], path: str | Path,
                    title: str = "") -> Path | None:
    """:func:`error_over_time_figure` saved at ``path``; None without ground truth."""
    return _save(error_over_time_figure(records, title), path)


#: Spacing (m) of the floor grid a camera view draws, and points per grid line.
_FLOOR_GRID_M = 0.5
_GRID_SAMPLES = 200


def _through(scene: Scene, camera6: np.ndarray, k: int, xy: np.ndarray, height: float) -> np.ndarray:
    """Pixels ``(N, 2)`` of floor-plane points ``xy`` ``(N, 2)`` m at ``height`` m through a
    6-DOF camera ``(6,)`` and camera k's lens; NaN where the camera does not see them."""
    poses = np.column_stack([xy, np.zeros(len(xy))])
    px, _, seen = project6(poses, camera6, scene.lenses[k], height)
    return np.where(seen[:, 0, None], px[:, 0], np.nan)


def camera_view_figure(records: Mapping[str, RunRecord], camera: int = 0,
                       title: str = "") -> Figure | None:
    """The scene through one 6-DOF camera (0-based ``camera``), as its lens images it.

    Draws the floor grid (every 0.5 m; the lens's distortion bends it) and the room's floor
    outline through the true camera, the robot's true path (its detected point) through the
    true camera, and the same path through each record's final estimate of the camera: how far
    the estimated camera would put the robot in the image (px). None without 6-DOF cameras or
    ground truth.
    """
    if not records:
        return None
    scene = next(iter(records.values())).scene
    truth = scene.truth_cameras
    if (scene.camera_dim != 6 or truth is None or scene.truth_robot is None
            or scene.point_height is None or not 0 <= camera < truth.shape[0]):
        return None
    lens = scene.lenses[camera]
    fig, ax = plt.subplots(figsize=(7.5, 6.0), layout="constrained")
    t = np.linspace(0.0, 1.0, _GRID_SAMPLES)
    if scene.room is not None:
        w, d = scene.room
        # (points, on the room's outline): lines of constant x, then of constant y
        lines = [(np.column_stack([np.full_like(t, x), t * d]), x in (0.0, w))
                 for x in np.arange(0.0, w + 1e-9, _FLOOR_GRID_M)]
        lines += [(np.column_stack([t * w, np.full_like(t, y)]), y in (0.0, d))
                  for y in np.arange(0.0, d + 1e-9, _FLOOR_GRID_M)]
        for i, (line, outline) in enumerate(lines):
            px = _through(scene, truth[camera], camera, line, 0.0)
            ax.plot(px[:, 0], px[:, 1], "-", color="0.35" if outline else "0.8",
                    lw=1.2 if outline else 0.6, label="floor grid (0.5 m)" if i == 0 else None)
    path = scene.truth_robot[:, :2]
    px = _through(scene, truth[camera], camera, path, scene.point_height)
    ax.plot(px[:, 0], px[:, 1], "k-", lw=2.0, label="robot path, true camera")
    colors = _colors()
    for i, (name, rec) in enumerate(records.items()):
        cams = rec.estimate.cameras
        if cams is None or cams.shape[-1] != 6 or camera >= cams.shape[1]:
            continue
        est = _through(scene, cams[-1, camera], camera, path, scene.point_height)
        ax.plot(est[:, 0], est[:, 1], "--", color=colors[i % len(colors)], lw=1.2,
                label=f"through {name}'s camera")
    ax.plot([0, lens.width, lens.width, 0, 0], [0, 0, lens.height, lens.height, 0], "k-",
            lw=1.0)
    ax.set_xlim(-0.05 * lens.width, 1.05 * lens.width)
    ax.set_ylim(1.05 * lens.height, -0.05 * lens.height)  # image rows grow downwards
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    pose = truth[camera]
    ax.set_title(title or f"camera {camera} at z {pose[2]:.2f} m, pitched "
                          f"{math.degrees(pose[4]):.0f} deg down")
    legend_beside(ax, fontsize=7)
    return fig


def camera_view(records: Mapping[str, RunRecord], path: str | Path, camera: int = 0,
                title: str = "") -> Path | None:
    """:func:`camera_view_figure` saved at ``path``; None without 6-DOF cameras."""
    return _save(camera_view_figure(records, camera, title), path)
