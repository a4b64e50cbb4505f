"""The room seen from above: trajectories, cameras with their fields of view, beacons.

Rendering only: it draws a run's scene (:class:`~slacbench.eval.run_record.Scene`) and
estimates, it computes no metric. Cameras and beacons are numbered from 0 in every figure, as
in the metric names (``camera0_trans_err_m``, ``beacon0_trans_err_m``) and ``cameras.json``.
A planar camera's view is its horizontal field of view; a 6-DOF camera's is its footprint, the
outline of what its image sees of the plane of the robot's detected point
(:func:`view_footprint`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402
from matplotlib.typing import LineStyleType  # noqa: E402

from slacbench.core import models  # noqa: E402
from slacbench.core.models import LensIntrinsics  # noqa: E402
from slacbench.estimators.base import Estimate  # noqa: E402
from slacbench.eval.run_record import Scene  # noqa: E402

#: Pixels sampled along each side of the image border for a 6-DOF camera's footprint.
FOOTPRINT_SAMPLES_PER_SIDE = 16
#: How far a 6-DOF camera's footprint is drawn (m) when the scene has no room to bound it.
FOOTPRINT_REACH_M = 10.0


def draw_camera(ax: Axes, pose: np.ndarray, half_fov: float, reach: float, color: str,
                label: str | None = None, style: str = "-") -> None:
    """A camera at ``pose`` (x m, y m, yaw rad) as a marker and its horizontal field of view."""
    x, y, yaw = (float(v) for v in pose)
    for s in (-1.0, 1.0):
        a = yaw + s * half_fov
        ax.plot([x, x + reach * math.cos(a)], [y, y + reach * math.sin(a)], style, color=color,
                lw=0.8, alpha=0.6)
    ax.plot([x], [y], marker=(3, 0, math.degrees(yaw) - 90), ms=10, color=color, ls="none",
            label=label)


def image_border(lens: LensIntrinsics, per_side: int = FOOTPRINT_SAMPLES_PER_SIDE) -> np.ndarray:
    """``(4 per_side, 2)`` px around the image border, clockwise from the top-left corner."""
    w, h = float(lens.width), float(lens.height)
    a = np.linspace(0.0, 1.0, per_side, endpoint=False)
    return np.concatenate([np.stack([a * w, np.zeros_like(a)], -1),
                           np.stack([np.full_like(a, w), a * h], -1),
                           np.stack([(1.0 - a) * w, np.full_like(a, h)], -1),
                           np.stack([np.zeros_like(a), (1.0 - a) * h], -1)])


def view_footprint(camera6: np.ndarray, lens: LensIntrinsics, point_height: float,
                   reach: float, per_side: int = FOOTPRINT_SAMPLES_PER_SIDE) -> np.ndarray:
    """The outline ``(4 per_side, 2)`` (x, y in m) of what a 6-DOF camera ``(6,)`` sees of the
    plane at ``point_height`` (m above the floor), within ``reach`` (m) of the camera.

    Each image border pixel goes through :func:`slacbench.core.models.backproject6`; a border
    ray that meets the plane farther than ``reach`` away, or not at all (it points above the
    horizon), is cut at ``reach`` along its horizontal direction.
    """
    cam = np.asarray(camera6, dtype=float)
    border = image_border(lens, per_side)
    points, _ = models.backproject6(border[:, None, :], cam[None], lens, point_height)
    points = points[:, 0]
    # Horizontal directions of the border rays: the optical rays (x, y, 1) in the world.
    normalized = models.undistort_pixels(border, lens)
    rays = np.column_stack([normalized, np.ones(len(border))]) @ \
        models.camera6_world_from_optical(cam)[:3, :3].T
    flat = rays[:, :2]
    length = np.linalg.norm(flat, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        horizon = cam[:2] + reach * flat / length
    offset = points - cam[:2]
    far = ~np.all(np.isfinite(points), axis=1) | (np.linalg.norm(offset, axis=1) > reach)
    return np.where(far[:, None], horizon, points)


def draw_camera6(ax: Axes, camera6: np.ndarray, lens: LensIntrinsics, point_height: float,
                 reach: float, color: str, label: str | None = None,
                 style: LineStyleType = "-", room: tuple[float, float] | None = None) -> None:
    """A 6-DOF camera ``[x, y, z, roll, pitch, yaw]`` (m, rad) from above: a marker turned to its
    yaw and its footprint on the detected point's plane (:func:`view_footprint`), drawn only
    inside the room ``(width, depth)`` m when given (a wall ends what a camera sees)."""
    cam = np.asarray(camera6, dtype=float)
    outline = view_footprint(cam, lens, point_height, reach)
    closed = np.vstack([outline, outline[:1]])
    if room is None:
        ax.plot(closed[:, 0], closed[:, 1], linestyle=style, color=color, lw=0.8, alpha=0.6)
    else:
        # Added as an artist, not a line: the part beyond the walls widens neither the axes'
        # limits nor the layout.
        line = Line2D(closed[:, 0], closed[:, 1], linestyle=style, color=color, lw=0.8,
                      alpha=0.6)
        line.set_in_layout(False)
        ax.add_artist(line)
        line.set_clip_path(Rectangle((0.0, 0.0), room[0], room[1], transform=ax.transData))
    ax.plot([cam[0]], [cam[1]], marker=(3, 0, math.degrees(cam[5]) - 90), ms=10, color=color,
            ls="none", label=label)


def number_sensors(ax: Axes, xy: np.ndarray, prefix: str) -> None:
    """Write ``prefix`` and the 0-based index beside each position of ``xy`` ``(n, 2)`` m."""
    for k, (x, y) in enumerate(np.asarray(xy, dtype=float)[:, :2]):
        ax.annotate(f"{prefix} {k}", (x, y), xytext=(5, 5), textcoords="offset points",
                    fontsize=7, color="k",
                    bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none",
                          "alpha": 0.7})


def legend_beside(ax: Axes, fontsize: float = 8) -> None:
    """The axes' legend to the right of it, where it cannot hide the room or its furniture.

    The figure must use the constrained layout (or be saved with ``bbox_inches="tight"``) to
    make room for it.
    """
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
              fontsize=fontsize)


def topview_figure(scene: Scene, estimates: Mapping[str, Estimate],
                   title: str | None = None) -> Figure:
    """The room from above with ground truth and each named estimate, the legend beside it."""
    fig, ax = plt.subplots(figsize=(9.5, 6.5), layout="constrained")
    if scene.map_image is not None and scene.map_extent is not None:
        ax.imshow(scene.map_image, cmap="Greys", origin="lower",
                  extent=tuple(scene.map_extent), alpha=0.5)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    reach = 1.5
    half_fov = scene.camera_half_fov
    reach6 = FOOTPRINT_REACH_M if scene.room is None else float(np.hypot(*scene.room))

    def camera(pose: np.ndarray, k: int, color: str, label: str | None) -> None:
        if scene.camera_dim == 6:
            assert scene.point_height is not None  # a 6-DOF scene has it (Scene validates)
            draw_camera6(ax, pose, scene.lenses[k], scene.point_height, reach6, color, label,
                         room=scene.room)
        else:
            draw_camera(ax, pose, float(half_fov[k]), reach, color, label)

    if scene.truth_robot is not None:
        ax.plot(scene.truth_robot[:, 0], scene.truth_robot[:, 1], "k-", lw=2.0,
                label="ground truth")
    for i, (name, est) in enumerate(estimates.items()):
        c = colors[i % len(colors)]
        ax.plot(est.robot[:, 0], est.robot[:, 1], "-", color=c, lw=1.2, label=name)
        if est.cameras is not None:
            for k, pose in enumerate(est.cameras[-1]):
                camera(pose, k, c, f"{name} cameras" if k == 0 else None)
        if est.beacons is not None and est.beacons.shape[1]:
            ax.plot(est.beacons[-1, :, 0], est.beacons[-1, :, 1], "o", mfc="none", ms=9,
                    color=c, ls="none", label=f"{name} beacons")
    n_cam = scene.prior_cameras.shape[0]
    for k in range(n_cam):
        if scene.truth_cameras is not None:
            camera(scene.truth_cameras[k], k, "k", "true cameras" if k == 0 else None)
        prior = scene.prior_cameras[k]
        ax.plot([prior[0]], [prior[1]], "x", color="0.5",
                label="hand-measured cameras" if k == 0 else None)
    if n_cam:
        number_sensors(ax, scene.truth_cameras if scene.truth_cameras is not None
                       else scene.prior_cameras, "camera")
    if scene.truth_beacons is not None and len(scene.truth_beacons):
        ax.plot(scene.truth_beacons[:, 0], scene.truth_beacons[:, 1], "k^", ls="none",
                label="true beacons")
        number_sensors(ax, scene.truth_beacons, "beacon")
    elif len(scene.prior_beacons):
        number_sensors(ax, scene.prior_beacons, "beacon")
    if scene.room is not None:
        w, d = scene.room
        ax.plot([0, w, w, 0, 0], [0, 0, d, d, 0], color="0.3", lw=1.0)
    # The limits grow to fill the axes: a fixed-size box left the constrained layout pushing the
    # axes' labels and legend past the figure's edge for rooms of some aspect ratios.
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or scene.name)
    legend_beside(ax, fontsize=7)
    ax.grid(alpha=0.3)
    return fig


def plot_topview(scene: Scene, estimates: Mapping[str, Estimate], path: str | Path,
                 title: str | None = None) -> Path:
    """Save a PNG of :func:`topview_figure` at ``path`` (written under a temporary name)."""
    fig = topview_figure(scene, estimates, title)
    out = Path(path)
    tmp = out.with_name(f".{out.stem}.tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    return out
